import dataclasses
import math
import types as _types
from dataclasses import dataclass, field
from pathlib import Path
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


# --------------------------------------------------------------------------- the shipped YAML files

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def _shipped() -> dict[str, type]:
    """``configs/<file>`` -> the dataclass it maps onto."""
    from dkpos.io.config import RecordingConfig
    from dkpos.pipeline.config import PipelineConfig
    from dkpos.pipeline.e2e_training import ExperimentConfig
    from dkpos.pipeline.evaluate import EvaluationConfig
    from dkpos.recognition.config import ClassifierTrainConfig
    from dkpos.sim.config import SimConfig

    return {
        "pipeline.yaml": PipelineConfig,  # dkpos run (and the pipeline of train-end-to-end)
        "evaluate.yaml": EvaluationConfig,  # dkpos evaluate
        "sim.yaml": SimConfig,  # dkpos render
        "end_to_end.yaml": ExperimentConfig,  # dkpos train-end-to-end
        "classifier.yaml": ClassifierTrainConfig,  # dkpos train-classifier
        "io.yaml": RecordingConfig,  # --input of dkpos run and dkpos evaluate
    }


#: command -> its shipped file (the commands with --print-config).
COMMAND_FILES = {
    "run": "pipeline.yaml",
    "evaluate": "evaluate.yaml",
    "render": "sim.yaml",
    "train-end-to-end": "end_to_end.yaml",
}


