"""Threshold segmentation (paper, "Image preprocessing": the fused image is thresholded).

Three ways to pick the threshold: fixed, Otsu (``cv2.threshold(...,
THRESH_OTSU)``, per image) and adaptive (``cv2.adaptiveThreshold`` with the
mean of a ``block_size`` window minus ``c``). Each has a hard mode (bool,
``x > T`` as ``cv2.THRESH_BINARY``) and a soft mode (``sigmoid((x - T) / tau)``).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_number, check_same_device, check_shape
from dkpos.vision._util import check_image, check_odd_ksize, check_temperature, pad_replicate

__all__ = ["threshold", "otsu_threshold", "otsu_from_histogram", "adaptive_threshold", "box_mean"]

_FLT_EPSILON = 1.1920928955078125e-07


def otsu_from_histogram(hist: Tensor) -> Tensor:
    """Otsu threshold index of each 256-bin histogram, as OpenCV's ``getThreshVal_Otsu_8u``.

    Args:
        hist: ``(B,N)`` non-negative counts (N = 256 for 8-bit levels).

    Returns:
        ``(B,)`` int64 bin index ``t`` maximising the between-class variance of
        ``{<= t}`` and ``{> t}`` (the first one on ties; 0 when every split is degenerate,
        an empty histogram included).
    """
    check_shape("hist", hist, ["B", "N"], expected="(B,N)")
    if hist.is_complex() or hist.dtype == torch.bool:
        raise TypeError(f"hist: expected real counts, got {hist.dtype}")
    if hist.shape[1] < 1:
        raise ValueError(f"hist: expected at least one bin, got {tuple(hist.shape)}")
    check_finite("hist", hist)
    if bool((hist < 0).any()):
        raise ValueError("hist: expected non-negative counts")
    h = hist.to(torch.float64)
    n = h.shape[-1]
    total = h.sum(-1, keepdim=True).clamp(min=1e-300)
    p = h / total
    i = torch.arange(n, dtype=torch.float64, device=h.device)
    q1 = torch.cumsum(p, -1)
    m1 = torch.cumsum(p * i, -1)
    mu = m1[..., -1:]
    q2 = 1.0 - q1
    ok = (torch.minimum(q1, q2) >= _FLT_EPSILON) & (torch.maximum(q1, q2) <= 1.0 - _FLT_EPSILON)
    mu1 = m1 / torch.where(ok, q1, torch.ones_like(q1))
    mu2 = (mu - q1 * mu1) / torch.where(ok, q2, torch.ones_like(q2))
    sigma = torch.where(ok, q1 * q2 * (mu2 - mu1) ** 2, torch.zeros_like(q1))
    best = sigma.max(-1, keepdim=True).values
    # first index attaining the maximum (strictly positive), else 0
    hit = (sigma == best) & (best > 0)
    first = torch.where(hit, torch.arange(n, device=h.device), n).amin(-1)
    return torch.where(first == n, 0, first)


def _levels(x: Tensor) -> tuple[Tensor, float]:
    """Levels of ``x`` in 0..255, 256 for a NaN pixel (no reading), and the scale from levels to ``x``'s units."""
    if x.dtype == torch.uint8:
        return x.long(), 1.0
    if not x.is_floating_point():
        raise TypeError(f"x: expected uint8 or a floating dtype, got {x.dtype}")
    return (x.detach() * 255.0).round().clamp(0, 255).nan_to_num(256.0).long(), 1.0 / 255.0


def otsu_threshold(x: Tensor) -> Tensor:
    """Otsu threshold of each image (over all its channels).

    Args:
        x: ``(B,C,H,W)``, uint8 in [0,255] or floating in [0,1] (quantised to 256 levels,
            values outside [0,1] clamped); NaN pixels (no reading) take no part.

    Returns:
        ``(B,)`` thresholds in the units of ``x`` (float64 levels for uint8,
        ``level / 255`` in ``x``'s dtype for floating): ``x > T`` is the
        foreground, exactly ``cv2.threshold(x, 0, 255, THRESH_BINARY + THRESH_OTSU)``.
        An image without a reading gets level 0.
    """
    x = check_image("x", x, None)
    q, scale = _levels(x)
    b = q.shape[0]
    offset = (torch.arange(b, device=x.device) * 257).view(b, *([1] * (q.dim() - 1)))
    hist = torch.bincount((q + offset).reshape(-1), minlength=b * 257).view(b, 257)[:, :256]
    t = otsu_from_histogram(hist)
    if x.dtype == torch.uint8:
        return t.to(torch.float64)
    return t.to(x.dtype) * scale


