"""The control law: the positioning error drives inverse kinematics (paper, Figure 1).

The paper maps the EEC-TC error "to the joint angle by inverse kinematics
modeling" and moves the arm "using forward kinematics". We make that a
position-based visual servo that is robust to calibration errors:

- the goal in the base frame is ``FK(q_m) + (TC - EEC)_m``: the arm's own
  kinematic position at the frame ``m`` of the latest vision measurement,
  plus the error seen by the camera at that same frame. Camera translation
  errors cancel in the difference (both points are seen by the same camera),
  and a small rotation error only bends the path, the loop still converges;
- each frame the commanded EE position moves a fraction ``gain`` of the way
  to the goal, at most ``max_step_m``, and the closed-form IK (branch nearest
  the current joints) turns it into joints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.config import Count, Positive, Range, check_fields
from dkpos.kinematics import DHChain
from dkpos.kinematics.ik import dls_ik, paper_arm_ik_position

__all__ = ["ControlConfig", "ControlStep", "control_step"]


@dataclass
class ControlConfig:
    """Closed-loop settings (none are in the paper, which gives no controller)."""

    # fraction of the remaining error commanded per frame, in (0, 1]: above 1 the loop overshoots the goal
    gain: Annotated[float, Range(gt=0, le=1)] = 0.5
    max_step_m: Positive = 0.02  # largest commanded EE displacement per frame (0.6 m/s at 30 fps)
    max_frames: Count = 150  # frame budget of the closed loop (the paper's video has 73)
    settle_frames: Count = 3  # consecutive frames within tolerance before "positioned"
    # stop when the estimated error is within this share of the permissible, in (0, 1]
    tolerance_fraction: Annotated[float, Range(gt=0, le=1)] = 0.5
    preferred_pitch_deg: Annotated[float, Range(ge=-180, le=180)] = 0.0  # tool approach elevation the IK prefers
    # frames of commanded motion before the arm counts as "never moved" (0: never)
    min_motion_frames: Annotated[int, Range(ge=0)] = 4
    ik: Literal["closed_form", "dls"] = "closed_form"  # "closed_form" (the paper's arm) or "dls" (any DHChain)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class ControlStep:
    """One control update.

    Attributes:
        q: ``(B,n)`` next joint command.
        reachable: ``(B,)`` bool, the commanded point was reachable.
        commanded: ``(B,3)`` the commanded EE position (m, base frame).
    """

    q: Tensor
    reachable: Tensor
    commanded: Tensor


def control_step(
    chain: DHChain, q: Tensor, goal: Tensor, cfg: ControlConfig, active: Tensor | None = None
) -> ControlStep:
    """Move the end-effector a bounded step towards ``goal``.

    Args:
        chain: the arm (its FK is the robot's own model of itself).
        q: ``(B,n)`` current joints (rad).
        goal: ``(B,3)`` desired EEC position (m, base frame).
        cfg: gains and limits.
        active: ``(B,)`` bool; inactive samples keep their joints.

    Returns:
        :class:`ControlStep`. An unreachable command keeps the current joints
        and is flagged, never raises.
    """
    check_shape("q", q, ["B", chain.n], expected=f"(B,{chain.n})")
    check_shape("goal", goal, [q.shape[0], 3], expected=f"({q.shape[0]},3)")
    p_now = chain.forward_kinematics(q)[:, :3, 3]
    delta = goal - p_now
    step = cfg.gain * delta
    norm = step.norm(dim=-1, keepdim=True)
    step = step * torch.clamp(cfg.max_step_m / norm.clamp_min(1e-12), max=1.0)
    commanded = p_now + step
    if cfg.ik == "closed_form":
        pitch = torch.full_like(commanded[:, 0], cfg.preferred_pitch_deg * torch.pi / 180.0)
        sol = paper_arm_ik_position(commanded, preferred_pitch=pitch, q_ref=q, chain=chain)
        q_new, ok = sol.q, sol.valid
    elif cfg.ik == "dls":
        sol = dls_ik(chain, commanded, q)
        q_new, ok = sol.q, sol.converged
    else:
        raise ValueError(f"cfg.ik: expected 'closed_form' or 'dls', got {cfg.ik!r}")
    if active is None:
        active = torch.ones_like(ok)
    move = active & ok
    return ControlStep(q=torch.where(move[:, None], q_new.to(q.dtype), q), reachable=ok, commanded=commanded)
