"""The Kinect v1 camera: intrinsics and the raw-disparity depth model.

The paper ("Point cloud acquisition") converts the 11-bit raw reading to
depth with ``d = K tan(H d_raw + L) - O``, H = 3.5e-4 rad, K = 12.36 cm,
O = 3.7 cm, L = 1.18 rad. Those are rounded forms of Magnenat's fit; Burrus's
``1 / (a d_raw + b)`` is the other common calibration. All three are presets
of :class:`DepthModel`. Raw 2047 means "no reading"; readings at or past the
tangent's pole (about raw 1117 with the paper's constants) or outside the
configured range are invalid and come back as NaN.

Pixel convention: ``u`` is the column, ``v`` the row, pixel centres at
integer coordinates (OpenCV's convention), camera frame x right, y down,
z forward (optical axis), metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import torch
from torch import Tensor

from dkpos._checks import check_shape, check_tensor

__all__ = ["DepthModel", "KinectV1", "raw_to_depth", "depth_to_raw", "project", "backproject"]

RAW_INVALID = 2047  # the Kinect's "no reading" code


@dataclass(frozen=True)
class DepthModel:
    """Raw 11-bit disparity <-> metric depth.

    ``kind="tan"``: ``d = K tan(H raw + L) - O`` (metres, radians).
    ``kind="inverse"``: ``d = 1 / (a raw + b)`` (Burrus).
    """

    kind: Literal["tan", "inverse"] = "tan"
    H: float = 3.5e-4  # rad per raw step (paper)
    K: float = 0.1236  # m (paper: 12.36 cm)
    O: float = 0.037  # m (paper: 3.7 cm)
    L: float = 1.18  # rad (paper)
    a: float = -0.0030711016  # 1/m per raw step (Burrus)
    b: float = 3.3309495161  # 1/m (Burrus)
    min_depth: float = 0.4  # m, nearest usable Kinect v1 reading
    max_depth: float = 5.0  # m, farthest usable reading

    @staticmethod
    def preset(name: Literal["paper", "magnenat", "burrus"]) -> DepthModel:
        """The paper's rounded constants, Magnenat's unrounded fit, or Burrus's inverse model."""
        if name == "paper":
            return DepthModel()
        if name == "magnenat":
            return DepthModel(kind="tan", H=1 / 2842.5, L=1.1863)
        if name == "burrus":
            return DepthModel(kind="inverse")
        raise ValueError(f"preset: expected 'paper', 'magnenat' or 'burrus', got {name!r}")

    @property
    def pole(self) -> float:
        """The first raw value with no finite depth (tan pole, or 1/0 for the inverse model)."""
        if self.kind == "tan":
            return (math.pi / 2 - self.L) / self.H
        return -self.b / self.a


