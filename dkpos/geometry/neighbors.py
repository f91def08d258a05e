"""Exact k-nearest-neighbour search on point clouds, batched, without O(N^2) memory.

The search hashes the reference points into a uniform grid of cubic cells of
side ``h`` (per sample), and compares each query with the points of the 27
cells around its own cell. The result for a query is exact once its k-th
distance is no larger than the distance from the query to the outside of that
3x3x3 block (at least ``h``); queries that fail the test are searched again
with a cell twice as large, until the block holds the whole sample, so the
answer is always the true kNN (ties aside) whatever the density.

Work is grouped by query cell: all queries of one cell share one candidate
list, and cells of similar size are padded together into chunks of bounded
size (``chunk_elements`` distances), so memory stays linear in N. Distances
are computed as coordinate differences (no ``|a|^2 + |b|^2 - 2ab`` expansion),
which keeps float32 results accurate to a few ulps.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_shape

__all__ = ["knn", "knn_self"]

_OFFSETS = torch.tensor([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=torch.int64)


def _check_cloud(name: str, points: Tensor, valid: Tensor | None) -> Tensor:
    check_shape(name, points, ["B", "N", 3], expected="(B,N,3)")
    check_floating(name, points)
    if valid is None:
        return torch.isfinite(points).all(-1)
    check_shape(f"{name}_valid", valid, [points.shape[0], points.shape[1]], expected="(B,N)")
    if valid.dtype != torch.bool:
        raise TypeError(f"{name}_valid: expected a bool mask, got {valid.dtype}")
    return valid & torch.isfinite(points).all(-1)


def _segment_minmax(x: Tensor, seg: Tensor, n_seg: int, fill: float) -> tuple[Tensor, Tensor]:
    """Per-segment min and max of rows ``x`` (M,3); empty segments get ``fill``."""
    lo = x.new_full((n_seg, 3), fill)
    hi = x.new_full((n_seg, 3), fill)
    idx = seg[:, None].expand(-1, 3)
    lo = lo.scatter_reduce(0, idx, x, "amin", include_self=False)
    hi = hi.scatter_reduce(0, idx, x, "amax", include_self=False)
    return lo, hi


class _Grid:
    """Reference points of all samples hashed into per-sample grids (one flat key space)."""

    def __init__(self, coords: Tensor, bidx: Tensor, lo: Tensor, h: Tensor, dims: Tensor):
        # coords (M,3) flat reference points, bidx (M,), lo (B,3), h (B,), dims (B,3) cells per axis.
        self.lo, self.h = lo, h
        padded = dims + 2  # one empty layer each side, so neighbour offsets never wrap
        self.stride = torch.stack([padded[:, 1] * padded[:, 2], padded[:, 2], torch.ones_like(padded[:, 2])], -1)
        size = padded.prod(-1)
        self.base = torch.cumsum(size, 0) - size
        keys = self.keys(coords, bidx)
        self.order = torch.argsort(keys)
        sorted_keys = keys[self.order]
        self.ukeys, self.counts = torch.unique_consecutive(sorted_keys, return_counts=True)
        self.starts = torch.cumsum(self.counts, 0) - self.counts
        self.coords_sorted = coords[self.order]

    def cell(self, coords: Tensor, bidx: Tensor) -> Tensor:
        c = torch.floor((coords - self.lo[bidx]) / self.h[bidx, None]).to(torch.int64)
        return c

    def keys_of_cells(self, cells: Tensor, bidx: Tensor) -> Tensor:
        return self.base[bidx] + ((cells + 1) * self.stride[bidx]).sum(-1)

    def keys(self, coords: Tensor, bidx: Tensor) -> Tensor:
        return self.keys_of_cells(self.cell(coords, bidx), bidx)

    def lookup(self, keys: Tensor) -> tuple[Tensor, Tensor]:
        """Start (into the sorted points) and count of the cells with these keys (count 0 if empty)."""
        if self.ukeys.numel() == 0:
            return torch.zeros_like(keys), torch.zeros_like(keys)
        pos = torch.searchsorted(self.ukeys, keys).clamp_max(self.ukeys.numel() - 1)
        found = self.ukeys[pos] == keys
        return self.starts[pos], torch.where(found, self.counts[pos], torch.zeros_like(pos))


def _chunks(nq: Tensor, tc: Tensor, budget: int) -> list[tuple[int, int]]:
    """Split cells (sorted by nq, then tc) into runs whose padded cost stays within ``budget``."""
    out = []
    M = nq.numel()
    s = 0
    while s < M:
        rmax = torch.cummax(tc[s:], 0).values
        n = torch.arange(1, M - s + 1, device=tc.device)
        cost = n * nq[s:] * rmax
        e = s + max(1, int(torch.searchsorted(cost, torch.tensor(budget, device=tc.device), right=True)))
        out.append((s, e))
        s = e
    return out


def knn(
    query: Tensor,
    points: Tensor,
    k: int,
    query_valid: Tensor | None = None,
    valid: Tensor | None = None,
    *,
    exclude_self: bool = False,
    max_radius: float | None = None,
    cell_size: Tensor | float | None = None,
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
        exclude_self: with ``query is points``, skip each point itself
            (PCL's convention: the m neighbours of a point exclude it).
        max_radius: if given, only neighbours within this distance (m) are
            returned; the search stops growing there (cheap for far queries).
        cell_size: starting grid cell (m), scalar or ``(B,)``; default from
            the density of each sample.
        chunk_elements: bound on the distances held in memory at once.

    Returns:
        ``dist`` ``(B,Q,k)`` ascending Euclidean distances (``inf`` where
        fewer than k neighbours exist) and ``idx`` ``(B,Q,k)`` int64 indices
        into ``points`` (``-1`` there). Distances are not differentiated
        through the search (recompute them from ``idx`` for gradients).
    """
    qvalid = _check_cloud("query", query, query_valid)
    rvalid = _check_cloud("points", points, valid)
    if query.shape[0] != points.shape[0]:
        raise ValueError(f"points: expected batch {query.shape[0]} like query, got {points.shape[0]}")
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k: expected an int >= 1, got {k!r}")
    if max_radius is not None and not (max_radius > 0 and math.isfinite(max_radius)):
        raise ValueError(f"max_radius: expected a positive finite distance, got {max_radius!r}")
    if exclude_self and query.shape != points.shape:
        raise ValueError("exclude_self: needs query and points to be the same cloud")
    B, Q, _ = query.shape
    N = points.shape[1]
    device, dtype = points.device, points.dtype
    with torch.no_grad():
        return _knn(
            query.detach(),
            points.detach(),
            k,
            qvalid,
            rvalid,
            exclude_self,
            max_radius,
            cell_size,
            chunk_elements,
            B,
            Q,
            N,
            device,
            dtype,
        )


