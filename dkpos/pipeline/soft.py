"""The pipeline's soft mode over whole sequences: the differentiable quantities end-to-end training needs.

:func:`run_soft` runs the stages of a :class:`~dkpos.pipeline.positioning.PositioningPipeline` in soft
mode (:meth:`~dkpos.pipeline.positioning.PositioningPipeline.set_soft`) over all frames of ``B``
sequences at once: soft motion masks of frames ``1 .. T-2``, the weighted gripper-sphere observation in
them, the particle filter with a differentiable resampling, its centre lifted with the fitted depth (the
EEC, as the hard session does), the target's straight-through centroid and class logits, the camera pose
with its learned correction, and the forward kinematics of the recorded joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.geometry.camera import lift_pixels, raw_to_depth
from dkpos.geometry.transforms import invert, transform_points
from dkpos.types import RGBDSequence
from dkpos.vision import preprocess_gray

__all__ = ["SoftOutput", "run_soft"]


@dataclass
class SoftOutput:
    """Soft-mode results for B sequences of T frames (metres, base frame unless named ``_cam``).

    Frames ``1 .. T-2`` carry end-effector values (the motion mask of a frame needs both neighbours);
    the others are marked invalid.

    Attributes:
        eec_obs_cam, eec_obs_base: ``(B,T,3)`` the frame's gripper-fit EEC (0 where not observed).
        eec_obs_valid: ``(B,T)`` bool.
        eec_px: ``(B,T,2)`` the particle centre (pixels); eec_base ``(B,T,3)`` it lifted with the
            latest fitted depth; eec_valid ``(B,T)`` bool (tracked, depth known).
        tc_cam: ``(B,3)`` the target centroid (camera frame); tc_base ``(B,3)`` it in the base frame through
            the detached camera pose; tc_valid ``(B,)`` bool; tc_surface_cam ``(B,3)`` the soft region's
            surface centroid.
        class_logits: ``(B,K)``; class_probs ``(B,K)``.
        fk_base: ``(B,T,3)`` FK of the joints (zeros without joints).
        T_base_cam: ``(B,4,4)`` the corrected camera pose used (differentiable in the correction).
        extras: ``motion`` soft masks ``(B,T-2,1,H,W)``, ``target_weights`` ``(B,1,H,W)``, ``track``.
    """

    eec_obs_cam: Tensor
    eec_obs_base: Tensor
    eec_obs_valid: Tensor
    eec_px: Tensor
    eec_base: Tensor
    eec_valid: Tensor
    tc_cam: Tensor
    tc_base: Tensor
    tc_valid: Tensor
    tc_surface_cam: Tensor
    class_logits: Tensor
    class_probs: Tensor
    fk_base: Tensor
    T_base_cam: Tensor
    extras: dict = field(default_factory=dict)


def _check(p, seq: RGBDSequence, T_base_cam: Tensor | None, q: Tensor | None) -> tuple[Tensor, Tensor | None]:
    if not isinstance(seq, RGBDSequence):
        raise TypeError(f"seq: expected an RGBDSequence, got {type(seq).__name__}")
    B, T = seq.batch_size, seq.num_frames
    if T < 3:
        raise ValueError(f"seq: expected at least 3 frames (three-frame differencing), got {T}")
    if T_base_cam is None:
        raise ValueError("T_base_cam: the sequence carries no camera pose; pass one (B,4,4)")
    check_shape("T_base_cam", T_base_cam, [B, 4, 4], expected=f"({B},4,4)")
    if q is None:
        q = seq.ground_truth.get("q")
    if q is not None:
        check_shape("q", q, [B, T, p.arm.n], expected=f"({B},{T},{p.arm.n})")
    return T_base_cam, q


def _latest_depth(z: Tensor, valid: Tensor) -> Tensor:
    """``(B,T')`` the depth of the latest valid observation up to each frame (NaN before the first)."""
    out, last = [], torch.full(z.shape[:1], math.nan, dtype=z.dtype, device=z.device)
    for t in range(z.shape[1]):
        last = torch.where(valid[:, t], z[:, t], last)
        out.append(last)
    return torch.stack(out, 1)


def run_soft(
    p, seq: RGBDSequence, T_base_cam: Tensor | None = None, q: Tensor | None = None, generator=None
) -> SoftOutput:
    """The soft chain of pipeline ``p`` (in soft mode) on ``seq``.

    Args:
        p: a :class:`~dkpos.pipeline.positioning.PositioningPipeline` after ``set_soft(True)``.
        seq: ``B`` sequences of ``T >= 3`` frames (uint8 RGB, raw or metric depth).
        T_base_cam: ``(B,4,4)`` the believed camera pose before the learned correction.
        q: ``(B,T,n)`` joints (for the kinematic term); default ``seq.ground_truth["q"]`` if present.
        generator: the particle filter's random source (default seeded by ``p.cfg.seed``).
    """
    T_base_cam, q = _check(p, seq, T_base_cam, q)
    B, T, _, H, W = seq.rgb.shape
    cam, dt, dev = seq.camera, torch.float64, seq.rgb.device
    T_bc = p.camera_pose(T_base_cam.to(dt))
    rgb = seq.rgb if not seq.rgb.is_floating_point() else (seq.rgb.clamp(0, 1) * 255).round().to(torch.uint8)
    if seq.raw_depth is None:
        depth = seq.depth.to(torch.float32)  # (B,T,1,H,W) m
    else:
        lut = raw_to_depth(torch.arange(2048, device=dev), cam).to(torch.float32)
        depth = lut[seq.raw_depth.clamp(0, 2047)]  # (B,T,1,H,W)
    gray = preprocess_gray(rgb.flatten(0, 1), p.cfg.vision.motion.median_ksize).unflatten(0, (B, T))
    motion = p.motion(gray[:, :-2].flatten(0, 1), gray[:, 1:-1].flatten(0, 1), gray[:, 2:].flatten(0, 1))
    obs = p.end_effector(motion, rgb[:, 1:-1].flatten(0, 1), depth[:, 1:-1].flatten(0, 1), cam)
    obs_uv, obs_valid = obs.uv.unflatten(0, (B, T - 2)), obs.valid.unflatten(0, (B, T - 2))
    obs_cam = obs.point.unflatten(0, (B, T - 2))
    up_cam = invert(T_bc.detach())[:, :3, 2]
    K = min(p.cfg.target.depth_frames, T)
    tgt = p.target(rgb[:, 0], depth[:, :K, 0], cam, up_cam=up_cam)
    if generator is None:
        generator = torch.Generator().manual_seed(p.cfg.seed)
    track = p.tracker(obs_uv, obs_valid, generator=generator)
    zf = _latest_depth(obs_cam[..., 2], obs_valid)
    known = track.tracked & torch.isfinite(zf)
    zs = torch.where(known, zf, torch.ones_like(zf))
    eec_cam = lift_pixels(track.center.flatten(0, 1), zs.flatten(0, 1), cam).unflatten(0, (B, T - 2))
    fk = torch.zeros(B, T, 3, dtype=dt, device=dev)
    if q is not None:
        fk = p.arm.forward_kinematics(q.to(dt).reshape(B * T, -1))[:, :3, 3].reshape(B, T, 3)

    def pad(x: Tensor, fill: float = 0.0) -> Tensor:
        e = torch.full((B, 1) + tuple(x.shape[2:]), fill, dtype=x.dtype, device=x.device)
        return torch.cat([e, x, e], 1)

    logits = tgt.extras["logits"]
    tc_cam = tgt.centroid
    return SoftOutput(
        eec_obs_cam=pad(obs_cam),
        eec_obs_base=pad(transform_points(T_bc[:, None], obs_cam)),
        eec_obs_valid=pad(obs_valid, False),
        eec_px=pad(track.center),
        eec_base=pad(transform_points(T_bc[:, None], eec_cam)),
        eec_valid=pad(known, False),
        tc_cam=tc_cam,
        tc_base=transform_points(T_bc.detach(), tc_cam),
        tc_valid=tgt.ok,
        tc_surface_cam=tgt.extras["soft_surface"],
        class_logits=logits,
        class_probs=torch.softmax(logits, -1),
        fk_base=fk,
        T_base_cam=T_bc,
        extras={"motion": motion.unflatten(0, (B, T - 2)), "target_weights": tgt.extras["weights"], "track": track},
    )