def _differences(a, b, key: str = "") -> list[str]:
    """The dotted keys where the nested dicts ``a`` and ``b`` differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in list(a) + [k for k in b if k not in a]:
            out += _differences(a.get(k, "<absent>"), b.get(k, "<absent>"), f"{key}.{k}" if key else k)
        return out
    return [] if a == b else [f"{key}: dataclass {a!r}, YAML {b!r}"]


def test_every_shipped_yaml_is_a_commands_and_has_its_dataclass():
    assert {p.name for p in CONFIGS.glob("*.yaml")} == set(_shipped())
    assert set(COMMAND_FILES.values()) <= set(_shipped())


@pytest.mark.parametrize("name", sorted(_shipped()))
def test_the_dataclass_defaults_are_the_yaml_key_by_key(name):
    cls = _shipped()[name]
    diffs = _differences(to_dict(cls()), to_dict(load_config(cls, CONFIGS / name)))
    assert not diffs, f"{name} and {cls.__name__}() disagree:\n" + "\n".join(diffs)


def test_the_pipeline_yaml_lists_every_key():
    """configs/pipeline.yaml documents the whole tree of a run: every key is written out, with its comment."""
    import yaml

    from dkpos.pipeline.config import PipelineConfig

    def keys(d, prefix=""):
        out = set()
        for k, v in d.items():
            out.add(prefix + k)
            if isinstance(v, dict):
                out |= keys(v, f"{prefix}{k}.")
        return out

    written = yaml.safe_load((CONFIGS / "pipeline.yaml").read_text())
    assert keys(to_dict(PipelineConfig())) == keys(written)


def test_the_pipeline_config_is_one_tree():
    from dkpos.geometry.camera import KinectV1
    from dkpos.kinematics import ArmConfig
    from dkpos.pipeline.config import PipelineConfig
    from dkpos.tracking import ParticleFilterConfig

    cfg = PipelineConfig()
    names = [f.name for f in dataclasses.fields(cfg)]
    assert names[:7] == ["camera", "arm", "vision", "end_effector", "target", "tracking", "control"]
    assert cfg.camera == KinectV1() and cfg.arm == ArmConfig() and cfg.tracking == ParticleFilterConfig()
    assert cfg.tracking.motion_model == "position"  # the paper's state, as dkpos run has run it
    edited = load_config(PipelineConfig, CONFIGS / "pipeline.yaml", ["camera.fx=500", "arm.arm_length_m=0.5"])
    assert edited.camera.fx == 500.0 and edited.arm.arm_length_m == 0.5


def test_a_section_of_a_file_loads_onto_its_stage(tmp_path):
    from dkpos.geometry.camera import KinectV1
    from dkpos.tracking import ParticleFilterConfig

    cam = load_config(KinectV1, CONFIGS / "pipeline.yaml", ["depth.kind=inverse"], section="camera")
    assert cam == dataclasses.replace(KinectV1(), depth=dataclasses.replace(KinectV1().depth, kind="inverse"))
    p = tmp_path / "c.yaml"
    p.write_text("tracking:\n  num_particles: 0\nother: 1\n")
    with pytest.raises(ConfigError, match=r"c\.yaml'?: tracking\.num_particles: expected an int in \[1, "):
        load_config(ParticleFilterConfig, p, section="tracking")
    assert load_config(ParticleFilterConfig, p, section="absent") == ParticleFilterConfig()
    with pytest.raises(ConfigError, match=r"other: expected a mapping"):
        load_config(ParticleFilterConfig, p, section="other")


def test_default_config_path_finds_the_shipped_files():
    from dkpos.config import default_config_path

    for name in _shipped():
        assert default_config_path(name) == CONFIGS / name  # a checkout: configs/ beside the package
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        default_config_path("nope.yaml")
    for bad in ("", "../configs/pipeline.yaml", "configs/pipeline.yaml"):
        with pytest.raises(ValueError, match="file name"):
            default_config_path(bad)


def test_the_wheel_ships_the_configs_and_every_package():
    tomllib = pytest.importorskip("tomllib")
    from setuptools import find_packages

    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(tool["packages"]) == set(find_packages(str(ROOT), include=["dkpos", "dkpos.*"])) | {"dkpos.configs"}
    assert tool["package-dir"] == {"dkpos.configs": "configs"}
    assert "*.yaml" in tool["package-data"]["dkpos.configs"]


# --------------------------------------------------------------------------- the commands and their configs


def _print_config(capsys, argv: list[str]) -> tuple[int, str]:
    from dkpos.cli import main

    capsys.readouterr()
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse: an unknown flag
        rc = e.code
    return rc, capsys.readouterr().out


@pytest.mark.parametrize("command", sorted(COMMAND_FILES))
def test_print_config_prints_what_the_command_resolves_from_its_shipped_file(command, capsys, monkeypatch, tmp_path):
    import yaml

    import dkpos.config

    name = COMMAND_FILES[command]
    cls = _shipped()[name]
    rc, out = _print_config(capsys, [command, "--print-config"])
    assert rc == 0
    assert yaml.safe_load(out) == to_dict(load_config(cls, CONFIGS / name))
    (tmp_path / "printed.yaml").write_text(out)
    assert load_config(cls, tmp_path / "printed.yaml") == load_config(cls, CONFIGS / name)  # it loads back
    # the command reads the file default_config_path gives (the wheel's copy, or the checkout's)
    edited = tmp_path / name
    data = yaml.safe_load((CONFIGS / name).read_text()) or {}
    data[{"render": "fps", "train-end-to-end": "eval_seed"}.get(command, "seed")] = 7
    edited.write_text(yaml.safe_dump(data))
    monkeypatch.setattr(dkpos.config, "default_config_path", lambda n: edited if n == name else CONFIGS / n)
    rc, out = _print_config(capsys, [command, "--print-config"])
    assert rc == 0 and yaml.safe_load(out) == to_dict(load_config(cls, edited))


def test_print_config_applies_the_overrides_and_the_flags(capsys):
    import yaml

    rc, out = _print_config(capsys, ["run", "--print-config", "control.gain=0.25", "camera.depth.kind=inverse"])
    assert rc == 0 and out.startswith("# ")
    cfg = yaml.safe_load(out)
    assert cfg["control"]["gain"] == 0.25 and cfg["camera"]["depth"]["kind"] == "inverse"
    rc, out = _print_config(capsys, ["evaluate", "--print-config", "--count", "3", "pipeline.seed=2"])
    assert rc == 0 and yaml.safe_load(out)["count"] == 3 and yaml.safe_load(out)["pipeline"]["seed"] == 2
    rc, out = _print_config(capsys, ["render", "--print-config", "--frames", "5", "--ideal"])
    cfg = yaml.safe_load(out)
    assert rc == 0 and cfg["scene"]["num_frames"] == 5 and cfg["sensor"]["depth_noise"] is False
    rc, out = _print_config(capsys, ["train-end-to-end", "--print-config", "--quick"])
    assert rc == 0 and yaml.safe_load(out)["training"]["max_epochs"] == 2
    assert _print_config(capsys, ["run", "--print-config", "control.gain=7"])[0] == 2  # still checked


def test_train_classifier_prints_its_config(capsys):
    import yaml

    rc, out = _print_config(capsys, ["train-classifier", "--print-config"])
    assert rc == 0 and yaml.safe_load(out)["optim"]["lr"] == 0.01


def test_the_readers_default_to_the_shipped_io_yaml(monkeypatch, tmp_path):
    import argparse

    import dkpos.config
    from dkpos.io.cli import add_input_arguments, input_config

    edited = tmp_path / "io.yaml"
    edited.write_text("fps: 15.0\n")
    monkeypatch.setattr(dkpos.config, "default_config_path", lambda n: edited if n == "io.yaml" else CONFIGS / n)
    parser = argparse.ArgumentParser()
    add_input_arguments(parser)
    assert input_config(parser.parse_args([])).fps == 15.0


def test_dkpos_run_saves_the_config_it_ran_with(tmp_path, capsys):
    from dkpos.cli import main

    overrides = ["control.max_frames=8", "control.gain=0.4"]
    rc, printed = _print_config(capsys, ["run", "--print-config", *overrides])
    assert rc == 0
    main(["run", "--no-figures", "--quiet", "--output", str(tmp_path / "run"), *overrides])
    assert (tmp_path / "run" / "config.yaml").read_text() == printed
    assert (tmp_path / "run" / "table.csv").is_file()


def test_dkpos_render_saves_the_config_it_ran_with(tmp_path):
    from dkpos.cli import main
    from dkpos.sim.config import SimConfig
    from dkpos.sim.sensor import SensorModel

    out = tmp_path / "r"
    assert (
        main(["render", "--out", str(out), "--frames", "2", "--ideal", "--no-preview", "--set", "image_scale=8"]) == 0
    )
    cfg = load_config(SimConfig, out / "config.yaml")
    assert cfg.scene.num_frames == 2 and cfg.image_scale == 8 and cfg.sensor == SensorModel.ideal()


# --------------------------------------------------------------------------- references and the paper's values


def _yaml_references() -> list[str]:
    import re

    refs = set()
    for p in CONFIGS.glob("*.yaml"):
        for line in p.read_text().splitlines():
            if "#" in line:
                refs |= set(re.findall(r"\bdkpos(?:\.[A-Za-z_]\w*)+", line.split("#", 1)[1]))
    return sorted(r for r in refs if r.rsplit(".", 1)[1] not in ("json", "yaml", "py", "pt"))  # not file names


@pytest.mark.parametrize("ref", _yaml_references())
def test_every_reference_in_a_yaml_comment_resolves(ref):
    import importlib

    parts = ref.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)  # AttributeError: the comment names something that does not exist
        return
    pytest.fail(f"{ref}: no such module")


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:  # 0xFFFF, 1j
        return None


@pytest.mark.parametrize(
    "literal",
    [
        "0.0118",  # MOTION_THRESHOLD
        "3.5e-4",  # DEPTH_H
        "0.1236",  # DEPTH_K_M
        "0.076",  # WAIST_LENGTH_M
        "0.2142",  # TARGET_CENTROID_MM
        "507.0",  # TC_PIXEL
    ],
)
def test_a_paper_value_is_written_once_in_dkpos_paper(literal):
    """The paper's distinctive values appear as numbers in the code only in dkpos/paper.py (elsewhere: its names)."""
    import io
    import tokenize

    here = []
    for p in sorted((ROOT / "dkpos").rglob("*.py")):
        if p.name == "paper.py" and p.parent.name == "dkpos":
            continue
        for tok in tokenize.generate_tokens(io.StringIO(p.read_text()).readline):
            if tok.type == tokenize.NUMBER and _number(tok.string) == float(literal):
                here.append(f"{p.relative_to(ROOT)}:{tok.start[0]}")
    assert not here, f"{literal} is written in {here}"