def threshold(x: Tensor, thresh: float | Tensor | str = "otsu", temperature: float | None = None) -> Tensor:
    """Binary threshold segmentation ``x > T``.

    Args:
        x: ``(B,C,H,W)`` uint8 or floating; a NaN pixel (no reading) is never
            foreground (False, or exactly 0 with zero gradient when soft).
        thresh: a fixed finite T (float, or ``(B,)`` tensor on the device of ``x``,
            one per image) in the units of ``x``, or ``"otsu"`` for :func:`otsu_threshold`.
        temperature: ``None`` for the hard bool mask; otherwise the mask is
            ``sigmoid((x - T) / temperature)`` (floating ``x`` keeps its dtype,
            uint8 ``x`` gives the default float dtype).

    Returns:
        ``(B,C,H,W)`` bool (hard) or floating in [0,1] (soft).
    """
    x = check_image("x", x, None)
    tau = check_temperature(temperature)
    if x.dtype != torch.uint8 and not x.is_floating_point():
        raise TypeError(f"x: expected uint8 or a floating dtype, got {x.dtype}")
    if isinstance(thresh, str):
        if thresh != "otsu":
            raise ValueError(f"thresh: expected a number, a (B,) tensor or 'otsu', got {thresh!r}")
        t = otsu_threshold(x)
    elif isinstance(thresh, Tensor):
        t = thresh
        if t.dim() > 1 or (t.dim() == 1 and t.shape[0] != x.shape[0]):
            raise ValueError(f"thresh: expected a scalar or (B,)=({x.shape[0]},) tensor, got {tuple(t.shape)}")
        if t.dtype == torch.bool or t.is_complex():
            raise TypeError(f"thresh: expected a real tensor, got {t.dtype}")
        check_same_device("x", x, thresh=t)
        check_finite("thresh", t)
    elif isinstance(thresh, (int, float)) and not isinstance(thresh, bool):
        t = torch.tensor(check_number("thresh", thresh), dtype=torch.float64, device=x.device)
    else:
        raise TypeError(f"thresh: expected a number, a (B,) tensor or 'otsu', got {type(thresh).__name__}")
    dt = x.dtype if x.is_floating_point() else (torch.float64 if tau is None else torch.get_default_dtype())
    tt = t.to(device=x.device, dtype=dt)
    if tt.dim() == 1:
        tt = tt[:, None, None, None]
    if tau is None:
        if x.dtype == torch.uint8:
            # integer x > T  <=>  x > floor(T)  (T may be fractional)
            ti = torch.floor(tt).clamp(-1, 255)
            return x.to(torch.int16) > ti.to(torch.int16)
        return x > tt  # NaN compares False: background
    xf = x.to(dt)
    if xf.is_floating_point() and x.is_floating_point():
        nan = torch.isnan(xf)
        if bool(nan.any()):  # -inf gives exactly 0 and a zero gradient, for the pixel and for T
            xf = torch.where(nan, torch.full_like(xf, -math.inf), xf)
    return torch.sigmoid((xf - tt) / tau)


def box_mean(x: Tensor, block_size: int) -> Tensor:
    """Mean of each ``block_size x block_size`` window, borders replicated; floating ``(B,C,H,W)``.

    Summed-area table over the replicate-padded image (exact for integer input
    in float64). A window holding a NaN pixel has a NaN mean.
    """
    x = check_image("x", x, None)
    if x.dtype == torch.bool:
        raise TypeError("x: expected a numeric image, got bool")
    k = check_odd_ksize("block_size", block_size)
    r = k // 2
    dt = x.dtype if x.is_floating_point() else torch.float64
    p = pad_replicate(x, r).to(dt)
    s = torch.nn.functional.pad(p.cumsum(-1).cumsum(-2), (1, 0, 1, 0))
    h, w = x.shape[-2:]
    tot = s[..., k : k + h, k : k + w] - s[..., 0:h, k : k + w] - s[..., k : k + h, 0:w] + s[..., 0:h, 0:w]
    return tot / float(k * k)


def adaptive_threshold(x: Tensor, block_size: int = 11, c: float = 2.0, temperature: float | None = None) -> Tensor:
    """Adaptive (local mean) threshold: foreground where ``x > mean_block(x) - c``.

    ``cv2.adaptiveThreshold(x, 255, ADAPTIVE_THRESH_MEAN_C, THRESH_BINARY, block_size, c)``
    on uint8 input: the window mean is rounded to an integer and ``c`` rounded up,
    as OpenCV does.

    Args:
        x: ``(B,C,H,W)`` uint8 or floating; a pixel whose window holds a NaN (no
            reading) or an infinite value is background (its window mean is unknown:
            False, or exactly 0 with zero gradient when soft).
        block_size: odd window side (>= 3).
        c: the finite constant subtracted from the mean, in the units of ``x``.
        temperature: ``None`` (hard bool) or the sigmoid width (soft).

    Returns:
        ``(B,C,H,W)`` bool (hard) or floating (soft).
    """
    x = check_image("x", x, None)
    k = check_odd_ksize("block_size", block_size)
    if k < 3:
        raise ValueError(f"block_size: expected an odd int >= 3, got {k}")
    c = check_number("c", c)
    tau = check_temperature(temperature)
    if x.dtype == torch.bool:
        raise TypeError("x: expected a numeric image, got bool")
    if x.is_complex():
        raise TypeError(f"x: expected a real image, got {x.dtype}")
    if x.is_floating_point():
        bad = ~torch.isfinite(x)
        if bool(bad.any()):
            return _adaptive_missing(x, bad, k, c, tau)
    mean = box_mean(x, k)
    if x.dtype == torch.uint8 and tau is None:
        # OpenCV: 8-bit mean rounded half to even (saturate_cast), then src - mean > -ceil(c)
        mi = torch.round(mean)
        return (x.to(torch.float64) - mi) > -math.ceil(c)
    if not x.is_floating_point() and tau is None:
        return x.to(torch.float64) > mean - c
    xf = x if x.is_floating_point() else x.to(torch.get_default_dtype())
    mean = mean.to(xf.dtype)
    if tau is None:
        return xf > mean - c
    return torch.sigmoid((xf - (mean - c)) / tau)


def _adaptive_missing(x: Tensor, bad: Tensor, k: int, c: float, tau: float | None) -> Tensor:
    """The adaptive mask of a floating image with non-finite pixels ``bad``: background (False, or exactly 0
    with zero gradient) wherever the pixel's window holds one, whose mean is unknown. They are replaced
    before the arithmetic, so no NaN reaches the backward pass."""
    xs = torch.where(bad, torch.zeros_like(x), x)
    missing = box_mean(bad.to(x.dtype), k) > 0
    mean = box_mean(xs, k)
    if tau is None:
        return (xs > mean - c) & ~missing
    out = torch.sigmoid((xs - (mean - c)) / tau)
    return torch.where(missing, torch.zeros_like(out), out)
