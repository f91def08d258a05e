"""The domains of configuration keys: :class:`Range`, :class:`Length`, :class:`Rule`, the named domains, and
the errors a bad value raises. :mod:`dkpos.config` re-exports every name; see its docstring for their use.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Annotated, Any

from dkpos.errors import UserError

__all__ = [
    "ConfigError",
    "ConfigTypeError",
    "Range",
    "Length",
    "Rule",
    "RIGID_TOLERANCE",
    "RIGID_TRANSFORM",
    "NON_EMPTY",
    "Count",
    "Seed",
    "Positive",
    "NonNegative",
    "Fraction",
    "Finite",
    "OddKernel",
]


class ConfigError(UserError):
    """A configuration key is unknown, or its value has the wrong type or lies outside the key's range.

    The message starts with the key (``"control.gain: expected ..., got nan"``).
    """


class ConfigTypeError(ConfigError, TypeError):
    """A value of the wrong type for its key (also a ``TypeError``, as for any argument of the wrong type)."""


class _RuleError(ConfigError):
    """A rule between fields failed; rendered again with the dotted key of the config that holds them."""

    def __init__(self, owner: str, fields: tuple[str, ...], values: tuple, expected: str):
        self.owner, self.fields, self.values, self.expected = owner, fields, values, expected
        super().__init__(self._render(lambda f: f"{owner}.{f}"))

    def _render(self, key: Callable[[str], str]) -> str:
        got = ", ".join(f"{key(f)}={_short(v)}" for f, v in zip(self.fields, self.values))
        return f"{key(self.fields[0])}: expected {self.expected}, got {got}"

    def under(self, prefix: str) -> ConfigError:
        return ConfigError(self._render(lambda f: f"{prefix}.{f}" if prefix else f))


def _short(value: Any, limit: int = 200) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _num(x: float) -> str:
    """A bound as people write it: 1, 0.5, 4096, 1e+12."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e6:
        return str(int(x))
    short = format(x, "g")
    return short if float(short) == x else repr(x)


# --------------------------------------------------------------------------------------------- declarations


