"""Spheres of a known radius through visible surface points: the gripper's centre from its cap.

With the radius fixed the fit is well conditioned even on the small cap a
camera sees, and occluders do not bias it (they only remove points). One
Gauss-Newton fit serves both modes of the chain: bool weights select points
(the hard observation), floating weights weigh them and the result is
differentiable in points, weights and the start (the soft observation).
"""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos._checks import check_shape

__all__ = ["fit_sphere_known_radius", "fit_sphere_robust"]


def fit_sphere_known_radius(
    points: Tensor, weights: Tensor, radius: float, init: Tensor, iterations: int = 8, damping: float = 1e-9
) -> tuple[Tensor, Tensor]:
    """Centre of a sphere of known ``radius`` minimising ``sum_i w_i (|p_i - c| - r)^2`` (Gauss-Newton, unrolled).

    Args:
        points: ``(N,P,3)`` metres (finite where the weight is not 0).
        weights: ``(N,P)`` bool (the points to use) or floating >= 0.
        radius: metres.
        init: ``(N,3)`` starting centres (e.g. the cap's mean pushed back along the view ray).
        iterations: Gauss-Newton steps.
        damping: Levenberg term added to the normal equations (keeps a row without points solvable: it
            keeps ``init``).

    Returns:
        ``(centre (N,3), ok (N,))``; ``ok`` needs at least 4 points of non-zero weight.
    """
    check_shape("points", points, ["N", "P", 3], expected="(N,P,3)")
    check_shape("weights", weights, [points.shape[0], points.shape[1]], expected="(N,P)")
    check_shape("init", init, [points.shape[0], 3], expected="(N,3)")
    w = weights.to(points.dtype)
    c = init.clone()
    eye = torch.eye(3, dtype=points.dtype, device=points.device)
    for _ in range(iterations):
        d = points - c[:, None]
        n = d.norm(dim=-1).clamp_min(1e-9)
        J = -d / n[..., None]
        JtJ = (J * w[..., None]).transpose(1, 2) @ J + damping * eye
        Jtr = (J * ((n - radius) * w)[..., None]).sum(1)
        c = c - torch.linalg.solve(JtJ, Jtr[..., None])[..., 0]
    ok = (weights > 0).sum(1) >= 4
    return c, ok


def fit_sphere_robust(
    points: Tensor,
    weights: Tensor,
    radius: float,
    init: Tensor,
    inlier_m: float | Tensor,
    max_rms_m: float | Tensor,
    min_inliers: float,
    iterations: int = 8,
) -> tuple[Tensor, Tensor]:
    """:func:`fit_sphere_known_radius`, refitted on the points within ``inlier_m`` of the first sphere.

    ``ok`` also needs the inliers' (weighted) RMS distance to the sphere below ``max_rms_m`` and an inlier
    share of at least ``min_inliers``: a blob that is not a sphere of that radius (another object of the
    marker's colour, pixels of an occluder) is not an observation. The inlier choice is a hard decision
    (no gradient); with floating weights the refit stays differentiable in the inliers' weights.

    Args:
        points: ``(N,P,3)`` metres; weights: ``(N,P)`` bool or floating >= 0.
        radius: metres.
        init: ``(N,3)`` starting centres.
        inlier_m, max_rms_m: metres, scalars or ``(N,)`` per row.
        min_inliers: share in [0, 1].
        iterations: Gauss-Newton steps of each of the two fits.

    Returns:
        ``(centre (N,3), ok (N,))``.
    """
    inlier_m = torch.as_tensor(inlier_m, dtype=points.dtype, device=points.device).reshape(-1)
    max_rms_m = torch.as_tensor(max_rms_m, dtype=points.dtype, device=points.device).reshape(-1)
    centre, ok = fit_sphere_known_radius(points, weights, radius, init, iterations)
    with torch.no_grad():
        resid = ((points - centre[:, None]).norm(dim=-1) - radius).abs()
        inl = (weights > 0) & (resid < inlier_m[:, None])
    w_in = inl if weights.dtype == torch.bool else weights * inl
    centre, ok2 = fit_sphere_known_radius(points, w_in, radius, centre, iterations)
    with torch.no_grad():
        resid = (points - centre[:, None]).norm(dim=-1) - radius
        if weights.dtype == torch.bool:  # counts: at least one point in each division
            rms = ((resid**2) * inl).sum(1).div(inl.sum(1).clamp_min(1)).sqrt()
            share = inl.sum(1) / weights.sum(1).clamp_min(1)
        else:
            w_in = w_in.detach()
            rms = ((resid**2) * w_in).sum(1).div(w_in.sum(1).clamp_min(1e-6)).sqrt()
            share = w_in.sum(1) / weights.detach().sum(1).clamp_min(1e-6)
    return centre, ok & ok2 & (rms < max_rms_m) & (share >= min_inliers)
