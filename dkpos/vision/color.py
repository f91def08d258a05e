"""Colour to grey (paper, "Image preprocessing": Gray = 0.299 R + 0.587 G + 0.114 B).

Which rounding the uint8 path matches (pinned by an exhaustive test over all
2**24 colours): OpenCV's ``cv2.cvtColor(..., COLOR_RGB2GRAY)`` on 8-bit images,
``Gray = (9798 R + 19235 G + 3735 B + 2**14) >> 15``, the paper's weights in
15-bit fixed point (9798 = round(0.299 * 2**15), 19235 = round(0.587 * 2**15),
and 3735 so that they sum to 2**15), rounded half up. It differs from
``round(0.299 R + 0.587 G + 0.114 B)`` (half up) by one grey level on 22411 of the 2**24
colours (0.13 %), those whose exact value lies near a half.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos.vision._util import check_image, chunk_slices

__all__ = ["to_gray", "GRAY_WEIGHTS", "GRAY_WEIGHTS_Q15"]

#: The paper's weights (R, G, B).
GRAY_WEIGHTS: tuple[float, float, float] = (0.299, 0.587, 0.114)

#: OpenCV's 15-bit fixed-point form of the same weights (R, G, B), summing to 2**15.
GRAY_WEIGHTS_Q15: tuple[int, int, int] = (9798, 19235, 3735)

# Exact int16 form of (9798 R + 19235 G + 3735 B + 2**14) >> 15. Each weight is split as 128 a + b with
# b in (-128, 128): (a, b) = (77, -58), (150, 35), (29, 23), chosen so that the b's sum to 0. Then
#   T = 128 H + L + 2**14,  H = 77 R + 150 G + 29 B in [0, 65280],  L = -58 R + 35 G + 23 B in [-14790, 14790],
# and Gray = T >> 15 = (H + ((L + 2**14) >> 7)) >> 8 (floor division nests), where L + 2**14 is in [1594, 31174]
# (fits int16) and H + ((L + 2**14) >> 7) is in [12, 65523] (16 bits: int16 arithmetic wraps it, and the
# final arithmetic shift by 8 followed by the uint8 cast keeps exactly its high byte).
_SPLIT_A = (77, 150, 29)
_SPLIT_B = (-58, 35, 23)

# Pixels per chunk of the uint8 path and per intra-op thread (each op of a block is split between the threads):
# a thread's share of the int16 planes (3 + 1) and of the uint8 input stays in cache, so every pass but the
# first read and the last write runs from cache; fewer, larger blocks with more threads also mean fewer
# thread barriers, which cost most on a busy machine.
_CHUNK_PIXELS = 1 << 18


def _gray_u8_block(x: Tensor, out: Tensor, a: Tensor, acc: Tensor, bias: Tensor) -> None:
    """Grey of one block: ``x`` ``(n,3,h,w)`` uint8 into ``out`` ``(n,1,h,w)`` uint8, scratch int16 ``a``, ``acc``;
    ``bias`` (broadcastable to ``acc``) holds 2**14."""
    a.copy_(x)
    r, g, b = a[:, 0:1], a[:, 1:2], a[:, 2:3]
    torch.add(bias, r, alpha=_SPLIT_B[0], out=acc)  # L + 2**14
    acc.add_(g, alpha=_SPLIT_B[1]).add_(b, alpha=_SPLIT_B[2])
    acc >>= 7
    acc.add_(r, alpha=_SPLIT_A[0]).add_(g, alpha=_SPLIT_A[1]).add_(b, alpha=_SPLIT_A[2])
    acc >>= 8
    out.copy_(acc)  # int16 -> uint8 keeps the low byte: the grey level


def _gray_u8(rgb: Tensor) -> Tensor:
    """``(9798 R + 19235 G + 3735 B + 2**14) >> 15`` exactly, in int16 arithmetic, block by block."""
    n, _, h, w = rgb.shape
    out = torch.empty((n, 1, h, w), dtype=torch.uint8, device=rgb.device)
    if rgb.device.type != "cpu":  # one block: no cache to fit
        frames, rows = max(n, 1), h
    else:
        frames, rows = chunk_slices(n, h, w, _CHUNK_PIXELS * max(1, torch.get_num_threads()))
    bn, bh = min(frames, n), min(rows, h)
    a = torch.empty((bn, 3, bh, w), dtype=torch.int16, device=rgb.device)
    acc = torch.empty((bn, 1, bh, w), dtype=torch.int16, device=rgb.device)
    bias = torch.full((1, 1, 1, w), 1 << 14, dtype=torch.int16, device=rgb.device)  # broadcast: one row read
    for t0 in range(0, n, frames):
        t1 = min(n, t0 + frames)
        for y0 in range(0, h, rows):
            y1 = min(h, y0 + rows)
            k, m = t1 - t0, y1 - y0
            _gray_u8_block(rgb[t0:t1, :, y0:y1], out[t0:t1, :, y0:y1], a[:k, :, :m], acc[:k, :, :m], bias)
    return out


def to_gray(rgb: Tensor) -> Tensor:
    """Grey image ``0.299 R + 0.587 G + 0.114 B`` of an RGB batch.

    Args:
        rgb: ``(B,3,H,W)``, channels in R, G, B order (OpenCV images are BGR:
            flip them first). Either uint8 in [0,255] or floating in [0,1].

    Returns:
        ``(B,1,H,W)`` of the same kind: uint8 computed exactly as
        ``cv2.cvtColor(..., COLOR_RGB2GRAY)`` (``(9798 R + 19235 G + 3735 B + 2**14) >> 15``,
        see the module docstring), or floating (same dtype, differentiable) for floating input.
    """
    rgb = check_image("rgb", rgb, 3)
    if rgb.dtype == torch.uint8:
        return _gray_u8(rgb)
    if not rgb.is_floating_point():
        raise TypeError(f"rgb: expected uint8 or a floating dtype, got {rgb.dtype}")
    r, g, b = GRAY_WEIGHTS
    return rgb[:, 0:1] * r + rgb[:, 1:2] * g + rgb[:, 2:3] * b
