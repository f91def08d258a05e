"""Colour to grey (paper, "Image preprocessing": Gray = 0.299 R + 0.587 G + 0.114 B)."""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos.vision._util import check_image

__all__ = ["to_gray", "GRAY_WEIGHTS"]

#: The paper's weights (R, G, B).
GRAY_WEIGHTS: tuple[float, float, float] = (0.299, 0.587, 0.114)

# OpenCV's 15-bit fixed-point form of the same weights (cv2.cvtColor RGB2GRAY on 8-bit images,
# OpenCV >= 4.x: round(0.299 * 2**15) = 9798, round(0.587 * 2**15) = 19235, 3735 so they sum to 2**15).
_FIX_SHIFT = 15
_FIX_R, _FIX_G, _FIX_B = 9798, 19235, 3735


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
        x = rgb.to(torch.int32)
        y = x[:, 0:1] * _FIX_R
        y += x[:, 1:2] * _FIX_G
        y += x[:, 2:3] * _FIX_B
        y += 1 << (_FIX_SHIFT - 1)
        y >>= _FIX_SHIFT
        return y.to(torch.uint8)
    if not rgb.is_floating_point():
        raise TypeError(f"rgb: expected uint8 or a floating dtype, got {rgb.dtype}")
    r, g, b = GRAY_WEIGHTS
    return rgb[:, 0:1] * r + rgb[:, 1:2] * g + rgb[:, 2:3] * b
