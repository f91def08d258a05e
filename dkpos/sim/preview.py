"""Pictures a person can look at: a contact sheet of frames and depth, and a short animation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dkpos.geometry.camera import raw_to_depth
from dkpos.types import RGBDSequence

__all__ = ["depth_to_color", "contact_sheet", "write_contact_sheet", "write_animation"]


def depth_to_color(depth: torch.Tensor, near: float = 0.5, far: float = 3.0) -> np.ndarray:
    """``(H,W,3)`` uint8 false-colour image of metric depth ``(H,W)`` (m); no reading is black.

    Uses matplotlib's ``turbo`` colour map (imported here only).
    """
    import matplotlib

    d = depth.detach().cpu().double().numpy()
    valid = np.isfinite(d)
    x = np.clip((np.where(valid, d, far) - near) / (far - near), 0.0, 1.0)
    rgb = (matplotlib.colormaps["turbo"](x)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def contact_sheet(seq: RGBDSequence, index: int = 0, frames: int = 6) -> np.ndarray:
    """``(2H', W'*frames, 3)`` uint8: ``frames`` evenly spaced RGB frames of sequence ``index`` over
    their measured depth (from the raw readings), at half resolution."""
    T = seq.num_frames
    ts = np.unique(np.linspace(0, T - 1, min(frames, T)).round().astype(int))
    rgb = seq.rgb[index] if not seq.rgb.is_floating_point() else (seq.rgb[index] * 255).round().to(torch.uint8)
    tops, bottoms = [], []
    for t in ts:
        im = rgb[t].permute(1, 2, 0).cpu().numpy()[::2, ::2]
        d = seq.depth[index, t, 0] if seq.raw_depth is None else raw_to_depth(seq.raw_depth[index, t, 0], seq.camera)
        dp = depth_to_color(d)[::2, ::2]
        tops.append(im)
        bottoms.append(dp)
    return np.concatenate([np.concatenate(tops, 1), np.concatenate(bottoms, 1)], 0)


def write_contact_sheet(seq: RGBDSequence, path: str | Path, index: int = 0, frames: int = 6) -> Path:
    """Save :func:`contact_sheet` as a PNG (Pillow)."""
    from PIL import Image

    path = Path(path)
    Image.fromarray(contact_sheet(seq, index, frames)).save(path)
    return path


def write_animation(seq: RGBDSequence, path: str | Path, index: int = 0, step: int = 2, scale: int = 2) -> Path:
    """Save every ``step``-th RGB frame of sequence ``index`` as an animated GIF at ``1/scale`` size,
    played at the sequence's frame rate / ``step`` (Pillow)."""
    from PIL import Image

    if step < 1 or scale < 1:
        raise ValueError(f"step, scale: expected ints >= 1, got {step}, {scale}")
    rgb = seq.rgb[index] if not seq.rgb.is_floating_point() else (seq.rgb[index] * 255).round().to(torch.uint8)
    frames = [
        Image.fromarray(rgb[t].permute(1, 2, 0).cpu().numpy()[::scale, ::scale]) for t in range(0, len(rgb), step)
    ]
    path = Path(path)
    duration = int(round(1000 * step / seq.fps))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=duration, loop=0)
    return path
