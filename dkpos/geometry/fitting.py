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

from dkpos._checks import check_floating, check_shape
from dkpos.geometry.cloud import cloud_centroid

__all__ = ["fit_sphere", "fit_cylinder", "fit_box", "fit_primitive", "class_aware_centroid", "masked_quantile"]


def _check(points: Tensor, valid: Tensor | None) -> Tensor:
    check_shape("points", points, ["B", "N", 3], expected="(B,N,3)")
    check_floating("points", points)
    finite = torch.isfinite(points).all(-1)
    if valid is None:
        return finite
    check_shape("valid", valid, list(points.shape[:2]), expected=str(tuple(points.shape[:2])))
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    return valid & finite


def _vec(name: str, v: Tensor | None, B: int, ref: Tensor, default: tuple[float, float, float]) -> Tensor:
    if v is None:
        v = torch.tensor(default, dtype=ref.dtype, device=ref.device)
    v = torch.as_tensor(v, dtype=ref.dtype, device=ref.device)
    if v.shape == (3,):
        v = v.expand(B, 3)
    check_shape(name, v, [B, 3], expected=f"(3,) or ({B},3)")
    return v


def masked_quantile(x: Tensor, mask: Tensor, q: float) -> Tensor:
    """Per-row quantile ``q`` in [0,1] of ``x`` ``(B,N)`` over ``mask`` (nearest rank); NaN for empty rows."""
    big = torch.finfo(x.dtype).max
    xs = torch.sort(torch.where(mask, x, torch.full_like(x, big)), dim=1).values
    n = mask.sum(1)
    i = torch.round(q * (n - 1).clamp_min(0).to(x.dtype)).to(torch.int64)
    v = xs.gather(1, i[:, None])[:, 0]
    return torch.where(n > 0, v, torch.full_like(v, math.nan))


def _solve(A: Tensor, b: Tensor) -> Tensor:
    """Batched solve of small SPD systems with a tiny ridge (singular samples give finite garbage, flagged later)."""
    n = A.shape[-1]
    eye = torch.eye(n, dtype=A.dtype, device=A.device)
    scale = torch.diagonal(A, dim1=-2, dim2=-1).abs().amax(-1).clamp_min(1e-30)
    return torch.linalg.solve(A + 1e-12 * scale[..., None, None] * eye, b[..., None])[..., 0]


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

    ``ok`` needs at least 4 valid points. ``rms`` is the root-mean-square
    geometric residual (m).
    """
    valid = _check(points, valid)
    w = valid.to(points.dtype)
    p = torch.where(valid[..., None], points, torch.zeros_like(points))
    c, r = _fit_circle_nd(p, w, iters)
    res = ((p - c[:, None]).norm(dim=-1) - r[:, None]) * w
    rms = (res.square().sum(1) / w.sum(1).clamp_min(1)).sqrt()
    ok = (valid.sum(1) >= 4) & torch.isfinite(c).all(-1) & torch.isfinite(r)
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

    Returns:
        ``{"center" (B,3), "radius" (B,), "height" (B,), "axis" (B,3), "ok" (B,)}``.
    """
    valid = _check(points, valid)
    B = points.shape[0]
    u, e1, e2 = _plane_basis(_vec("up", up, B, points, (0.0, 0.0, 1.0)))
    p = torch.where(valid[..., None], points, torch.zeros_like(points))
    h = (p * u[:, None]).sum(-1)
    h_lo, h_hi = _height_range(h, valid, trim)
    side = valid & (h <= (h_hi - cap_fraction * (h_hi - h_lo))[:, None])
    side = torch.where((side.sum(1) >= 3)[:, None], side, valid)
    xy = torch.stack([(p * e1[:, None]).sum(-1), (p * e2[:, None]).sum(-1)], -1)
    c2, r = _fit_circle_nd(xy, side.to(points.dtype), iters)
    h_mid = 0.5 * (h_lo + h_hi)
    center = c2[:, :1] * e1 + c2[:, 1:] * e2 + h_mid[:, None] * u
    ok = (valid.sum(1) >= 5) & torch.isfinite(center).all(-1)
    return {"center": center, "radius": r, "height": h_hi - h_lo, "axis": u, "ok": ok}


def fit_box(
    points: Tensor,
    valid: Tensor | None = None,
    up: Tensor | None = None,
    viewpoint: Tensor | None = None,
    n_angles: int = 90,
    trim: float = 0.005,
    thin_ratio: float = 0.25,
    closeness_floor: float = 0.002,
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

    Returns:
        ``{"center" (B,3), "size" (B,3) footprint a, b and height, "yaw" (B,)
        rad about ``up`` from the plane basis, "ok" (B,)}``.
    """
    valid = _check(points, valid)
    B = points.shape[0]
    u, e1, e2 = _plane_basis(_vec("up", up, B, points, (0.0, 0.0, 1.0)))
    view = _vec("viewpoint", viewpoint, B, points, (0.0, 0.0, 0.0))
    p = torch.where(valid[..., None], points, torch.zeros_like(points))
    h = (p * u[:, None]).sum(-1)
    h_lo, h_hi = _height_range(h, valid, trim)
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
    ok = (valid.sum(1) >= 4) & torch.isfinite(center).all(-1)
    return {"center": center, "size": size, "yaw": th[best], "ok": ok}


def fit_primitive(
    points: Tensor,
    valid: Tensor | None,
    label: Tensor,
    up: Tensor | None = None,
    viewpoint: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Centre of the primitive of class ``label`` fitted to each cloud.

    Args:
        points: ``(B,N,3)`` (m). valid: ``(B,N)`` bool or None.
        label: ``(B,)`` int64 index into ``TARGET_CLASSES`` (cylinder, box,
            sphere); any other value means "not recognised".
        up, viewpoint: see :func:`fit_cylinder` / :func:`fit_box`.

    Returns:
        ``center`` ``(B,3)`` and ``ok`` ``(B,)`` (False for unrecognised labels
        or failed fits; the centre is NaN there).
    """
    valid = _check(points, valid)
    B = points.shape[0]
    check_shape("label", label, [B], expected=f"({B},)")
    if label.is_floating_point():
        raise TypeError(f"label: expected integer class indices, got {label.dtype}")
    cyl = fit_cylinder(points, valid, up)
    box = fit_box(points, valid, up, viewpoint)
    sph = fit_sphere(points, valid)
    centers = torch.stack([cyl["center"], box["center"], sph["center"]], 1)  # (B,3,3)
    oks = torch.stack([cyl["ok"], box["ok"], sph["ok"]], 1)
    known = (label >= 0) & (label < 3)
    li = label.clamp(0, 2)
    center = centers.gather(1, li[:, None, None].expand(-1, 1, 3))[:, 0]
    ok = known & oks.gather(1, li[:, None])[:, 0]
    return torch.where(ok[:, None], center, torch.full_like(center, math.nan)), ok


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
    point exists).
    """
    fitted, fit_ok = fit_primitive(points, valid, label, up, viewpoint)
    surf, ok = cloud_centroid(points, _check(points, valid))
    return torch.where(fit_ok[:, None], fitted, surf), ok | fit_ok
