"""Private helpers of :mod:`dkpos.vision`: input checks, padding and window reductions.

The hard (inference) path works on uint8 / bool / integer tensors with
shifted slices: no ``unfold``, no float conversion, so a 3x3 window costs a
handful of elementwise ops on the whole batch at once.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos._checks import check_shape, check_tensor


def check_image(name: str, x: object, channels: int | None = 1) -> Tensor:
    """``x`` must be a ``(B,C,H,W)`` tensor with ``C == channels`` (if given) and ``H, W >= 1``."""
    x = check_tensor(name, x)
    want = f"(B,{channels if channels is not None else 'C'},H,W)"
    check_shape(name, x, ["B", channels, "H", "W"], expected=want)
    if x.shape[-1] < 1 or x.shape[-2] < 1:
        raise ValueError(f"{name}: expected a non-empty image {want}, got {tuple(x.shape)}")
    if x.is_complex():
        raise TypeError(f"{name}: expected a real tensor, got {x.dtype}")
    return x


def check_mask(name: str, x: object) -> Tensor:
    """``x`` must be a ``(B,1,H,W)`` bool (hard) or floating (soft) mask."""
    x = check_image(name, x, 1)
    if x.dtype != torch.bool and not x.is_floating_point():
        raise TypeError(f"{name}: expected a bool (hard) or floating (soft) mask, got {x.dtype}")
    return x


def check_temperature(temperature: float | Tensor | None) -> float | Tensor | None:
    """A positive finite temperature: a float, or a scalar floating tensor (a learnable one stays a tensor)."""
    if temperature is None:
        return None
    if isinstance(temperature, Tensor):
        if temperature.dim() != 0 or not temperature.is_floating_point():
            raise TypeError(
                f"temperature: expected a scalar floating tensor, got {temperature.dtype} {tuple(temperature.shape)}"
            )
        if not bool(torch.isfinite(temperature) & (temperature > 0)):
            raise ValueError(f"temperature: expected a positive finite value, got {float(temperature)}")
        return temperature
    if isinstance(temperature, bool) or not isinstance(temperature, (int, float)):
        raise TypeError(f"temperature: expected a positive float or None, got {type(temperature).__name__}")
    if not temperature > 0 or temperature != temperature or temperature == float("inf"):
        raise ValueError(f"temperature: expected a positive finite float or None, got {temperature}")
    return float(temperature)


def check_odd_ksize(name: str, k: object) -> int:
    if isinstance(k, bool) or not isinstance(k, int):
        raise TypeError(f"{name}: expected an odd positive int, got {type(k).__name__}")
    if k < 1 or k % 2 == 0:
        raise ValueError(f"{name}: expected an odd positive int, got {k}")
    return k


def as_hard_mask(mask: Tensor) -> Tensor:
    """bool view of a mask: itself when bool, ``> 0.5`` when soft."""
    return mask if mask.dtype == torch.bool else mask > 0.5


def dtype_max(dtype: torch.dtype) -> float | int | bool:
    if dtype == torch.bool:
        return True
    if dtype.is_floating_point:
        return torch.finfo(dtype).max  # as OpenCV's border value for erosion (DBL_MAX saturated)
    return torch.iinfo(dtype).max


def dtype_min(dtype: torch.dtype) -> float | int | bool:
    if dtype == torch.bool:
        return False
    if dtype.is_floating_point:
        return -torch.finfo(dtype).max
    return torch.iinfo(dtype).min


def pad_constant(x: Tensor, top: int, bottom: int, left: int, right: int, value) -> Tensor:
    """Pad the last two dims with a constant; works for every dtype (bool and uint8 included)."""
    if top == bottom == left == right == 0:
        return x
    h, w = x.shape[-2], x.shape[-1]
    out = x.new_full((*x.shape[:-2], h + top + bottom, w + left + right), value)
    out[..., top : top + h, left : left + w] = x
    return out


def pad_replicate(x: Tensor, r: int) -> Tensor:
    """Replicate-pad the last two dims by ``r`` (OpenCV ``BORDER_REPLICATE``), any dtype."""
    if r == 0:
        return x
    h, w = x.shape[-2], x.shape[-1]
    out = x.new_empty((*x.shape[:-2], h + 2 * r, w + 2 * r))
    out[..., r : r + h, r : r + w] = x
    out[..., r : r + h, :r] = x[..., :, :1]
    out[..., r : r + h, r + w :] = x[..., :, w - 1 :]
    out[..., :r, :] = out[..., r : r + 1, :]
    out[..., r + h :, :] = out[..., r + h - 1 : r + h, :]
    return out


def _reduce(a: Tensor, b: Tensor, op: str) -> Tensor:
    if a.dtype == torch.bool:
        return a & b if op == "min" else a | b
    return torch.minimum(a, b) if op == "min" else torch.maximum(a, b)


def window_reduce_1d(x: Tensor, k: int, dim: int, op: str, anchor: int | None = None) -> Tensor:
    """min/max over a length-``k`` window along ``dim`` (-1 or -2); outside pixels ignored.

    ``out[i] = op(x[i - anchor + j] for j in range(k))``, ``anchor = k // 2`` by
    default (OpenCV's centred anchor). Runs in ``O(log k)`` shifted-slice ops
    (window doubling), any dtype.
    """
    if k == 1:
        return x
    a = k // 2 if anchor is None else anchor
    neutral = dtype_max(x.dtype) if op == "min" else dtype_min(x.dtype)
    n = x.shape[dim]
    before, after = a, k - 1 - a
    if dim in (-1, x.dim() - 1):
        p = pad_constant(x, 0, 0, before, after, neutral)
    else:
        p = pad_constant(x, before, after, 0, 0, neutral)
    # window doubling: w holds op over [i, i + span)
    w, span = p, 1
    while span * 2 <= k:
        m = w.shape[dim] - span
        w = _reduce(w.narrow(dim, 0, m), w.narrow(dim, span, m), op)
        span *= 2
    if span == k:
        return w.narrow(dim, 0, n)
    # combine two overlapping windows of length ``span`` covering [i, i + k)
    return _reduce(w.narrow(dim, 0, n), w.narrow(dim, k - span, n), op)


def compare_scalar(x: Tensor, op: str, value: int | float) -> Tensor:
    """``x > value`` / ``x < value`` ... as a bool tensor.

    Comparing an integer tensor with a Python scalar is not vectorised by
    PyTorch's CPU kernels (about 4x slower than tensor-tensor); comparing with
    a filled tensor of the same dtype is.
    """
    other = torch.full_like(x, value) if not x.is_floating_point() else value
    if op == "gt":
        return torch.gt(x, other)
    if op == "ge":
        return torch.ge(x, other)
    if op == "lt":
        return torch.lt(x, other)
    if op == "le":
        return torch.le(x, other)
    raise ValueError(f"op: unknown comparison {op!r}")


def chunk_slices(n: int, h: int, w: int, pixels: int) -> tuple[int, int]:
    """Block shape ``(frames, rows)`` of about ``pixels`` pixels for cache-sized passes over ``(n, ., h, w)``.

    Whole frames are grouped while they fit (``rows == h``); a larger frame is
    cut into equal bands of ``rows`` full-width rows (at least one), as few as
    keep a band within ``pixels``.
    """
    per_frame = max(h * w, 1)
    if per_frame <= pixels:
        return max(1, min(n, pixels // per_frame)), h
    bands = -(-h // max(1, pixels // max(w, 1)))
    return 1, -(-h // bands)
