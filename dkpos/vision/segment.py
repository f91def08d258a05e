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

from dkpos.vision._util import check_image, check_odd_ksize, check_temperature, pad_replicate

__all__ = ["threshold", "otsu_threshold", "otsu_from_histogram", "adaptive_threshold", "box_mean"]

_FLT_EPSILON = 1.1920928955078125e-07


def otsu_from_histogram(hist: Tensor) -> Tensor:
    """Otsu threshold index of each 256-bin histogram, as OpenCV's ``getThreshVal_Otsu_8u``.

    Args:
        hist: ``(B,N)`` non-negative counts (N = 256 for 8-bit levels).

    Returns:
        ``(B,)`` int64 bin index ``t`` maximising the between-class variance of
        ``{<= t}`` and ``{> t}`` (the first one on ties; 0 when every split is degenerate).
    """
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
    """uint8 levels of ``x`` and the scale from levels to ``x``'s units."""
    if x.dtype == torch.uint8:
        return x.long(), 1.0
    if not x.is_floating_point():
        raise TypeError(f"x: expected uint8 or a floating dtype, got {x.dtype}")
    return (x.detach() * 255.0).round().clamp(0, 255).long(), 1.0 / 255.0


def otsu_threshold(x: Tensor) -> Tensor:
    """Otsu threshold of each image (over all its channels).

    Args:
        x: ``(B,C,H,W)``, uint8 in [0,255] or floating in [0,1] (quantised to 256 levels).

    Returns:
        ``(B,)`` thresholds in the units of ``x`` (float64 levels for uint8,
        ``level / 255`` in ``x``'s dtype for floating): ``x > T`` is the
        foreground, exactly ``cv2.threshold(x, 0, 255, THRESH_BINARY + THRESH_OTSU)``.
    """
    x = check_image("x", x, None)
    q, scale = _levels(x)
    b = q.shape[0]
    offset = (torch.arange(b, device=x.device) * 256).view(b, *([1] * (q.dim() - 1)))
    hist = torch.bincount((q + offset).reshape(-1), minlength=b * 256).view(b, 256)
    t = otsu_from_histogram(hist)
    if x.dtype == torch.uint8:
        return t.to(torch.float64)
    return t.to(x.dtype) * scale


def threshold(x: Tensor, thresh: float | Tensor | str = "otsu", temperature: float | None = None) -> Tensor:
    """Binary threshold segmentation ``x > T``.

    Args:
        x: ``(B,C,H,W)`` uint8 or floating.
        thresh: a fixed T (float, or ``(B,)`` tensor, one per image) in the units
            of ``x``, or ``"otsu"`` for :func:`otsu_threshold`.
        temperature: ``None`` for the hard bool mask; otherwise the mask is
            ``sigmoid((x - T) / temperature)`` (floating ``x`` keeps its dtype,
            uint8 ``x`` gives the default float dtype).

    Returns:
        ``(B,C,H,W)`` bool (hard) or floating in [0,1] (soft).
    """
    x = check_image("x", x, None)
    tau = check_temperature(temperature)
    if x.dtype == torch.bool:
        raise TypeError("x: expected a numeric image, got bool")
    if isinstance(thresh, str):
        if thresh != "otsu":
            raise ValueError(f"thresh: expected a number, a (B,) tensor or 'otsu', got {thresh!r}")
        t = otsu_threshold(x)
    elif isinstance(thresh, Tensor):
        t = thresh
        if t.dim() > 1 or (t.dim() == 1 and t.shape[0] != x.shape[0]):
            raise ValueError(f"thresh: expected a scalar or (B,)=({x.shape[0]},) tensor, got {tuple(t.shape)}")
    elif isinstance(thresh, (int, float)) and not isinstance(thresh, bool):
        t = torch.tensor(float(thresh), dtype=torch.float64, device=x.device)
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
        return x > tt
    return torch.sigmoid((x.to(dt) - tt) / tau)


def box_mean(x: Tensor, block_size: int) -> Tensor:
    """Mean of each ``block_size x block_size`` window, borders replicated; floating ``(B,C,H,W)``.

    Summed-area table over the replicate-padded image (exact for integer input
    in float64).
    """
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
        x: ``(B,C,H,W)`` uint8 or floating.
        block_size: odd window side (>= 3).
        c: the constant subtracted from the mean, in the units of ``x``.
        temperature: ``None`` (hard bool) or the sigmoid width (soft).

    Returns:
        ``(B,C,H,W)`` bool (hard) or floating (soft).
    """
    x = check_image("x", x, None)
    k = check_odd_ksize("block_size", block_size)
    if k < 3:
        raise ValueError(f"block_size: expected an odd int >= 3, got {k}")
    tau = check_temperature(temperature)
    if x.dtype == torch.bool:
        raise TypeError("x: expected a numeric image, got bool")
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
