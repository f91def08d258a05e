"""Arm trajectories for the simulator: the end-effector approaching the target.

The paper's video (73 frames) shows the end-effector centre (EEC) converging
on the target centroid (TC). :func:`approach_trajectory` reproduces that: the
EEC follows the straight segment from a start point to the TC with a smooth
(cosine) time law, stopping at the TC, while the tool keeps a chosen approach
pitch. Joint angles come from a batched damped-least-squares tracker on any
:class:`~dkpos.kinematics.DHChain` (resolved-rate motion: each frame starts
from the previous one, so the joint path is continuous and never jumps
between IK branches).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_shape

__all__ = ["solve_pose", "approach_trajectory", "cosine_profile", "tool_pitch"]


def cosine_profile(num_frames: int, dtype: torch.dtype = torch.float64, device=None) -> Tensor:
    """``(T,)`` path fraction ``s(t) = (1 - cos(pi t/(T-1)))/2``: 0 at the first frame, 1 at the last,
    zero velocity at both ends."""
    if not isinstance(num_frames, int) or num_frames < 1:
        raise ValueError(f"num_frames: expected an int >= 1, got {num_frames!r}")
    if num_frames == 1:
        return torch.ones(1, dtype=dtype, device=device)
    t = torch.arange(num_frames, dtype=dtype, device=device) / (num_frames - 1)
    return 0.5 * (1.0 - torch.cos(math.pi * t))


def tool_pitch(T_base_tool: Tensor) -> Tensor:
    """``(...)`` approach elevation (rad) of the tool z axis above the base xy plane."""
    check_shape("T_base_tool", T_base_tool, ["...", 4, 4])
    return torch.asin(T_base_tool[..., 2, 2].clamp(-1.0, 1.0))


def solve_pose(
    chain,
    position: Tensor,
    q0: Tensor,
    pitch: Tensor | float | None = 0.0,
    iterations: int = 60,
    damping: float = 1e-3,
    pitch_weight: float = 0.3,
) -> tuple[Tensor, Tensor]:
    """Damped least squares for an EEC position (and optionally the tool pitch), batched.

    Minimises ``|p(q) - position|^2 + (w (sin pitch(q) - sin pitch))^2`` from ``q0``
    with Levenberg-style steps, clamping to the chain's joint limits.

    Args:
        chain: a :class:`~dkpos.kinematics.DHChain` (``forward_kinematics``, ``jacobian``, ``qlim``).
        position: ``(B,3)`` target EEC positions, base frame (m).
        q0: ``(B,n)`` starting joint values (rad).
        pitch: tool approach pitch (rad), scalar or ``(B,)``; ``None`` for position only.
        iterations: number of steps.
        damping: Levenberg damping ``lambda^2`` (m^2).
        pitch_weight: weight of the pitch residual (m per unit of sin pitch).

    Returns:
        ``q (B,n)`` and the remaining position error ``(B,)`` (m).
    """
    check_shape("position", position, ["B", 3], expected="(B,3)")
    check_shape("q0", q0, [position.shape[0], chain.n], expected=f"({position.shape[0]},{chain.n})")
    check_floating("position", position)
    q = q0.to(position.dtype).clone()
    qlim = chain.qlim.to(dtype=q.dtype, device=q.device)
    eye = torch.eye(chain.n, dtype=q.dtype, device=q.device)
    use_pitch = pitch is not None
    if use_pitch:
        sp = torch.sin(torch.as_tensor(pitch, dtype=q.dtype, device=q.device)).expand(q.shape[0])
    for _ in range(iterations):
        T = chain.forward_kinematics(q)
        J = chain.jacobian(q)
        err = position - T[:, :3, 3]
        Jp = J[:, :3]
        if use_pitch:
            z_tool = T[:, :3, 2]
            # d(z_tool . e_z)/dq_j = ((w_j x z_tool) . e_z)
            w = J[:, 3:].transpose(1, 2)  # (B,n,3)
            dz = torch.linalg.cross(w, z_tool[:, None, :].expand_as(w))[..., 2]  # (B,n)
            Jp = torch.cat([Jp, pitch_weight * dz[:, None, :]], dim=1)
            err = torch.cat([err, (pitch_weight * (sp - z_tool[:, 2]))[:, None]], dim=1)
        JtJ = Jp.transpose(1, 2) @ Jp + damping * eye
        dq = torch.linalg.solve(JtJ, (Jp.transpose(1, 2) @ err[..., None]))[..., 0]
        q = torch.minimum(torch.maximum(q + dq, qlim[:, 0]), qlim[:, 1])
    final = (position - chain.forward_kinematics(q)[:, :3, 3]).norm(dim=-1)
    return q, final


def approach_trajectory(
    chain,
    start: Tensor,
    goal: Tensor,
    q_seed: Tensor,
    num_frames: int = 73,
    pitch: float | None = 0.0,
    iterations_per_frame: int = 8,
) -> tuple[Tensor, Tensor]:
    """Joint trajectory moving the EEC from ``start`` to ``goal`` along a straight segment.

    Args:
        chain: the arm (:class:`~dkpos.kinematics.DHChain`).
        start, goal: ``(B,3)`` EEC start point and goal (the target centroid), base frame (m).
        q_seed: ``(B,n)`` seed for the start configuration (picks the IK branch, e.g. elbow back).
        num_frames: T (the paper's video has 73 frames).
        pitch: tool approach pitch to hold (rad), ``None`` for position only.
        iterations_per_frame: DLS steps per frame and per centimetre of EEC motion in that frame
            (the start pose gets 50x as many).

    Returns:
        ``q (B,T,n)`` and the per-frame EEC position error ``(B,T)`` (m) against the
        straight-line path (large where a point is out of reach).
    """
    check_shape("start", start, ["B", 3], expected="(B,3)")
    check_shape("goal", goal, [start.shape[0], 3], expected=f"({start.shape[0]},3)")
    s = cosine_profile(num_frames, dtype=start.dtype, device=start.device)
    path = start[:, None, :] + s[None, :, None] * (goal - start)[:, None, :]  # (B,T,3)
    q, err0 = solve_pose(chain, path[:, 0], q_seed, pitch=pitch, iterations=50 * iterations_per_frame)
    qs, errs = [q], [err0]
    for t in range(1, num_frames):
        # more steps for longer moves (a short sequence takes big steps): one batch of steps per 1 cm
        step = float((path[:, t] - path[:, t - 1]).norm(dim=-1).max())
        its = iterations_per_frame * max(1, math.ceil(step / 0.01))
        q, err = solve_pose(chain, path[:, t], q, pitch=pitch, iterations=its)
        qs.append(q)
        errs.append(err)
    return torch.stack(qs, dim=1), torch.stack(errs, dim=1)
