"""Input checks shared by every stage.

Each check raises ``ValueError`` or ``TypeError`` naming the argument and what
was expected, so a user sees ``points: expected (...,3), got (4, 2)`` rather
than a broadcasting error three calls deeper.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Integral, Real

import torch
from torch import Tensor

__all__ = [
    "valid_points",
    "check_tensor",
    "check_shape",
    "check_same_shape",
    "check_finite",
    "check_floating",
    "check_same_device",
    "check_same_dtype",
    "check_number",
    "check_int",
]


def check_tensor(name: str, x: object) -> Tensor:
    """Raise ``TypeError`` unless ``x`` is a tensor; return it."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    return x


def _describe(pattern: Sequence[int | str | None]) -> str:
    return "(" + ",".join("..." if p == "..." else ("*" if p is None else str(p)) for p in pattern) + ")"


def check_shape(name: str, x: object, pattern: Sequence[int | str | None], expected: str | None = None) -> Tensor:
    """Check the shape of ``x`` against ``pattern``.

    ``pattern`` lists one entry per dimension: an int for a fixed size, a
    string (a name such as ``"B"``) or ``None`` for any size, and ``"..."``
    once, first, for any number of leading dimensions. ``expected`` is the
    human form used in the message (default: derived from the pattern).
    """
    x = check_tensor(name, x)
    pattern = list(pattern)
    want = expected or _describe(pattern)
    if pattern and pattern[0] == "...":
        tail = pattern[1:]
        if x.dim() < len(tail):
            raise ValueError(f"{name}: expected {want}, got {tuple(x.shape)}")
        dims = x.shape[x.dim() - len(tail) :]
    else:
        tail = pattern
        if x.dim() != len(tail):
            raise ValueError(f"{name}: expected {want}, got {tuple(x.shape)}")
        dims = x.shape
    for size, p in zip(dims, tail):
        if isinstance(p, int) and not isinstance(p, bool) and size != p:
            raise ValueError(f"{name}: expected {want}, got {tuple(x.shape)}")
    return x


def check_same_shape(expected: str | None = None, **tensors: object) -> None:
    """Check that all keyword tensors share one shape (``expected`` names it)."""
    items = [(k, check_tensor(k, v)) for k, v in tensors.items()]
    if not items:
        return
    first_name, first = items[0]
    for name, t in items[1:]:
        if t.shape != first.shape:
            hint = f" {expected}" if expected else ""
            raise ValueError(
                f"{name}: expected the same shape{hint} as {first_name} {tuple(first.shape)}, got {tuple(t.shape)}"
            )


def check_finite(name: str, x: Tensor) -> Tensor:
    """Raise ``ValueError`` if ``x`` holds NaN or infinity."""
    if x.is_floating_point() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return x


def check_floating(name: str, x: Tensor) -> Tensor:
    """Raise ``TypeError`` unless ``x`` has a floating dtype."""
    if not x.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got {x.dtype}")
    return x


def check_same_device(ref_name: str, ref: Tensor, **tensors: object) -> None:
    """Raise ``ValueError`` unless every keyword tensor lives on the device of ``ref``."""
    for name, t in tensors.items():
        t = check_tensor(name, t)
        if t.device != ref.device:
            raise ValueError(f"{name}: expected a tensor on the device of {ref_name} ({ref.device}), got {t.device}")


def check_same_dtype(ref_name: str, ref: Tensor, **tensors: object) -> None:
    """Raise ``TypeError`` unless every keyword tensor has the dtype of ``ref``."""
    for name, t in tensors.items():
        t = check_tensor(name, t)
        if t.dtype != ref.dtype:
            raise TypeError(f"{name}: expected the dtype of {ref_name} ({ref.dtype}), got {t.dtype}")


def check_number(
    name: str,
    v: object,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    finite: bool = True,
) -> float:
    """A real Python (or NumPy) scalar parameter; return it as a float.

    ``TypeError`` unless ``v`` is a real number (``bool`` is not one); ``ValueError`` if it is NaN,
    infinite while ``finite`` is set, or outside ``[low, high]`` (``low_open``/``high_open`` make that
    end strict).
    """
    if isinstance(v, bool) or not isinstance(v, Real):
        raise TypeError(f"{name}: expected a number, got {type(v).__name__}")
    x = float(v)
    if math.isnan(x) or (finite and math.isinf(x)):
        raise ValueError(f"{name}: expected a finite number, got {x}")
    if low is not None and (x < low or (low_open and x == low)):
        raise ValueError(f"{name}: expected a number {'>' if low_open else '>='} {low}, got {x}")
    if high is not None and (x > high or (high_open and x == high)):
        raise ValueError(f"{name}: expected a number {'<' if high_open else '<='} {high}, got {x}")
    return x


def check_int(name: str, v: object, low: int | None = None, high: int | None = None) -> int:
    """An integer Python (or NumPy) scalar parameter within ``[low, high]``; return it as an int.

    ``TypeError`` unless ``v`` is an integer (``bool`` is not one), ``ValueError`` when out of range.
    """
    if isinstance(v, bool) or not isinstance(v, Integral):
        raise TypeError(f"{name}: expected an int, got {type(v).__name__}")
    i = int(v)
    if low is not None and i < low:
        raise ValueError(f"{name}: expected an int >= {low}, got {i}")
    if high is not None and i > high:
        raise ValueError(f"{name}: expected an int <= {high}, got {i}")
    return i


def valid_points(points: Tensor, valid: Tensor | None) -> Tensor:
    """``(B,N)`` bool: the points of ``points (B,N,3)`` that are finite and, when ``valid`` ``(B,N)`` bool is
    given, marked valid there (its shape, dtype and device checked)."""
    finite = torch.isfinite(points).all(-1)
    if valid is None:
        return finite
    check_shape("valid", valid, list(points.shape[:2]), expected=str(tuple(points.shape[:2])))
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    check_same_device("points", points, valid=valid)
    return valid & finite
