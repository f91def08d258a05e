"""Class-aware target centroids: fit the recognised primitive to the visible surface.

A Kinect sees only the front of the target, so the centroid of its points
lies in front of the true centroid (by about ``r/2`` for a sphere of radius
``r``: the mean depth of a hemisphere seen from its axis). Fitting the
primitive the classifier recognised (``TARGET_CLASSES``: cylinder, box,
sphere) to the cleaned cloud recovers the hidden half:

- sphere: algebraic (Kasa) fit, refined by Gauss-Newton on the geometric
  distance;
- cylinder standing on the table (axis along ``up``): a circle fit of the
  side points projected on the table plane, and the height from the extent
  along ``up``;
- box standing on the table: the yaw whose footprint rectangle the points
  hug best (the closeness criterion of L-shape fitting, Zhang et al. 2017)
  over a grid of angles; a footprint seen from one face only is completed to
  a square behind that face (away from the viewpoint); height from the
  extent along ``up``.

Everything is batched over samples (no loop over the batch), masked by
``valid``, and dtype/device follow the input.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import (
    check_finite,
    check_floating,
    check_int,
    check_number,
    check_same_device,
    check_shape,
    valid_points,
)
from dkpos.geometry.cloud import cloud_centroid, masked_quantile

__all__ = [
    "fit_sphere",
    "fit_cylinder",
    "fit_box",
    "fit_primitive",
    "select_primitive",
    "class_aware_centroid",
    "primitive_centroid",
    "masked_quantile",
]


def _check(points: Tensor, valid: Tensor | None) -> Tensor:
    check_shape("points", points, ["B", "N", 3], expected="(B,N,3)")
    check_floating("points", points)
    return valid_points(points, valid)


def _vec(
    name: str, v: Tensor | None, B: int, ref: Tensor, default: tuple[float, float, float], nonzero: bool = False
) -> Tensor:
    """A direction or position parameter ``(3,)``/``(B,3)``: finite (and not zero when it is a direction)."""
    if v is None:
        v = torch.tensor(default, dtype=ref.dtype, device=ref.device)
    if isinstance(v, Tensor):
        if v.dtype == torch.bool or v.is_complex():
            raise TypeError(f"{name}: expected real coordinates, got {v.dtype}")
        check_same_device("points", ref, **{name: v})
    v = torch.as_tensor(v, dtype=ref.dtype, device=ref.device)
    if v.shape == (3,):
        v = v.expand(B, 3)
    check_shape(name, v, [B, 3], expected=f"(3,) or ({B},3)")
    check_finite(name, v)
    if nonzero and bool((v == 0).all(-1).any()):
        raise ValueError(f"{name}: expected a non-zero direction, got (0, 0, 0)")
    return v


def _check_fraction(name: str, v: float, high: float = 1.0) -> float:
    return check_number(name, v, low=0.0, high=high, high_open=True)


def _degenerate(q: Tensor, w: Tensor) -> Tensor:
    """``(B,)`` bool: the weighted points ``q`` ``(B,N,d)`` do not span ``d`` dimensions.

    The smallest eigenvalue of their covariance is no larger than round-off of the largest (identical,
    collinear or, in 3-D, coplanar points): a circle or sphere through them is not determined.
    """
    q, w = q.detach(), w.detach()
    tiny = torch.finfo(q.dtype).tiny
    ws = w.sum(1).clamp_min(tiny)
    mean = (w[..., None] * q).sum(1) / ws[:, None]
    c = (q - mean[:, None]) * w[..., None].sqrt()
    # scaled to a unit spread first: the ratio test does not depend on the scale, and nothing overflows
    c = c / c.abs().amax((1, 2), keepdim=True).clamp_min(tiny) if c.shape[1] else c
    bad = ~torch.isfinite(c).all(-1).all(-1)
    c = torch.where(bad[:, None, None], torch.zeros_like(c), c)
    ev = torch.linalg.eigvalsh(c.transpose(1, 2) @ c)
    tol = 64 * torch.finfo(q.dtype).eps * ev[:, -1]
    return bad | ~(ev[:, -1] > 0) | ~(ev[:, 0] > tol)


def _solve(A: Tensor, b: Tensor) -> Tensor:
    """Batched solve of small SPD systems with a tiny ridge (singular samples give finite garbage, flagged later)."""
    n = A.shape[-1]
    eye = torch.eye(n, dtype=A.dtype, device=A.device)
    scale = torch.diagonal(A, dim1=-2, dim2=-1).abs().amax(-1).clamp_min(1e-30)
    # solve_ex: a sample whose system is still singular (in float32 the ridge can vanish) must not
    # raise for the whole batch; its step is 0 and its fit is flagged by the caller's checks
    sol, info = torch.linalg.solve_ex(A + 1e-12 * scale[..., None, None] * eye, b[..., None])
    sol = sol[..., 0]
    bad = (info != 0)[..., None] | ~torch.isfinite(sol)
    return torch.where(bad, torch.zeros_like(sol), sol)


def _fit_circle_nd(p: Tensor, w: Tensor, iters: int) -> tuple[Tensor, Tensor]:
    """Least-squares circle/sphere in ``d`` dims: centre ``(B,d)``, radius ``(B,)``; weights ``w`` ``(B,N)``."""
    d = p.shape[-1]
    ws = w.sum(1).clamp_min(1e-30)
    mean = (w[..., None] * p).sum(1) / ws[:, None]
    q = p - mean[:, None]  # centred for conditioning
    A = torch.cat([2 * q, torch.ones_like(q[..., :1])], -1)  # (B,N,d+1)
    rhs = q.square().sum(-1)
    AtA = (A * w[..., None]).transpose(1, 2) @ A
    Atb = ((A * w[..., None]) * rhs[..., None]).sum(1)
    sol = _solve(AtA, Atb)
    c = sol[:, :d]
    r = (sol[:, d] + c.square().sum(-1)).clamp_min(0).sqrt()
    # Gauss-Newton on the geometric residual |q - c| - r
    for _ in range(iters):
        diff = q - c[:, None]
        dist = diff.norm(dim=-1).clamp_min(1e-12)
        res = dist - r[:, None]
        J = torch.cat([-diff / dist[..., None], -torch.ones_like(dist[..., None])], -1)  # (B,N,d+1)
        Jw = J * w[..., None]
        JtJ = Jw.transpose(1, 2) @ J
        Jtr = (Jw * res[..., None]).sum(1)
        step = _solve(JtJ, -Jtr)
        c = c + step[:, :d]
        r = (r + step[:, d]).abs()
    return c + mean, r


def fit_sphere(points: Tensor, valid: Tensor | None = None, iters: int = 10) -> dict[str, Tensor]:
    """Sphere through the points (m): ``{"center" (B,3), "radius" (B,), "rms" (B,), "ok" (B,)}``.

    ``ok`` needs at least 4 valid points that span 3-D (identical, collinear
    or coplanar points determine no sphere: ``ok`` is False). ``rms`` is the
    root-mean-square geometric residual (m). ``iters``: Gauss-Newton steps (int >= 0).
    """
    valid = _check(points, valid)
    iters = check_int("iters", iters, low=0)
    w = valid.to(points.dtype)
    p = torch.where(valid[..., None], points, torch.zeros_like(points))
    c, r = _fit_circle_nd(p, w, iters)
    res = ((p - c[:, None]).norm(dim=-1) - r[:, None]) * w
    rms = (res.square().sum(1) / w.sum(1).clamp_min(1)).sqrt()
    ok = (valid.sum(1) >= 4) & torch.isfinite(c).all(-1) & torch.isfinite(r) & ~_degenerate(p, w)
    return {"center": c, "radius": r, "rms": rms, "ok": ok}


def _plane_basis(up: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Unit ``up`` and two unit vectors spanning the plane orthogonal to it (all ``(B,3)``)."""
    u = up / up.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    helper = torch.where(
        (u[:, :1].abs() < 0.9),
        torch.tensor([1.0, 0.0, 0.0], dtype=u.dtype, device=u.device).expand_as(u),
        torch.tensor([0.0, 1.0, 0.0], dtype=u.dtype, device=u.device).expand_as(u),
    )
    e1 = torch.linalg.cross(u, helper)
    e1 = e1 / e1.norm(dim=-1, keepdim=True)
    e2 = torch.linalg.cross(u, e1)
    return u, e1, e2


