from dataclasses import dataclass, field

import pytest

from dkpos.config import ConfigError, load_config, save_config, to_dict


@dataclass
class Inner:
    num_particles: int = 100
    process_noise: float = 10.0
    mode: str = "hard"


@dataclass
class Outer:
    name: str = "paper"
    inner: Inner = field(default_factory=Inner)
    permissible_mm: tuple[float, float, float] = (20.0, 25.0, 20.0)
    temperature: float | None = None
    flag: bool = False


def test_defaults_without_file():
    cfg = load_config(Outer)
    assert cfg == Outer()


def test_yaml_and_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("name: x\ninner:\n  num_particles: 50\npermissible_mm: [1, 2, 3]\n")
    cfg = load_config(Outer, p, ["inner.process_noise=2.5", "temperature=0.1", "flag=true"])
    assert cfg.name == "x" and cfg.inner.num_particles == 50 and cfg.inner.process_noise == 2.5
    assert cfg.permissible_mm == (1.0, 2.0, 3.0) and cfg.temperature == 0.1 and cfg.flag is True


def test_unknown_key_is_named(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("inner:\n  num_particle: 50\n")
    with pytest.raises(ConfigError, match=r"inner\.num_particle: unknown key"):
        load_config(Outer, p)
    with pytest.raises(ConfigError, match=r"inner\.nope: unknown key"):
        load_config(Outer, overrides=["inner.nope=1"])


def test_wrong_type_is_named():
    with pytest.raises(ConfigError, match=r"inner\.num_particles: expected int"):
        load_config(Outer, overrides=["inner.num_particles=abc"])
    with pytest.raises(ConfigError, match=r"inner\.num_particles: expected int"):
        load_config(Outer, overrides=["inner.num_particles=1.5"])
    with pytest.raises(ConfigError, match=r"flag: expected bool"):
        load_config(Outer, overrides=["flag=3"])
    with pytest.raises(ConfigError, match="expected 3 items"):
        load_config(Outer, overrides=["permissible_mm=[1, 2]"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_config(Outer, overrides=["inner.num_particles"])


def test_missing_and_malformed_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(Outer, tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(Outer, bad)


def test_save_round_trip(tmp_path):
    cfg = load_config(Outer, overrides=["inner.mode=soft", "temperature=0.5"])
    save_config(cfg, tmp_path / "out.yaml")
    assert load_config(Outer, tmp_path / "out.yaml") == cfg
    assert to_dict(cfg)["inner"]["mode"] == "soft"


@dataclass
class WithFactory:
    inner: Inner = field(default_factory=lambda: Inner(num_particles=7, mode="soft"))


def test_partial_mapping_refines_the_fields_own_default():
    cfg = load_config(WithFactory, overrides=["inner.process_noise=3.0"])
    assert cfg.inner == Inner(num_particles=7, process_noise=3.0, mode="soft")
