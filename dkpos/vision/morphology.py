"""Mathematical morphology (paper, "Image preprocessing" and the motion clean-up).

Flat structuring elements, OpenCV semantics: ``erode(x)(p) = min over the
element's offsets s of x(p + s - anchor)``, the anchor at the element's
centre, the element not reflected, pixels outside the image ignored (the
border acts as +inf for erosion, -inf for dilation, as ``cv2.erode/dilate``
with their default border).

Hard mode works on bool (binary) or numeric (grey) tensors with in-place
shifted-slice AND/OR/min/max (a 3x3 square is separable: 4 ops). Soft mode
(``temperature=``) replaces min/max by a log-mean-exp over the element,
``-tau log mean exp(-x / tau)`` for erosion, which is differentiable, exact
on constant windows, and tends to the hard min/max as ``tau -> 0``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from dkpos.vision._util import check_image, check_temperature, dtype_max, dtype_min, pad_constant

__all__ = ["erode", "dilate", "opening", "closing", "morphology"]


def _parse_element(ksize: int | tuple[int, int], kernel: Tensor | None, device) -> tuple[Tensor | None, int, int]:
    """Return (kernel-or-None-for-full-rectangle, kh, kw)."""
    if kernel is not None:
        if not isinstance(kernel, Tensor):
            raise TypeError(f"kernel: expected a (kh,kw) tensor, got {type(kernel).__name__}")
        if kernel.dim() != 2 or kernel.shape[0] < 1 or kernel.shape[1] < 1:
            raise ValueError(f"kernel: expected a non-empty (kh,kw) tensor, got {tuple(kernel.shape)}")
        if kernel.device != device and kernel.device.type != "cpu":
            raise ValueError(f"kernel: expected a tensor on cpu or on the device of x ({device}), got {kernel.device}")
        if kernel.is_floating_point() and not bool(torch.isfinite(kernel).all()):
            raise ValueError("kernel: expected finite values, got NaN or inf")
        k = kernel.detach().to(device=device) != 0
        if bool(k.all()):
            return None, int(k.shape[0]), int(k.shape[1])
        return k, int(k.shape[0]), int(k.shape[1])
    if isinstance(ksize, bool):
        raise TypeError("ksize: expected an int or a (kh,kw) pair, got bool")
    if isinstance(ksize, int):
        kh = kw = ksize
    elif isinstance(ksize, (tuple, list)) and len(ksize) == 2 and all(isinstance(v, int) for v in ksize):
        kh, kw = int(ksize[0]), int(ksize[1])
    else:
        raise TypeError(f"ksize: expected an int or a (kh,kw) pair of ints, got {ksize!r}")
    if kh < 1 or kw < 1:
        raise ValueError(f"ksize: expected positive sizes, got {ksize!r}")
    return None, kh, kw


def _combine_(out: Tensor, other: Tensor, op: str) -> None:
    if out.dtype == torch.bool:
        if op == "min":
            torch.logical_and(out, other, out=out)
        else:
            torch.logical_or(out, other, out=out)
    elif op == "min":
        torch.minimum(out, other, out=out)
    else:
        torch.maximum(out, other, out=out)


def _extent(k: int, n: int) -> tuple[int, int]:
    """Reach ``(before, after)`` of a centred length-``k`` window on an axis of ``n`` pixels.

    Pixels outside the image are ignored, so a reach beyond ``n - 1`` covers nothing more: clipping
    it gives the same result and keeps a huge ``ksize`` from costing time or memory.
    """
    a = k // 2
    last = max(n - 1, 0)
    return min(a, last), min(k - 1 - a, last)


def _shift_reduce_1d(x: Tensor, k: int, dim: int, op: str) -> Tensor:
    """op over ``x[i - k//2 + j], j < k`` along ``dim`` (-1 or -2), outside ignored, any dtype."""
    if k == 1:
        return x
    n = x.shape[dim]
    before, after = _extent(k, n)
    out = x.clone()
    for s in range(-before, after + 1):
        if s == 0:
            continue
        m = n - abs(s)
        dst = out.narrow(dim, max(0, -s), m)
        src = x.narrow(dim, max(0, s), m)
        _combine_(dst, src, op)
    return out


def _hard(x: Tensor, kernel: Tensor | None, kh: int, kw: int, op: str) -> Tensor:
    if kernel is None and x.requires_grad and kh % 2 == 1 and kw % 2 == 1:
        # A floating mask that carries a gradient (the soft chain's masks with min/max morphology): max
        # pooling is the same operation (outside ignored: -inf padding) and routes the sub-gradient.
        pool = lambda t: F.max_pool2d(t.flatten(0, -3)[:, None], (kh, kw), 1, (kh // 2, kw // 2))[:, 0]  # noqa: E731
        out = pool(x) if op == "max" else -pool(-x)
        return out.reshape(x.shape)
    if kernel is None:
        return _shift_reduce_1d(_shift_reduce_1d(x, kh, -2, op), kw, -1, op)
    ay, ax = kh // 2, kw // 2
    h, w = x.shape[-2], x.shape[-1]
    neutral = dtype_max(x.dtype) if op == "min" else dtype_min(x.dtype)
    p = pad_constant(x, ay, kh - 1 - ay, ax, kw - 1 - ax, neutral)
    offsets = kernel.nonzero().tolist()
    if not offsets:  # empty element: OpenCV leaves the image unchanged
        return x.clone()
    out = p[..., offsets[0][0] : offsets[0][0] + h, offsets[0][1] : offsets[0][1] + w].clone()
    for i, j in offsets[1:]:
        _combine_(out, p[..., i : i + h, j : j + w], op)
    return out


def _soft_lme_1d(z: Tensor, k: int, dim: int, count: Tensor) -> tuple[Tensor, Tensor]:
    """log-sum-exp of ``z`` over a centred window along ``dim`` with -inf outside; also window counts."""
    if k == 1:
        return z, count
    n = z.shape[dim]
    a, b = _extent(k, n)
    if dim == -1:
        p = pad_constant(z, 0, 0, a, b, float("-inf"))
        c = pad_constant(count, 0, 0, a, b, 0.0)
    else:
        p = pad_constant(z, a, b, 0, 0, float("-inf"))
        c = pad_constant(count, a, b, 0, 0, 0.0)
    vals = torch.stack([p.narrow(dim, j, n) for j in range(a + b + 1)])
    cnt = torch.stack([c.narrow(dim, j, n) for j in range(a + b + 1)]).sum(0)
    return torch.logsumexp(vals, dim=0), cnt


def _soft(x: Tensor, kernel: Tensor | None, kh: int, kw: int, op: str, tau: float) -> Tensor:
    sign = -1.0 if op == "min" else 1.0
    z = x * (sign / tau)
    count = torch.ones((1, 1, x.shape[-2], x.shape[-1]), dtype=x.dtype, device=x.device)
    if kernel is None:
        lse, cnt = _soft_lme_1d(z, kh, -2, count)
        # counts multiply across the separable passes; the sum of exps is separable too
        lse, cnt = _soft_lme_1d(lse, kw, -1, cnt)
    else:
        ay, ax = kh // 2, kw // 2
        h, w = x.shape[-2], x.shape[-1]
        p = pad_constant(z, ay, kh - 1 - ay, ax, kw - 1 - ax, float("-inf"))
        c = pad_constant(count, ay, kh - 1 - ay, ax, kw - 1 - ax, 0.0)
        offsets = kernel.nonzero().tolist()
        if not offsets:
            return x.clone()
        lse = torch.logsumexp(torch.stack([p[..., i : i + h, j : j + w] for i, j in offsets]), dim=0)
        cnt = torch.stack([c[..., i : i + h, j : j + w] for i, j in offsets]).sum(0)
    return (sign * tau) * (lse - cnt.log())


def morphology(
    x: Tensor,
    op: str,
    ksize: int | tuple[int, int] = 3,
    kernel: Tensor | None = None,
    iterations: int = 1,
    temperature: float | None = None,
) -> Tensor:
    """Erosion (``op="erode"``), dilation, opening or closing with a flat structuring element.

    Args:
        x: ``(B,C,H,W)``: bool (binary), integer (grey, e.g. uint8) or floating
            (grey / soft mask; a NaN pixel makes every output pixel whose element covers it NaN).
        op: ``"erode"``, ``"dilate"``, ``"open"`` (erode then dilate) or ``"close"``.
        ksize: side of the square element, or ``(kh, kw)``; ignored when ``kernel`` is given.
        kernel: optional ``(kh,kw)`` flat element (nonzero = member), anchor at ``(kh//2, kw//2)``.
        iterations: times each elementary operation is applied (``cv2`` semantics:
            opening = ``iterations`` erosions then as many dilations). The hard mode stops early
            at a fixed point; the soft mode, and an element without its anchor, allow at most 256.
        temperature: ``None`` for the hard operation; otherwise the log-mean-exp
            temperature (floating ``x`` only; same units as ``x``).

    Returns:
        ``(B,C,H,W)`` of the dtype of ``x``.
    """
    x = check_image("x", x, None)
    if op not in ("erode", "dilate", "open", "close"):
        raise ValueError(f"op: expected 'erode', 'dilate', 'open' or 'close', got {op!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"iterations: expected a non-negative int, got {iterations!r}")
    tau = check_temperature(temperature)
    if tau is not None and not x.is_floating_point():
        raise TypeError(f"x: the soft mode (temperature) needs a floating tensor, got {x.dtype}")
    if tau is not None and iterations > _SOFT_MAX_ITERATIONS:
        # the soft operation has no exact fixed point to stop at: each iteration costs a full pass
        raise ValueError(f"iterations: expected at most {_SOFT_MAX_ITERATIONS} in the soft mode, got {iterations}")
    k, kh, kw = _parse_element(ksize, kernel, x.device)
    if k is not None and not bool(k[kh // 2, kw // 2]) and iterations > _SOFT_MAX_ITERATIONS:
        # without its anchor an element need not reach a fixed point (it can cycle): bound the count
        raise ValueError(
            f"iterations: expected at most {_SOFT_MAX_ITERATIONS} with an element that leaves out its anchor, "
            f"got {iterations}"
        )
    steps = {"erode": ["min"], "dilate": ["max"], "open": ["min", "max"], "close": ["max", "min"]}[op]
    out = x
    for elementary in steps:
        for i in range(iterations):
            if tau is not None:
                out = _soft(out, k, kh, kw, elementary, tau)
                continue
            new = _hard(out, k, kh, kw, elementary)
            # a hard operation applied to its own result changes nothing more: a huge count stops there
            if i >= _CONVERGENCE_CHECK_FROM and _same(new, out):
                break
            out = new
    return out if out is not x else x.clone()


def _same(a: Tensor, b: Tensor) -> bool:
    """``a`` equals ``b`` element for element, NaN equal to NaN (a NaN pixel stays NaN at the fixed point)."""
    if not a.is_floating_point():
        return torch.equal(a, b)
    return bool(((a == b) | (a.isnan() & b.isnan())).all())


#: iterations from which the hard mode checks for a fixed point (the check costs one comparison pass)
_CONVERGENCE_CHECK_FROM = 4
_SOFT_MAX_ITERATIONS = 256


def erode(x: Tensor, ksize: int | tuple[int, int] = 3, kernel: Tensor | None = None, iterations: int = 1,
          temperature: float | None = None) -> Tensor:  # fmt: skip
    """Erosion (min over the element); see :func:`morphology` for the arguments. ``(B,C,H,W) -> (B,C,H,W)``."""
    return morphology(x, "erode", ksize, kernel, iterations, temperature)


def dilate(x: Tensor, ksize: int | tuple[int, int] = 3, kernel: Tensor | None = None, iterations: int = 1,
           temperature: float | None = None) -> Tensor:  # fmt: skip
    """Dilation (max over the element); see :func:`morphology`. ``(B,C,H,W) -> (B,C,H,W)``."""
    return morphology(x, "dilate", ksize, kernel, iterations, temperature)


def opening(x: Tensor, ksize: int | tuple[int, int] = 3, kernel: Tensor | None = None, iterations: int = 1,
            temperature: float | None = None) -> Tensor:  # fmt: skip
    """Opening (erode then dilate: removes specks); see :func:`morphology`. ``(B,C,H,W) -> (B,C,H,W)``."""
    return morphology(x, "open", ksize, kernel, iterations, temperature)


def closing(x: Tensor, ksize: int | tuple[int, int] = 3, kernel: Tensor | None = None, iterations: int = 1,
            temperature: float | None = None) -> Tensor:  # fmt: skip
    """Closing (dilate then erode: fills holes); see :func:`morphology`. ``(B,C,H,W) -> (B,C,H,W)``."""
    return morphology(x, "close", ksize, kernel, iterations, temperature)