def _height_range(h: Tensor, valid: Tensor, trim: float) -> tuple[Tensor, Tensor]:
    return masked_quantile(h, valid, trim), masked_quantile(h, valid, 1.0 - trim)


def fit_cylinder(
    points: Tensor,
    valid: Tensor | None = None,
    up: Tensor | None = None,
    iters: int = 10,
    cap_fraction: float = 0.15,
    trim: float = 0.005,
    support: Tensor | None = None,
) -> dict[str, Tensor]:
    """Upright cylinder (axis along ``up``) through the visible points.

    The side points (all but the top ``cap_fraction`` of the height range,
    where a visible top cap would bias the circle) give the axis by a circle
    fit in the plane orthogonal to ``up``; the extent along ``up`` (trimmed
    quantiles ``trim``, ``1 - trim``) gives the height and the centre.

    Args:
        points: ``(B,N,3)`` (m). valid: ``(B,N)`` bool.
        up: ``(3,)`` or ``(B,3)`` the table normal in the points' frame
            (default ``(0,0,1)``: base frame).
        support: ``(B,)`` height along ``up`` of the plane the cylinder stands
            on (see :func:`~dkpos.geometry.support.support_height`; NaN: unknown). Where known it is
            the bottom: the lowest visible rim is often lost to the mask's
            erosion and the depth edge.

    Returns:
        ``{"center" (B,3), "radius" (B,), "height" (B,), "axis" (B,3),
        "rms" (B,) side points' RMS distance to the lateral surface (m), "ok" (B,)}``;
        ``ok`` needs 5 valid points whose side points span the plane (a circle
        through collinear points is not determined).
    """
    valid = _check(points, valid)
    iters = check_int("iters", iters, low=0)
    cap_fraction = _check_fraction("cap_fraction", cap_fraction)
    trim = _check_fraction("trim", trim, 0.5)
    B = points.shape[0]
    u, e1, e2 = _plane_basis(_vec("up", up, B, points, (0.0, 0.0, 1.0), nonzero=True))
    p = torch.where(valid[..., None], points, torch.zeros_like(points))
    h = (p * u[:, None]).sum(-1)
    h_lo, h_hi = _height_range(h, valid, trim)
    h_lo = _supported_bottom(h_lo, h_hi, support)
    side = valid & (h <= (h_hi - cap_fraction * (h_hi - h_lo))[:, None])
    side = torch.where((side.sum(1) >= 3)[:, None], side, valid)
    xy = torch.stack([(p * e1[:, None]).sum(-1), (p * e2[:, None]).sum(-1)], -1)
    w = side.to(points.dtype)
    c2, r = _fit_circle_nd(xy, w, iters)
    res = ((xy - c2[:, None]).norm(dim=-1) - r[:, None]) * w
    rms = (res.square().sum(1) / w.sum(1).clamp_min(1)).sqrt()
    h_mid = 0.5 * (h_lo + h_hi)
    center = c2[:, :1] * e1 + c2[:, 1:] * e2 + h_mid[:, None] * u
    ok = (valid.sum(1) >= 5) & torch.isfinite(center).all(-1) & ~_degenerate(xy, w)
    return {"center": center, "radius": r, "height": h_hi - h_lo, "axis": u, "rms": rms, "ok": ok}


