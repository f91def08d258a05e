"""What every inverse-kinematics solver shares: the result record, the solver signature, angle wrapping
and overflow-safe norms.

A solver is any callable ``ik(chain, target, q0) -> DLSResult`` (:data:`IKSolver`): ``target`` ``(B,3)``
tool positions (m, world frame), ``q0`` ``(B,n)`` the current or initial joints (rad). The damped least
squares solver (:func:`~dkpos.kinematics.ik_dls.dls_ik`) has it as is; the paper arm's closed form is
wrapped to it by :class:`~dkpos.kinematics.robots.paper_arm.ClosedFormSolver`. Each
:class:`~dkpos.kinematics.robots.Robot` names its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_tensor
from dkpos.kinematics.dh import DHChain

__all__ = ["DLSResult", "IKSolver", "wrap_angle"]


@dataclass
class DLSResult:
    """Result of an IK solver (:func:`~dkpos.kinematics.ik_dls.dls_ik`, or any :data:`IKSolver`).

    Attributes:
        q: ``(B,n)`` the best joint values found (within limits when ``joint_limits``).
        converged: ``(B,)`` bool: errors within the tolerances.
        position_error: ``(B,)`` metres.
        orientation_error: ``(B,)`` radians (zeros for position-only targets).
        iterations: ``(B,)`` long, iterations spent on each sample (all attempts; 0 for a closed form).
        restarts_used: ``(B,)`` long, random restarts used on each sample.
    """

    q: Tensor
    converged: Tensor
    position_error: Tensor
    orientation_error: Tensor
    iterations: Tensor
    restarts_used: Tensor


#: A position IK solver: ``ik(chain, target (B,3) m, q0 (B,n) rad) -> DLSResult``. Per-sample failures
#: are flags (``converged = False``), never exceptions or NaN.
IKSolver = Callable[[DHChain, Tensor, Tensor], DLSResult]


def wrap_angle(x: Tensor) -> Tensor:
    """Angles wrapped to ``[-pi, pi)``, element-wise (differentiable, gradient 1).

    ``x``: a floating tensor of finite angles (rad); NaN or inf has no wrapped value (``ValueError``).
    """
    check_tensor("x", x)
    check_floating("x", x)
    check_finite("x", x)
    return wrap(x)


def wrap(x: Tensor) -> Tensor:
    """:func:`wrap_angle` without the input checks."""
    return x - 2 * math.pi * torch.floor((x + math.pi) / (2 * math.pi))


def safe_norm(v: Tensor) -> Tensor:
    """Euclidean norm over the last dimension with a finite gradient at zero."""
    sq = (v * v).sum(-1)
    tiny = torch.finfo(v.dtype).tiny
    return torch.sqrt(sq.clamp_min(tiny)).masked_fill(sq < tiny, 0.0)


def scaled_norm(v: Tensor) -> Tensor:
    """Euclidean norm over the last dimension without overflow (scaled by the largest entry), with a
    finite gradient at zero."""
    s = v.detach().abs().amax(-1, keepdim=True)
    s = torch.where(s > 0, s, torch.ones_like(s))
    return safe_norm(v / s) * s[..., 0]
