"""Batched damped-least-squares (Levenberg-Marquardt) inverse kinematics for any :class:`DHChain`.

One solve is a :class:`_Problem` (what stays fixed: the chain, limits, weights, tolerances) and a
:class:`_State` (per-sample joints, errors, damping, counters, the best configuration seen), updated
in place by :func:`_iterate` and :func:`_restart_stalled` until every sample converged or the
iteration budget is spent. Only unconverged samples are computed; loops run over iterations, never
over the batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_same_device, check_shape, check_tensor
from dkpos.geometry.transforms import matrix_to_axis_angle
from dkpos.kinematics.dh import DHChain
from dkpos.kinematics.ik_common import DLSResult, scaled_norm

__all__ = ["dls_ik"]


def _pose_error(T: Tensor, target: Tensor, orientation: bool) -> tuple[Tensor, Tensor]:
    """Error twist ``(N,6)`` or ``(N,3)`` (world frame) from ``T`` to ``target``."""
    ep = target[:, :3, 3] - T[:, :3, 3]
    if not orientation:
        return ep, ep
    er = matrix_to_axis_angle(target[:, :3, :3] @ T[:, :3, :3].transpose(-1, -2))
    return torch.cat([ep, er], dim=-1), er


def _dls_step(Jw: Tensor, e: Tensor, lam: Tensor, eye: Tensor) -> Tensor:
    """``J^T (J J^T + lam^2 I)^-1 e`` for ``J`` ``(N,m,n)``, ``e`` ``(N,m)``, ``lam`` ``(N,)`` -> ``(N,n)``."""
    A = Jw @ Jw.transpose(-1, -2) + (lam * lam)[:, None, None] * eye
    return (Jw.transpose(-1, -2) @ torch.linalg.solve(A, e[:, :, None]))[:, :, 0]


@dataclass
class _Problem:
    """What stays fixed during one solve (dtype and device of the target).

    ``lim`` ``(n,2)``; ``full_turn`` ``(n,)`` bool, revolute joints whose range spans a full turn (they
    wrap around instead of stopping at their limits); ``weight`` ``(m,)`` and ``eye`` ``(m,m)``, m = 3
    (position) or 6 (pose).
    """

    chain: DHChain
    orientation: bool
    joint_limits: bool
    tolerance: float
    rot_tolerance: float
    lim: Tensor
    full_turn: Tensor
    weight: Tensor
    eye: Tensor

    def clamp(self, q: Tensor) -> Tensor:
        """``q`` ``(N,n)`` into the joint limits (full-turn joints wrapped), or as is without ``joint_limits``."""
        if not self.joint_limits:
            return q
        lim = self.lim
        out = torch.minimum(torch.maximum(q, lim[:, 0]), lim[:, 1])
        if bool(self.full_turn.any()):
            outside = (q < lim[:, 0]) | (q > lim[:, 1])
            wrapped = lim[:, 0] + torch.remainder(q - lim[:, 0], 2 * math.pi)
            out = torch.where(self.full_turn & outside, wrapped, out)
        return out

    def evaluate(self, q: Tensor, tgt: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Weighted error ``(N,m)``, position error ``(N,)`` (m) and rotation error ``(N,)`` (rad) of
        joints ``q`` ``(N,n)`` against poses ``tgt`` ``(N,4,4)``."""
        T = self.chain._forward_kinematics(q)  # iterates are finite by construction (rejected steps are undone)
        e, er = _pose_error(T, tgt, self.orientation)
        pe = scaled_norm(e[:, :3])  # a far target's squared coordinates overflow: scale first
        re = scaled_norm(er) if self.orientation else torch.zeros_like(pe)
        return e * self.weight, pe, re

    def done(self, pe: Tensor, re: Tensor) -> Tensor:
        """``(N,)`` bool: both errors within the tolerances."""
        return (pe <= self.tolerance) & (re <= self.rot_tolerance)