def _supported_bottom(h_lo: Tensor, h_hi: Tensor, support: Tensor | None, reach: float = 0.08) -> Tensor:
    """The bottom height: the support plane where it is known, lies below the lowest point and not
    farther than ``reach`` (m) below it (beyond that the "support" is another surface), else ``h_lo``."""
    if support is None:
        return h_lo
    if isinstance(support, Tensor):
        check_same_device("points", h_lo, support=support)
    support = torch.as_tensor(support, dtype=h_lo.dtype, device=h_lo.device)
    check_shape("support", support, list(h_lo.shape), expected=str(tuple(h_lo.shape)))
    use = torch.isfinite(support) & (support <= h_lo + 0.002) & (support >= h_lo - reach) & (support < h_hi)
    return torch.where(use, support, h_lo)


def fit_box(
    points: Tensor,
    valid: Tensor | None = None,
    up: Tensor | None = None,
    viewpoint: Tensor | None = None,
    n_angles: int = 90,
    trim: float = 0.005,
    thin_ratio: float = 0.25,
    closeness_floor: float = 0.002,
    cap_fraction: float = 0.15,
    support: Tensor | None = None,
) -> dict[str, Tensor]:
    """Upright box (one axis along ``up``) through the visible points.

    The footprint is the rectangle, over ``n_angles`` yaws in [0, 90 deg),
    whose edges the projected points hug best (L-shape closeness criterion:
    sum of ``1 / max(d, closeness_floor)``, ``d`` the distance to the nearer
    edge). A footprint thinner than ``thin_ratio`` of its length means one
    face was seen: it is completed to a square on the side away from the
    viewpoint.

    Args:
        points: ``(B,N,3)`` (m). valid: ``(B,N)`` bool.
        up: ``(3,)``/``(B,3)`` table normal (default ``(0,0,1)``).
        viewpoint: ``(3,)``/``(B,3)`` camera centre in the points' frame
            (default the origin: points in the camera frame).
        cap_fraction: the top share of the height range left out of the
            residual (a visible top face lies inside the footprint).
        support: ``(B,)`` support-plane height along ``up`` (see :func:`fit_cylinder`).

    Returns:
        ``{"center" (B,3), "size" (B,3) footprint a, b and height, "yaw" (B,)
        rad about ``up`` from the plane basis, "rms" (B,) the side points' RMS
        distance to the nearest footprint edge (m), "ok" (B,)}``; ``ok`` needs 4
        valid points with a footprint of non-zero extent.
    """
    valid = _check(points, valid)
    n_angles = check_int("n_angles", n_angles, low=1)
    trim = _check_fraction("trim", trim, 0.5)
    thin_ratio = check_number("thin_ratio", thin_ratio, low=0.0, high=1.0)
    closeness_floor = check_number("closeness_floor", closeness_floor, low=0.0, low_open=True)
    cap_fraction = _check_fraction("cap_fraction", cap_fraction)
    B = points.shape[0]
    u, e1, e2 = _plane_basis(_vec("up", up, B, points, (0.0, 0.0, 1.0), nonzero=True))
    view = _vec("viewpoint", viewpoint, B, points, (0.0, 0.0, 0.0))
    if points.shape[1] == 0:  # no point: nothing to fit (the reductions below need one)
        nan = points.new_full((B, 3), math.nan)
        z = points.new_zeros(B)
        return {"center": nan, "size": nan.clone(), "yaw": z, "rms": z.clone(),
                "ok": torch.zeros(B, dtype=torch.bool, device=points.device)}  # fmt: skip
    p = torch.where(valid[..., None], points, torch.zeros_like(points))
    h = (p * u[:, None]).sum(-1)
    h_lo, h_hi = _height_range(h, valid, trim)
    h_lo = _supported_bottom(h_lo, h_hi, support)
    x = (p * e1[:, None]).sum(-1)
    y = (p * e2[:, None]).sum(-1)
    th = torch.arange(n_angles, dtype=points.dtype, device=points.device) * (math.pi / 2 / n_angles)
    c, s = torch.cos(th), torch.sin(th)
    # rotated coordinates (B,A,N)
    xr = x[:, None] * c[None, :, None] + y[:, None] * s[None, :, None]
    yr = -x[:, None] * s[None, :, None] + y[:, None] * c[None, :, None]
    m = valid[:, None].expand_as(xr)
    big = torch.finfo(points.dtype).max
    x_lo = torch.where(m, xr, big).amin(-1)
    x_hi = torch.where(m, xr, -big).amax(-1)
    y_lo = torch.where(m, yr, big).amin(-1)
    y_hi = torch.where(m, yr, -big).amax(-1)
    dx = torch.minimum(xr - x_lo[..., None], x_hi[..., None] - xr)
    dy = torch.minimum(yr - y_lo[..., None], y_hi[..., None] - yr)
    d = torch.minimum(dx, dy).clamp_min(closeness_floor)
    score = torch.where(m, 1.0 / d, 0.0).sum(-1)  # (B,A)
    best = score.argmax(-1)
    gi = best[:, None]
    side = valid & (h <= (h_hi - cap_fraction * (h_hi - h_lo))[:, None])
    side = torch.where((side.sum(1) >= 3)[:, None], side, valid)
    # Residual: each side point belongs to its nearest edge; the edges are placed by least squares (the mean
    # inward offset of their points), since the extreme points that bound the rectangle sit in the noise tail.
    n_pts = dx.shape[-1]
    xg = xr.gather(1, gi[..., None].expand(-1, 1, n_pts))[:, 0]
    yg = yr.gather(1, gi[..., None].expand(-1, 1, n_pts))[:, 0]
    lo_hi = [x_lo.gather(1, gi), x_hi.gather(1, gi), y_lo.gather(1, gi), y_hi.gather(1, gi)]
    d4 = torch.stack([xg - lo_hi[0], lo_hi[1] - xg, yg - lo_hi[2], lo_hi[3] - yg], -1)  # (B,N,4)
    d_edge, edge = d4.min(-1)
    w_side = side.to(points.dtype)
    s1 = torch.zeros(B, 4, dtype=points.dtype, device=points.device).scatter_add_(1, edge, d_edge * w_side)
    n1 = torch.zeros(B, 4, dtype=points.dtype, device=points.device).scatter_add_(1, edge, w_side)
    offset = (s1 / n1.clamp_min(1)).gather(1, edge)
    rms = (((d_edge - offset).square() * w_side).sum(1) / w_side.sum(1).clamp_min(1)).sqrt()
    cb, sb = c[best], s[best]
    xl, xh = x_lo.gather(1, gi)[:, 0], x_hi.gather(1, gi)[:, 0]
    yl, yh = y_lo.gather(1, gi)[:, 0], y_hi.gather(1, gi)[:, 0]
    a_len, b_len = xh - xl, yh - yl
    cx, cy = 0.5 * (xl + xh), 0.5 * (yl + yh)
    # one face seen: complete to a square away from the viewpoint
    vx0 = (view * e1).sum(-1)
    vy0 = (view * e2).sum(-1)
    vx = vx0 * cb + vy0 * sb
    vy = -vx0 * sb + vy0 * cb
    thin_a = a_len < thin_ratio * b_len
    thin_b = b_len < thin_ratio * a_len
    sign_x = torch.where(vx < cx, 1.0, -1.0)  # extend away from the viewer
    sign_y = torch.where(vy < cy, 1.0, -1.0)
    cx = torch.where(thin_a, cx + sign_x * 0.5 * (b_len - a_len), cx)
    a_len = torch.where(thin_a, b_len, a_len)
    cy = torch.where(thin_b, cy + sign_y * 0.5 * (a_len - b_len), cy)
    b_len = torch.where(thin_b, a_len, b_len)
    # back to the plane basis, then 3-D
    ex = cx * cb - cy * sb
    ey = cx * sb + cy * cb
    h_mid = 0.5 * (h_lo + h_hi)
    center = ex[:, None] * e1 + ey[:, None] * e2 + h_mid[:, None] * u
    size = torch.stack([a_len, b_len, h_hi - h_lo], -1)
    # a footprint of no extent (identical or vertically stacked points) places no box
    extent = torch.maximum(xh - xl, yh - yl)
    scale = torch.maximum(torch.maximum(xl.abs(), xh.abs()), torch.maximum(yl.abs(), yh.abs()))
    flat = ~(extent > 64 * torch.finfo(points.dtype).eps * scale)
    ok = (valid.sum(1) >= 4) & torch.isfinite(center).all(-1) & ~flat
    return {"center": center, "size": size, "yaw": th[best], "rms": rms, "ok": ok}


