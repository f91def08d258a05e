"""End-effector motion by three-frame differencing (paper, "End-effector motion estimation").

``D1 = |I_t - I_(t-1)|``, ``D2 = |I_(t+1) - I_t|``, motion where
``D1 > T and D2 > T`` with the paper's ``T = 0.0118`` on [0,1] grey (about
3/255). On uint8 frames the same rule is ``|d| > floor(255 T)``, exact in
integers, and runs without leaving uint8.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_same_shape, check_shape
from dkpos.vision._util import check_image, check_temperature

__all__ = ["three_frame_difference", "motion_masks", "frame_difference_mask"]


def _check_threshold(threshold: object) -> float:
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)):
        raise TypeError(f"threshold: expected a float, got {type(threshold).__name__}")
    if threshold != threshold:
        raise ValueError("threshold: expected a number, got NaN")
    return float(threshold)


def frame_difference_mask(a: Tensor, b: Tensor, threshold: float = 0.0118, temperature: float | None = None) -> Tensor:
    """``|a - b| > threshold`` (hard, bool) or ``sigmoid((|a - b| - threshold) / temperature)`` (soft).

    Args:
        a, b: same-shaped grey tensors: uint8 in [0,255] or floating in [0,1].
        threshold: in [0,1] grey units (uint8 inputs compare against ``255 * threshold``).
        temperature: ``None`` for the hard mask, else the sigmoid width (grey units).
    """
    check_same_shape(a=a, b=b)
    if a.dtype != b.dtype:
        raise TypeError(f"b: expected the dtype of a ({a.dtype}), got {b.dtype}")
    t = _check_threshold(threshold)
    tau = check_temperature(temperature)
    if a.dtype == torch.uint8:
        if tau is not None:
            scale = 1.0 / 255.0
            af = a.to(torch.get_default_dtype()) * scale
            bf = b.to(torch.get_default_dtype()) * scale
            return torch.sigmoid(((af - bf).abs() - t) / tau)
        c = math.floor(255.0 * t)  # integer d > 255 t  <=>  d > floor(255 t)
        if c < 0:
            return torch.ones(a.shape, dtype=torch.bool, device=a.device)
        if c >= 255:
            return torch.zeros(a.shape, dtype=torch.bool, device=a.device)
        d = torch.maximum(a, b)
        m = torch.minimum(a, b)
        d -= m  # |a - b| without leaving uint8
        # compare with a filled tensor (vectorised, unlike a Python scalar), reusing m's memory
        return torch.gt(d, m.fill_(c))
    if not a.is_floating_point():
        raise TypeError(f"a: expected uint8 or a floating dtype, got {a.dtype}")
    d = (a - b).abs()
    if tau is None:
        return d > t
    return torch.sigmoid((d - t) / tau)


def three_frame_difference(
    prev: Tensor,
    cur: Tensor,
    next: Tensor,
    threshold: float = 0.0118,
    temperature: float | None = None,
) -> Tensor:
    """Motion mask of frame ``cur`` from its two neighbours (paper, three-frame differencing).

    Args:
        prev, cur, next: grey frames ``(B,1,H,W)``: uint8 in [0,255] or floating in [0,1].
        threshold: the binary threshold T on absolute differences, [0,1] grey units
            (the paper's 0.0118; on uint8 frames it means ``|d| > floor(255 T) = 3``).
        temperature: ``None`` for the hard mask; otherwise the width of the
            sigmoid that replaces the step, for a differentiable mask.

    Returns:
        ``(B,1,H,W)``: bool when hard, floating in [0,1] when soft (the product of the two sigmoids).
    """
    check_image("prev", prev, 1)
    check_same_shape(expected="(B,1,H,W)", prev=prev, cur=cur, next=next)
    m1 = frame_difference_mask(cur, prev, threshold, temperature)
    m2 = frame_difference_mask(next, cur, threshold, temperature)
    return m1 & m2 if m1.dtype == torch.bool else m1 * m2


def motion_masks(gray_seq: Tensor, threshold: float = 0.0118, temperature: float | None = None) -> Tensor:
    """Three-frame difference masks of a whole sequence batch, frames ``1 .. T-2``.

    Each consecutive difference is computed once and shared by the two masks that use it.

    Args:
        gray_seq: ``(B,T,1,H,W)`` grey frames (uint8 or floating in [0,1]), ``T >= 3``.
        threshold, temperature: as in :func:`three_frame_difference`.

    Returns:
        ``(B,T-2,1,H,W)``: entry ``t`` is the mask of frame ``t + 1``; bool (hard) or floating (soft).
    """
    check_shape("gray_seq", gray_seq, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
    if gray_seq.shape[1] < 3:
        raise ValueError(f"gray_seq: expected at least 3 frames (B,T>=3,1,H,W), got {tuple(gray_seq.shape)}")
    d = frame_difference_mask(gray_seq[:, 1:], gray_seq[:, :-1], threshold, temperature)  # (B,T-1,...)
    return d[:, :-1] & d[:, 1:] if d.dtype == torch.bool else d[:, :-1] * d[:, 1:]
