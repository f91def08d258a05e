"""Data containers shared by the stages: what the simulator renders, what the
recording readers return, and what the pipeline consumes.

Keeping one container for simulated and recorded data is what lets the same
pipeline run on both (the simulator is a default, not a wall).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.geometry.camera import KinectV1

__all__ = ["TARGET_CLASSES", "RGBDSequence"]

#: Target classes in the paper's order (its output vector {cylinder, square, spherical}).
#: Integer labels everywhere in dkpos index this tuple.
TARGET_CLASSES: tuple[str, str, str] = ("cylinder", "box", "sphere")


@dataclass
class RGBDSequence:
    """A batch of Kinect v1 RGB + raw depth sequences.

    Attributes:
        rgb: ``(B,T,3,H,W)``, uint8 in [0,255] (what a Kinect delivers; the
            hard vision path works on it directly) or float in [0,1].
        raw_depth: ``(B,T,1,H,W)`` int64, raw 11-bit readings, 2047 = none.
        camera: the depth camera model (intrinsics and depth model).
        fps: frame rate (the Kinect v1 streams at 30 Hz).
        timestamps: ``(B,T)`` seconds, or ``None`` for ``arange(T) / fps``.
        ground_truth: optional per-sequence truth, keyed by name. Keys used
            across dkpos (all SI, base frame unless named otherwise):

            - ``"q"`` ``(B,T,n)`` joint angles (rad)
            - ``"eec_base"`` ``(B,T,3)`` end-effector centre (m)
            - ``"eec_px"`` ``(B,T,2)`` end-effector centre in pixels (u, v)
            - ``"tc_base"`` ``(B,3)`` target centroid (m)
            - ``"tc_px"`` ``(B,2)`` target centroid in pixels (u, v)
            - ``"target_class"`` ``(B,)`` int64 index into :data:`TARGET_CLASSES`
            - ``"T_base_cam"`` ``(B,4,4)`` camera pose
            - ``"depth"`` ``(B,T,1,H,W)`` true metric depth (m), NaN for no surface
            - ``"instance"`` ``(B,T,1,H,W)`` int64 object ids (see ``dkpos.sim``)
        meta: free-form per-batch information (source paths, scene seeds).
    """

    rgb: Tensor
    raw_depth: Tensor
    camera: KinectV1 = field(default_factory=KinectV1)
    fps: float = 30.0
    timestamps: Tensor | None = None
    ground_truth: dict[str, Tensor] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_shape("rgb", self.rgb, ["B", "T", 3, "H", "W"], expected="(B,T,3,H,W)")
        check_shape("raw_depth", self.raw_depth, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
        B, T, _, H, W = self.rgb.shape
        if self.raw_depth.shape != (B, T, 1, H, W):
            raise ValueError(f"raw_depth: expected {(B, T, 1, H, W)} to match rgb, got {tuple(self.raw_depth.shape)}")
        if self.raw_depth.is_floating_point():
            raise TypeError(f"raw_depth: expected integer raw readings, got {self.raw_depth.dtype}")
        if T == 0:
            raise ValueError("rgb: expected at least one frame, got an empty sequence")
        if self.timestamps is not None:
            check_shape("timestamps", self.timestamps, [B, T], expected=f"({B},{T})")

    @property
    def batch_size(self) -> int:
        return self.rgb.shape[0]

    @property
    def num_frames(self) -> int:
        return self.rgb.shape[1]

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W)"""
        return self.rgb.shape[-2], self.rgb.shape[-1]

    def times(self) -> Tensor:
        """``(B,T)`` timestamps in seconds (from ``fps`` when none were recorded)."""
        if self.timestamps is not None:
            return self.timestamps
        t = torch.arange(self.num_frames, dtype=torch.float64) / self.fps
        return t.expand(self.batch_size, -1)

    def rgb_float(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """``rgb`` as float in [0,1]."""
        if self.rgb.is_floating_point():
            return self.rgb.to(dtype)
        return self.rgb.to(dtype) / 255.0

    def select(self, index) -> RGBDSequence:
        """A sub-batch (``index`` a slice, list or bool/int tensor over B)."""
        gt = {k: v[index] for k, v in self.ground_truth.items()}
        ts = None if self.timestamps is None else self.timestamps[index]
        return RGBDSequence(self.rgb[index], self.raw_depth[index], self.camera, self.fps, ts, gt, dict(self.meta))