def _fits(points, valid, up, viewpoint, support):
    if support is not None:
        valid = _above_support(points, valid, up, support)
    return (
        fit_cylinder(points, valid, up, support=support),
        fit_box(points, valid, up, viewpoint, support=support),
        fit_sphere(points, valid),
    )


def _above_support(points: Tensor, valid: Tensor, up: Tensor | None, support: Tensor, margin: float = 0.005) -> Tensor:
    """Drop the points more than ``margin`` (m) under the support plane (a leak of the mask onto the table's
    front face or the floor): nothing of an object standing on it lies there."""
    B = points.shape[0]
    u = _vec("up", up, B, points, (0.0, 0.0, 1.0), nonzero=True)
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    if isinstance(support, Tensor):
        check_same_device("points", points, support=support)
    support = torch.as_tensor(support, dtype=points.dtype, device=points.device)
    check_shape("support", support, [B], expected=f"({B},)")
    h = (torch.nan_to_num(points) * u[:, None]).sum(-1)
    below = torch.isfinite(support)[:, None] & (h < (support - margin)[:, None])
    kept = valid & ~below
    return torch.where((kept.sum(1) >= 5)[:, None], kept, valid)


def select_primitive(
    fits: tuple[dict, dict, dict],
    surface: Tensor,
    label: Tensor,
    label_margin: float = 1.5,
    max_offset_m: float = 0.06,
    max_sphere_radius_m: float = 0.15,
) -> Tensor:
    """The class (index into ``TARGET_CLASSES``) whose fitted primitive explains the cloud best.

    A primitive is plausible when its fit succeeded, its centre lies within
    ``max_offset_m`` of the visible-surface centroid ``surface`` ``(B,3)``
    (the camera sees the front of an object of that size) and, for a
    sphere, its radius is at most ``max_sphere_radius_m`` (a flat face fits
    a huge sphere well). Of the plausible ones the smallest RMS residual
    wins, the recognised ``label`` ``(B,)``'s residual being divided by
    ``label_margin`` (finite, > 0) first: the geometry overrides the classifier
    only when it is clearly better. ``-1`` where none is plausible. The two
    distances are > 0 (``inf`` allowed: no bound).
    """
    label_margin = check_number("label_margin", label_margin, low=0.0, low_open=True)
    max_offset_m = check_number("max_offset_m", max_offset_m, low=0.0, low_open=True, finite=False)
    max_sphere_radius_m = check_number("max_sphere_radius_m", max_sphere_radius_m, low=0.0, low_open=True, finite=False)
    _check_label(label, surface.shape[0])
    rms = torch.stack([f["rms"] for f in fits], 1)  # (B,3)
    centers = torch.stack([f["center"] for f in fits], 1)
    ok = torch.stack([f["ok"] for f in fits], 1)
    near = (centers - surface[:, None]).norm(dim=-1) <= max_offset_m
    ok = ok & near & torch.isfinite(rms)
    ok[:, 2] &= fits[2]["radius"] <= max_sphere_radius_m
    classes = torch.arange(3, device=label.device)
    cost = torch.where(classes[None] == label[:, None], rms / label_margin, rms)
    cost = torch.where(ok, cost, torch.full_like(cost, math.inf))
    best = cost.argmin(1)
    return torch.where(ok.any(1), best, torch.full_like(best, -1))


