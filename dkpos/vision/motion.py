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

from dkpos._checks import check_number, check_same_device, check_same_shape, check_shape
from dkpos.paper import MOTION_THRESHOLD
from dkpos.vision._util import check_image, check_temperature

__all__ = ["three_frame_difference", "motion_masks", "frame_difference_mask"]

# blocks of the uint8 sequence form: up to 32 frames (the extra difference of a block costs 1/32) over a band
# of rows, about 2**20 mask pixels per intra-op thread (its 2 one-byte planes and the input stay in L3; few blocks,
# so few thread barriers)
_BLOCK_FRAMES = 32
_BLOCK_PIXELS = 1 << 20


def _check_threshold(threshold: object) -> float | Tensor:
    # a threshold <= 0 marks every pixel as moving and one >= 1 none: both are configuration errors
    if isinstance(threshold, Tensor):  # a learnable threshold: a scalar floating tensor, kept differentiable
        if threshold.dim() != 0 or not threshold.is_floating_point():
            raise TypeError(f"threshold: expected a float or a scalar floating tensor, got {tuple(threshold.shape)}")
        value = float(threshold.detach())
        if not 0.0 < value < 1.0:
            raise ValueError(f"threshold: expected a value in (0, 1), got {value}")
        return threshold
    return check_number("threshold", threshold, low=0.0, high=1.0, low_open=True, high_open=True)


def _check_frames(ref_name: str, ref: Tensor, **others: Tensor) -> None:
    """Grey frames of one call: uint8 or floating, one dtype and one device (named in the error)."""
    if ref.dtype != torch.uint8 and not ref.is_floating_point():
        raise TypeError(f"{ref_name}: expected uint8 or a floating dtype, got {ref.dtype}")
    for name, t in others.items():
        if t.dtype != ref.dtype:
            raise TypeError(f"{name}: expected the dtype of {ref_name} ({ref.dtype}), got {t.dtype}")
    check_same_device(ref_name, ref, **others)


def _soft_difference(a: Tensor, b: Tensor, t: float, tau: float) -> Tensor:
    """``sigmoid((|a - b| - t) / tau)`` of floating frames; exactly 0, with zero gradient, where either is NaN.

    A NaN pixel has no reading, so it is never moving. The NaN entries are replaced before the
    arithmetic (not after), so no NaN reaches the backward pass of the finite pixels.
    """
    d = (a - b).abs()
    out = torch.sigmoid((d - t) / tau)
    missing = torch.isnan(d)
    if not bool(missing.any()):
        return out
    a_s = torch.where(missing, torch.zeros_like(a), a)
    b_s = torch.where(missing, torch.zeros_like(b), b)
    out = torch.sigmoid(((a_s - b_s).abs() - t) / tau)
    return torch.where(missing, torch.zeros_like(out), out)


def frame_difference_mask(
    a: Tensor, b: Tensor, threshold: float = MOTION_THRESHOLD, temperature: float | None = None
) -> Tensor:
    """``|a - b| > threshold`` (hard, bool) or ``sigmoid((|a - b| - threshold) / temperature)`` (soft).

    Args:
        a, b: same-shaped grey tensors (one dtype, one device): uint8 in [0,255] or floating in
            [0,1], NaN where a pixel has no reading (never moving: False, or exactly 0 when soft).
        threshold: in (0,1) grey units (uint8 inputs compare against ``255 * threshold``).
        temperature: ``None`` for the hard mask, else the sigmoid width (grey units).

    Returns:
        the shape of ``a``: bool (hard) or floating in [0,1] (soft).
    """
    check_same_shape(a=a, b=b)
    _check_frames("a", a, b=b)
    t = _check_threshold(threshold)
    tau = check_temperature(temperature)
    if a.dtype == torch.uint8:
        if tau is not None:
            scale = 1.0 / 255.0
            af = a.to(torch.get_default_dtype()) * scale
            bf = b.to(torch.get_default_dtype()) * scale
            return torch.sigmoid(((af - bf).abs() - t) / tau)
        c = _uint8_level(t)  # in [0, 254] for a threshold in (0, 1)
        d = torch.maximum(a, b)
        m = torch.minimum(a, b)
        d -= m  # |a - b| without leaving uint8
        # compare with a filled tensor (vectorised, unlike a Python scalar), reusing m's memory
        return torch.gt(d, m.fill_(c))
    if tau is None:
        return (a - b).abs() > t  # a NaN difference compares False: no motion
    return _soft_difference(a, b, t, tau)


