"""Every config key has a declared domain, the defaults and the shipped YAML files lie in it, and a value outside
it is refused, at load and in Python, with the key named.

The walk starts at the top-level config of every command (every file in ``configs/``) and of the studies, and
follows the nested dataclasses, so a config added later is covered without editing this file.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Annotated, Any

import pytest

from dkpos.config import ConfigError, Length, Range, Rule, from_dict, load_config

ROOT = Path(__file__).resolve().parents[2]


def _top_level() -> dict[str, type]:
    """``configs/<name>.yaml`` -> the dataclass it maps onto: the commands' configs (the camera, the arm, the
    vision stage and the particle filter are sections of ``pipeline``)."""
    from dkpos.io.config import RecordingConfig
    from dkpos.pipeline.config import PipelineConfig
    from dkpos.pipeline.e2e_training import ExperimentConfig
    from dkpos.pipeline.evaluate import EvaluationConfig
    from dkpos.recognition.config import ClassifierTrainConfig
    from dkpos.sim.config import SimConfig

    return {
        "pipeline": PipelineConfig,  # dkpos run
        "evaluate": EvaluationConfig,  # dkpos evaluate
        "sim": SimConfig,  # dkpos render
        "classifier": ClassifierTrainConfig,  # dkpos train-classifier
        "end_to_end": ExperimentConfig,  # dkpos train-end-to-end
        "io": RecordingConfig,  # --input of run and evaluate
    }


def _roots() -> list[type]:
    """Where the walk starts: the commands' configs and the configs of the studies (which have no YAML file)."""
    from dkpos.studies.distal import DistalTrackerConfig

    return [*_top_level().values(), DistalTrackerConfig]


def _strip(tp: Any) -> tuple[Any, list]:
    """``(type without Annotated, the marks of every Annotated level on the way)``."""
    marks: list = []
    while typing.get_origin(tp) is Annotated:
        args = typing.get_args(tp)
        tp, marks = args[0], marks + list(args[1:])
    return tp, marks


def _leaves(tp: Any) -> tuple[set, list]:
    """The scalar types a field holds (through Optional, lists and tuples) and every mark met on the way."""
    tp, marks = _strip(tp)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType, list, tuple):
        out: set = set()
        for arg in typing.get_args(tp):
            if arg is type(None) or arg is Ellipsis:
                continue
            sub, sub_marks = _leaves(arg)
            out |= sub
            marks = marks + sub_marks
        return out, marks
    return {tp}, marks


def _walk() -> dict[type, dict[str, Any]]:
    """Every config dataclass reachable from the top-level ones -> its field hints (with the Annotated marks)."""
    seen: dict[type, dict[str, Any]] = {}
    todo = _roots()
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        hints = typing.get_type_hints(cls, include_extras=True)
        seen[cls] = hints
        for f in dataclasses.fields(cls):
            leaves, _ = _leaves(hints[f.name])
            todo += [t for t in leaves if dataclasses.is_dataclass(t)]
    return seen


CONFIGS = _walk()
NUMERIC = [
    (cls, name)
    for cls, hints in CONFIGS.items()
    for name in hints
    if {int, float} & _leaves(hints[name])[0] and name in {f.name for f in dataclasses.fields(cls)}
]


def _range(cls: type, name: str) -> list[Range]:
    return [m for m in _leaves(CONFIGS[cls][name])[1] if isinstance(m, Range)]


def test_the_walk_reaches_every_stage():
    names = {c.__name__ for c in CONFIGS}
    assert {
        "PipelineConfig", "VisionConfig", "MotionConfig", "SegmentConfig", "EndEffectorConfig", "TargetConfig",
        "ParticleFilterConfig", "ControlConfig", "EvaluationConfig", "ExperimentConfig", "EndToEndConfig",
        "MiscalibrationConfig", "TrainingConfig", "SimConfig", "SceneConfig", "SensorModel", "ShapeSampleConfig",
        "ClassifierTrainConfig", "NetConfig", "OptimConfig", "RecordingConfig", "KinectV1", "DepthModel",
        "ArmConfig", "DistalTrackerConfig",
    } <= names  # fmt: skip
    assert len(NUMERIC) > 150


def test_every_shipped_yaml_has_its_dataclass():
    assert {p.stem for p in (ROOT / "configs").glob("*.yaml")} == set(_top_level())


@pytest.mark.parametrize("cls,name", NUMERIC, ids=[f"{c.__name__}.{n}" for c, n in NUMERIC])
def test_every_numeric_field_declares_a_range(cls, name):
    assert _range(cls, name), f"{cls.__name__}.{name}: no Range declared beside its type"


@pytest.mark.parametrize("cls", list(CONFIGS), ids=[c.__name__ for c in CONFIGS])
def test_defaults_pass_and_post_init_checks(cls):
    default = cls()  # the defaults pass their own declarations
    assert dataclasses.is_dataclass(default)
    field_names = [f.name for f in dataclasses.fields(cls)]
    assert "__post_init__" in vars(cls), f"{cls.__name__}: no __post_init__, so construction is not checked"
    # a wrong type in any field is refused on construction, naming the class and the field
    name = field_names[0]
    with pytest.raises(ConfigError, match=rf"{cls.__name__}\.{name}"):
        dataclasses.replace(default, **{name: object()})


@pytest.mark.parametrize("name", sorted(_top_level()))
def test_shipped_yaml_loads(name):
    cls = _top_level()[name]
    cfg = load_config(cls, ROOT / "configs" / f"{name}.yaml")
    assert isinstance(cfg, cls)