def test_the_paper_values_are_the_defaults():
    import inspect

    from dkpos import paper
    from dkpos.pipeline.config import PipelineConfig
    from dkpos.vision.modules import MotionDetector
    from dkpos.vision.motion import frame_difference_mask, motion_masks

    cfg = PipelineConfig()
    assert cfg.vision.motion.threshold == paper.MOTION_THRESHOLD
    for fn in (frame_difference_mask, motion_masks, MotionDetector):
        assert inspect.signature(fn).parameters["threshold"].default == paper.MOTION_THRESHOLD
    assert (cfg.target.sor_k, cfg.target.sor_std_mul) == (paper.SOR_NEIGHBOURS, paper.SOR_STD_MUL)
    t = cfg.tracking
    assert (t.num_particles, t.process_noise_var, t.measurement_noise_var) == (
        paper.NUM_PARTICLES,
        paper.PROCESS_NOISE_VAR,
        paper.MEASUREMENT_NOISE_VAR,
    )
    assert cfg.permissible_mm == paper.PERMISSIBLE_MM and cfg.arm.waist_length_m == paper.WAIST_LENGTH_M
    d = cfg.camera.depth
    assert (d.H, d.K, d.O, d.L) == (paper.DEPTH_H, paper.DEPTH_K_M, paper.DEPTH_O_M, paper.DEPTH_L)
