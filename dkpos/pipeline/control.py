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
  to the goal, at most ``max_step_m``, and the robot's IK solver turns it
  into joints: for the paper arm its closed form (the branch nearest the
  current joints), for other arms damped least squares from the current
  joints (:attr:`dkpos.kinematics.Robot.ik`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Annotated, Literal

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.config import Count, Positive, Range, check_fields
from dkpos.kinematics import ClosedFormSolver, DHChain, IKSolver, Robot, dls_ik

__all__ = ["ControlConfig", "ControlStep", "control_step", "solver"]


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
    # tool approach elevation (degrees) the paper arm's closed form prefers; it replaces the robot's own
    preferred_pitch_deg: Annotated[float, Range(ge=-180, le=180)] = 0.0
    # frames of commanded motion before the arm counts as "never moved" (0: never)
    min_motion_frames: Annotated[int, Range(ge=0)] = 4
    # the IK solver: "auto" the robot's own (a bare chain: the paper arm's closed form), "closed_form" the
    # paper arm's closed form (a chain of its structure), "dls" damped least squares (any chain)
    ik: Literal["auto", "closed_form", "dls"] = "auto"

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
    arm: Robot | DHChain,
    q: Tensor,
    goal: Tensor,
    cfg: ControlConfig,
    active: Tensor | None = None,
    *,
    ik: IKSolver | None = None,
) -> ControlStep:
    """Move the end-effector a bounded step towards ``goal``.

    Args:
        arm: the robot (its chain's FK is the robot's own model of itself, its ``ik`` the solver), or a
            bare chain (solved by the paper arm's closed form).
        q: ``(B,n)`` current joints (rad).
        goal: ``(B,3)`` desired EEC position (m, base frame).
        cfg: gains and limits; ``cfg.ik`` picks the solver (:func:`solver`).
        active: ``(B,)`` bool; inactive samples keep their joints.
        ik: a solver ``ik(chain, target (B,3), q0 (B,n)) -> DLSResult`` to use instead of the robot's
            (with ``cfg.ik = "auto"``).

    Returns:
        :class:`ControlStep`. An unreachable command keeps the current joints
        and is flagged, never raises.
    """
    chain = arm.chain if isinstance(arm, Robot) else arm
    check_shape("q", q, ["B", chain.n], expected=f"(B,{chain.n})")
    check_shape("goal", goal, [q.shape[0], 3], expected=f"({q.shape[0]},3)")
    solve = solver(arm, cfg, ik)
    p_now = chain.forward_kinematics(q)[:, :3, 3]
    delta = goal - p_now
    step = cfg.gain * delta
    norm = step.norm(dim=-1, keepdim=True)
    step = step * torch.clamp(cfg.max_step_m / norm.clamp_min(1e-12), max=1.0)
    commanded = p_now + step
    sol = solve(chain, commanded, q)
    q_new, ok = sol.q, sol.converged
    if active is None:
        active = torch.ones_like(ok)
    move = active & ok
    return ControlStep(q=torch.where(move[:, None], q_new.to(q.dtype), q), reachable=ok, commanded=commanded)


def solver(arm: Robot | DHChain, cfg: ControlConfig, ik: IKSolver | None = None) -> IKSolver:
    """The IK solver of a control step: by ``cfg.ik``, ``"dls"`` :func:`~dkpos.kinematics.dls_ik`,
    ``"closed_form"`` the paper arm's closed form, ``"auto"`` ``ik`` if given, else the robot's own
    (``arm.ik``; a bare chain: the closed form). A closed-form solver keeps ``cfg.preferred_pitch_deg``."""
    if cfg.ik == "dls":
        return dls_ik
    if cfg.ik == "closed_form":
        chosen: IKSolver = ClosedFormSolver()
    elif cfg.ik == "auto":
        chosen = ik if ik is not None else arm.ik if isinstance(arm, Robot) else ClosedFormSolver()
    else:
        raise ValueError(f"cfg.ik: expected 'auto', 'closed_form' or 'dls', got {cfg.ik!r}")
    if isinstance(chosen, ClosedFormSolver):
        chosen = replace(chosen, preferred_pitch=cfg.preferred_pitch_deg * math.pi / 180.0)
    return chosen