def _knn(query, points, k, qvalid, rvalid, exclude_self, max_radius, cell_size, chunk_elements, B, Q, N, device, dtype):
    out_d2 = torch.full((B * Q, k), math.inf, dtype=dtype, device=device)
    out_idx = torch.full((B * Q, k), -1, dtype=torch.int64, device=device)
    r_flat = rvalid.reshape(-1).nonzero().squeeze(1)  # global ref ids b*N+i
    q_flat = qvalid.reshape(-1).nonzero().squeeze(1)
    if q_flat.numel() == 0:
        return out_d2.view(B, Q, k), out_idx.view(B, Q, k)
    r_b = torch.div(r_flat, N, rounding_mode="floor")
    q_b = torch.div(q_flat, Q, rounding_mode="floor")
    r_xyz = points.reshape(-1, 3)[r_flat]
    q_xyz = query.reshape(-1, 3)[q_flat]
    n_ref = torch.bincount(r_b, minlength=B)

    # Bounding box of each sample over queries and references together (empty samples: the origin).
    lo, hi = _segment_minmax(torch.cat([r_xyz, q_xyz]), torch.cat([r_b, q_b]), B, 0.0)
    ext3 = hi - lo
    extent = ext3.amax(-1).clamp_min(torch.finfo(dtype).tiny * 1e6)
    # Cells per axis are capped (2^16) so that the flat keys never overflow.
    h_min = extent / 65536.0
    if cell_size is None:
        h0 = _initial_cell_size(r_xyz, r_b, lo, ext3, extent, n_ref, k, B)
    else:
        h0 = torch.as_tensor(cell_size, dtype=dtype, device=device).expand(B).clone()
        if not bool((h0 > 0).all()):
            raise ValueError("cell_size: expected positive values")
    if max_radius is not None:
        h0 = torch.minimum(h0, torch.full_like(h0, max_radius))
    h0 = torch.maximum(h0, h_min)
    # Each query has a level j: it is searched in the grid of side h0 * 2^j. A failed query moves to
    # the level whose cell covers its best k-th distance so far, which then succeeds.
    level = torch.zeros(q_flat.numel(), dtype=torch.int64, device=device)
    pending = torch.ones(q_flat.numel(), dtype=torch.bool, device=device)
    j = 0
    while bool(pending.any()):
        sel = (pending & (level == j)).nonzero().squeeze(1)
        if sel.numel() == 0:
            j += 1
            continue
        h = h0 * (2.0**j)
        dims = torch.floor(ext3 / h[:, None]).to(torch.int64) + 1
        grid = _Grid(r_xyz, r_b, lo, h, dims)
        res_d2, res_idx, ok = _search(
            grid, q_xyz[sel], q_b[sel], q_flat[sel], r_flat, n_ref, k, exclude_self, chunk_elements
        )
        if max_radius is not None:
            hb = h[q_b[sel]]
            ok = ok | (hb >= max_radius)
        done = sel[ok]
        out_d2[q_flat[done]] = res_d2[ok]
        out_idx[q_flat[done]] = res_idx[ok]
        pending[done] = False
        fail = sel[~ok]
        if fail.numel():
            kth = res_d2[~ok, -1].sqrt()
            need = torch.ceil(torch.log2((kth / h0[q_b[fail]]).clamp_min(1.0)))
            need = torch.where(torch.isfinite(need), need, torch.full_like(need, j + 1.0)).to(torch.int64)
            level[fail] = torch.maximum(need, torch.full_like(need, j + 1))
        j += 1
    dist = out_d2.sqrt()
    if max_radius is not None:
        far = dist > max_radius
        dist = dist.masked_fill(far, math.inf)
        out_idx = out_idx.masked_fill(far, -1)
    idx = torch.where(out_idx >= 0, out_idx - torch.div(out_idx, N, rounding_mode="floor") * N, out_idx)
    return dist.view(B, Q, k), idx.view(B, Q, k)


