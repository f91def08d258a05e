"""Typed configuration: YAML files in ``configs/`` mapped onto dataclasses, every key checked against its domain.

Each stage declares its settings as a (nested) dataclass whose defaults are the paper's values.
:func:`load_config` reads a YAML file onto it and applies command-line overrides of single keys
(``"tracking.num_particles=200"``). An unknown key, a value of the wrong type or a value outside the
key's range raises :class:`ConfigError` naming the full dotted key, the value and what was expected,
before any work is done, so a typo or a nonsense value never passes silently.

Declaring a key's domain
------------------------

A field declares its range beside its type, with ``typing.Annotated``::

    threshold: Annotated[float, Range(gt=0, lt=1)] = MOTION_THRESHOLD   # a step on gray in [0,1]
    median_ksize: OddKernel = 3                                         # a named domain (below)
    permissible_mm: Annotated[tuple[float, float, float], Range(gt=0)] = PERMISSIBLE_MM
    qlim_low_deg: Annotated[list[float], Range(ge=-360, le=360), Length(5)] = ...
    T_base_cam: Annotated[list[list[float]] | None, Range(), RIGID_TRANSFORM] = None

- :class:`Range` bounds a number (``ge``/``gt``/``le``/``lt``, ``odd``); on a list or tuple it bounds
  every item. A float must be finite: NaN never passes, and ``Range(finite=False)`` lets +-inf through.
  A float that has no Range is still checked to be finite.
- :class:`Length` bounds the number of items of a list or tuple.
- :class:`Rule` is any other check of one value (:data:`RIGID_TRANSFORM`: a 4x4 rigid transform;
  :data:`NON_EMPTY`: a string with something in it).
- ``Literal[...]`` restricts a string to its choices, also inside a list (``tuple[Literal["open", ...], ...]``).
- Named domains for the common cases: :data:`Count` (an int >= 1), :data:`Seed` (an int in [0, 2^32)),
  :data:`Positive`, :data:`NonNegative`, :data:`Fraction` (a float in [0,1]), :data:`Finite`,
  :data:`OddKernel` (an odd window side in [1, 31]).

A default that is one of the paper's values uses its name in :mod:`dkpos.paper` (``MOTION_THRESHOLD``), so
each paper value is written once.

The dataclass's ``__post_init__`` calls :func:`check_fields`, so the same checks run when a config is
built in Python (``ParticleFilterConfig(process_noise_var=float("inf"))`` raises too, and so does
``dataclasses.replace``); rules between fields (Canny ``low <= high``) follow it as
``check_rule(self, ok, ("canny_low", "canny_high"), "canny_low <= canny_high")``. Loaded from YAML, the
error names the dotted key (``vision.segment.canny_low``); built in Python, the class and the field
(``SegmentConfig.canny_low``). A config changed by attribute assignment after it was built is not
checked again.

A value of the wrong type raises :class:`ConfigTypeError` (a ``ConfigError`` and a ``TypeError``). Both are
user errors (:class:`dkpos.errors.UserError`), which the ``dkpos`` command reports in one line with exit status 2.

The shipped files
-----------------

``configs/`` holds one YAML file per command (``pipeline.yaml`` for ``dkpos run``, ``evaluate.yaml``,
``sim.yaml`` for ``dkpos render``, ``classifier.yaml``, ``end_to_end.yaml``, ``io.yaml`` for ``--input``), each
equal, key by key, to its dataclass's defaults (``tests/test_config.py`` checks it). The wheel ships the
folder as ``dkpos/configs``; :func:`default_config_path` finds a file there or, in a source checkout, in
``configs/`` beside the package, so an installed ``dkpos`` and a checkout run the same settings. Every command
writes the configuration it resolved (file, then overrides) as ``config.yaml`` beside its outputs, and
``--print-config`` prints it (:func:`dump_config`) without running.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, TypeVar

from dkpos import config_domains
from dkpos.config_domains import *  # noqa: F403  (the domains are public names of dkpos.config)
from dkpos.config_domains import ConfigError, ConfigTypeError, Length, Range, Rule, _RuleError, _short

__all__ = [
    *config_domains.__all__,
    "check_fields",
    "check_rule",
    "from_dict",
    "to_dict",
    "load_config",
    "parse_override",
    "save_config",
    "dump_config",
    "config_header",
    "default_config_path",
]

T = TypeVar("T")


# --------------------------------------------------------------------------------------------- checking


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Annotated:
        return _type_name(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        return " or ".join("None" if a is type(None) else _type_name(a) for a in typing.get_args(tp))
    if origin is not None:
        return getattr(origin, "__name__", str(origin))
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str, ranged: bool = False) -> Any:
    """Check ``value`` against the annotation ``tp`` (type, then any declared domain); convert where lossless.

    ``ranged``: a :class:`Range` above checks the numbers' finiteness (so plain floats skip it here).
    """
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin is Annotated:
        base, marks = args[0], args[1:]
        value = _coerce(value, base, key, ranged or any(isinstance(m, Range) for m in marks))
        if value is not None:
            for m in marks:
                if isinstance(m, (Range, Length, Rule)):
                    m.check(value, key)
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        arms = [a for a in args if a is not type(None)]
        if len(arms) == 1:
            if value is None:
                raise ConfigTypeError(f"{key}: expected {_type_name(tp)}, got None")
            return _coerce(value, arms[0], key, ranged)
        for arg in arms:
            try:
                return _coerce(value, arg, key, ranged)
            except ConfigError:
                continue
        raise ConfigTypeError(f"{key}: expected {_type_name(tp)}, got {_short(value)}")
    if origin is typing.Literal:
        if isinstance(value, bool) or value not in args:
            raise ConfigError(f"{key}: expected one of {list(args)}, got {_short(value)}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigTypeError(f"{key}: expected a mapping for {tp.__name__}, got {_short(value)}")
        return from_dict(tp, value, prefix=key)
    if origin in (list, tuple) or tp in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigTypeError(f"{key}: expected a list, got {_short(value)}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{key}: expected {len(args)} items, got {len(value)}: {_short(value)}")
            items = [_coerce(v, a, f"{key}[{i}]", ranged) for i, (v, a) in enumerate(zip(value, args))]
        else:
            item_tp = args[0] if args else Any
            items = [_coerce(v, item_tp, f"{key}[{i}]", ranged) for i, v in enumerate(value)]
        return tuple(items) if (origin is tuple or tp is tuple) else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigTypeError(f"{key}: expected a mapping, got {_short(value)}")
        vt = args[1] if len(args) == 2 else Any
        return {k: _coerce(v, vt, f"{key}.{k}", ranged) for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigTypeError(f"{key}: expected bool, got {_short(value)}")
        return value
    if tp is int:
        if type(value) is int:
            return value
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ConfigTypeError(f"{key}: expected int, got {_short(value)}")
        return int(value)
    if tp is float:
        if type(value) is not float and (isinstance(value, bool) or not isinstance(value, numbers.Real)):
            raise ConfigTypeError(f"{key}: expected float, got {_short(value)}")
        value = float(value)
        if not ranged and not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite float, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigTypeError(f"{key}: expected str, got {_short(value)}")
        return value
    if tp is Path:
        if not isinstance(value, (str, Path)):
            raise ConfigTypeError(f"{key}: expected a path, got {_short(value)}")
        return Path(value)
    if isinstance(tp, type):
        if not isinstance(value, tp):
            raise ConfigTypeError(f"{key}: expected {tp.__name__}, got {_short(value)}")
        return value
    return value


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls, include_extras=True)


def check_fields(cfg: Any) -> None:
    """Check every field of the config dataclass ``cfg`` against its declared type and domain (``__post_init__``).

    Values are normalised in place as :func:`load_config` would give them (an int in a float field becomes
    a float, a list in a tuple field a tuple).

    Raises:
        ConfigError: naming ``ClassName.field``, the value and what was expected.
    """
    cls = type(cfg)
    hints = _hints(cls)
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        new = _coerce(value, hints[f.name], f"{cls.__name__}.{f.name}")
        if new is not value:
            object.__setattr__(cfg, f.name, new)


def check_rule(cfg: Any, ok: bool, fields: str | Sequence[str], expected: str) -> None:
    """Raise a :class:`ConfigError` naming ``fields`` of ``cfg`` and their values unless the rule ``ok`` holds.

    Args:
        cfg: the config dataclass (in its ``__post_init__``, after :func:`check_fields`).
        ok: the rule's outcome.
        fields: the fields it relates, the one to change first (``("canny_low", "canny_high")``).
        expected: the rule, in words (``"canny_low <= canny_high"``).
    """
    if ok:
        return
    names = (fields,) if isinstance(fields, str) else tuple(fields)
    raise _RuleError(type(cfg).__name__, names, tuple(getattr(cfg, n) for n in names), expected)


def from_dict(cls: type[T], data: Mapping[str, Any], prefix: str = "") -> T:
    """Build dataclass ``cls`` from a nested mapping, checking keys, types and domains."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"from_dict: {cls!r} is not a dataclass")
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or cls.__name__}: expected a mapping, got {_short(data)}")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else str(name)
        if name not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{key}: unknown key (known keys of {cls.__name__}: {known})")
        default = _default_of(fields[name])
        if isinstance(value, Mapping) and dataclasses.is_dataclass(default) and not isinstance(default, type):
            # A partial mapping refines the field's own default (which may differ from its class's defaults).
            value = _merge(to_dict(default), value)
        kwargs[name] = _coerce(value, hints[name], key)
    try:
        return cls(**kwargs)
    except _RuleError as e:
        raise e.under(prefix) from None
    except (TypeError, ValueError) as e:
        if isinstance(e, ConfigError):
            raise
        # A check of the class's own that names one of its fields ("max_depth: expected ...") is put under the
        # dotted key of that field; any other message under the key of the config.
        msg = " ".join(str(e).split())
        head = msg.split(":", 1)[0].strip()
        error = ConfigTypeError if isinstance(e, TypeError) else ConfigError
        if head in fields:
            raise error(f"{prefix}.{msg}" if prefix else msg) from e
        raise error(f"{prefix or cls.__name__}: {msg}") from e


