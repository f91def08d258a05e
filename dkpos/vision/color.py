"""Colour to grey (paper, "Image preprocessing": Gray = 0.299 R + 0.587 G + 0.114 B)."""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos.vision._util import check_image

__all__ = ["to_gray", "GRAY_WEIGHTS"]

#: The paper's weights (R, G, B).
GRAY_WEIGHTS: tuple[float, float, float] = (0.299, 0.587, 0.114)

# OpenCV's 15-bit fixed-point form of the same weights (cv2.cvtColor RGB2GRAY on 8-bit images,
# OpenCV >= 4.x): round(0.299 * 2**15) = 9798, round(0.587 * 2**15) = 19235, and 3735 so they sum to 2**15.


def _gray_u8(rgb: Tensor) -> Tensor:
    """``(9798 R + 19235 G + 3735 B + 2**14) >> 15`` exactly, in int16 arithmetic (half the memory traffic of int32).

    Each weight is split as ``256 a + c``: ``T = 256 (38 R + 75 G + 14 B) + (70 R + 35 G + 151 B) + 2**14``.
    The high part is at most 32385 (fits int16); the low part is below 2**16, so its int16 sum wraps but its
    unsigned high byte ``(lo >> 8) & 255`` is exact; then ``T >> 15 = (high + (lo >> 8) + 64) >> 7``.
    """
    r = rgb[:, 0:1].to(torch.int16)
    g = rgb[:, 1:2].to(torch.int16)
    b = rgb[:, 2:3].to(torch.int16)
    lo = r * 70
    lo.add_(g, alpha=35).add_(b, alpha=151)
    lo >>= 8
    lo &= 255
    r.mul_(38).add_(g, alpha=75).add_(b, alpha=14).add_(lo).add_(64)
    r >>= 7
    return r.to(torch.uint8)


def to_gray(rgb: Tensor) -> Tensor:
    """Grey image ``0.299 R + 0.587 G + 0.114 B`` of an RGB batch.

    Args:
        rgb: ``(B,3,H,W)``, channels in R, G, B order (OpenCV images are BGR:
            flip them first). Either uint8 in [0,255] or floating in [0,1].

    Returns:
        ``(B,1,H,W)`` of the same kind: uint8 computed exactly as
        ``cv2.cvtColor(..., COLOR_RGB2GRAY)`` (15-bit fixed point, rounded),
        or floating (same dtype, differentiable) for floating input.
    """
    rgb = check_image("rgb", rgb, 3)
    if rgb.dtype == torch.uint8:
        return _gray_u8(rgb)
    if not rgb.is_floating_point():
        raise TypeError(f"rgb: expected uint8 or a floating dtype, got {rgb.dtype}")
    r, g, b = GRAY_WEIGHTS
    return rgb[:, 0:1] * r + rgb[:, 1:2] * g + rgb[:, 2:3] * b