@dataclasses.dataclass(frozen=True)
class Range:
    """The domain of a number (or of every number in a list or tuple): bounds, oddness, finiteness.

    Args:
        ge, gt, le, lt: inclusive / exclusive bounds (``None``: unbounded on that side).
        odd: the number must be an odd int (window sides).
        finite: a float must be finite (NaN is always refused; ``False`` admits +-inf).
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    odd: bool = False
    finite: bool = True

    def contains(self, v: float) -> bool:
        if isinstance(v, float) and (math.isnan(v) or (self.finite and math.isinf(v))):
            return False
        if self.ge is not None and not v >= self.ge:
            return False
        if self.gt is not None and not v > self.gt:
            return False
        if self.le is not None and not v <= self.le:
            return False
        if self.lt is not None and not v < self.lt:
            return False
        return not self.odd or (isinstance(v, int) and v % 2 == 1)

    def describe(self, v: Any) -> str:
        if self.odd:
            what = "an odd int"
        elif isinstance(v, float):
            what = "a finite float" if self.finite else "a float"
        else:
            what = "an int"
        lo = ("[", self.ge) if self.ge is not None else ("(", self.gt) if self.gt is not None else None
        hi = ("]", self.le) if self.le is not None else (")", self.lt) if self.lt is not None else None
        if lo and hi:
            return f"{what} in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
        if lo:
            return f"{what} {'>=' if lo[0] == '[' else '>'} {_num(lo[1])}"
        if hi:
            return f"{what} {'<=' if hi[0] == ']' else '<'} {_num(hi[1])}"
        return what

    def check(self, value: Any, key: str) -> None:
        if value is None or isinstance(value, (bool, str)):
            return
        if isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                self.check(item, f"{key}[{i}]")
            return
        if isinstance(value, (int, float)) and not self.contains(value):
            raise ConfigError(f"{key}: expected {self.describe(value)}, got {_short(value)}")


@dataclasses.dataclass(frozen=True)
class Length:
    """The number of items of a list or tuple: exactly ``exact``, or within ``[min, max]``."""

    exact: int | None = None
    min: int | None = None
    max: int | None = None

    def check(self, value: Any, key: str) -> None:
        if value is None:
            return
        n = len(value)
        if self.exact is not None and n != self.exact:
            raise ConfigError(f"{key}: expected {self.exact} items, got {n}: {_short(value)}")
        if self.min is not None and n < self.min:
            raise ConfigError(f"{key}: expected at least {self.min} items, got {n}: {_short(value)}")
        if self.max is not None and n > self.max:
            raise ConfigError(f"{key}: expected at most {self.max} items, got {n}: {_short(value)}")


@dataclasses.dataclass(frozen=True)
class Rule:
    """Any other check of a value: ``test(value)`` must hold; ``expected`` says what in the error."""

    test: Callable[[Any], bool]
    expected: str

    def check(self, value: Any, key: str) -> None:
        if value is not None and not self.test(value):
            raise ConfigError(f"{key}: expected {self.expected}, got {_short(value)}")


#: Largest deviation of ``R^T R`` from I (and of ``det R`` from 1) accepted for a rigid pose: float32 poses that
#: went through YAML or a recording carry ~1e-7 of round-off; a skew or a scale is orders of magnitude larger.
RIGID_TOLERANCE = 1e-4


def _is_rigid_transform(m: Any, tol: float = RIGID_TOLERANCE) -> bool:
    """A row-major 4x4 whose rotation block is orthonormal with determinant +1 and whose last row is 0 0 0 1."""
    rows = m if isinstance(m, (list, tuple)) else ()
    if len(rows) != 4 or not all(isinstance(r, (list, tuple)) and len(r) == 4 for r in rows):
        return False
    if not all(isinstance(x, (int, float)) and math.isfinite(x) for r in m for x in r):
        return False
    if any(abs(float(x) - e) > 1e-9 for x, e in zip(m[3], (0.0, 0.0, 0.0, 1.0))):
        return False
    R = [[float(x) for x in r[:3]] for r in m[:3]]
    for i in range(3):
        for j in range(3):
            dot = sum(R[i][k] * R[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > tol:
                return False
    det = (
        R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1])
        - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
        + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0])
    )
    return abs(det - 1.0) <= tol


#: ``T_a_b`` as a row-major 4x4 list: a rotation (orthonormal to :data:`RIGID_TOLERANCE`, determinant +1), a
#: translation, 0 0 0 1.
RIGID_TRANSFORM = Rule(
    _is_rigid_transform, "a 4x4 rigid transform (4 rows of 4 numbers, an orthonormal rotation, last row 0 0 0 1)"
)

#: A string with something in it (a path, a name).
NON_EMPTY = Rule(lambda s: bool(str(s).strip()), "a non-empty string")

#: An int >= 1 (particles, frames, epochs, scenes, ...).
Count = Annotated[int, Range(ge=1)]
#: A random seed: an int in [0, 2^32) (what numpy, torch and Python's random all take).
Seed = Annotated[int, Range(ge=0, lt=2**32)]
#: A finite float > 0 (variances, lengths, learning rates, temperatures).
Positive = Annotated[float, Range(gt=0)]
#: A finite float >= 0 (weights, tolerances that may be 0).
NonNegative = Annotated[float, Range(ge=0)]
#: A finite float in [0, 1] (probabilities, shares, fractions).
Fraction = Annotated[float, Range(ge=0, le=1)]
#: Any finite float (offsets, coordinates).
Finite = Annotated[float, Range()]
#: An odd window side in [1, 31] pixels (1: the filter is off; wider windows erase the ~13 px gripper).
OddKernel = Annotated[int, Range(ge=1, le=31, odd=True)]
