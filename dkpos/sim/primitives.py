"""Closed-form ray intersections with the simulator's analytic primitives.

Every function intersects rays ``o + t d`` (``o``, ``d`` of shape ``(...,3)``,
``d`` need not be unit length, so with camera rays ``d = ((u-cx)/fx, (v-cy)/fy, 1)``
the ray parameter ``t`` *is* the depth ``z``) with one primitive whose
parameters broadcast against the rays, and returns

- ``t`` ``(...)``: the nearest ray parameter ``> eps`` of a hit, ``inf`` for a miss;
- ``normal`` ``(...,3)``: the outward unit surface normal at the hit (zeros for a miss).

Primitives: an infinite plane, a sphere, an oriented box, a capped cylinder
and a capsule (a segment swept by a sphere; a zero-length capsule is a
sphere). Oriented primitives take ``T_obj_frame``, the transform from the
rays' frame into the object's frame, i.e. the *inverse* of the object's pose.
All are branch-free tensor code: batched, dtype/device from the inputs.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos._checks import check_shape

__all__ = [
    "intersect_plane",
    "intersect_sphere",
    "intersect_box",
    "intersect_cylinder",
    "intersect_capsule",
]

_EPS = 1e-9


def _dot(a: Tensor, b: Tensor) -> Tensor:
    # explicit components: a reduction over a last dimension of 3 is ~4x slower in torch on CPU
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _inf_like(x: Tensor) -> Tensor:
    return torch.full_like(x, float("inf"))


def _check_rays(origins: Tensor, directions: Tensor) -> None:
    check_shape("origins", origins, ["...", 3])
    check_shape("directions", directions, ["...", 3])
    if not origins.is_floating_point() or not directions.is_floating_point():
        raise TypeError(f"origins, directions: expected floating tensors, got {origins.dtype}, {directions.dtype}")


def _rotate(R: Tensor, v: Tensor, transpose: bool = False) -> Tensor:
    """``R @ v`` (or ``R^T @ v``) for rotations ``(...,3,3)`` and vectors ``(...,3)`` that broadcast.

    When ``R`` is shared along the vectors' second-to-last dimension (size 1 there), this is one
    batched GEMM; otherwise an explicit per-vector product.
    """
    Rt = R if transpose else R.transpose(-1, -2)  # v_row @ R^T == (R v)^T
    if R.dim() >= 3 and R.shape[-3] == 1 and v.dim() >= 2:
        lead = torch.broadcast_shapes(R.shape[:-3], v.shape[:-2])
        M = Rt.squeeze(-3).expand(*lead, 3, 3)
        return torch.matmul(v.expand(*lead, *v.shape[-2:]), M)
    return (Rt.transpose(-1, -2) * v[..., None, :]).sum(-1)


def _to_local(T_obj_frame: Tensor, origins: Tensor, directions: Tensor) -> tuple[Tensor, Tensor]:
    check_shape("T_obj_frame", T_obj_frame, ["...", 4, 4])
    R = T_obj_frame[..., :3, :3]
    p = T_obj_frame[..., :3, 3]
    return _rotate(R, origins) + p, _rotate(R, directions)


def _to_frame(T_obj_frame: Tensor, normal_local: Tensor) -> Tensor:
    # Normals rotate with R^T (R is a rotation: the inverse transpose equals R).
    return _rotate(T_obj_frame[..., :3, :3], normal_local, transpose=True)


def intersect_plane(origins: Tensor, directions: Tensor, normal: Tensor, offset: Tensor) -> tuple[Tensor, Tensor]:
    """Ray / infinite plane ``{x : n . x = offset}``.

    Args:
        origins, directions: rays ``(...,3)``.
        normal: plane unit normal ``(...,3)`` (broadcasts).
        offset: ``(...)`` signed distance of the plane from the origin along ``normal`` (m).

    Returns:
        ``t (...)`` and the normal ``(...,3)`` turned to face the ray (a plane is two-sided).
    """
    _check_rays(origins, directions)
    check_shape("normal", normal, ["...", 3])
    den = _dot(normal, directions)
    num = offset - _dot(normal, origins)
    ok = den.abs() > _EPS
    t = num / torch.where(ok, den, torch.ones_like(den))
    hit = ok & (t > _EPS)
    t = torch.where(hit, t, _inf_like(t))
    facing = torch.where(den > 0, -torch.ones_like(den), torch.ones_like(den))
    n = normal * facing[..., None]
    n = torch.where(hit[..., None], n, torch.zeros_like(n))
    return t, n


def _sphere_t(o: Tensor, d: Tensor, center: Tensor, radius: Tensor) -> Tensor:
    oc = o - center
    a = _dot(d, d)
    b = _dot(d, oc)
    c = _dot(oc, oc) - radius * radius
    disc = b * b - a * c
    ok = disc >= 0
    s = torch.sqrt(torch.where(ok, disc, torch.zeros_like(disc)))
    t0 = (-b - s) / a
    t1 = (-b + s) / a
    t = torch.where(t0 > _EPS, t0, t1)
    return torch.where(ok & (t > _EPS), t, _inf_like(t))


def intersect_sphere(origins: Tensor, directions: Tensor, center: Tensor, radius: Tensor) -> tuple[Tensor, Tensor]:
    """Ray / sphere of ``center (...,3)`` and ``radius (...)`` (m).

    Returns the nearest hit in front of the origin (the far one when the
    origin is inside) and the outward normal.
    """
    _check_rays(origins, directions)
    check_shape("center", center, ["...", 3])
    radius = torch.as_tensor(radius, dtype=origins.dtype, device=origins.device)
    t = _sphere_t(origins, directions, center, radius)
    hit = torch.isfinite(t)
    p = origins + torch.where(hit, t, torch.zeros_like(t))[..., None] * directions
    n = (p - center) / radius[..., None]
    return t, torch.where(hit[..., None], n, torch.zeros_like(n))


def intersect_box(
    origins: Tensor, directions: Tensor, T_obj_frame: Tensor, half_extents: Tensor
) -> tuple[Tensor, Tensor]:
    """Ray / oriented box (slab method).

    Args:
        origins, directions: rays ``(...,3)`` in some frame F.
        T_obj_frame: ``(...,4,4)`` transform from F into the box frame, whose
            origin is the box centre and whose axes are the box's edges.
        half_extents: ``(...,3)`` half side lengths (m).

    Returns:
        ``t (...)`` and the outward normal ``(...,3)`` in frame F.
    """
    _check_rays(origins, directions)
    check_shape("half_extents", half_extents, ["...", 3])
    o, d = _to_local(T_obj_frame, origins, directions)
    small = d.abs() < _EPS
    d_safe = torch.where(small, torch.full_like(d, _EPS), d)
    inv = 1.0 / d_safe
    t_a = (-half_extents - o) * inv
    t_b = (half_extents - o) * inv
    t_near = torch.minimum(t_a, t_b)
    t_far = torch.maximum(t_a, t_b)
    # A ray parallel to a slab is inside it for all t or for none.
    inside_slab = o.abs() <= half_extents
    big = torch.full_like(t_near, float("inf"))
    t_near = torch.where(small, torch.where(inside_slab, -big, big), t_near)
    t_far = torch.where(small, torch.where(inside_slab, big, -big), t_far)
    t_enter, axis = t_near.max(-1)
    t_exit = t_far.min(-1).values
    hit = (t_enter <= t_exit) & (t_exit > _EPS)
    from_inside = t_enter <= _EPS
    t = torch.where(from_inside, t_exit, t_enter)
    t = torch.where(hit & torch.isfinite(t), t, _inf_like(t))
    # Normal: the axis of entry, against the ray; from inside, the axis of exit, along it.
    exit_axis = t_far.argmin(-1)
    ax = torch.where(from_inside, exit_axis, axis)
    onehot = torch.nn.functional.one_hot(ax, 3).to(o.dtype)
    d_ax = (d * onehot).sum(-1)
    sign = torch.where(from_inside, torch.sign(d_ax), -torch.sign(d_ax))
    n_local = onehot * sign[..., None]
    n = _to_frame(T_obj_frame, n_local)
    return t, torch.where(torch.isfinite(t)[..., None], n, torch.zeros_like(n))


def intersect_cylinder(
    origins: Tensor, directions: Tensor, T_obj_frame: Tensor, radius: Tensor, half_height: Tensor
) -> tuple[Tensor, Tensor]:
    """Ray / capped cylinder, axis the local z axis, centred at the local origin.

    Args:
        origins, directions: rays ``(...,3)`` in frame F.
        T_obj_frame: ``(...,4,4)`` from F into the cylinder frame.
        radius: ``(...)`` (m).
        half_height: ``(...)`` half the length along the axis (m).

    Returns:
        ``t (...)`` and the outward normal ``(...,3)`` in frame F.
    """
    _check_rays(origins, directions)
    o, d = _to_local(T_obj_frame, origins, directions)
    radius = torch.as_tensor(radius, dtype=o.dtype, device=o.device)
    half_height = torch.as_tensor(half_height, dtype=o.dtype, device=o.device)
    ox, oy, oz = o.unbind(-1)
    dx, dy, dz = d.unbind(-1)
    # Side: (ox + t dx)^2 + (oy + t dy)^2 = r^2, |oz + t dz| <= h.
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - radius * radius
    disc = b * b - a * c
    ok = (disc >= 0) & (a > _EPS)
    s = torch.sqrt(torch.where(ok, disc, torch.zeros_like(disc)))
    a_safe = torch.where(a > _EPS, a, torch.ones_like(a))
    inf = _inf_like(ox)
    t_side = inf
    for root in ((-b - s) / a_safe, (-b + s) / a_safe):
        z = oz + root * dz
        good = ok & (root > _EPS) & (z.abs() <= half_height)
        t_side = torch.where(good & (root < t_side), root, t_side)
    # Caps: z = +-h, x^2 + y^2 <= r^2.
    dz_safe = torch.where(dz.abs() > _EPS, dz, torch.full_like(dz, _EPS))
    t_cap = inf
    cap_sign = torch.zeros_like(ox)
    for sgn in (-1.0, 1.0):
        root = (sgn * half_height - oz) / dz_safe
        x = ox + root * dx
        y = oy + root * dy
        good = (dz.abs() > _EPS) & (root > _EPS) & (x * x + y * y <= radius * radius)
        better = good & (root < t_cap)
        t_cap = torch.where(better, root, t_cap)
        cap_sign = torch.where(better, torch.full_like(cap_sign, sgn), cap_sign)
    use_cap = t_cap < t_side
    t = torch.where(use_cap, t_cap, t_side)
    p = o + torch.where(torch.isfinite(t), t, torch.zeros_like(t))[..., None] * d
    n_side = torch.stack([p[..., 0], p[..., 1], torch.zeros_like(ox)], -1) / radius[..., None]
    n_cap = torch.stack([torch.zeros_like(ox), torch.zeros_like(ox), cap_sign], -1)
    n_local = torch.where(use_cap[..., None], n_cap, n_side)
    # From inside (not used by the renderer, whose camera is outside every solid) the normal still points out.
    n = _to_frame(T_obj_frame, n_local)
    return t, torch.where(torch.isfinite(t)[..., None], n, torch.zeros_like(n))


def intersect_capsule(
    origins: Tensor, directions: Tensor, a: Tensor, b: Tensor, radius: Tensor
) -> tuple[Tensor, Tensor]:
    """Ray / capsule: all points within ``radius`` of the segment ``a``-``b``.

    Args:
        origins, directions: rays ``(...,3)``.
        a, b: segment end points ``(...,3)`` (m); ``a == b`` gives a sphere.
        radius: ``(...)`` (m).

    Returns:
        ``t (...)`` (nearest hit ahead of the origin) and the outward normal ``(...,3)``.
    """
    _check_rays(origins, directions)
    check_shape("a", a, ["...", 3])
    check_shape("b", b, ["...", 3])
    radius = torch.as_tensor(radius, dtype=origins.dtype, device=origins.device)
    t = capsule_t(origins, directions, a, b, radius)
    hit = torch.isfinite(t)
    p = origins + torch.where(hit, t, torch.zeros_like(t))[..., None] * directions
    n = capsule_normal(p, a, b, radius)
    return t, torch.where(hit[..., None], n, torch.zeros_like(n))


def capsule_t(o: Tensor, d: Tensor, a: Tensor, b: Tensor, radius: Tensor) -> Tensor:
    """Ray parameter of the nearest capsule hit (``inf`` for a miss); no checks (hot path)."""
    ba = b - a
    oa = o - a
    baba = _dot(ba, ba)
    bard = _dot(ba, d)
    baoa = _dot(ba, oa)
    dd = _dot(d, d)
    # Body: infinite cylinder about the axis, clipped to the segment: |(oa + t d) x ba|^2 = r^2 |ba|^2.
    qa = baba * dd - bard * bard
    qb = baba * _dot(d, oa) - baoa * bard
    qc = baba * _dot(oa, oa) - baoa * baoa - radius * radius * baba
    disc = qb * qb - qa * qc
    body_ok = (disc >= 0) & (qa > _EPS * baba * dd) & (baba > 0)
    s = torch.sqrt(torch.where(body_ok, disc, torch.zeros_like(disc)))
    t_body = (-qb - s) / torch.where(body_ok, qa, torch.ones_like(qa))
    y = baoa + t_body * bard
    t_body = torch.where(body_ok & (t_body > _EPS) & (y > 0) & (y < baba), t_body, _inf_like(t_body))
    # End spheres.
    t_a = _sphere_t(o, d, a, radius)
    t_b = _sphere_t(o, d, b, radius)
    return torch.minimum(t_body, torch.minimum(t_a, t_b))


def capsule_t_camera(dx: Tensor, dy: Tensor, dd: Tensor, a: Tensor, b: Tensor, radius: Tensor) -> Tensor:
    """:func:`capsule_t` for camera rays ``o = 0``, ``d = (dx, dy, 1)`` in structure-of-arrays form.

    Args:
        dx, dy: ``(...)`` ray direction components; ``dd = dx^2 + dy^2 + 1``.
        a, b: ``(...,3)`` capsule end points in the camera frame (broadcasting, usually one per row).
        radius: ``(...)``.

    Returns ``t (...)`` (the depth of the hit, ``inf`` for a miss). Every product is between
    plain tensors (no reductions over a length-3 axis), which is several times faster on CPU.
    """
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    bax, bay, baz = bx - ax, by - ay, bz - az
    baba = bax * bax + bay * bay + baz * baz
    aa = ax * ax + ay * ay + az * az
    baoa = -(bax * ax + bay * ay + baz * az)
    r2 = radius * radius
    bard = bax * dx + bay * dy + baz
    doa = -(ax * dx + ay * dy + az)
    qa = baba * dd - bard * bard
    qb = baba * doa - baoa * bard
    qc = baba * aa - baoa * baoa - r2 * baba
    disc = qb * qb - qa * qc
    inf = torch.full_like(disc, float("inf"))
    body_ok = (disc >= 0) & (qa > _EPS * baba * dd) & (baba > 0)
    t_body = (-qb - torch.sqrt(disc.clamp(min=0))) / torch.where(body_ok, qa, torch.ones_like(qa))
    y = baoa + t_body * bard
    t_body = torch.where(body_ok & (t_body > _EPS) & (y > 0) & (y < baba), t_body, inf)

    def sphere(dc: Tensor, cc: Tensor) -> Tensor:  # dc = d . (o - c), cc = |o - c|^2 - r^2
        h = dc * dc - dd * cc
        s = torch.sqrt(h.clamp(min=0))
        t0 = (-dc - s) / dd
        t1 = (-dc + s) / dd
        t = torch.where(t0 > _EPS, t0, t1)
        return torch.where((h >= 0) & (t > _EPS), t, inf)

    t_a = sphere(doa, aa - r2)
    t_b = sphere(-(bx * dx + by * dy + bz), bx * bx + by * by + bz * bz - r2)
    return torch.minimum(t_body, torch.minimum(t_a, t_b))


def capsule_normal(p: Tensor, a: Tensor, b: Tensor, radius: Tensor) -> Tensor:
    """Outward normal at a surface point ``p`` of the capsule ``a``-``b`` (no checks)."""
    ba = b - a
    baba = _dot(ba, ba)
    h = (_dot(p - a, ba) / torch.where(baba > 0, baba, torch.ones_like(baba))).clamp(0.0, 1.0)
    closest = a + h[..., None] * ba
    return (p - closest) / radius[..., None]