@dataclass
class _State:
    """Per-sample state of one solve, ``(B,...)``, updated in place.

    ``q`` ``(B,n)``, ``e`` ``(B,m)`` weighted error, ``pe``/``re`` ``(B,)`` errors, ``cost`` ``(B,)``
    squared weighted error, ``best`` the best ``(q, pe, re, cost)`` seen, ``lam`` ``(B,)`` damping (m),
    ``iterations``/``attempt_it``/``restarts_used`` ``(B,)`` long counters (all attempts, the current
    attempt, restarts).
    """

    q: Tensor
    e: Tensor
    pe: Tensor
    re: Tensor
    cost: Tensor
    best: tuple[Tensor, Tensor, Tensor, Tensor]
    lam: Tensor
    iterations: Tensor
    attempt_it: Tensor
    restarts_used: Tensor

    def keep_best(self) -> None:
        """Record the configurations that beat the best seen so far."""
        improved = self.cost < self.best[3]
        for dst, src in zip(self.best, (self.q, self.pe, self.re, self.cost)):
            dst[improved] = src[improved]


def _check_target(chain: DHChain, target: Tensor) -> tuple[Tensor, bool, Tensor | None]:
    """Validate ``target`` ``(B,3)`` or ``(B,4,4)``; return the target pose ``(B,4,4)``, whether the
    orientation counts, and the ``(B,)`` mask of non-finite targets (``None`` when all are finite)."""
    if not isinstance(chain, DHChain):
        raise TypeError(f"chain: expected a DHChain, got {type(chain).__name__}")
    check_tensor("target", target)
    check_floating("target", target)
    if target.dim() == 2:
        check_shape("target", target, ["B", 3], expected="(B,3) or (B,4,4)")
        pose = torch.zeros(target.shape[0], 4, 4, dtype=target.dtype, device=target.device)
        pose[:, :3, 3] = target
        orientation = False
    else:
        check_shape("target", target, ["B", 4, 4], expected="(B,3) or (B,4,4)")
        pose = target
        orientation = True
    finite = torch.isfinite(target.flatten(1)).all(-1)
    missing = None if bool(finite.all()) else ~finite
    return pose, orientation, missing


def _check_options(counts: dict[str, tuple[int, int]], positives: dict[str, float]) -> None:
    """``counts``: name -> (value, smallest allowed int); ``positives``: name -> value (finite, > 0)."""
    for name, (v, lo) in counts.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name}: expected an int >= {lo}, got {v!r}")
    for name, v in positives.items():
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
            raise ValueError(f"{name}: expected a positive number, got {v!r}")


def _start(chain: DHChain, target: Tensor, q0: Tensor | None, lim: Tensor) -> Tensor:
    """The checked initial joints ``(B,n)`` (default: the middle of the joint limits)."""
    B, n = target.shape[0], chain.n
    if q0 is None:
        q0 = lim.mean(dim=1).expand(B, n)
    check_shape("q0", q0, [B, n], expected=f"({B},{n})")
    check_floating("q0", q0)
    check_same_device("target", target, q0=q0)
    check_finite("q0", q0)
    return q0


def _problem(chain: DHChain, target: Tensor, lim: Tensor, orientation: bool, **settings) -> _Problem:
    """The fixed part of a solve; ``settings``: joint_limits, tolerance, rot_tolerance, orientation_weight."""
    dtype, device = target.dtype, target.device
    m = 6 if orientation else 3
    weight = torch.ones(m, dtype=dtype, device=device)
    if orientation:
        weight[3:] = settings["orientation_weight"]
    full_turn = (~chain.prismatic.to(device)) & ((lim[:, 1] - lim[:, 0]) >= 2 * math.pi - 1e-9)
    return _Problem(
        chain=chain,
        orientation=orientation,
        joint_limits=settings["joint_limits"],
        tolerance=settings["tolerance"],
        rot_tolerance=settings["rot_tolerance"],
        lim=lim,
        full_turn=full_turn,
        weight=weight,
        eye=torch.eye(m, dtype=dtype, device=device),
    )