@dataclass(frozen=True)
class KinectV1:
    """Kinect v1 depth camera: pinhole intrinsics (pixels) and the depth model.

    Defaults are Burrus's depth-camera calibration (REFERENCE.md); the RGB
    camera's are in :meth:`rgb`. ``rgb_offset`` is the baseline (m) from the
    IR camera to the RGB camera along x, used for registration.
    """

    fx: float = 594.21
    fy: float = 591.04
    cx: float = 339.31
    cy: float = 242.74
    width: int = 640
    height: int = 480
    depth: DepthModel = field(default_factory=DepthModel)
    rgb_offset: float = 0.025

    @staticmethod
    def rgb() -> KinectV1:
        """The Kinect v1 RGB camera's intrinsics (Burrus)."""
        return KinectV1(fx=529.22, fy=525.56, cx=328.94, cy=267.48)

    @staticmethod
    def primesense_default() -> KinectV1:
        """The common 525/525/319.5/239.5 intrinsics."""
        return KinectV1(fx=525.0, fy=525.0, cx=319.5, cy=239.5)

    def with_depth_model(self, name: Literal["paper", "magnenat", "burrus"]) -> KinectV1:
        return replace(self, depth=DepthModel.preset(name))

    def intrinsic_matrix(self, dtype: torch.dtype = torch.float64, device=None) -> Tensor:
        """``(3,3)`` pinhole matrix K."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=dtype, device=device
        )


def _model(model: DepthModel | KinectV1) -> DepthModel:
    return model.depth if isinstance(model, KinectV1) else model


def raw_to_depth(raw: Tensor, model: DepthModel | KinectV1 = DepthModel()) -> Tensor:
    """Metric depth (m) of raw Kinect readings, NaN where invalid.

    Args:
        raw: raw 11-bit readings, any shape, integer or float dtype.
        model: the depth model (or a camera carrying one).

    Returns:
        depth in metres, same shape, float (the input's float dtype, else the
        default dtype). NaN for raw 2047, negative raw, raw at or past the
        pole, and depth outside ``[min_depth, max_depth]``.
    """
    check_tensor("raw", raw)
    m = _model(model)
    x = raw if raw.is_floating_point() else raw.to(torch.get_default_dtype())
    if m.kind == "tan":
        arg = m.H * x + m.L
        ok = (arg < math.pi / 2) & (x >= 0)
        d = m.K * torch.tan(torch.where(ok, arg, torch.zeros_like(arg))) - m.O
    else:
        den = m.a * x + m.b
        ok = (den > 0) & (x >= 0)
        d = 1.0 / torch.where(ok, den, torch.ones_like(den))
    ok = ok & (x != RAW_INVALID) & (d >= m.min_depth) & (d <= m.max_depth) & torch.isfinite(x)
    return torch.where(ok, d, torch.full_like(d, float("nan")))


def depth_to_raw(depth: Tensor, model: DepthModel | KinectV1 = DepthModel()) -> Tensor:
    """Raw 11-bit readings (int64) for metric depth (m): the inverse of :func:`raw_to_depth`.

    Rounds to the nearest raw step, so ``raw_to_depth(depth_to_raw(d))`` is
    within one raw step of ``d``. NaN, non-positive or out-of-range depth, and
    depth the 11-bit code cannot represent, give 2047.
    """
    check_tensor("depth", depth)
    if not depth.is_floating_point():
        raise TypeError(f"depth: expected a floating-point tensor, got {depth.dtype}")
    m = _model(model)
    valid = torch.isfinite(depth) & (depth >= m.min_depth) & (depth <= m.max_depth)
    d = torch.where(valid, depth, torch.ones_like(depth))
    if m.kind == "tan":
        raw = (torch.atan((d + m.O) / m.K) - m.L) / m.H
    else:
        raw = (1.0 / d - m.b) / m.a
    raw = torch.round(raw)
    valid = valid & (raw >= 0) & (raw < min(RAW_INVALID, math.ceil(m.pole)))
    return torch.where(valid, raw, torch.full_like(raw, RAW_INVALID)).to(torch.int64)


def project(points: Tensor, camera: KinectV1 = KinectV1()) -> Tensor:
    """Pinhole projection of camera-frame points ``(...,3)`` (m) to pixels ``(...,2)`` as (u, v).

    Points at or behind the camera (z <= 0) and NaN points give NaN.
    """
    check_shape("points", points, ["...", 3])
    x, y, z = points.unbind(-1)
    front = z > 0
    z_safe = torch.where(front, z, torch.ones_like(z))
    u = camera.fx * x / z_safe + camera.cx
    v = camera.fy * y / z_safe + camera.cy
    uv = torch.stack([u, v], dim=-1)
    return torch.where(front[..., None], uv, torch.full_like(uv, float("nan")))


def backproject(depth: Tensor, camera: KinectV1 = KinectV1()) -> Tensor:
    """Organized point cloud ``(B,H,W,3)`` (camera frame, m) from metric depth ``(B,1,H,W)``.

    NaN depth gives NaN points, so invalid pixels stay marked.
    """
    check_shape("depth", depth, ["B", 1, "H", "W"], expected="(B,1,H,W)")
    if not depth.is_floating_point():
        raise TypeError(f"depth: expected metric float depth, got {depth.dtype} (use raw_to_depth first)")
    _, _, H, W = depth.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype, device=depth.device),
        torch.arange(W, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    z = depth[:, 0]
    x = (u - camera.cx) / camera.fx * z
    y = (v - camera.cy) / camera.fy * z
    return torch.stack([x, y, z], dim=-1)
