import dataclasses
import math
import types as _types
from dataclasses import dataclass, field
from typing import Annotated

import pytest

from dkpos.config import (
    ConfigError,
    ConfigTypeError,
    Count,
    Length,
    OddKernel,
    Range,
    Rule,
    check_fields,
    check_rule,
    from_dict,
    load_config,
    parse_override,
    save_config,
    to_dict,
)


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


# --------------------------------------------------------------------------- declared domains


@dataclass
class Ranged:
    threshold: Annotated[float, Range(gt=0, lt=1)] = 0.5
    ksize: OddKernel = 3
    count: Count = 2
    limit: Annotated[float, Range(gt=0, finite=False)] = math.inf
    plain: float = 1.0  # no Range: still finite
    vec: Annotated[tuple[float, float, float], Range(ge=0)] = (1.0, 2.0, 3.0)
    names: Annotated[list[str], Length(min=1), Rule(lambda v: len(set(v)) == len(v), "distinct names")] = field(
        default_factory=lambda: ["a"]
    )
    low: float = 1.0
    high: float = 2.0
    temperature: Annotated[float, Range(gt=0)] | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, self.low <= self.high, ("low", "high"), "low <= high")


@dataclass
class Holder:
    inner: Ranged = field(default_factory=Ranged)


def test_a_value_outside_its_range_names_the_key_the_value_and_the_range():
    cases = {
        "inner.threshold=0": r"^inner\.threshold: expected a finite float in \(0, 1\), got 0\.0$",
        "inner.threshold=.nan": r"^inner\.threshold: expected a finite float in \(0, 1\), got nan$",
        "inner.ksize=4": r"^inner\.ksize: expected an odd int in \[1, 31\], got 4$",
        "inner.ksize=0": r"^inner\.ksize: expected an odd int in \[1, 31\], got 0$",
        "inner.count=0": r"^inner\.count: expected an int >= 1, got 0$",
        "inner.limit=.nan": r"^inner\.limit: expected a float > 0, got nan$",
        "inner.plain=.inf": r"^inner\.plain: expected a finite float, got inf$",
        "inner.vec=[1, -2, 3]": r"^inner\.vec\[1\]: expected a finite float >= 0, got -2\.0$",
        "inner.names=[]": r"^inner\.names: expected at least 1 items, got 0",
        "inner.names=[a, a]": r"^inner\.names: expected distinct names, got \['a', 'a'\]$",
        "inner.temperature=0": r"^inner\.temperature: expected a finite float > 0, got 0\.0$",
        "inner.low=3": r"^inner\.low: expected low <= high, got inner\.low=3\.0, inner\.high=2\.0$",
    }
    for override, pattern in cases.items():
        with pytest.raises(ConfigError, match=pattern):
            load_config(Holder, overrides=[override])
    cfg = load_config(Holder, overrides=["inner.limit=.inf", "inner.temperature=0.1", "inner.ksize=1"])
    assert cfg.inner.limit == math.inf and cfg.inner.temperature == 0.1 and cfg.inner.ksize == 1


def test_building_a_config_in_python_checks_it_too():
    with pytest.raises(ConfigError, match=r"^Ranged\.threshold: expected a finite float in \(0, 1\), got inf$"):
        Ranged(threshold=math.inf)
    rule = r"^Ranged\.low: expected low <= high, got Ranged\.low=5\.0, Ranged\.high=2\.0$"
    with pytest.raises(ConfigError, match=rule):
        Ranged(low=5, high=2)
    with pytest.raises(ConfigTypeError, match=r"^Ranged\.count: expected int, got 2\.5$") as e:
        Ranged(count=2.5)
    assert isinstance(e.value, TypeError) and isinstance(e.value, ValueError)
    r = Ranged(threshold=1 / 4, vec=[0, 0, 1])  # normalised as a load would give it
    assert r.vec == (0.0, 0.0, 1.0) and isinstance(r.vec[0], float)
    with pytest.raises(ConfigError, match=r"^Ranged\.threshold"):
        dataclasses.replace(r, threshold=-1.0)


def test_from_dict_names_nested_keys_under_the_prefix():
    with pytest.raises(ConfigError, match=r"^top\.inner\.high: expected a finite float, got nan$"):
        from_dict(Holder, {"inner": {"high": float("nan")}}, prefix="top")
    with pytest.raises(ConfigError, match=r"^inner\.low: expected low <= high"):
        from_dict(Holder, {"inner": {"low": 9.0}})


def test_overrides_that_are_not_plain_yaml_are_one_line_errors(tmp_path):
    marker = tmp_path / "ran"
    for text, key in (
        (f'inner.count=!!python/object/apply:os.system ["touch {marker}"]', "inner.count"),
        ("inner.vec=[1", "inner.vec"),
        ("inner.names={a: [1", "inner.names"),
        ("inner.count=*undefined_alias", "inner.count"),
    ):
        with pytest.raises(ConfigError) as e:
            parse_override(text)
        msg = str(e.value)
        assert msg.startswith(f"{key}: the value ") and "not plain YAML" in msg and "\n" not in msg, msg
    assert not marker.exists()
    assert parse_override("a.b=[1, 2]") == (["a", "b"], [1, 2])


def test_file_errors_are_one_line_and_name_the_file_and_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("inner:\n  vec: [1, 2\n")
    with pytest.raises(ConfigError) as e:
        load_config(Holder, bad)
    assert "bad.yaml" in str(e.value) and "\n" not in str(e.value)
    ranged = tmp_path / "ranged.yaml"
    ranged.write_text("inner:\n  threshold: 2\n")
    with pytest.raises(ConfigError, match=r"ranged\.yaml'?: inner\.threshold: expected a finite float in \(0, 1\)"):
        load_config(Holder, ranged)


# --------------------------------------------------------------------------- the CLI's error handling


def _fake_command(monkeypatch, exc: BaseException):
    from dkpos import cli

    def main(args):
        raise exc

    module = _types.SimpleNamespace(add_arguments=lambda parser: None, main=main)
    monkeypatch.setitem(cli.COMMANDS, "fake", ("tests.fake", "a command that fails"))
    monkeypatch.setattr(cli, "_load", lambda name: module if name == "fake" else None)
    return cli


def test_cli_reports_user_errors_in_one_line(monkeypatch, capsys):
    from dkpos.errors import CheckpointError
    from dkpos.io.errors import RecordingError

    for exc in (
        ConfigError("control.gain: expected a finite float in (0, 1], got nan"),
        CheckpointError("checkpoint 'x.pt': spec: expected a field of every checkpoint, got nothing"),
        RecordingError("rec: no readable frame\n(12 corrupt)"),
    ):
        cli = _fake_command(monkeypatch, exc)
        assert cli.main(["fake"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("dkpos fake: ") and "Traceback" not in err, err
        assert " ".join(str(exc).split()) in err


def test_cli_keeps_the_traceback_of_internal_errors(monkeypatch):
    for exc in (RuntimeError("a bug"), KeyError("spec"), ValueError("an unexpected internal ValueError")):
        cli = _fake_command(monkeypatch, exc)
        with pytest.raises(type(exc)):
            cli.main(["fake"])
