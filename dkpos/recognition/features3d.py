"""RGB-D features of a segmented target: what a Kinect gives beyond the silhouette.

The default recognizer's inputs (:data:`RGBD_FEATURE_NAMES`), computed from the organized cloud of a
frame (camera frame, m), the target cluster's mask on it and the support plane the target stands
on (its unit normal ``up`` in the camera frame and its height ``support`` along ``up``). Every
feature is a function of the object's shape and of how much of it is seen, not of where it stands:
moving the camera about its centre (pan, tilt, roll: a rigid rotation of the cloud together with the
plane) leaves them unchanged up to sampling, and none depends on pixel coordinates.

The depth features read the cluster less its **flying points** (:func:`flying_points`): the pixels that
read another surface's depth, as the band of a target beside a nearer occluder does where the Kinect's
correlation window lets the occluder win (and the mixed pixel past it). They are found by their depth
alone (over 4% of the depth off the median of their 7x7 window, three passes), not by the mask; one of
them, tens of centimetres off, moves an extreme, a fit and an RMS residual far more than the sensor's
noise, and a cluster from a mask keeps them. The silhouette features read the mask as it is.

Features, in order:

- **extents** (m): ``height`` (the cluster's top above the support, 99th percentile of the heights),
  ``width`` and ``depth`` (the footprint's trimmed extents, 2nd to 98th percentile, along the principal
  axes of the points projected on the plane; ``width >= depth``);
- **fit residuals** relative to size: RMS (m) of :func:`~dkpos.geometry.fitting.fit_sphere`,
  :func:`~dkpos.geometry.fitting.fit_cylinder` (upright) and :func:`~dkpos.geometry.fitting.fit_box`
  (upright), each divided by the size ``L = max(height, width) / 2``, clipped to [0, 1]; and
  ``depth_noise``, the mean length of the second difference of neighbouring points along the rows,
  divided by ``L``: the sensor's noise and quantisation at the target's range, the scale against
  which the residuals are read (the one feature that grows with the distance, as the Kinect's
  error does);
- **fitted sizes**: ``sphere_radius`` = fitted sphere radius / L, ``sphere_rest`` = height of the fitted
  sphere's centre above the support / its radius (1 for a ball lying on the table), ``cylinder_radius``
  = fitted cylinder radius / (width / 2); clipped to [0, 4] ([-2, 4] for the rest);
- **normals** (from the organized neighbourhood, :func:`organized_normals`, at a step ``s`` that grows
  with the target's width in pixels, on the cloud averaged over the cluster's pixels of a
  ``(2s+1)^2`` window, which averages the Kinect's depth steps out): ``top_fraction`` (share of
  normals within 26 degrees of ``up``), ``side_fraction`` (within 17 degrees of horizontal),
  ``slanted_fraction`` (between 31 and 69 degrees from ``up``: a ball's surface, where boxes and
  cylinders have none), ``fourfold`` (the 4-fold alignment ``|mean w exp(4 i psi)| / mean w`` of
  the horizontal normal directions ``psi``, ``w`` their horizontal length: 1 for box faces at right
  angles, 0 for a surface turning through half a circle); these, the curvatures and the depth noise
  are statistics over up to 1024 of the cluster's pixels (every k-th in raster order);
- **curvature**: medians of the normal curvature along the horizontal tangent ``t_h = up x n`` and
  along the vertical tangent ``t_v = n x t_h`` (the shape operator from the normals' and points'
  organized differences), times ``width / 2``: about (1, 1) for a ball, (1, 0) for an upright
  cylinder's side, (0, 0) for a box's faces;
- **silhouette** (scale free; :func:`dkpos.vision.region_properties` of the mask): ``rectangularity``
  (area / boundary rectangle), ``flatness`` (its short / long side), ``elongation`` (of the second
  moments), ``azimuth`` (feature V of the paper mode: the longest axis's angle to the principal axis,
  times the elongation), ``circularity`` (area / the disc on the longest axis).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_int, check_same_device, check_shape
from dkpos.geometry.fitting import fit_box, fit_cylinder, fit_sphere, masked_quantile
from dkpos.vision import dilate, erode
from dkpos.vision.shape import region_properties

__all__ = ["RGBD_FEATURE_NAMES", "FEATURE_SETS", "organized_normals", "rgbd_features", "normal_step", "flying_points"]

RGBD_FEATURE_NAMES: tuple[str, ...] = (
    "height",
    "width",
    "depth",
    "sphere_rms",
    "cylinder_rms",
    "box_rms",
    "depth_noise",
    "sphere_radius",
    "sphere_rest",
    "cylinder_radius",
    "top_fraction",
    "side_fraction",
    "slanted_fraction",
    "fourfold",
    "curvature_horizontal",
    "curvature_vertical",
    "rectangularity",
    "flatness",
    "elongation",
    "azimuth",
    "circularity",
)

#: Feature set name -> its feature names (a checkpoint's ``feature_set`` says which one its net reads).
FEATURE_SETS: dict[str, tuple[str, ...]] = {"rgbd": RGBD_FEATURE_NAMES}

_MIN_POINTS = 20  # fewer valid points: no features (a few pixels of depth say nothing of a shape)
_FLYING_RADIUS, _FLYING_TOL, _FLYING_PASSES = 3, 0.04, 3  # flying points: 7x7 median depth, 4% of it, 3 passes
_STAT_PIXELS = 1024  # the normals', curvatures' and noise statistics are taken at up to this many pixels
_TOP_COS, _SIDE_COS = math.cos(math.radians(26.0)), math.sin(math.radians(17.0))
_SLANT_LO, _SLANT_HI = math.cos(math.radians(69.0)), math.cos(math.radians(31.0))


def normal_step(width_px: Tensor) -> Tensor:
    """Per-sample difference step (pixels) for :func:`organized_normals`: ``(B,)`` int64 in [1, 8].

    A tenth of the target's width in pixels (``width_px (B,)``: the short side of its boundary
    rectangle), rounded: one pixel on a far, small target, wider on a near one, so that the Kinect's
    depth noise (millimetres) is small against the step's baseline while the normals and their
    differences (which need two steps on each side) still fit inside a thin object's silhouette.
    """
    return (width_px.to(torch.float64) / 10).round().clamp(1, 8).to(torch.int64)


def _steps(step: int | Tensor, B: int, device) -> Tensor:
    if isinstance(step, Tensor):
        check_shape("step", step, [B], expected=f"({B},)")
        if step.is_floating_point() or step.dtype == torch.bool or (step.numel() and int(step.min()) < 1):
            raise ValueError("step: expected integer steps >= 1")
        return step.to(device=device, dtype=torch.int64)
    return torch.full((B,), check_int("step", step, low=1), dtype=torch.int64, device=device)


class _Pixels:
    """The selected pixels ``(b, v, u)`` of a ``(B,H,W)`` grid and their neighbours at a per-sample step."""

    def __init__(self, sel: Tensor, steps: Tensor):
        self.B, self.H, self.W = sel.shape
        self.sel = sel
        self.b, self.v, self.u = sel.nonzero(as_tuple=True)
        self.s = steps[self.b]

    def at(self, grid: Tensor, ok: Tensor, dv: int, du: int) -> tuple[Tensor, Tensor]:
        """Values of ``grid (B,H,W,...)`` and ``ok (B,H,W)`` at the neighbours ``(v + dv s, u + du s)``."""
        vv, uu = self.v + dv * self.s, self.u + du * self.s
        inside = (vv >= 0) & (vv < self.H) & (uu >= 0) & (uu < self.W)
        vv, uu = vv.clamp(0, self.H - 1), uu.clamp(0, self.W - 1)
        return grid[self.b, vv, uu], ok[self.b, vv, uu] & inside

    def dense(self, values: Tensor, ok: Tensor) -> tuple[Tensor, Tensor]:
        """Per-pixel ``values (K,...)`` and ``ok (K,)`` scattered back onto the grid (0 / False elsewhere)."""
        out = values.new_zeros((self.B, self.H, self.W, *values.shape[1:]))
        out[self.b, self.v, self.u] = torch.where(ok.reshape(-1, *([1] * (values.dim() - 1))), values, 0.0)
        flag = torch.zeros_like(self.sel)
        flag[self.b, self.v, self.u] = ok
        return out, flag


def _normals(px: _Pixels, cloud: Tensor, use: Tensor) -> tuple[Tensor, Tensor]:
    p0, ok0 = cloud[px.b, px.v, px.u], use[px.b, px.v, px.u]
    pr, okr = px.at(cloud, use, 0, 1)
    pl, okl = px.at(cloud, use, 0, -1)
    pd, okd = px.at(cloud, use, 1, 0)
    pu, oku = px.at(cloud, use, -1, 0)
    a, b = pr - pl, pd - pu
    c = torch.linalg.cross(a, b, dim=-1)
    norm2 = (c * c).sum(-1)
    ok = ok0 & okr & okl & okd & oku & (norm2 > 1e-12 * (a * a).sum(-1) * (b * b).sum(-1))
    cn = c / torch.where(ok, norm2, torch.ones_like(norm2)).sqrt()[..., None]
    cn = torch.where(((cn * p0).sum(-1) > 0)[..., None], -cn, cn)
    return torch.where(ok[..., None], cn, torch.zeros_like(cn)), ok


def organized_normals(cloud: Tensor, valid: Tensor, step: int | Tensor = 1) -> tuple[Tensor, Tensor]:
    """Unit surface normals of an organized cloud by central differences, turned towards the camera.

    ``n = normalize((p[v, u+s] - p[v, u-s]) x (p[v+s, u] - p[v-s, u]))``, flipped so that
    ``n . p <= 0`` (the camera is at the origin). Differentiable in ``cloud``; only the pixels of
    ``valid`` are computed (the work follows the cluster, not the frame).

    Args:
        cloud: ``(B,H,W,3)`` camera-frame points (m); NaN where invalid.
        valid: ``(B,H,W)`` bool, the pixels that may be used (e.g. the target's cluster).
        step: the difference step ``s`` in pixels: an int >= 1, or ``(B,)`` integers, one per sample.

    Returns:
        ``(normals (B,H,W,3), ok (B,H,W) bool)``: ``ok`` where the pixel and its four neighbours at
        ``s`` are valid and finite and the two differences span a plane; normals are 0 elsewhere.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    B, H, W, _ = cloud.shape
    check_shape("valid", valid, [B, H, W], expected=f"({B},{H},{W})")
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    check_same_device("cloud", cloud, valid=valid)
    steps = _steps(step, B, cloud.device)
    use = valid & torch.isfinite(cloud).all(-1)
    p = torch.where(use[..., None], cloud, torch.zeros_like(cloud))
    px = _Pixels(use, steps)
    n, ok = _normals(px, p, use)
    return px.dense(n, ok)


def _basis(up: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Unit ``up (B,3)`` and two unit vectors spanning the plane orthogonal to it."""
    u = up / up.norm(dim=-1, keepdim=True)
    ex = torch.tensor([1.0, 0.0, 0.0], dtype=u.dtype, device=u.device).expand_as(u)
    ey = torch.tensor([0.0, 1.0, 0.0], dtype=u.dtype, device=u.device).expand_as(u)
    helper = torch.where(u[:, :1].abs() < 0.9, ex, ey)
    e1 = torch.linalg.cross(u, helper, dim=-1)
    e1 = e1 / e1.norm(dim=-1, keepdim=True)
    return u, e1, torch.linalg.cross(u, e1, dim=-1)


def _curvatures(
    px: _Pixels, p: Tensor, use: Tensor, ng: Tensor, nokg: Tensor, up: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Normal curvatures (1/m) along the horizontal and the vertical tangent at each selected pixel, and where
    they are known (``(K,)`` each).

    The shape operator ``S`` maps a surface step to the normal's change: with the organized
    differences ``dp_u, dp_v`` (points) and ``dn_u, dn_v`` (normals) at the pixel's step, a tangent
    ``t`` is written ``t = alpha dp_u + beta dp_v`` (least squares) and ``S t = alpha dn_u + beta dn_v``,
    so the normal curvature along ``t`` is ``t . S t``. ``ng (B,H,W,3)``, ``nokg (B,H,W)``: the normals
    (:func:`_normals`, scattered onto the grid) wherever ``px``'s pixels and their neighbours need them.

    Returns ``(k_h, k_v, ok, n, n_ok)``, each ``(K,)`` (``n (K,3)``: the normal at each pixel).
    """
    n, n_ok = ng[px.b, px.v, px.u], nokg[px.b, px.v, px.u]
    pr, _ = px.at(p, use, 0, 1)
    pl, _ = px.at(p, use, 0, -1)
    pd, _ = px.at(p, use, 1, 0)
    pu, _ = px.at(p, use, -1, 0)
    nr, okr = px.at(ng, nokg, 0, 1)
    nl, okl = px.at(ng, nokg, 0, -1)
    nd, okd = px.at(ng, nokg, 1, 0)
    nu, oku = px.at(ng, nokg, -1, 0)
    dpu, dpv, dnu, dnv = pr - pl, pd - pu, nr - nl, nd - nu
    ok = n_ok & okr & okl & okd & oku
    uu = up[px.b]
    th = torch.linalg.cross(uu, n, dim=-1)
    th_len = th.norm(dim=-1)
    ok = ok & (th_len > 0.45)  # away from a top face, where the horizontal tangent is not defined
    th = th / th_len.clamp_min(1e-12)[..., None]
    tv = torch.linalg.cross(n, th, dim=-1)
    g11, g12, g22 = (dpu * dpu).sum(-1), (dpu * dpv).sum(-1), (dpv * dpv).sum(-1)
    det = g11 * g22 - g12 * g12
    ok = ok & (det > 1e-6 * g11 * g22)
    det = torch.where(ok, det, torch.ones_like(det))

    def along(t: Tensor) -> Tensor:
        r1, r2 = (dpu * t).sum(-1), (dpv * t).sum(-1)
        alpha, beta = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
        return (t * (alpha[..., None] * dnu + beta[..., None] * dnv)).sum(-1)

    return torch.where(ok, along(th), 0.0), torch.where(ok, along(tv), 0.0), ok, n, n_ok


def _per_sample_mean(x: Tensor, w: Tensor, b: Tensor, B: int) -> Tensor:
    """Weighted mean of ``x (K,)`` per sample ``b (K,)``; 0 where a sample's weights sum to 0."""
    sw = torch.zeros(B, dtype=x.dtype, device=x.device).index_add_(0, b, w)
    sx = torch.zeros(B, dtype=x.dtype, device=x.device).index_add_(0, b, x * w)
    return torch.where(sw > 0, sx / sw.clamp_min(1e-30), torch.zeros_like(sw))


def _per_sample_median(x: Tensor, ok: Tensor, b: Tensor, B: int) -> Tensor:
    """Median of ``x (K,)`` over the ``ok`` entries of each sample (``b (K,)`` sorted); 0 where none."""
    packed, valid = _pack(x[ok], b[ok], B)
    return masked_quantile(packed, valid, 0.5).nan_to_num(0.0)


def _smooth(p: Tensor, sel: Tensor, steps: Tensor, where: Tensor) -> Tensor:
    """The cloud ``p (B,H,W,3)`` averaged over the selected pixels of a ``(2s+1)^2`` window (``s`` per sample)
    at the pixels ``where (B,H,W)`` (elsewhere ``p`` as it is).

    Box sums from an integral image (float64: the sums of many coordinates must keep their millimetres),
    so the cost does not grow with the window.
    """
    B, H, W, _ = p.shape
    x = torch.cat([p * sel[..., None], sel[..., None].to(p.dtype)], -1).to(torch.float64)  # (B,H,W,4)
    ii = torch.nn.functional.pad(x.cumsum(1).cumsum(2), (0, 0, 1, 0, 1, 0))  # (B,H+1,W+1,4)
    b, v, u = where.nonzero(as_tuple=True)
    r = steps[b]
    v0, v1 = (v - r).clamp(0, H), (v + r + 1).clamp(0, H)
    u0, u1 = (u - r).clamp(0, W), (u + r + 1).clamp(0, W)
    box = ii[b, v1, u1] - ii[b, v0, u1] - ii[b, v1, u0] + ii[b, v0, u0]
    out = p.clone()
    out[b, v, u] = (box[:, :3] / box[:, 3:].clamp_min(0.5)).to(p.dtype)
    return out


def _sample(sel: Tensor, max_pixels: int) -> Tensor:
    """Every k-th selected pixel in raster order (``k`` per sample, so that at most ``max_pixels`` remain)."""
    B = sel.shape[0]
    flat = sel.reshape(B, -1)
    k = (flat.sum(1) + max_pixels - 1).div(max_pixels, rounding_mode="floor").clamp_min(1)
    rank = flat.cumsum(1) - 1
    return (flat & (rank % k[:, None] == 0)).reshape(sel.shape)


def _neighbourhood(px: _Pixels, sel: Tensor) -> Tensor:
    """The selected pixels among ``px``'s pixels and their four neighbours at the step: where normals are needed."""
    need = torch.zeros_like(sel)
    need[px.b, px.v, px.u] = True
    for dv, du in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        vv = (px.v + dv * px.s).clamp(0, px.H - 1)
        uu = (px.u + du * px.s).clamp(0, px.W - 1)
        need[px.b, vv, uu] = True
    return need & sel


def _pack(values: Tensor, b: Tensor, B: int) -> tuple[Tensor, Tensor]:
    """Per-pixel ``values (K,...)`` of samples ``b (K,)`` (sorted) packed into ``(B,N,...)`` with ``valid (B,N)``."""
    counts = torch.bincount(b, minlength=B)
    n = max(int(counts.max()) if b.numel() else 0, 1)
    start = torch.cumsum(counts, 0) - counts
    slot = torch.arange(b.numel(), device=b.device) - start[b]
    out = values.new_zeros((B, n, *values.shape[1:]))
    valid = torch.zeros(B, n, dtype=torch.bool, device=b.device)
    out[b, slot], valid[b, slot] = values, True
    return out, valid


def _subsample(points: Tensor, valid: Tensor, max_points: int) -> tuple[Tensor, Tensor]:
    """Every k-th point of packed ``points (B,N,3)`` (``k`` per sample, so that at most ``max_points``
    remain), packed again."""
    count = valid.sum(1)
    k = (count + max_points - 1).div(max_points, rounding_mode="floor").clamp_min(1)
    idx = torch.arange(points.shape[1], device=points.device)
    keep = valid & (idx[None] % k[:, None] == 0)
    n = max(int(keep.sum(1).max()) if points.shape[0] else 0, 1)
    order = torch.sort((~keep).to(torch.uint8), dim=1, stable=True).indices[:, :n]
    kept = torch.gather(keep, 1, order)
    pts = torch.gather(points, 1, order[..., None].expand(-1, -1, 3))
    return torch.where(kept[..., None], pts, torch.zeros_like(pts)), kept


def _crop(cloud: Tensor, mask: Tensor, margin: int) -> tuple[Tensor, Tensor]:
    """Each sample's cloud and mask cut to its own mask's bounding box plus ``margin`` pixels, in windows of
    the largest box's size (the mask False, the cloud NaN past a sample's box): the work follows the
    clusters, wherever in their frames they are."""
    B, H, W = mask.shape
    rows, cols = mask.any(-1), mask.any(-2)  # (B,H), (B,W)
    if not bool(rows.any()):
        return cloud[:, :1, :1], mask[:, :1, :1]
    ir, ic = torch.arange(H, device=mask.device), torch.arange(W, device=mask.device)
    r0 = torch.where(rows, ir, H).amin(1).clamp(max=H - 1) - margin
    r1 = torch.where(rows, ir, -1).amax(1).clamp(min=0) + margin
    c0 = torch.where(cols, ic, W).amin(1).clamp(max=W - 1) - margin
    c1 = torch.where(cols, ic, -1).amax(1).clamp(min=0) + margin
    hc, wc = int((r1 - r0).amax()) + 1, int((c1 - c0).amax()) + 1
    vv = r0[:, None] + torch.arange(hc, device=mask.device)[None]  # (B,hc)
    uu = c0[:, None] + torch.arange(wc, device=mask.device)[None]  # (B,wc)
    inside = ((vv >= 0) & (vv < H) & (vv <= r1[:, None]))[:, :, None] & ((uu >= 0) & (uu < W) & (uu <= c1[:, None]))[
        :, None
    ]
    bi = torch.arange(B, device=mask.device)[:, None, None]
    vi, ui = vv.clamp(0, H - 1)[:, :, None], uu.clamp(0, W - 1)[:, None, :]
    m = mask[bi, vi, ui] & inside
    c = torch.where(inside[..., None], cloud[bi, vi, ui], torch.full_like(cloud[:1, :1, :1], math.nan))
    return c, m


def _local_median_ok(z: Tensor, sel: Tensor, radius: int, tol: float) -> Tensor:
    """``(B,H,W)`` bool: the ``sel`` pixels whose depth ``z (B,H,W)`` lies within ``tol`` times the median depth
    of the ``sel`` pixels of their ``(2 radius + 1)^2`` window (themselves included); False elsewhere.

    Certified shortcut: where every ``sel`` depth of the window lies within ``a z`` of the pixel's own ``z``,
    ``a = tol / (1 + tol)``, so does the median ``m``, and ``|z - m| <= a z <= tol m``: the pixel passes without
    its median (``a`` is taken 1% smaller, so that rounding cannot move a pixel across the bound). Only the
    others (near depth edges) gather their window and take the median.
    """
    k = 2 * radius + 1  # the window's extremes over the sel pixels: grey erosion / dilation of the masked depth
    lo = erode(torch.where(sel, z, torch.full_like(z, math.inf))[:, None], k)[:, 0]
    hi = dilate(torch.where(sel, z, torch.full_like(z, -math.inf))[:, None], k)[:, 0]
    a = 0.99 * tol / (1 + tol)
    sure = sel & (hi <= z * (1 + a)) & (lo >= z * (1 - a))
    out = sure.clone()
    b, v, u = (sel & ~sure).nonzero(as_tuple=True)
    if b.numel() == 0:
        return out
    zz = torch.where(sel, z, torch.full_like(z, math.nan))
    pad = torch.nn.functional.pad(zz, (radius, radius, radius, radius), value=math.nan)
    dv = torch.arange(k, device=z.device).repeat_interleave(k)
    du = torch.arange(k, device=z.device).repeat(k)
    win = pad[b[:, None], v[:, None] + dv[None], u[:, None] + du[None]]  # (K, k*k): only the selected pixels
    med = torch.nanmedian(win, dim=-1).values
    out[b, v, u] = (z[b, v, u] - med).abs() <= tol * med
    return out


def flying_points(cloud: Tensor, valid: Tensor, passes: int = _FLYING_PASSES) -> Tensor:
    """The ``valid`` pixels of an organized cloud that read another surface's depth: ``(B,H,W)`` bool.

    At a depth edge the Kinect's correlation window lets the nearer surface win, so a band of 1-3 pixels of
    a target next to a nearer occluder (and the mixed pixels beyond it) reads the occluder's depth, tens of
    centimetres off the target's surface; a cluster taken from a mask keeps them, and a single one of them
    moves an extreme, a fit or an RMS residual far more than the sensor's noise does. A pixel is flying
    where its depth is farther than 4% of the median depth (the lower middle value of an even count) of the
    remaining valid pixels of its 7x7 window
    from that median (a surface's own depth changes by well under 4% over 3 pixels, short of grazing,
    where the readings are lost; an occluder is at least 15% nearer, a mixed pixel half that); ``passes``
    times, each on what the last left (a clump of flying points can hold its own median once).

    Args:
        cloud: ``(B,H,W,3)`` camera-frame points (m); NaN where there is no reading.
        valid: ``(B,H,W)`` bool, the cluster's pixels.
        passes: int >= 1.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    B, H, W, _ = cloud.shape
    check_shape("valid", valid, [B, H, W], expected=f"({B},{H},{W})")
    passes = check_int("passes", passes, low=1)
    keep = valid & torch.isfinite(cloud).all(-1)
    z = torch.where(keep, cloud[..., 2], torch.zeros_like(cloud[..., 2]))
    for _ in range(passes):
        keep = keep & _local_median_ok(z, keep, _FLYING_RADIUS, _FLYING_TOL)
    return valid & torch.isfinite(cloud).all(-1) & ~keep


def _check_plane(up: Tensor, support: Tensor | None, B: int, ref: Tensor) -> tuple[Tensor, Tensor]:
    check_same_device("cloud", ref, up=up)
    up = up.to(ref.dtype)
    if up.shape == (3,):
        up = up.expand(B, 3)
    check_shape("up", up, [B, 3], expected=f"(3,) or ({B},3)")
    check_finite("up", up)
    if bool((up.norm(dim=-1) == 0).any()):
        raise ValueError("up: expected a non-zero direction, got (0, 0, 0)")
    if support is None:
        support = ref.new_full((B,), math.nan)
    else:
        check_same_device("cloud", ref, support=support)
        support = support.to(ref.dtype)
        check_shape("support", support, [B], expected=f"({B},)")
    return up, support


@torch.no_grad()
def rgbd_features(
    cloud: Tensor,
    mask: Tensor,
    up: Tensor,
    support: Tensor | None = None,
    max_points: int = 256,
    dtype: torch.dtype | None = None,
) -> tuple[Tensor, Tensor]:
    """The default recognizer's features (:data:`RGBD_FEATURE_NAMES`) of each target cluster.

    Args:
        cloud: ``(B,H,W,3)`` organized camera-frame cloud (m), NaN where there is no reading; a crop
            of a frame works as well as the frame (only the masked pixels and their neighbours are read).
        mask: ``(B,1,H,W)`` bool, the target's cluster (its pixels without a reading and its flying points,
            :func:`flying_points`, are skipped by the depth features).
        up: ``(3,)`` or ``(B,3)`` the support plane's normal in the camera frame (pointing up, away
            from the table; need not be unit length).
        support: ``(B,)`` the plane's height along the unit ``up`` (m; the plane is ``up . p = support``);
            None or NaN: the lowest point of the cluster (1st percentile of the heights).
        max_points: at most this many points (every k-th in raster order) enter the primitive fits (a
            few hundred pin a residual down well; the box fit's cost grows with them).
        dtype: the floating dtype the features are computed in (default: the cloud's). The clusters are cut
            out of the cloud first and converted after, so a float32 frame gives the features of its float64
            conversion without converting the whole frame.

    Returns:
        ``(features (B,21), valid (B,))``: the features in ``dtype``; ``valid`` False (features 0) where the
        cluster has fewer than 20 points with a reading.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    B, H, W, _ = cloud.shape
    check_shape("mask", mask, [B, 1, H, W], expected=f"({B},1,{H},{W})")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask: expected a bool mask, got {mask.dtype}")
    check_same_device("cloud", cloud, mask=mask)
    max_points = check_int("max_points", max_points, low=8)
    dt = cloud.dtype if dtype is None else dtype
    if not dt.is_floating_point:
        raise TypeError(f"dtype: expected a floating dtype, got {dt}")
    cloud, m = _crop(cloud, mask[:, 0], 1)
    cloud = cloud.to(dt)
    up, support = _check_plane(up, support, B, cloud)
    props = region_properties(m[:, None], largest=False)
    steps = normal_step(torch.minimum(props.rect_length, props.rect_width))
    sel = m & torch.isfinite(cloud).all(-1)
    sel = sel & ~flying_points(cloud, sel)  # every depth feature reads the cluster less its flying points
    p = torch.where(sel[..., None], cloud, torch.zeros_like(cloud))
    px = _Pixels(sel, steps)
    packed, selv = _pack(p[px.b, px.v, px.u], px.b, B)  # (B,K,3): the cluster's points, sample by sample
    count = selv.sum(1)
    valid = count >= _MIN_POINTS
    u, e1, e2 = _basis(up)
    h_raw = (packed * u[:, None]).sum(-1)
    lowest = masked_quantile(h_raw, selv, 0.01)
    support = torch.where(torch.isfinite(support), support, lowest)
    height = masked_quantile(h_raw - support[:, None], selv, 0.99)
    # footprint: principal axes of the points projected on the plane
    x, y = (packed * e1[:, None]).sum(-1), (packed * e2[:, None]).sum(-1)
    w = selv.to(dt)
    nw = w.sum(1).clamp_min(1)
    mx, my = (x * w).sum(1) / nw, (y * w).sum(1) / nw
    cxx = (((x - mx[:, None]) ** 2) * w).sum(1) / nw
    cyy = (((y - my[:, None]) ** 2) * w).sum(1) / nw
    cxy = ((x - mx[:, None]) * (y - my[:, None]) * w).sum(1) / nw
    phi = 0.5 * torch.atan2(2 * cxy, cxx - cyy)
    along = x * torch.cos(phi)[:, None] + y * torch.sin(phi)[:, None]
    across = -x * torch.sin(phi)[:, None] + y * torch.cos(phi)[:, None]

    def extent(v: Tensor) -> Tensor:
        return masked_quantile(v, selv, 0.98) - masked_quantile(v, selv, 0.02)

    ea, eb = extent(along), extent(across)
    width, depth = torch.maximum(ea, eb), torch.minimum(ea, eb)
    size = (0.5 * torch.maximum(height, width)).clamp_min(0.005)
    half_w = (0.5 * width).clamp_min(0.0025)

    pts, pv = _subsample(packed, selv, max_points)
    pv = pv & valid[:, None]
    sph = fit_sphere(pts, pv)
    cyl = fit_cylinder(pts, pv, u, support=support)
    # the box fit tries footprint yaws on a grid laid from its plane basis; turning the points about `up` so
    # that their footprint's principal axis lies on that basis anchors the grid to the object instead
    ct, st = torch.cos(-phi)[:, None, None], torch.sin(-phi)[:, None, None]
    uu = u[:, None]
    along_up = (pts * uu).sum(-1, keepdim=True) * uu
    turned = pts * ct + torch.linalg.cross(uu.expand_as(pts), pts, dim=-1) * st + along_up * (1 - ct)
    box = fit_box(turned, pv, u, n_angles=90, support=support)  # yaw to 1 degree from the principal axis

    def rel(rms: Tensor, ok: Tensor) -> Tensor:
        return torch.where(ok & torch.isfinite(rms), (rms / size).clamp(0, 1), torch.ones_like(rms))

    sph_rms, cyl_rms, box_rms = rel(sph["rms"], sph["ok"]), rel(cyl["rms"], cyl["ok"]), rel(box["rms"], box["ok"])
    r_s = torch.where(sph["ok"], sph["radius"], torch.full_like(size, math.inf))
    sph_radius = (r_s / size).nan_to_num(4.0).clamp(0, 4)
    rest = ((sph["center"] * u).sum(-1) - support) / r_s.clamp_min(1e-6)
    sph_rest = torch.where(sph["ok"], rest, torch.full_like(rest, 4.0)).nan_to_num(4.0).clamp(-2, 4)
    r_c = torch.where(cyl["ok"], cyl["radius"], torch.full_like(size, math.inf))
    cyl_radius = (r_c / half_w).nan_to_num(4.0).clamp(0, 4)

    # normals and curvatures at up to _STAT_PIXELS of the cluster's pixels (their statistics do not need all),
    # each sample at its own step, on the cloud smoothed over the cluster (a box filter of the step's radius:
    # the Kinect's depth steps average out)
    pxs = _Pixels(_sample(sel, _STAT_PIXELS), steps)
    pxn = _Pixels(_neighbourhood(pxs, sel), steps)
    ps = _smooth(p, sel, steps, _neighbourhood(pxn, sel))
    ng, nokg = pxn.dense(*_normals(pxn, ps, sel))
    kh, kv, kok, nrm, nok = _curvatures(pxs, ps, sel, ng, nokg, u)
    b = pxs.b
    c = (nrm * u[b]).sum(-1)
    wn = nok.to(dt)
    hx, hy = (nrm * e1[b]).sum(-1), (nrm * e2[b]).sum(-1)
    psi = torch.atan2(hy, hx)
    hw = (hx * hx + hy * hy) * (c.abs() < 0.5) * wn
    four = torch.hypot(_per_sample_mean(torch.cos(4 * psi), hw, b, B), _per_sample_mean(torch.sin(4 * psi), hw, b, B))
    top = _per_sample_mean((c > _TOP_COS).to(dt), wn, b, B)
    side = _per_sample_mean((c.abs() < _SIDE_COS).to(dt), wn, b, B)
    slant = _per_sample_mean(((c > _SLANT_LO) & (c < _SLANT_HI)).to(dt), wn, b, B)
    kh_med = _per_sample_median(kh, kok, b, B) * half_w
    kv_med = _per_sample_median(kv, kok, b, B) * half_w
    # the depth noise: mean |second difference| of neighbouring points along a row (quantisation and noise
    # of the sensor at the target's range), against which the fit residuals are read
    one = _Pixels(pxs.sel, torch.ones_like(steps))
    pr, okr = one.at(p, sel, 0, 1)
    pl, okl = one.at(p, sel, 0, -1)
    d2 = (pr - 2 * p[one.b, one.v, one.u] + pl).norm(dim=-1)
    noise = (_per_sample_mean(d2, (okr & okl).to(dt), one.b, B) / size).clamp(0, 1)

    area = props.area.to(dt)
    rect = (props.rect_length * props.rect_width).to(dt)
    rectangularity = torch.where(rect > 0, area / rect.clamp_min(1e-30), torch.zeros_like(area)).clamp(0, 1)
    diam = props.longest_axis.to(dt) + 1.0
    circularity = (4 * area / (math.pi * diam * diam)).clamp(0, 1.5)
    feats = torch.stack(
        [
            height,
            width,
            depth,
            sph_rms,
            cyl_rms,
            box_rms,
            noise,
            sph_radius,
            sph_rest,
            cyl_radius,
            top,
            side,
            slant,
            four,
            kh_med.clamp(-4, 4),
            kv_med.clamp(-4, 4),
            rectangularity,
            props.rectangle_flatness.to(dt),
            props.elongation.to(dt),
            props.azimuth.to(dt),
            circularity,
        ],
        -1,
    )
    feats = torch.where(valid[:, None] & torch.isfinite(feats), feats, torch.zeros_like(feats))
    return feats, valid