def _search(grid: _Grid, pq_xyz, pq_b, pq_gid, r_flat, n_ref, k, exclude_self, chunk_elements):
    """Search queries in one grid. Returns squared distances (Qs,k), global ref ids (Qs,k), exact flags (Qs,)."""
    device, dtype = pq_xyz.device, pq_xyz.dtype
    Qs = pq_xyz.shape[0]
    q_cell = grid.cell(pq_xyz, pq_b)
    q_keys = grid.keys_of_cells(q_cell, pq_b)
    q_order = torch.argsort(q_keys)
    _, q_counts = torch.unique_consecutive(q_keys[q_order], return_counts=True)
    q_starts = torch.cumsum(q_counts, 0) - q_counts
    first = q_order[q_starts]
    cell_b = pq_b[first]
    cells = q_cell[first]  # (Mq,3)
    nb_keys = grid.keys_of_cells(cells[:, None, :] + _OFFSETS.to(device), cell_b[:, None].expand(-1, 27))
    st, cnt = grid.lookup(nb_keys)  # (Mq,27)
    tc = cnt.sum(1)
    # Sort cells by (queries in the cell, candidates) so that chunks pad little.
    cell_sort = torch.argsort(q_counts * (int(tc.max()) + 1) + tc)
    res_d2 = torch.full((Qs, k), math.inf, dtype=dtype, device=device)
    res_idx = torch.full((Qs, k), -1, dtype=torch.int64, device=device)
    seen_all = torch.zeros(Qs, dtype=torch.bool, device=device)
    nq_s = q_counts[cell_sort]
    tc_s = tc[cell_sort].clamp_min(k)
    for s, e in _chunks(nq_s, tc_s, chunk_elements):
        cs = cell_sort[s:e]
        nqm = int(nq_s[s:e].max())
        tcm = int(tc_s[s:e].max())
        jq = torch.arange(nqm, device=device)
        q_slot = q_starts[cs, None] + jq  # (C,nqm) positions in q_order
        q_ok = jq < q_counts[cs, None]
        q_loc = q_order[torch.where(q_ok, q_slot, torch.zeros_like(q_slot))]  # index into this query set
        qx = pq_xyz[q_loc]  # (C,nqm,3)
        jc = torch.arange(tcm, device=device).expand(cs.numel(), tcm).contiguous()
        c_cnt = cnt[cs]
        cum = torch.cumsum(c_cnt, 1)
        o = torch.searchsorted(cum, jc, right=True).clamp_max(26)
        c_pos = st[cs].gather(1, o) + jc - (cum - c_cnt).gather(1, o)
        c_ok = jc < tc[cs, None]
        c_pos = torch.where(c_ok, c_pos, torch.zeros_like(c_pos))
        cx = grid.coords_sorted[c_pos]  # (C,tcm,3)
        d2 = (qx[:, :, None, 0] - cx[:, None, :, 0]).square_()
        d2 += (qx[:, :, None, 1] - cx[:, None, :, 1]).square_()
        d2 += (qx[:, :, None, 2] - cx[:, None, :, 2]).square_()
        c_gid = r_flat[grid.order[c_pos]]  # global ref ids (C,tcm)
        bad = ~c_ok[:, None, :]
        if exclude_self:
            bad = bad | (c_gid[:, None, :] == pq_gid[q_loc][:, :, None])
        d2.masked_fill_(bad, math.inf)
        vals, arg = torch.topk(d2, k, dim=-1, largest=False, sorted=True)
        ids = torch.gather(c_gid[:, None, :].expand(-1, nqm, -1), 2, arg)
        ids = torch.where(torch.isfinite(vals), ids, torch.full_like(ids, -1))
        sel = q_loc[q_ok]
        res_d2[sel] = vals[q_ok]
        res_idx[sel] = ids[q_ok]
        seen_all[sel] = (tc[cs] == n_ref[cell_b[cs]])[:, None].expand(-1, nqm)[q_ok]
    # Exact when the k-th distance is within the guaranteed radius (h plus the distance from the query
    # to its own cell's walls, a hair less for round-off in the cell assignment), or the block held
    # the whole sample.
    hb = grid.h[pq_b]
    rel = (pq_xyz - grid.lo[pq_b]) - q_cell.to(dtype) * hb[:, None]
    wall = torch.minimum(rel, hb[:, None] - rel).amin(-1).clamp_min(0)
    guarantee = hb * (1 - 1e-5) + wall
    ok = seen_all | (res_d2[:, -1] <= guarantee.square())
    return res_d2, res_idx, ok