def _default_of(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None


def _merge(base: dict, update: Mapping) -> dict:
    out = dict(base)
    for k, v in update.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out


def to_dict(obj: Any) -> Any:
    """Plain nested dict/list form of a config dataclass (YAML-serialisable)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _yaml_problem(e: Exception) -> str:
    """A YAML error in one line: what is wrong and where (line and column of the text parsed)."""
    problem = getattr(e, "problem", None)
    if not problem:
        return " ".join(str(e).split())
    context = getattr(e, "context", None)
    mark = getattr(e, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return " ".join(f"{context + ': ' if context else ''}{problem}{where}".split())


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``"a.b.c=value"`` into ``(["a","b","c"], value)``; the value is parsed as plain YAML.

    Raises:
        ConfigError: no ``=``, an empty key, or a value that is not plain YAML (malformed, or a tag such as
            ``!!python/object``, which the safe loader refuses without running anything); the message is one
            line and starts with the key.
    """
    import yaml

    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected KEY=VALUE, e.g. tracking.num_particles=200")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r}: empty key")
    if not raw.strip():
        return key.split("."), ""
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError as e:
        raise ConfigError(f"{key}: the value {_short(raw)} is not plain YAML ({_yaml_problem(e)})") from None
    return key.split("."), value


def _set_nested(data: dict, path: list[str], value: Any) -> None:
    node = data
    for part in path[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            child = {}
            node[part] = child
        node = child
    node[path[-1]] = value


def load_config(
    cls: type[T],
    path: str | Path | None = None,
    overrides: Iterable[str] = (),
    section: str | None = None,
) -> T:
    """Load ``cls`` from the YAML file ``path`` (defaults when ``None``) and apply overrides.

    Args:
        cls: the config dataclass.
        path: a YAML file whose keys are a subset of ``cls``'s fields.
        overrides: ``"key.sub=value"`` strings, applied after the file (keys of ``cls``, not of the file).
        section: a dotted key of the file whose mapping is ``cls``'s, e.g.
            ``load_config(KinectV1, default_config_path("pipeline.yaml"), section="camera")``; ``None``: the
            whole file. A section the file leaves out gives the defaults.

    Raises:
        ConfigError: unknown key, wrong type, a value outside its range, an unreadable or malformed file
            (the file's errors name the file, then the key).
    """
    import yaml

    data: dict[str, Any] = {}
    base: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config file {str(p)!r} does not exist")
        try:
            loaded = yaml.safe_load(p.read_text())
        except yaml.YAMLError as e:
            raise ConfigError(f"config file {str(p)!r} is not valid YAML: {_yaml_problem(e)}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"config file {str(p)!r} cannot be read: {e}") from None
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"config file {str(p)!r}: expected a mapping at the top level")
        data = loaded
        for i, part in enumerate(section.split(".") if section else ()):
            data = data.get(part, {})
            if data is None:
                data = {}
            if not isinstance(data, dict):
                key = ".".join(section.split(".")[: i + 1])
                raise ConfigError(f"config file {str(p)!r}: {key}: expected a mapping, got {_short(data)}")
        try:
            base = to_dict(from_dict(cls, data, prefix=section or ""))  # validate the file before overrides
        except ConfigError as e:
            raise ConfigError(f"config file {str(p)!r}: {e}") from None
    else:
        base = to_dict(from_dict(cls, data))
    for text in overrides:
        keys, value = parse_override(text)
        _set_nested(base, keys, value)
    return from_dict(cls, base)


def dump_config(obj: Any, header: str | None = None) -> str:
    """A config dataclass as YAML text (keys in field order), after ``header`` as ``#`` comment lines.

    :func:`load_config` of the text gives the config back.
    """
    import yaml

    class Dumper(yaml.SafeDumper):
        pass

    def sequence(dumper: yaml.SafeDumper, items: list) -> Any:  # a list of scalars on one line: [20.0, 25.0, 20.0]
        flow = not any(isinstance(v, (list, dict)) for v in items)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", items, flow_style=flow)

    Dumper.add_representer(list, sequence)
    lines = [f"# {line}".rstrip() for line in header.splitlines()] if header else []
    body = yaml.dump(to_dict(obj), Dumper=Dumper, sort_keys=False, width=120)
    return "".join(f"{line}\n" for line in lines) + body


def config_header(command: str, inputs: str = "file, then overrides") -> str:
    """The comment a command puts above the config it prints (``--print-config``) and saves (``config.yaml``)."""
    return f"The settings `{command}` resolved ({inputs}); `{command} --config FILE` runs them again."


def save_config(obj: Any, path: str | Path, header: str | None = None) -> None:
    """Write a config dataclass as YAML (:func:`dump_config`)."""
    Path(path).write_text(dump_config(obj, header))


def default_config_path(name: str) -> Path:
    """The shipped ``configs/<name>`` (``"pipeline.yaml"``, ...) that a command reads when given no ``--config``.

    The copy inside the installed package (``dkpos/configs/``, where the wheel puts the folder), else, in a
    source checkout (an editable install), the one in ``configs/`` beside the package.

    Raises:
        ValueError: ``name`` is not a plain file name.
        FileNotFoundError: no such shipped file (a typo, or an install without its package data).
    """
    if not name or Path(name).name != name:
        raise ValueError(f"name: expected a file name in configs/, e.g. 'pipeline.yaml', got {name!r}")
    package = Path(__file__).resolve().parent
    folders = [package / "configs"]
    if (package.parent / "pyproject.toml").is_file():  # a source checkout: configs/ beside the package
        folders.append(package.parent / "configs")
    for folder in folders:
        path = folder / name
        if path.is_file():
            return path
    raise FileNotFoundError(f"{name}: not among the shipped configs (looked in {', '.join(map(str, folders))})")