def fit_primitive(
    points: Tensor,
    valid: Tensor | None,
    label: Tensor,
    up: Tensor | None = None,
    viewpoint: Tensor | None = None,
    support: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Centre of the primitive of class ``label`` fitted to each cloud.

    Args:
        points: ``(B,N,3)`` (m). valid: ``(B,N)`` bool or None.
        label: ``(B,)`` integer index into ``TARGET_CLASSES`` (cylinder, box,
            sphere), or -1 for "not recognised"; any other value is refused.
        up, viewpoint, support: see :func:`fit_cylinder` / :func:`fit_box`.

    Returns:
        ``center`` ``(B,3)`` and ``ok`` ``(B,)`` (False for unrecognised labels
        or failed fits; the centre is NaN there).
    """
    valid = _check(points, valid)
    _check_label(label, points.shape[0])
    check_same_device("points", points, label=label)
    return _pick(_fits(points, valid, up, viewpoint, support), label)


def _check_label(label: Tensor, B: int) -> None:
    check_shape("label", label, [B], expected=f"({B},)")
    if label.is_floating_point() or label.is_complex() or label.dtype == torch.bool:
        raise TypeError(f"label: expected integer class indices, got {label.dtype}")
    if label.numel() and bool(((label < -1) | (label > 2)).any()):
        bad = label[(label < -1) | (label > 2)][0].item()
        raise ValueError(
            f"label: expected class indices 0..2 (cylinder, box, sphere) or -1 (not recognised), got {bad}"
        )


def _pick(fits: tuple[dict, dict, dict], label: Tensor) -> tuple[Tensor, Tensor]:
    cyl, box, sph = fits
    centers = torch.stack([cyl["center"], box["center"], sph["center"]], 1)  # (B,3,3)
    oks = torch.stack([cyl["ok"], box["ok"], sph["ok"]], 1)
    known = (label >= 0) & (label < 3)
    li = label.clamp(0, 2)
    center = centers.gather(1, li[:, None, None].expand(-1, 1, 3))[:, 0]
    ok = known & oks.gather(1, li[:, None])[:, 0]
    return torch.where(ok[:, None], center, torch.full_like(center, math.nan)), ok


def primitive_centroid(
    points: Tensor,
    valid: Tensor | None,
    label: Tensor,
    up: Tensor | None = None,
    viewpoint: Tensor | None = None,
    support: Tensor | None = None,
    select: str = "label",
    label_margin: float = 1.5,
    max_offset_m: float = math.inf,
) -> dict[str, Tensor]:
    """The target centroid from a fitted primitive, falling back to the visible-surface centroid.

    Args:
        points, valid, up, viewpoint, support: see :func:`fit_primitive`.
        label: ``(B,)`` the recognised class (-1: not recognised).
        select: ``"label"`` fits the recognised class; ``"residual"`` lets
            :func:`select_primitive` pick the class whose fit explains the
            points best, the recognised one favoured by ``label_margin``.
        max_offset_m: a fitted centre farther than this from the surface
            centroid is implausible (a box face read as a huge cylinder) and
            is not used.

    Returns:
        ``{"centroid" (B,3), "ok" (B,) some valid point exists, "shape" (B,)
        the class whose fit gave the centroid (-1: the surface centroid),
        "surface" (B,3) the visible-surface centroid}``.
    """
    if select not in ("label", "residual"):
        raise ValueError(f"select: expected 'label' or 'residual', got {select!r}")
    valid = _check(points, valid)
    _check_label(label, points.shape[0])
    check_same_device("points", points, label=label)
    label_margin = check_number("label_margin", label_margin, low=0.0, low_open=True)
    max_offset_m = check_number("max_offset_m", max_offset_m, low=0.0, low_open=True, finite=False)
    surf, ok = cloud_centroid(points, valid)
    fits = _fits(points, valid, up, viewpoint, support)
    shape = select_primitive(fits, surf, label, label_margin, max_offset_m) if select == "residual" else label
    fitted, fit_ok = _pick(fits, shape)
    fit_ok = fit_ok & ~((fitted - surf).norm(dim=-1) > max_offset_m)
    shape = torch.where(fit_ok, shape, torch.full_like(shape, -1))
    centroid = torch.where(fit_ok[:, None], fitted, surf)
    return {"centroid": centroid, "ok": ok | fit_ok, "shape": shape, "surface": surf}


def class_aware_centroid(
    points: Tensor,
    valid: Tensor | None,
    label: Tensor,
    up: Tensor | None = None,
    viewpoint: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """The target centroid from the recognised class, falling back to the visible-surface centroid.

    :func:`fit_primitive` where the label is known and the fit succeeded;
    elsewhere :func:`~dkpos.geometry.cloud.cloud_centroid` of the visible
    points. Returns ``centroid`` ``(B,3)`` and ``ok`` ``(B,)`` (some valid
    point exists). :func:`primitive_centroid` has the other options.
    """
    out = primitive_centroid(points, valid, label, up, viewpoint)
    return out["centroid"], out["ok"]