def _initial_state(
    p: _Problem, q0: Tensor, pose: Tensor, missing: Tensor | None, damping: float
) -> tuple[_State, Tensor]:
    """The state at the (clamped) start joints, and the target poses with the missing ones replaced by
    the start pose (so those rows stay put)."""
    B = q0.shape[0]
    dtype, device = pose.dtype, pose.device
    q = p.clamp(q0.detach().to(dtype).clone())
    if missing is not None:
        here = p.chain._forward_kinematics(q)
        pose = torch.where(missing[:, None, None], here, pose)
    e, pe, re = p.evaluate(q, pose)
    cost = (e * e).sum(-1)
    state = _State(
        q=q,
        e=e,
        pe=pe,
        re=re,
        cost=cost,
        best=(q.clone(), pe.clone(), re.clone(), cost.clone()),
        lam=torch.full((B,), float(damping), dtype=dtype, device=device),
        iterations=torch.zeros(B, dtype=torch.long, device=device),
        attempt_it=torch.zeros(B, dtype=torch.long, device=device),
        restarts_used=torch.zeros(B, dtype=torch.long, device=device),
    )
    return state, pose


def _iterate(p: _Problem, s: _State, pose: Tensor, a: Tensor) -> None:
    """One damped step on the active samples ``a`` (indices): accepted where the cost dropped
    (``lambda /= 2``), undone where it did not (``lambda *= 4``)."""
    s.iterations[a] += 1
    s.attempt_it[a] += 1
    qa, ea, la = s.q[a], s.e[a], s.lam[a]
    J = p.chain._jacobian(qa)
    Jw = (J if p.orientation else J[:, :3]) * p.weight[:, None]
    dq = _dls_step(Jw, ea, la, p.eye)
    if p.joint_limits:
        # active set: joints at a limit that the step pushes further out are frozen, and the
        # step is solved again in the others (a clamped step is no descent direction)
        blocked = ((qa <= p.lim[:, 0]) & (dq < 0)) | ((qa >= p.lim[:, 1]) & (dq > 0))
        if bool(blocked.any()):
            dq = _dls_step(Jw * (~blocked)[:, None, :].to(pose.dtype), ea, la, p.eye)
    q_new = p.clamp(qa + dq)
    e_new, pe_new, re_new = p.evaluate(q_new, pose[a])
    cost_new = (e_new * e_new).sum(-1)
    ok = cost_new < s.cost[a]
    s.q[a] = torch.where(ok[:, None], q_new, qa)
    s.e[a] = torch.where(ok[:, None], e_new, ea)
    s.pe[a] = torch.where(ok, pe_new, s.pe[a])
    s.re[a] = torch.where(ok, re_new, s.re[a])
    s.cost[a] = torch.where(ok, cost_new, s.cost[a])
    s.lam[a] = torch.where(ok, (la * 0.5).clamp_min(1e-12), la * 4.0)


def _restart_stalled(
    p: _Problem,
    s: _State,
    pose: Tensor,
    restarts: int,
    attempt_iterations: int,
    damping: float,
    generator: torch.Generator | None,
) -> None:
    """Restart, from random joints within the limits, the unconverged samples whose damping exceeds
    1e3 or whose attempt spent ``attempt_iterations``, while they have restarts left."""
    stalled = ~p.done(s.pe, s.re) & ((s.lam > 1e3) | (s.attempt_it >= attempt_iterations))
    stalled &= s.restarts_used < restarts
    r = torch.nonzero(stalled).flatten()
    if r.numel() == 0:
        return
    lim = p.lim
    u = torch.rand(r.numel(), p.chain.n, generator=generator, dtype=torch.float64)
    u = u.to(dtype=pose.dtype, device=pose.device)
    s.q[r] = lim[:, 0] + u * (lim[:, 1] - lim[:, 0])
    e_r, pe_r, re_r = p.evaluate(s.q[r], pose[r])
    s.e[r], s.pe[r], s.re[r], s.cost[r] = e_r, pe_r, re_r, (e_r * e_r).sum(-1)
    s.lam[r] = float(damping)
    s.attempt_it[r] = 0
    s.restarts_used[r] += 1


