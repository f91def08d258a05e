"""The end-effector stages: motion masks, and the gripper observation in them (hard and soft).

- :class:`MotionStage` (paper, "End-effector motion estimation"): three-frame
  difference with the threshold T, then the morphological clean-up. Hard: a
  bool mask, exact; soft: ``sigmoid((|dI| - T) / tau)`` per difference, a
  learnable T and tau, differentiable morphology.
- :class:`EndEffectorStage`: the observation of the end-effector centre (EEC)
  in the moving regions. The whole arm moves, so its blob centroid is not the
  EEC: with ``observation="motion_color"`` the observation is the gripper's
  colour blob that the motion touches, and the EEC the centre of the sphere of
  the gripper's radius fitted to the blob's depth points
  (:func:`~dkpos.geometry.spheres.fit_sphere_robust`). Hard: the blob is a
  connected component; soft: every marker pixel is weighted by the soft
  motion near it and the same fit is weighted. ``observation="motion"`` keeps
  the paper's plain largest-blob centroid at its mean depth (hard only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from dkpos.geometry.camera import KinectV1, mask_points, project
from dkpos.geometry.spheres import fit_sphere_robust
from dkpos.pipeline.config import EndEffectorConfig
from dkpos.vision import (
    color_mask,
    component_touching,
    connected_components,
    dilate,
    largest_component,
    mask_centroid,
    morphology,
    three_frame_difference,
)
from dkpos.vision.config import MotionConfig
from dkpos.vision.target import batch_box

__all__ = ["MotionStage", "EndEffectorStage", "EndEffectorObservation", "check_raw_range", "frozen"]


def frozen(value: float) -> nn.Parameter:
    """A float64 scalar parameter that is not trained until ``requires_grad_(True)`` unfreezes it."""
    return nn.Parameter(torch.tensor(float(value), dtype=torch.float64), requires_grad=False)


class MotionStage(nn.Module):
    """Cleaned three-frame-difference masks of gray frames ``(N,1,H,W)`` uint8 (already median-filtered).

    Attributes:
        threshold: the binary threshold T on [0,1] grey differences (parameter, frozen by default).
        log_temperature: log of the soft step's width tau, 8-bit grey levels (soft mode only).
        soft: the mode; ``morph_temperature`` (grey units in [0,1], None: min/max sub-gradients) shapes the
            soft clean-up.
    """

    def __init__(self, cfg: MotionConfig):
        super().__init__()
        self.cfg = cfg
        self.threshold = frozen(cfg.threshold)
        self.log_temperature = frozen(0.0)
        self.min_temperature = 0.25
        self.morph_temperature: float | None = None
        self.soft = False

    @property
    def temperature(self) -> Tensor:
        """The soft step's width, grey levels (kept above ``min_temperature``)."""
        return self.log_temperature.exp().clamp_min(self.min_temperature)

    def forward(self, prev: Tensor, cur: Tensor, nxt: Tensor) -> Tensor:
        """``(N,1,H,W)`` motion mask of ``cur``: bool (hard) or float32 in [0,1] (soft)."""
        cfg = self.cfg
        if not self.soft:
            m = three_frame_difference(prev, cur, nxt, threshold=float(self.threshold))
            for op in cfg.morphology:
                m = morphology(m, op, cfg.morph_ksize)
            return m
        m = three_frame_difference(
            prev, cur, nxt, threshold=self.threshold.to(torch.float32), temperature=self.temperature.float() / 255.0
        )
        for op in cfg.morphology:
            m = morphology(m, op, cfg.morph_ksize, temperature=self.morph_temperature)
        return m


@dataclass
class EndEffectorObservation:
    """Per-frame end-effector observation of N frames.

    Attributes:
        uv: ``(N,2)`` pixels of the observed EEC (0 where not valid).
        valid: ``(N,)`` bool, observed this frame.
        blob: ``(N,1,H,W)`` the pixels used: bool (hard), or their float weights (soft).
        point: ``(N,3)`` the EEC in the camera frame (m; NaN where not valid when hard, 0 when soft).
    """

    uv: Tensor
    valid: Tensor
    blob: Tensor
    point: Tensor


