"""What a recording is made of: where each frame lives (:class:`FrameRef`) and a decoded frame (:class:`Frame`).

A format's opener turns its folder into one :class:`FrameRef` per frame and
two decoders (:data:`DecodeRGB`, :data:`DecodeDepth`); the
:class:`~dkpos.io.recording.Recording` decodes frames into :class:`Frame`
objects when they are asked for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from torch import Tensor

__all__ = ["FrameRef", "Frame", "DecodeRGB", "DecodeDepth"]


@dataclass(frozen=True)
class FrameRef:
    """Where one frame lives: its RGB and depth files and its time.

    ``timestamp`` is in seconds. ``source_index`` is the frame's row in the
    recording's stored per-frame ground truth (``-1`` when it has none).
    ``rgb`` and ``depth`` are what the decoders are given (files for the
    readers of dkpos.io).
    """

    rgb: Path
    depth: Path
    timestamp: float
    source_index: int = -1


@dataclass
class Frame:
    """One decoded frame.

    Attributes:
        index: position in the recording (its frame number: skipping other
            frames does not change it).
        rgb: ``(3,H,W)`` uint8.
        raw_depth: ``(1,H,W)`` int64 raw 11-bit readings, 2047 = none; ``None`` for a recording of metric
            depth (TUM, point clouds).
        timestamp: seconds.
        ground_truth: this frame's rows of the per-frame ground truth
            (``"q"`` ``(n,)``, ``"eec_px"`` ``(2,)``, ...).
        rgb_file, depth_file: the files it came from.
        depth: ``(1,H,W)`` float32 metric depth (m), NaN = no reading, for a recording of metric depth;
            else ``None``.
    """

    index: int
    rgb: Tensor
    raw_depth: Tensor | None
    timestamp: float
    ground_truth: dict[str, Tensor] = field(default_factory=dict)
    rgb_file: Path | None = None
    depth_file: Path | None = None
    depth: Tensor | None = None


#: ``(path[, size=(H, W) | None]) -> (H,W,3)`` uint8; raises :class:`~dkpos.io.errors.FrameError` for a bad file.
DecodeRGB = Callable[..., np.ndarray]
#: ``(path[, size=(H, W) | None]) -> (H,W)`` integer raw readings, or float32 metres (NaN = no reading) for a
#: recording of metric depth; raises :class:`~dkpos.io.errors.FrameError`.
DecodeDepth = Callable[..., np.ndarray]
