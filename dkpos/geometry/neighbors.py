"""Exact k-nearest-neighbour search on point clouds, batched, without O(N^2) memory.

:func:`knn` and :func:`knn_self` search unorganized ``(B,N,3)`` clouds through a uniform grid
whose cell grows until each answer is proven exact, with a bounding-box index for isolated points
(:mod:`~dkpos.geometry._knn_engines`); memory stays linear in N (``chunk_elements``), and returned
distances are exact to rounding (0 for duplicates).

Organized clouds (one point per pixel, a Kinect frame) have a faster exact route,
:func:`organized_knn_sum`: the k nearest are searched among the points of an image window with
dense tensor operations, and each pixel's answer is certified by a lower bound, from the data
alone, on the distance to every point outside the window (:mod:`~dkpos.geometry._organized`); the
few pixels it does not certify go to larger windows and to the bounding-box index.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_same_device, check_same_dtype, check_shape
from dkpos.geometry._knn_engines import _Blocks, _Grid, _initial_cell_size, _search, _segment_minmax
from dkpos.geometry._organized import _padded_planes, _RayBounds, _window_brute_force, _window_pass

__all__ = ["knn", "knn_self", "organized_knn_sum"]


def _check_cloud(name: str, points: Tensor, valid: Tensor | None) -> Tensor:
    check_shape(name, points, ["B", "N", 3], expected="(B,N,3)")
    check_floating(name, points)
    if valid is None:
        return torch.isfinite(points).all(-1)
    check_shape(f"{name}_valid", valid, [points.shape[0], points.shape[1]], expected="(B,N)")
    if valid.dtype != torch.bool:
        raise TypeError(f"{name}_valid: expected a bool mask, got {valid.dtype}")
    check_same_device(name, points, **{f"{name}_valid": valid})
    return valid & torch.isfinite(points).all(-1)


def knn(
    query: Tensor,
    points: Tensor,
    k: int,
    query_valid: Tensor | None = None,
    valid: Tensor | None = None,
    *,
    exclude_self: bool = False,
    self_index: Tensor | None = None,
    max_radius: float | None = None,
    cell_size: Tensor | float | None = None,
    radius_hint: Tensor | None = None,
    chunk_elements: int = 1 << 21,
) -> tuple[Tensor, Tensor]:
    """The ``k`` nearest reference points of each query point, exact.

    Args:
        query: ``(B,Q,3)`` query points (m).
        points: ``(B,N,3)`` reference points (m), searched per sample.
        k: neighbours wanted, ``>= 1``.
        query_valid, valid: ``(B,Q)`` / ``(B,N)`` bool masks (default: the
            finite points). Invalid queries get no neighbours; invalid
            references are never returned.
        exclude_self: ``query`` is ``points``: skip each point itself (PCL's
            convention: the m neighbours of a point exclude it).
        self_index: ``(B,Q)`` int64, the index into ``points`` each query must
            not return (-1: none), for queries that are a subset of the points.
        max_radius: if given, only neighbours within this distance (m) are
            returned; the search stops growing there (cheap for far queries).
        cell_size: starting grid cell (m), scalar or ``(B,)``; default from
            the density of each sample.
        radius_hint: ``(B,Q)`` an upper bound (m) on each query's k-th
            distance if known (``inf`` if not): the search then starts at a
            cell that covers it and succeeds in one pass.
        chunk_elements: bound on the distances held in memory at once.

    Returns:
        ``dist`` ``(B,Q,k)`` ascending Euclidean distances (``inf`` where
        fewer than k neighbours exist) and ``idx`` ``(B,Q,k)`` int64 indices
        into ``points`` (``-1`` there). The search is not differentiated
        (recompute distances from ``idx`` for gradients).
    """
    qvalid = _check_cloud("query", query, query_valid)
    rvalid = _check_cloud("points", points, valid)
    if query.shape[0] != points.shape[0]:
        raise ValueError(f"points: expected batch {query.shape[0]} like query, got {points.shape[0]}")
    check_same_device("query", query, points=points)
    check_same_dtype("query", query, points=points)
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k: expected an int >= 1, got {k!r}")
    if max_radius is not None and not (max_radius > 0 and math.isfinite(max_radius)):
        raise ValueError(f"max_radius: expected a positive finite distance, got {max_radius!r}")
    B, Q, _ = query.shape
    N = points.shape[1]
    if exclude_self:
        if query.shape != points.shape:
            raise ValueError("exclude_self: needs query and points to be the same cloud")
        if self_index is not None:
            raise ValueError("self_index: give either exclude_self or self_index")
        self_index = torch.arange(N, device=points.device).expand(B, N)
    if self_index is not None:
        check_shape("self_index", self_index, [B, Q], expected=f"({B},{Q})")
    if radius_hint is not None:
        check_shape("radius_hint", radius_hint, [B, Q], expected=f"({B},{Q})")
        if radius_hint.is_floating_point() and bool(torch.isnan(radius_hint).any()):
            raise ValueError("radius_hint: expected upper bounds (inf where unknown), got NaN")
    with torch.no_grad():
        return _knn(
            query.detach(),
            points.detach(),
            k,
            qvalid,
            rvalid,
            self_index,
            max_radius,
            cell_size,
            radius_hint,
            chunk_elements,
        )


def _knn(query, points, k, qvalid, rvalid, self_index, max_radius, cell_size, radius_hint, chunk_elements):
    B, Q, _ = query.shape
    N = points.shape[1]
    device, dtype = points.device, points.dtype
    out_d2 = torch.full((B * Q, k), math.inf, dtype=dtype, device=device)
    out_idx = torch.full((B * Q, k), -1, dtype=torch.int64, device=device)
    r_flat = rvalid.reshape(-1).nonzero().squeeze(1)  # global ref ids b*N+i
    q_flat = qvalid.reshape(-1).nonzero().squeeze(1)
    if q_flat.numel() == 0 or r_flat.numel() == 0:  # nothing to search for, or nothing to find
        return out_d2.view(B, Q, k), out_idx.view(B, Q, k)
    r_b = torch.div(r_flat, N, rounding_mode="floor")
    q_b = torch.div(q_flat, Q, rounding_mode="floor")
    r_xyz = points.reshape(-1, 3)[r_flat]
    q_xyz = query.reshape(-1, 3)[q_flat]
    n_ref = torch.bincount(r_b, minlength=B)
    if self_index is not None:
        si = self_index.reshape(-1)[q_flat]
        q_self = torch.where(si >= 0, q_b * N + si, torch.full_like(si, -1))  # global ref id to skip
    else:
        q_self = None
    hint = None if radius_hint is None else radius_hint.reshape(-1)[q_flat].to(dtype)

    # Bounding box of each sample over queries and references together (empty samples: the origin).
    lo, hi = _segment_minmax(torch.cat([r_xyz, q_xyz]), torch.cat([r_b, q_b]), B, 0.0)
    ext3 = hi - lo
    extent = ext3.amax(-1).clamp_min(torch.finfo(dtype).tiny * 1e6)
    # Cells per axis are capped (2^16) so that the flat keys never overflow.
    h_min = extent / 65536.0
    if cell_size is not None:
        h0 = torch.as_tensor(cell_size, dtype=dtype, device=device).expand(B).clone()
        if not bool((h0 > 0).all()):
            raise ValueError("cell_size: expected positive values")
    elif hint is not None and bool(torch.isfinite(hint).any()):
        fh = torch.where(torch.isfinite(hint), hint, torch.full_like(hint, math.inf))
        h0 = torch.full((B,), math.inf, dtype=dtype, device=device).scatter_reduce(0, q_b, fh, "amin")
        h0 = torch.where(torch.isfinite(h0), h0, extent)
    else:
        h0 = _initial_cell_size(r_xyz, r_b, lo, ext3, extent, n_ref, k, B)
    if max_radius is not None:
        h0 = torch.minimum(h0, torch.full_like(h0, max_radius))
    h0 = torch.maximum(h0, h_min)
    # Each query has a level j: it is searched in the grid of side h0 * 2^j. A failed query moves to
    # the level whose cell covers its best k-th distance so far, which then succeeds.
    level = torch.zeros(q_flat.numel(), dtype=torch.int64, device=device)
    if hint is not None:
        need = torch.ceil(torch.log2((hint / h0[q_b]).clamp_min(1.0)))
        level = torch.where(torch.isfinite(need), need, torch.zeros_like(need)).to(torch.int64)
    pending = torch.ones(q_flat.numel(), dtype=torch.bool, device=device)
    start_level = level.clone()
    hard = torch.zeros(q_flat.numel(), dtype=torch.bool, device=device)
    j = int(level.min())
    while bool(pending.any()):
        sel = (pending & (level == j)).nonzero().squeeze(1)
        if sel.numel() == 0:
            j += 1
            continue
        h = h0 * (2.0**j)
        dims = torch.floor(ext3 / h[:, None]).to(torch.int64) + 1
        grid = _Grid(r_xyz, r_b, lo, h, dims)
        grid.gid_sorted = r_flat[grid.order]
        res_d2, res_idx, ok = _search(
            grid, q_xyz[sel], q_b[sel], None if q_self is None else q_self[sel], r_flat, n_ref, k, chunk_elements
        )
        if max_radius is not None:
            ok = ok | (h[q_b[sel]] >= max_radius)
        done = sel[ok]
        out_d2[q_flat[done]] = res_d2[ok]
        out_idx[q_flat[done]] = res_idx[ok]
        pending[done] = False
        fail = sel[~ok]
        if fail.numel():
            kth = res_d2[~ok, -1].sqrt()
            need = torch.ceil(torch.log2((kth / h0[q_b[fail]]).clamp_min(1.0)))
            # fewer than k candidates: grow the cell 4x (16x the candidates on a surface)
            need = torch.where(torch.isfinite(need), need, torch.full_like(need, j + 2.0)).to(torch.int64)
            need = torch.maximum(need, torch.full_like(need, j + 1))
            level[fail] = need
            if max_radius is None:
                # far from the rest (the cell must grow 4x or more): the block index is cheaper
                far = need - start_level[fail] >= 2
                hard[fail[far]] = True
                pending[fail[far]] = False
        j += 1
    if bool(hard.any()):
        blocks = _Blocks(r_xyz, r_b, r_flat, lo, extent, B)
        hq = hard.nonzero().squeeze(1)
        d2h, idh = blocks.search_tree(q_xyz[hq], q_b[hq], None if q_self is None else q_self[hq], k, chunk_elements)
        out_d2[q_flat[hq]] = d2h
        out_idx[q_flat[hq]] = idh
    dist = out_d2.sqrt()
    if max_radius is not None:
        far = dist > max_radius
        dist = dist.masked_fill(far, math.inf)
        out_idx = out_idx.masked_fill(far, -1)
    idx = torch.where(out_idx >= 0, out_idx - torch.div(out_idx, N, rounding_mode="floor") * N, out_idx)
    return dist.view(B, Q, k), idx.view(B, Q, k)


def knn_self(points: Tensor, k: int, valid: Tensor | None = None, **kwargs) -> tuple[Tensor, Tensor]:
    """kNN of every point of ``points`` ``(B,N,3)`` among the others (itself excluded).

    See :func:`knn`; returns ``dist`` ``(B,N,k)`` and ``idx`` ``(B,N,k)``.
    """
    _check_cloud("points", points, valid)
    return knn(points, points, k, valid, valid, exclude_self=True, **kwargs)


def organized_knn_sum(
    cloud: Tensor,
    k: int,
    window: int | None = None,
    *,
    depth: int = 16,
    band_elements: int | None = None,
    chunk_elements: int = 1 << 21,
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact sum of the distances from each point of an organized cloud to its k nearest other points.

    The k nearest neighbours (in 3-D, among all the points of the sample, itself excluded) of a pixel's
    point usually project near it. So the search runs first over the ``window x window`` image square,
    as dense, batched tensor operations, and each pixel's result is *certified* before it is used:

    1. the k-th smallest window distance ``t`` is found and checked exactly (``#{d < t} < k`` and
       ``#{d > t} <= n - k`` over the window's ``n`` distances), and the sum of the k smallest is read
       from the concave function ``F(t) = sum_i min(d_i, t) - (n - k) t``, which ``t`` maximizes;
    2. every point outside the window (``window // 2 + 1`` or more rows or columns away) is farther
       than a lower bound ``g`` taken from the data alone (the point lies outside the half-spaces that
       hold those pixels' rays: see :class:`_RayBounds`; no camera model, needs ``z > 0``); ``t <= g``
       proves the window's k nearest are the true k nearest.

    Pixels that fail (depth edges, grazing surfaces, isolated "flying" pixels) are searched again in
    image squares grown until the same bound covers their known upper bound on the k-th distance, and
    the rest (isolated points whose neighbours are far in the image too) by :func:`knn` over the whole
    sample. The result is the exact kNN sum (float round-off aside) whatever the cloud; the speed
    comes from clouds where most neighbours are image neighbours (Kinect frames).

    Args:
        cloud: ``(B,H,W,3)`` organized points (m), NaN where invalid.
        k: neighbours, ``>= 1`` (the point itself excluded: PCL's ``setMeanK``).
        window: odd side of the first image square (default: the smallest with at least ``3k``
            other pixels, 9 for ``k = 25``).
        depth: largest-values tracked by the streaming guess of the k-th window distance.
        band_elements: pixels per band of rows (default ``2^14``: a band's distance maps stay in
            cache, and the per-pixel streaming operations stay below torch's parallel grain, so
            that only the large per-band operations use threads).
        chunk_elements: bound on the distances held at once in the fallback searches.

    Returns:
        ``sum`` ``(B,H,W)``: the sum of the distances to the ``count`` nearest other points, ``count``
        ``(B,H,W)`` int64: ``min(k, valid points of the sample - 1)`` (0 for invalid pixels), and
        ``kth`` ``(B,H,W)``: the k-th distance where all k exist (an upper bound on it where certified
        by the window with ties at the k-th, exact otherwise; ``inf`` where fewer). Not differentiated.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k: expected an int >= 1, got {k!r}")
    if window is None:
        window = 3
        while window * window - 1 < 3 * k:
            window += 2
    if not isinstance(window, int) or isinstance(window, bool) or window < 3 or window % 2 == 0:
        raise ValueError(f"window: expected an odd int >= 3, got {window!r}")
    if window * window - 1 < k:
        raise ValueError(f"window: a {window}x{window} square holds fewer than k = {k} other pixels")
    if not isinstance(depth, int) or depth < 1:
        raise ValueError(f"depth: expected an int >= 1, got {depth!r}")
    with torch.no_grad():
        return _organized_knn_sum(cloud.detach(), k, window, depth, band_elements, chunk_elements)


def _organized_knn_sum(cloud, k, window, depth, band_elements, chunk_elements, max_window_pixels=4096):
    B, H, W, _ = cloud.shape
    dev = cloud.device
    R = window // 2
    planes, valid, far = _padded_planes(cloud, R)
    if band_elements is None:
        band_elements = 1 << 14
    rows = max(1, band_elements // max(B * W, 1))
    t, total, ok, ub = _window_pass(planes, far, H, W, R, k, window, depth, rows)
    del planes
    n_valid = valid.flatten(1).sum(1)  # (B,)
    count = torch.minimum(n_valid - 1, torch.full_like(n_valid, k)).clamp_min(0)
    count = torch.where(valid, count[:, None, None], torch.zeros_like(count)[:, None, None])
    kth = torch.where(count == k, t, torch.full_like(t, math.inf))
    total = torch.where(valid, total, torch.full_like(total, math.nan))
    flat_valid = valid.reshape(-1)
    todo = flat_valid.clone()
    if not bool(todo.any()):
        return total, count, kth
    bounds = _RayBounds(cloud, valid)
    pix = torch.arange(B * H * W, device=dev)
    b_all = torch.div(pix, H * W, rounding_mode="floor")
    rc = pix - b_all * (H * W)
    r_all = torch.div(rc, W, rounding_mode="floor")
    c_all = rc - r_all * W
    flat = cloud.reshape(-1, 3)
    flat_p = flat.t().contiguous()
    # 1) certify the window results
    g = bounds.radius(flat.nan_to_num(0.0), b_all, r_all, c_all, R + 1)
    todo &= ~(ok.reshape(-1) & (t.reshape(-1) <= g))
    # 2) grown image squares: the smallest M (growing) whose bound covers the known upper bound
    rest = todo.nonzero().squeeze(1)
    if rest.numel():
        t_f = t.reshape(-1)[rest]
        U = torch.where(ok.reshape(-1)[rest], t_f, ub.reshape(-1)[rest])  # upper bounds on the k-th distance
        lost = (~torch.isfinite(U)).nonzero().squeeze(1)
        if lost.numel():  # a missing point among the first k: the window's exact k-th instead
            p = rest[lost]
            U[lost] = _window_brute_force(flat_p, b_all[p], r_all[p], c_all[p], R, H, W, k, chunk_elements)[2]
        level_M = torch.full_like(rest, -1)
        M = R
        while (2 * M + 1) ** 2 <= max_window_pixels:
            open_ = (level_M < 0) & torch.isfinite(U)
            if not bool(open_.any()):
                break
            sel = open_.nonzero().squeeze(1)
            p = rest[sel]
            gm = bounds.radius(flat[p], b_all[p], r_all[p], c_all[p], M + 1)
            level_M[sel[U[sel] <= gm]] = M
            M = max(M + 1, (7 * M) // 5)  # windows grow by about 2x in area
        sums = total.reshape(-1)
        kths = kth.reshape(-1)
        for M in sorted(set(level_M.tolist()) - {-1}):
            p = rest[level_M == M]
            s_m, n_m, t_m = _window_brute_force(flat_p, b_all[p], r_all[p], c_all[p], M, H, W, k, chunk_elements)
            sums[p] = s_m
            kths[p] = t_m
            todo[p] = False
    # 3) the rest (isolated points: their neighbours are far in the image too): the exact bounding-box
    # search over Morton blocks of the whole sample
    rest = todo.nonzero().squeeze(1)
    if rest.numel():
        r_flat = flat_valid.nonzero().squeeze(1)
        r_b = b_all[r_flat]
        r_xyz = flat[r_flat]
        lo, hi = _segment_minmax(r_xyz, r_b, B, 0.0)
        extent = (hi - lo).amax(-1).clamp_min(torch.finfo(cloud.dtype).tiny * 1e6)
        blocks = _Blocks(r_xyz, r_b, r_flat, lo, extent, B)
        d2, _ = blocks.search_tree(flat[rest], b_all[rest], rest, k, chunk_elements)
        d = d2.sqrt()
        fin = torch.isfinite(d)
        total.reshape(-1)[rest] = torch.where(fin, d, torch.zeros_like(d)).sum(1)
        kth.reshape(-1)[rest] = d[:, -1]
    return total, count, kth