def _result(p: _Problem, s: _State, missing: Tensor | None) -> DLSResult:
    """The best configuration seen per sample, flagged; missing targets get infinite errors."""
    s.keep_best()
    best_q, best_pe, best_re, _ = s.best
    converged = p.done(best_pe, best_re)
    if missing is not None:
        converged = converged & ~missing
        best_pe = torch.where(missing, torch.full_like(best_pe, math.inf), best_pe)
        best_re = torch.where(missing, torch.full_like(best_re, math.inf), best_re)
    return DLSResult(
        q=best_q,
        converged=converged,
        position_error=best_pe,
        orientation_error=best_re,
        iterations=s.iterations,
        restarts_used=s.restarts_used,
    )


def dls_ik(
    chain: DHChain,
    target: Tensor,
    q0: Tensor | None = None,
    *,
    max_iterations: int = 300,
    tolerance: float = 1e-9,
    rot_tolerance: float = 1e-9,
    damping: float = 1e-2,
    orientation_weight: float = 0.5,
    joint_limits: bool = True,
    restarts: int = 20,
    attempt_iterations: int = 15,
    generator: torch.Generator | None = None,
) -> DLSResult:
    """Batched damped-least-squares (Levenberg-Marquardt) IK for any :class:`DHChain`.

    Each iteration solves ``dq = J^T (J J^T + lambda^2 I)^-1 e`` for the weighted error twist ``e``
    (position, or position and ``orientation_weight`` x the rotation vector of ``R_target R^T``, world
    frame), clamps ``q + dq`` into the joint limits, and per sample accepts the step if the error
    dropped (``lambda /= 2``) or rejects it (``lambda *= 4``). A sample that stalls (``lambda`` above
    1e3, i.e. stuck against a limit or in a local minimum, or ``attempt_iterations`` spent in the
    current attempt) restarts from a random configuration within the limits, drawn from
    ``generator``, at most ``restarts`` times; the best configuration seen is returned. Only
    unconverged samples are computed; the loop runs over iterations, never over the batch.

    Args:
        chain: the arm.
        target: ``(B,3)`` tool positions (m) or ``(B,4,4)`` tool poses, world frame.
        q0: ``(B,n)`` initial joints (default: the middle of the joint limits).
        max_iterations: total iteration cap per sample (all attempts together).
        tolerance: position tolerance (m); rot_tolerance: orientation tolerance (rad).
        damping: initial ``lambda`` (m).
        orientation_weight: metres per radian in the error (pose targets).
        joint_limits: keep ``q`` within ``chain.qlim``: clamp after each step (freezing joints pushed
            against a limit), except revolute joints whose range spans a full turn, which wrap.
        restarts: random restarts allowed per sample.
        attempt_iterations: iterations before an unconverged attempt counts as stalled.
        generator: ``torch.Generator`` for the restarts (deterministic for a given seed).

    Returns:
        :class:`DLSResult`; per-sample failures are flags, never exceptions or NaN. A target with a
        NaN or infinite entry is such a failure: ``converged = False``, ``q`` the (clamped) start
        joints, both errors ``inf``; the other rows are unaffected. Not differentiable (runs under
        ``no_grad``); differentiate through :meth:`DHChain.forward_kinematics` instead.
    """
    pose, orientation, missing = _check_target(chain, target)
    _check_options(
        {
            "max_iterations": (max_iterations, 1),
            "restarts": (restarts, 0),
            "attempt_iterations": (attempt_iterations, 1),
        },
        {
            "tolerance": tolerance,
            "rot_tolerance": rot_tolerance,
            "damping": damping,
            "orientation_weight": orientation_weight,
        },
    )
    lim = chain.qlim.to(dtype=target.dtype, device=target.device)
    q0 = _start(chain, target, q0, lim)
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator: expected a torch.Generator or None, got {type(generator).__name__}")
    p = _problem(
        chain,
        target,
        lim,
        orientation,
        joint_limits=joint_limits,
        tolerance=tolerance,
        rot_tolerance=rot_tolerance,
        orientation_weight=orientation_weight,
    )
    with torch.no_grad():
        s, pose = _initial_state(p, q0, pose, missing, damping)
        for _ in range(max_iterations):
            a = torch.nonzero(~p.done(s.pe, s.re)).flatten()
            if a.numel() == 0:
                break
            _iterate(p, s, pose, a)
            s.keep_best()
            _restart_stalled(p, s, pose, restarts, attempt_iterations, damping, generator)
        return _result(p, s, missing)