def _outside(r: Range, is_int: bool) -> list:
    """Values just outside ``r`` (and NaN / inf for floats)."""
    out: list = []
    if r.gt is not None:
        out.append(int(r.gt) if is_int and float(r.gt).is_integer() else r.gt)
    if r.ge is not None:
        out.append(int(r.ge) - 1 if is_int else r.ge - max(1e-6, abs(r.ge) * 1e-3))
    if r.lt is not None:
        out.append(int(r.lt) if is_int and float(r.lt).is_integer() else r.lt)
    if r.le is not None:
        out.append(int(r.le) + 1 if is_int else r.le + max(1e-6, abs(r.le) * 1e-3))
    if r.odd:
        lo = r.ge if r.ge is not None else 1
        out.append(int(lo) + 1 if int(lo) % 2 else int(lo))
    if not is_int:
        out.append(float("nan"))
        if r.finite:
            out += [float("inf"), float("-inf")]
    return out


def _scalar_cases():
    for cls, name in NUMERIC:
        tp, _ = _strip(CONFIGS[cls][name])
        leaves, _ = _leaves(CONFIGS[cls][name])
        if typing.get_origin(tp) in (list, tuple):
            continue  # sequences: below
        is_int = int in leaves
        for r in _range(cls, name):
            for v in _outside(r, is_int):
                yield cls, name, v


SCALAR_CASES = list(_scalar_cases())


@pytest.mark.parametrize("cls,name,value", SCALAR_CASES, ids=[f"{c.__name__}.{n}={v!r}" for c, n, v in SCALAR_CASES])
def test_a_value_outside_the_range_is_refused(cls, name, value):
    with pytest.raises(ConfigError, match=rf"^{cls.__name__}\.{name}: expected") as e:
        dataclasses.replace(cls(), **{name: value})
    assert repr(value) in str(e.value) or str(value) in str(e.value)
    with pytest.raises(ConfigError, match=rf"^outer\.{name}: expected"):
        from_dict(cls, {name: value}, prefix="outer")


def _sequence_cases():
    for cls, name in NUMERIC:
        tp, marks = _strip(CONFIGS[cls][name])
        if typing.get_origin(tp) not in (list, tuple) and not any(isinstance(m, (Length, Rule)) for m in marks):
            continue
        default = getattr(cls(), name)
        if not default:
            continue
        first = default[0]
        bad = float("nan") if isinstance(first, float) else (list(first[:-1]) if isinstance(first, list) else -(10**9))
        yield cls, name, [bad, *default[1:]]


SEQUENCE_CASES = list(_sequence_cases())


@pytest.mark.parametrize("cls,name,value", SEQUENCE_CASES, ids=[f"{c.__name__}.{n}" for c, n, _ in SEQUENCE_CASES])
def test_a_bad_item_is_refused(cls, name, value):
    with pytest.raises(ConfigError, match=rf"^{cls.__name__}\.{name}"):
        dataclasses.replace(cls(), **{name: value})


def _dotted(cls: type, prefix: str = ""):
    """Every numeric scalar key of ``cls`` as a dotted path, with its Range."""
    hints = CONFIGS[cls]
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        leaves, _ = _leaves(hints[f.name])
        nested = [t for t in leaves if dataclasses.is_dataclass(t)]
        if nested:
            yield from _dotted(nested[0], key + ".")
        elif {int, float} & leaves and typing.get_origin(_strip(hints[f.name])[0]) not in (list, tuple):
            yield key, float in leaves


@pytest.mark.parametrize("name", ["pipeline", "evaluate", "sim", "classifier", "end_to_end", "io"])
def test_every_key_of_a_command_is_checked_at_load(name):
    """NaN (floats) and a negative billion (ints) for every key of a command's config: refused, the key named."""
    cls = _top_level()[name]
    keys = list(_dotted(cls))
    assert keys
    for key, is_float in keys:
        value = ".nan" if is_float else "-1000000000"
        with pytest.raises(ConfigError, match="^" + re.escape(key) + ": expected"):
            load_config(cls, None, [f"{key}={value}"])


def test_a_rigid_pose_passes_and_others_do_not():
    from dkpos.pipeline.config import PipelineConfig

    c, s = round(math.cos(0.5), 6), round(math.sin(0.5), 6)  # a rotation written to 6 digits
    ok = [[c, -s, 0.0, 0.1], [s, c, 0.0, -0.2], [0.0, 0.0, 1.0, 1.5], [0.0, 0.0, 0.0, 1.0]]
    assert PipelineConfig(T_base_cam=ok).T_base_cam == ok
    for bad in (
        [[1.0, 0.0], [0.0, 1.0]],  # 2x2
        [[2.0, 0, 0, 0], [0, 2.0, 0, 0], [0, 0, 2.0, 0], [0, 0, 0, 1.0]],  # scaled
        [[0.0, 1, 0, 0], [1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]],  # a reflection (det -1)
        [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0.5, 1.0]],  # projective last row
        [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0]],  # 3x4
    ):
        with pytest.raises(ConfigError, match="T_base_cam: expected a 4x4 rigid transform"):
            PipelineConfig(T_base_cam=bad)


def test_cross_field_rules_name_every_key():
    from dkpos.pipeline.config import PipelineConfig

    with pytest.raises(ConfigError) as e:
        load_config(PipelineConfig, None, ["vision.segment.canny_low=200"])
    msg = str(e.value)
    assert msg.startswith("vision.segment.canny_low: expected") and "vision.segment.canny_high=150.0" in msg
    with pytest.raises(ConfigError, match=r"^SegmentConfig\.canny_low: expected"):
        from dkpos.vision.config import SegmentConfig

        SegmentConfig(canny_low=10.0, canny_high=5.0)