def _initial_cell_size(
    xyz: Tensor, b: Tensor, lo: Tensor, ext3: Tensor, extent: Tensor, n: Tensor, k: int, B: int
) -> Tensor:
    """Per-sample cell side so that a point's own cell holds about ``k/2`` points.

    Occupancy is measured point-weighted (sum of squared cell counts over N),
    so the dense regions, which dominate the work, set the size; sparse points
    fall through to larger cells. Two probes give the local dimension of the
    cloud (occupancy grows as h^2 on surfaces, h^3 in volumes), and a third
    step solves for the target.
    """
    nf = n.clamp_min(1).to(xyz.dtype)
    target = max(k / 2.0, 1.0)

    def occupancy(h: Tensor) -> Tensor:
        h = torch.maximum(h, extent / 65536.0)
        dims = torch.floor(ext3 / h[:, None]).to(torch.int64) + 1
        grid = _Grid(xyz, b, lo, h, dims)
        cell_b = b[grid.order][grid.starts]
        sq = torch.zeros(B, dtype=xyz.dtype, device=xyz.device).index_add_(
            0, cell_b, grid.counts.to(xyz.dtype).square()
        )
        return (sq / nf).clamp_min(1.0)

    h1 = extent * (k / nf).sqrt()  # about the k-th neighbour distance of a surface spanning the box
    if xyz.numel() == 0:
        return h1
    occ1 = occupancy(h1)
    h2 = h1 * (target / occ1).clamp(1 / 4096, 4096).sqrt()
    occ2 = occupancy(h2)
    ratio = (occ2 / occ1).log()
    step = (h2 / h1).log()
    dim = torch.where(step.abs() > 1e-3, ratio / torch.where(step.abs() > 1e-3, step, torch.ones_like(step)), 2.0)
    dim = dim.clamp(1.0, 3.0)
    return h2 * (target / occ2).clamp(1 / 4096, 4096) ** (1.0 / dim)


def knn_self(points: Tensor, k: int, valid: Tensor | None = None, **kwargs) -> tuple[Tensor, Tensor]:
    """kNN of every point of ``points`` ``(B,N,3)`` among the others (itself excluded).

    See :func:`knn`; returns ``dist`` ``(B,N,k)`` and ``idx`` ``(B,N,k)``.
    """
    return knn(points, points, k, valid, valid, exclude_self=True, **kwargs)