def three_frame_difference(
    prev: Tensor,
    cur: Tensor,
    next: Tensor,
    threshold: float = MOTION_THRESHOLD,
    temperature: float | None = None,
) -> Tensor:
    """Motion mask of frame ``cur`` from its two neighbours (paper, three-frame differencing).

    Args:
        prev, cur, next: grey frames ``(B,1,H,W)`` of one dtype and device: uint8 in [0,255] or
            floating in [0,1]; a NaN pixel has no reading and is never moving.
        threshold: the binary threshold T on absolute differences, in (0,1) grey units
            (the paper's 0.0118; on uint8 frames it means ``|d| > floor(255 T) = 3``).
        temperature: ``None`` for the hard mask; otherwise the width of the
            sigmoid that replaces the step, for a differentiable mask.

    Returns:
        ``(B,1,H,W)``: bool when hard, floating in [0,1] when soft (the product of the two sigmoids).
    """
    check_image("prev", prev, 1)
    check_same_shape(expected="(B,1,H,W)", prev=prev, cur=cur, next=next)
    _check_frames("prev", prev, cur=cur, next=next)
    m1 = frame_difference_mask(cur, prev, threshold, temperature)
    m2 = frame_difference_mask(next, cur, threshold, temperature)
    return m1 & m2 if m1.dtype == torch.bool else m1 * m2


def _uint8_level(threshold: float) -> int:
    """The integer rule on uint8 frames: ``d > 255 T  <=>  d > floor(255 T)`` for integer ``d``."""
    return math.floor(255.0 * threshold)


def _motion_masks_u8(seq: Tensor, c: int) -> Tensor:
    """Hard masks of a uint8 ``(B,T,1,H,W)`` sequence, ``0 <= c < 255``, in cache-sized blocks.

    A block is frames ``t0 .. t1+1`` of every sequence over a band of rows:
    its ``t1 - t0 + 1`` differences ``D = |I_(t+1) - I_t|`` (max - min) are
    computed once; mask ``t`` is ``min(D_(t-1), D_t) > c``. Five uint8 passes
    in cache per mask. The loop runs over blocks (for the cache), never over
    sequences or frames one by one.
    """
    b, t, _, h, w = seq.shape
    out = torch.empty((b, t - 2, 1, h, w), dtype=torch.bool, device=seq.device)
    if seq.device.type == "cpu":
        # many frames per block, so the one extra difference per block is cheap; bands of rows to fit
        bn = min(t - 2, _BLOCK_FRAMES)
        px = _BLOCK_PIXELS * max(1, torch.get_num_threads())  # per intra-op thread
        bands = -(-h // max(1, px // max(1, b * bn * w)))
        bh = -(-h // bands)  # equal bands
    else:  # one block: no cache to fit
        bn, bh = t - 2, h
    hi = seq.new_empty((b, bn + 1, 1, bh, w))
    lo = seq.new_empty((b, bn + 1, 1, bh, w))
    level = torch.full((1, 1, 1, 1, w), c, dtype=torch.uint8, device=seq.device)  # broadcast: one row read
    for t0 in range(0, t - 2, bn):
        t1 = min(t - 2, t0 + bn)
        k = t1 - t0 + 1  # differences of frames t0 .. t1 + 1
        for y0 in range(0, h, bh):
            y1 = min(h, y0 + bh)
            m = y1 - y0
            nxt, cur = seq[:, t0 + 1 : t1 + 2, :, y0:y1], seq[:, t0 : t1 + 1, :, y0:y1]
            d, e = hi[:, :k, :, :m], lo[:, :k, :, :m]
            torch.maximum(nxt, cur, out=d)
            torch.minimum(nxt, cur, out=e)
            d -= e  # D = |I_(t+1) - I_t| without leaving uint8
            # D_(t-1) > c and D_t > c  <=>  min(D_(t-1), D_t) > c (tensor-tensor compare: vectorised)
            torch.minimum(d[:, :-1], d[:, 1:], out=e[:, :-1])
            torch.gt(e[:, :-1], level, out=out[:, t0:t1, :, y0:y1])
    return out


def motion_masks(gray_seq: Tensor, threshold: float = MOTION_THRESHOLD, temperature: float | None = None) -> Tensor:
    """Three-frame difference masks of a whole sequence batch, frames ``1 .. T-2``.

    Each consecutive difference is computed once and shared by the two masks that use it.

    Args:
        gray_seq: ``(B,T,1,H,W)`` grey frames (uint8 or floating in [0,1], NaN: no reading), ``T >= 3``.
        threshold, temperature: as in :func:`three_frame_difference`.

    Returns:
        ``(B,T-2,1,H,W)``: entry ``t`` is the mask of frame ``t + 1``; bool (hard) or floating (soft).
    """
    check_shape("gray_seq", gray_seq, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
    if gray_seq.shape[1] < 3:
        raise ValueError(f"gray_seq: expected at least 3 frames (B,T>=3,1,H,W), got {tuple(gray_seq.shape)}")
    _check_frames("gray_seq", gray_seq)
    t = _check_threshold(threshold)
    check_temperature(temperature)
    if gray_seq.dtype == torch.uint8 and temperature is None:
        return _motion_masks_u8(gray_seq, _uint8_level(t))
    d = frame_difference_mask(gray_seq[:, 1:], gray_seq[:, :-1], threshold, temperature)  # (B,T-1,...)
    return d[:, :-1] & d[:, 1:] if d.dtype == torch.bool else d[:, :-1] * d[:, 1:]