class EndEffectorStage(nn.Module):
    """The EEC observation of frames whose motion masks are known (see the module docstring).

    ``forward(motion, rgb, depth, camera, depth_lut=None)``: ``motion`` ``(N,1,H,W)`` bool (hard) or
    floating (soft), ``rgb`` ``(N,3,H,W)`` uint8 or float, ``depth`` ``(N,1,H,W)`` metric depth (m, NaN
    invalid) or, with ``depth_lut`` ``(2048,)`` (metres per raw reading), the raw 11-bit readings (only the
    pixels near the marker are converted) -> :class:`EndEffectorObservation`.
    """

    def __init__(self, cfg: EndEffectorConfig):
        super().__init__()
        self.cfg = cfg
        self.soft = False
        self.iterations = 8  # Gauss-Newton steps of each of the two sphere fits (hard mode)
        self.soft_iterations = 6  # the same, unrolled for the gradient (soft mode)

    def forward(
        self, motion: Tensor, rgb: Tensor, depth: Tensor, camera: KinectV1, depth_lut: Tensor | None = None
    ) -> EndEffectorObservation:
        cfg = self.cfg
        if cfg.observation not in ("motion_color", "motion"):
            raise ValueError(f"observation: expected 'motion_color' or 'motion', got {cfg.observation!r}")
        if depth_lut is not None:
            if depth.is_floating_point():
                raise TypeError(f"depth: expected raw integer readings with depth_lut, got {depth.dtype}")
            depth = _Raw(depth, depth_lut)
        if self.soft:
            if cfg.observation != "motion_color":
                raise ValueError("observation: the soft mode observes the colour marker ('motion_color')")
            return self._soft(motion, rgb, depth.metric() if isinstance(depth, _Raw) else depth, camera)
        if cfg.observation == "motion":
            blob = largest_component(motion)
            depth = depth.metric() if isinstance(depth, _Raw) else depth
            return self._observe_blob(blob, depth, camera)
        marker = color_mask(rgb, cfg.hue_deg, cfg.hue_tolerance_deg, cfg.min_saturation, cfg.min_value)
        # The marker is a few hundred pixels of the frame: label and fit inside the box that holds every
        # marker pixel of the batch, grown by the motion reach (motion farther out cannot touch a marker).
        box = batch_box(marker, cfg.motion_reach_px)
        if box is None:
            empty = torch.zeros_like(marker[..., :1, :1])
            obs = self._observe_blob(empty, torch.full(empty.shape, math.nan, device=marker.device), camera)
            obs.blob = torch.zeros_like(marker)
            return obs
        y0, y1, x0, x1 = box
        m_c, k_c = motion[..., y0:y1, x0:x1], marker[..., y0:y1, x0:x1]
        near_motion = dilate(m_c, 2 * cfg.motion_reach_px + 1) if cfg.motion_reach_px > 0 else m_c
        blob_c = component_touching(connected_components(k_c), near_motion & k_c)
        d_c = depth[..., y0:y1, x0:x1]
        obs = self._observe_blob(blob_c, d_c.metric() if isinstance(d_c, _Raw) else d_c, camera, offset=(x0, y0))
        blob = torch.zeros_like(marker)
        blob[..., y0:y1, x0:x1] = blob_c
        obs.blob = blob
        return obs

    def _observe_blob(
        self, blob: Tensor, depth: Tensor, camera: KinectV1, offset: tuple[int, int] = (0, 0)
    ) -> EndEffectorObservation:
        """The observation of blobs ``(N,1,h,w)`` of an image window whose top-left pixel is ``offset`` (u, v)."""
        cfg = self.cfg
        N = blob.shape[0]
        uv, valid = mask_centroid(blob)
        uv = uv.to(torch.float64) + torch.tensor(offset, dtype=torch.float64, device=uv.device)
        area = blob.reshape(N, -1).sum(1)
        finite = blob & torch.isfinite(depth)
        n_d = finite.reshape(N, -1).sum(1)
        d = torch.where(finite, depth, torch.zeros_like(depth)).reshape(N, -1).to(torch.float64)
        mean_depth = torch.where(n_d > 0, d.sum(1) / n_d.clamp_min(1), torch.full_like(d[:, 0], math.nan))
        valid = valid & (area >= cfg.min_blob_px) & (n_d > 0)
        color = cfg.observation == "motion_color"
        point = _behind_cap(uv, mean_depth, camera, cfg.radius_m if color else 0.0)
        if color:
            z = torch.where(torch.isfinite(mean_depth), mean_depth, torch.ones_like(mean_depth))
            valid = valid & (area >= cfg.min_visible_fraction * self._expected_area(z, camera))
            pts, pvalid, _ = mask_points(finite, depth, camera, offset)
            centre, ok = self._fit(pts, pvalid, torch.nan_to_num(point), z)
            valid = valid & ok & torch.isfinite(centre).all(-1)
            point = centre
            uv = project(centre, camera)
        valid = valid & torch.isfinite(uv).all(-1)
        uv = torch.where(valid[:, None], uv, torch.zeros_like(uv))
        point = torch.where(valid[:, None], point, torch.full_like(point, math.nan))
        return EndEffectorObservation(uv=uv, valid=valid, blob=blob, point=point)

    def _expected_area(self, z: Tensor, camera: KinectV1) -> Tensor:
        """Pixels of the gripper's image disc at depth ``z`` (m)."""
        r = self.cfg.radius_m
        return math.pi * (camera.fx * r / z) * (camera.fy * r / z)

    def _fit(self, pts: Tensor, weights: Tensor, init: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """The robust gripper-sphere fit; its tolerances are set at 1 m and grow with the depth noise ~ z^2."""
        cfg = self.cfg
        noise = z.square().clamp_min(1.0)
        return fit_sphere_robust(
            pts,
            weights,
            cfg.radius_m,
            init,
            cfg.fit_inlier_m * noise,
            cfg.fit_max_rms_m * noise,
            cfg.fit_min_inliers,
            iterations=self.soft_iterations if self.soft else self.iterations,
        )

    def _soft(self, motion: Tensor, rgb: Tensor, depth: Tensor, camera: KinectV1) -> EndEffectorObservation:
        """Marker pixels weighted by the soft motion near them -> the weighted sphere fit (differentiable)."""
        cfg = self.cfg
        N = motion.shape[0]
        reach = 2 * cfg.motion_reach_px + 1
        near = morphology(motion, "dilate", reach, temperature=None) if cfg.motion_reach_px > 0 else motion
        marker = color_mask(rgb, cfg.hue_deg, cfg.hue_tolerance_deg, cfg.min_saturation, cfg.min_value)
        pts, pvalid, index = mask_points(marker & torch.isfinite(depth), depth, camera)
        w = near.reshape(N, -1).gather(1, index).to(torch.float64) * pvalid
        wsum = w.sum(1)
        mean = (pts * w[..., None]).sum(1) / wsum.clamp_min(1e-6)[:, None]
        # start: the weighted surface mean pushed back 2r/3 along its ray (as _behind_cap)
        init = mean + mean / mean.norm(dim=-1, keepdim=True).clamp_min(1e-6) * (2.0 * cfg.radius_m / 3.0)
        with torch.no_grad():
            zs = torch.where(mean[:, 2] > 0, mean[:, 2], torch.ones_like(mean[:, 2]))
        c, ok = self._fit(pts, w, init, zs)
        with torch.no_grad():
            zc = torch.where(c[:, 2] > 0, c[:, 2], torch.ones_like(c[:, 2]))
            valid = (
                ok
                & (wsum >= cfg.min_blob_px)
                & (wsum >= cfg.min_visible_fraction * self._expected_area(zc, camera))
                & (c[:, 2] > 0.05)
                & torch.isfinite(c).all(-1)
            )
        c = torch.where(valid[:, None], c, torch.zeros_like(c))
        zc = torch.where(valid, c[:, 2], torch.ones_like(c[:, 2]))
        uv = torch.stack([camera.fx * c[:, 0] / zc + camera.cx, camera.fy * c[:, 1] / zc + camera.cy], -1)
        uv = torch.where(valid[:, None], uv, torch.zeros_like(uv))
        return EndEffectorObservation(uv=uv, valid=valid, blob=near, point=c)


def _behind_cap(uv: Tensor, mean_depth: Tensor, camera: KinectV1, radius_m: float) -> Tensor:
    """EEC in the camera frame ``(N,3)`` from its pixel ``(N,2)`` and the blob's mean depth ``(N,)``.

    The mean depth of a sphere's pixels lies ``2r/3`` in front of its centre
    (the visible cap averaged over the image disc), so the point is pushed
    back along the viewing ray by that much.
    """
    ray = torch.stack(
        [(uv[:, 0] - camera.cx) / camera.fx, (uv[:, 1] - camera.cy) / camera.fy, torch.ones_like(uv[:, 0])], -1
    )
    surface = ray * mean_depth[:, None]
    return surface + ray / ray.norm(dim=-1, keepdim=True) * (2.0 * radius_m / 3.0)


class _Raw:
    """Raw depth readings converted through a table on demand (slicing stays raw)."""

    def __init__(self, raw: Tensor, lut: Tensor):
        self.raw, self.lut = raw, lut

    def __getitem__(self, index) -> _Raw:
        return _Raw(self.raw[index], self.lut)

    def metric(self) -> Tensor:
        check_raw_range("raw_depth", self.raw, self.lut.numel() - 1)
        return torch.take(self.lut, self.raw)


def check_raw_range(name: str, raw: Tensor, top: int = 2047) -> None:
    """Refuse raw depth readings outside ``[0, top]`` (not a Kinect reading: a corrupt or foreign depth encoding)."""
    if raw.numel():
        lo, hi = torch.aminmax(raw)
        if int(lo) < 0 or int(hi) > top:
            raise ValueError(
                f"{name}: expected raw 11-bit readings in [0, {top}], got values in [{int(lo)}, {int(hi)}]"
            )
