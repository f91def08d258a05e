"""Kinematic calibration: fit DH parameters to observed tool poses by gradient descent.

Because :class:`~dkpos.kinematics.dh.DHChain` is differentiable in its table, calibration is a
least-squares fit: given joint readings ``q`` and measured tool poses (or positions), minimise the
pose residual over the chosen DH parameters with L-BFGS (float64 recommended).

Identifiability: not every parameter can be recovered from tool poses. With consecutive parallel
joint axes (the paper arm's J2-J4) only the sum of their ``d`` values matters, ``theta`` duplicates
``offset`` for revolute joints, and from positions alone the roll joint's offset is invisible when
the tool point lies on its axis. Freeze such entries with ``mask``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_number, check_same_device, check_shape
from dkpos.geometry.transforms import matrix_to_axis_angle
from dkpos.kinematics.dh import DH_PARAMETERS, DHChain

__all__ = ["CalibrationResult", "calibrate_dh"]


@dataclass
class CalibrationResult:
    """Outcome of :func:`calibrate_dh`.

    Attributes:
        loss: final mean squared residual (m^2; rotation residuals weighted).
        position_rms: final RMS position residual (m).
        rotation_rms: final RMS rotation residual (rad; 0 for position observations).
        iterations: L-BFGS iterations run.
        history: loss after each outer step.
    """

    loss: float
    position_rms: float
    rotation_rms: float
    iterations: int
    history: list[float]


def calibrate_dh(
    chain: DHChain,
    q: Tensor,
    observed: Tensor,
    names: Sequence[str] = ("a", "alpha", "d", "offset"),
    mask: Mapping[str, Tensor] | None = None,
    orientation_weight: float = 0.1,
    max_iterations: int = 100,
    tolerance: float = 1e-20,
) -> CalibrationResult:
    """Fit the DH parameters ``names`` of ``chain`` (in place) to observations.

    Args:
        chain: the nominal chain; its parameters ``names`` become ``nn.Parameter``\\ s and are updated.
        q: ``(N,n)`` joint readings (rad / m).
        observed: ``(N,4,4)`` measured tool poses or ``(N,3)`` measured tool positions (m), world frame.
        names: which DH parameters to fit (subset of ``a, alpha, d, theta, offset``).
        mask: optional ``{name: (n,) bool}``: only the ``True`` entries of that parameter move.
        orientation_weight: metres per radian of the rotation residual (pose observations).
        max_iterations: L-BFGS iterations (each with a strong-Wolfe line search).
        tolerance: stop when the loss falls below this (m^2).

    Returns:
        :class:`CalibrationResult`.
    """
    if not isinstance(chain, DHChain):
        raise TypeError(f"chain: expected a DHChain, got {type(chain).__name__}")
    check_shape("q", q, ["N", chain.n], expected=f"(N,{chain.n})")
    if q.shape[0] == 0:
        raise ValueError(f"q: expected at least one observation (N >= 1), got {tuple(q.shape)}")
    check_floating("q", q)
    check_finite("q", q)
    check_floating("observed", observed)
    check_same_device("q", q, observed=observed)
    check_finite("observed", observed)
    orientation_weight = check_number("orientation_weight", orientation_weight, low=0.0)
    tolerance = check_number("tolerance", tolerance, low=0.0)
    if observed.dim() == 2:
        check_shape("observed", observed, [q.shape[0], 3], expected=f"({q.shape[0]},3) or ({q.shape[0]},4,4)")
        pose = False
    else:
        check_shape("observed", observed, [q.shape[0], 4, 4], expected=f"({q.shape[0]},3) or ({q.shape[0]},4,4)")
        pose = True
    names = tuple(names)
    for name in names:
        if name not in DH_PARAMETERS:
            raise ValueError(f"names: expected a subset of {DH_PARAMETERS}, got {name!r}")
    masks = {}
    for name, m in (mask or {}).items():
        if name not in names:
            raise ValueError(f"mask: {name!r} is not among the fitted names {names}")
        m = torch.as_tensor(m)
        check_shape(f"mask[{name!r}]", m, [chain.n], expected=f"({chain.n},)")
        if m.dtype != torch.bool:
            raise TypeError(f"mask[{name!r}]: expected a bool mask, got {m.dtype}")
        masks[name] = m.to(dtype=getattr(chain, name).dtype, device=getattr(chain, name).device)
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise ValueError(f"max_iterations: expected an int >= 1, got {max_iterations!r}")

    chain.requires_grad_dh(True, names=names)
    params = [getattr(chain, name) for name in names]
    opt = torch.optim.LBFGS(
        params,
        lr=1.0,
        max_iter=20,
        line_search_fn="strong_wolfe",
        tolerance_grad=1e-15,
        tolerance_change=1e-20,
        history_size=50,
    )

    def residuals() -> tuple[Tensor, Tensor, Tensor]:
        T = chain.forward_kinematics(q)
        if not pose:
            rp = T[:, :3, 3] - observed
            return (rp * rp).sum(-1).mean(), rp, torch.zeros_like(rp[:, 0])
        rp = T[:, :3, 3] - observed[:, :3, 3]
        rr = matrix_to_axis_angle(observed[:, :3, :3].transpose(-1, -2) @ T[:, :3, :3])
        loss = (rp * rp).sum(-1).mean() + orientation_weight**2 * (rr * rr).sum(-1).mean()
        return loss, rp, rr.norm(dim=-1)

    def closure() -> Tensor:
        opt.zero_grad()
        loss, _, _ = residuals()
        loss.backward()
        for name, m in masks.items():
            getattr(chain, name).grad.mul_(m)
        return loss

    history: list[float] = []
    steps = 0
    for _ in range(max(1, max_iterations // 20)):
        opt.step(closure)
        steps += 20
        with torch.no_grad():
            loss, _, _ = residuals()
        history.append(float(loss))
        if float(loss) < tolerance or (len(history) > 1 and history[-1] >= history[-2]):
            break
    with torch.no_grad():
        loss, rp, rr = residuals()
    return CalibrationResult(
        loss=float(loss),
        position_rms=float(rp.norm(dim=-1).pow(2).mean().sqrt()),
        rotation_rms=float(rr.pow(2).mean().sqrt()),
        iterations=steps,
        history=history,
    )
