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
of the candidates come from one batched matrix product on coordinates centred
on each cell (well conditioned, since all lie within about 2h of the centre);
the k selected are recomputed as coordinate differences, so returned
distances are exact to rounding (and exactly 0 for duplicates). Queries far from
everything else (whose grid block would hold most of the cloud) go to a
second index: Morton-sorted blocks of 32 points and superblocks of 32 blocks
with bounding boxes, opened only where a box is nearer than an upper bound of
the k-th distance.

Organized clouds (one point per pixel, a Kinect frame) have a faster exact
route, :func:`organized_knn_sum`: the k nearest are searched among the points
of an image window with dense tensor operations, and each pixel's answer is
certified by a lower bound, from the data alone, on the distance to every
point outside the window; the few pixels it does not certify go to larger
windows and to the block index.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_same_device, check_same_dtype, check_shape

__all__ = ["knn", "knn_self", "organized_knn_sum"]

_OFFSETS = torch.tensor([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=torch.int64)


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
        self.gid_sorted: Tensor | None = None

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


def _spread_bits(x: Tensor) -> Tensor:
    """Spread the low 16 bits of ``x`` (int64) to every third bit (Morton encoding)."""
    x = x & 0xFFFF
    x = (x | (x << 16)) & 0x0000FF0000FF
    x = (x | (x << 8)) & 0x00F00F00F00F
    x = (x | (x << 4)) & 0x0C30C30C30C3
    x = (x | (x << 2)) & 0x249249249249
    return x


class _Blocks:
    """Reference points sorted along a Morton curve, cut into blocks of ``S`` with bounding boxes.

    A two-level bounding-volume hierarchy (blocks of ``S`` points, superblocks
    of 32 consecutive blocks): for a query, the distance to a box bounds the
    distance to all its points, so only the boxes nearer than a known upper
    bound of the k-th distance need be opened. It serves the queries the grid
    handles badly: isolated points far from the rest, whose neighbourhood in a
    uniform grid would hold most of the cloud.
    """

    def __init__(self, r_xyz: Tensor, r_b: Tensor, r_flat: Tensor, lo: Tensor, extent: Tensor, B: int, S: int = 32):
        dev = r_xyz.device
        self.S = S
        qc = ((r_xyz - lo[r_b]) / extent[r_b, None] * 65535.0).clamp(0, 65535).to(torch.int64)
        code = _spread_bits(qc[:, 0]) | (_spread_bits(qc[:, 1]) << 1) | (_spread_bits(qc[:, 2]) << 2)
        order = torch.argsort(r_b * (1 << 48) + code)
        self.xyz = r_xyz[order]
        self.gid = r_flat[order]
        n = torch.bincount(r_b, minlength=B)
        first = torch.cumsum(n, 0) - n
        nblk = torch.div(n + S - 1, S, rounding_mode="floor")
        self.blk_first = torch.cumsum(nblk, 0) - nblk
        self.nblk = nblk
        M = int(nblk.sum())
        blk_b = torch.repeat_interleave(torch.arange(B, device=dev), nblk, output_size=M)
        local = torch.arange(M, device=dev) - self.blk_first[blk_b]
        self.start = first[blk_b] + local * S  # each sample's points are contiguous, blocks full but its last
        self.count = torch.minimum(n[blk_b] - local * S, torch.full_like(local, S))
        # boxes: the last point of a short block is repeated, which changes no min or max
        js = torch.arange(S, device=dev)
        pos = self.start[:, None] + torch.minimum(js, (self.count - 1).clamp_min(0)[:, None])
        p = _take(self.xyz, pos)
        self.lo, self.hi = p.amin(1), p.amax(1)
        # second level: G consecutive blocks of a sample make a superblock (G*S consecutive points)
        G = self.G = 32
        nsb = torch.div(nblk + G - 1, G, rounding_mode="floor")
        self.nsb = nsb
        self.sb_first = torch.cumsum(nsb, 0) - nsb
        n_sb = int(nsb.sum())
        sb_b = torch.repeat_interleave(torch.arange(B, device=dev), nsb, output_size=n_sb)
        local = torch.arange(n_sb, device=dev) - self.sb_first[sb_b]
        self.sb_blk_first = self.blk_first[sb_b] + local * G
        self.sb_nblk = torch.minimum(nblk[sb_b] - local * G, torch.full_like(local, G))
        self.sb_start = self.start[self.sb_blk_first] if n_sb else self.start[:0]
        self.sb_count = torch.minimum(n[sb_b] - local * G * S, torch.full_like(local, G * S))
        jg = torch.arange(G, device=dev)
        bpos = self.sb_blk_first[:, None] + torch.minimum(jg, (self.sb_nblk - 1).clamp_min(0)[:, None])
        self.sb_lo, self.sb_hi = _take(self.lo, bpos).amin(1), _take(self.hi, bpos).amax(1)
        # coordinate planes (3,n): distances by per-coordinate fused ops, not sums over a last dim of 3
        self.xyz_p = self.xyz.t().contiguous()
        self.lo_p, self.hi_p = self.lo.t().contiguous(), self.hi.t().contiguous()
        self.sb_lo_p, self.sb_hi_p = self.sb_lo.t().contiguous(), self.sb_hi.t().contiguous()

    def search_tree(self, q: Tensor, qb: Tensor, qself: Tensor | None, k: int, budget: int) -> tuple[Tensor, Tensor]:
        """Exact kNN of queries ``q`` (Qh,3) in samples ``qb`` through the two-level hierarchy.

        1) An upper bound of the k-th distance from the points of the few nearest blocks of the two
        nearest superblocks; 2) the superblocks, and inside them the blocks, whose boxes come within
        it, and a tighter bound from the nearest of those blocks; 3) the points of the blocks still
        within it. Returns squared distances and global reference ids ``(Qh,k)`` (``inf`` / -1
        where fewer exist).
        """
        dev, dtype = q.device, q.dtype
        Qh = q.shape[0]
        out_d2 = torch.full((Qh, k), math.inf, dtype=dtype, device=dev)
        out_id = torch.full((Qh, k), -1, dtype=torch.int64, device=dev)
        if Qh == 0 or self.count.numel() == 0:
            return out_d2, out_id
        S, G = self.S, self.G
        nsbmax = int(self.nsb.max())
        m1 = min(2, nsbmax)
        per = max(1, budget // max(nsbmax, m1 * G, 64 * S))
        js = torch.arange(nsbmax, device=dev)
        jg = torch.arange(G, device=dev)
        for s in range(0, Qh, per):
            e = min(Qh, s + per)
            qs, bs = q[s:e], qb[s:e]
            nq = e - s
            qsf = None if qself is None else qself[s:e]
            sb_ok = js < self.nsb[bs, None]
            sb = torch.where(sb_ok, self.sb_first[bs, None] + js, torch.zeros_like(js))
            qp = qs.t()
            lbS = _box_lb2_p(qp[..., None], _take_p(self.sb_lo_p, sb), _take_p(self.sb_hi_p, sb))
            lbS.masked_fill_(~sb_ok, math.inf)
            # 1) an upper bound of the k-th distance: the points of the nearest blocks of the m1
            # nearest superblocks
            near = torch.topk(lbS, m1, dim=1, largest=False)
            sbn = sb.gather(1, near.indices)  # (q,m1)
            bok = (jg < _take(self.sb_nblk, sbn)[..., None]) & torch.isfinite(near.values)[..., None]
            blk = torch.where(bok, _take(self.sb_blk_first, sbn)[..., None] + jg, torch.zeros_like(jg)).flatten(1)
            lbB = _box_lb2_p(qp[..., None], _take_p(self.lo_p, blk), _take_p(self.hi_p, blk))
            lbB.masked_fill_(~bok.flatten(1), math.inf)
            nearB = torch.topk(lbB, min(blk.shape[1], -(-k // S) + 2), dim=1, largest=False)
            d2, _ = self._distances(qs, qsf, blk.gather(1, nearB.indices), torch.isfinite(nearB.values))
            if d2.shape[1] >= k:
                ub = torch.topk(d2, k, dim=1, largest=False).values[:, -1]
            else:
                ub = torch.full((nq,), math.inf, dtype=dtype, device=dev)
            # 2) superblocks, then blocks, whose boxes come within the bound
            f = ((lbS <= ub[:, None]) & sb_ok).view(-1).nonzero().squeeze(1)
            qi = torch.div(f, nsbmax, rounding_mode="floor")  # sorted by query
            sbp = sb.view(-1).index_select(0, f)
            bok = jg < _take(self.sb_nblk, sbp)[:, None]
            blk = torch.where(bok, _take(self.sb_blk_first, sbp)[:, None] + jg, torch.zeros_like(jg))
            lbB = _box_lb2_p(_take_p(qp, qi)[..., None], _take_p(self.lo_p, blk), _take_p(self.hi_p, blk))
            lbB.masked_fill_(~bok, math.inf)
            f = ((lbB <= _take(ub, qi)[:, None]) & bok).view(-1).nonzero().squeeze(1)
            pq = qi.index_select(0, torch.div(f, G, rounding_mode="floor"))  # sorted by query
            pblk = blk.view(-1).index_select(0, f)
            plb = lbB.view(-1).index_select(0, f)
            if pq.numel():
                # 2b) a tighter bound from the m0 nearest of those blocks (a segmented sort by box
                # distance; any m0 of them would give a valid bound, so a float32 key is enough)
                m0 = 8 * (-(-k // S)) + 8
                top = float(plb.max()) * 1.001 + 1e-30
                o = torch.argsort(pq.to(torch.float32) + (plb / top).to(torch.float32) * 0.999)
                cnt_b = torch.bincount(pq, minlength=nq)
                rank_b = torch.arange(pq.numel(), device=dev) - _take(torch.cumsum(cnt_b, 0) - cnt_b, pq)
                head = (rank_b < m0).nonzero().squeeze(1)  # rank in o equals rank_b (both sorted by query)
                first = o.index_select(0, head)
                tbl = torch.zeros((nq, m0), dtype=torch.int64, device=dev)
                tok = torch.zeros((nq, m0), dtype=torch.bool, device=dev)
                slot = _take(pq, first) * m0 + _take(rank_b, head)
                tbl.view(-1)[slot] = _take(pblk, first)
                tok.view(-1)[slot] = True
                d2, _ = self._distances(qs, qsf, tbl, tok)
                if d2.shape[1] >= k:
                    ub = torch.minimum(ub, torch.topk(d2, k, dim=1, largest=False).values[:, -1])
                keep = (plb <= _take(ub, pq)).nonzero().squeeze(1)
                pq, pblk = pq.index_select(0, keep), pblk.index_select(0, keep)
            # 3) the points of the opened blocks within the bound, then the k nearest of each query
            jp = torch.arange(S, device=dev)
            pos = _take(self.start, pblk)[:, None] + jp
            ok = jp < _take(self.count, pblk)[:, None]
            pos = torch.where(ok, pos, torch.zeros_like(pos))
            d2 = _dist2_p(_take_p(self.xyz_p, pos), _take_p(qp, pq)[..., None])
            ok &= d2 <= _take(ub, pq)[:, None]
            if qsf is not None:
                ok &= _take(self.gid, pos) != _take(qsf, pq)[:, None]
            f = ok.view(-1).nonzero().squeeze(1)
            cq = pq.index_select(0, torch.div(f, S, rounding_mode="floor"))  # sorted by query
            cd = d2.view(-1).index_select(0, f)
            cid = self.gid.index_select(0, pos.view(-1).index_select(0, f))
            cnt = torch.bincount(cq, minlength=nq)
            rank = torch.arange(cq.numel(), device=dev) - _take(torch.cumsum(cnt, 0) - cnt, cq)
            # queries in order of candidate count, cut into groups of bounded padded size
            order = torch.argsort(cnt)
            c_sorted = cnt[order]
            row_of = torch.empty_like(order)
            row_of[order] = torch.arange(nq, device=dev)
            crow = _take(row_of, cq)
            corder = torch.argsort(crow)
            crow, rank, cd, cid = crow[corder], rank[corder], cd[corder], cid[corder]
            i = 0
            while i < nq:
                j = min(nq, i + max(1, budget // max(int(c_sorted[min(nq - 1, i + 255)]), k, 1)))
                j = i + max(1, min(j - i, budget // max(int(c_sorted[j - 1]), k, 1)))
                width = max(int(c_sorted[j - 1]), k)
                lo_c, hi_c = torch.searchsorted(crow, torch.tensor([i, j], device=dev)).tolist()
                table = torch.full(((j - i) * width,), math.inf, dtype=dtype, device=dev)
                tid = torch.full(((j - i) * width,), -1, dtype=torch.int64, device=dev)
                slot = (crow[lo_c:hi_c] - i) * width + rank[lo_c:hi_c]
                table[slot] = cd[lo_c:hi_c]
                tid[slot] = cid[lo_c:hi_c]
                vals, arg = torch.topk(table.view(j - i, width), k, dim=1, largest=False)
                gid = tid.view(j - i, width).gather(1, arg)
                qrows = order[i:j] + s
                out_d2[qrows] = vals
                out_id[qrows] = torch.where(torch.isfinite(vals), gid, torch.full_like(gid, -1))
                i = j
        return out_d2, out_id

    def _distances(self, q, qself, blocks, blocks_ok=None):
        """Squared distances (Qc, nb*S) from queries to all points of the given blocks (inf for padding/self)."""
        S = self.S
        js = torch.arange(S, device=q.device)
        pos = _take(self.start, blocks)[..., None] + js  # (Qc,nb,S)
        ok = js < _take(self.count, blocks)[..., None]
        if blocks_ok is not None:
            ok = ok & blocks_ok[..., None]
        pos = torch.where(ok, pos, torch.zeros_like(pos)).flatten(1)
        ok = ok.flatten(1)
        d2 = _dist2_p(_take_p(self.xyz_p, pos), q.t()[..., None])
        ids = _take(self.gid, pos)
        d2.masked_fill_(~ok, math.inf)
        if qself is not None:
            d2.masked_fill_(ids == qself[:, None], math.inf)
        return d2, ids


def _take_p(t: Tensor, idx: Tensor) -> Tensor:
    """``t[:, idx]`` for coordinate planes ``t`` (3,n) and an index tensor of any shape."""
    return t.index_select(1, idx.reshape(-1)).view(t.shape[0], *idx.shape)


def _dist2_p(a: Tensor, q: Tensor) -> Tensor:
    """Squared distances between points given as coordinate planes ``(3,...)`` (broadcast)."""
    d = a[0] - q[0]
    out = d * d
    for c in (1, 2):
        torch.sub(a[c], q[c], out=d)
        out.addcmul_(d, d)
    return out


def _box_lb2_p(q: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """Squared distance from points ``q`` to the boxes ``[lo, hi]``, all as coordinate planes ``(3,...)``."""
    out = None
    for c in range(3):
        d = torch.maximum(lo[c] - q[c], q[c] - hi[c]).clamp_min_(0)
        out = d * d if out is None else out.addcmul_(d, d)
    return out


def _take(t: Tensor, idx: Tensor) -> Tensor:
    """``t[idx]`` for an index tensor of any shape, through ``index_select`` (much faster than ``aten::index``)."""
    return t.index_select(0, idx.reshape(-1)).view(*idx.shape, *t.shape[1:])


def _nq_bucket(nq: Tensor) -> Tensor:
    """Bucket of a cell's query count: counts within a factor 1.5 share a bucket."""
    return torch.floor(torch.log(nq.to(torch.float64)) / math.log(1.5)).to(torch.int64)


def _chunks(bucket: Tensor, nq: Tensor, tc: Tensor, budget: int) -> list[tuple[int, int]]:
    """Split cells (sorted by query-count bucket, then candidate count) into padded chunks.

    A chunk stays within one bucket, spans candidate counts within a factor
    1.5, and holds at most ``budget`` padded distances.
    """
    out = []
    M = nq.numel()
    # run boundaries of equal buckets
    change = torch.nonzero(bucket[1:] != bucket[:-1]).squeeze(1) + 1
    ends = change.tolist() + [M]
    s = 0
    for run_end in ends:
        nq_max = int(nq[s:run_end].max())
        while s < run_end:
            t0 = float(tc[s])
            e = s + int(torch.searchsorted(tc[s:run_end], torch.tensor(1.5 * t0, dtype=tc.dtype), right=True))
            e = max(e, s + 1)
            t_end = int(tc[e - 1])
            e = min(e, s + max(1, budget // max(nq_max * t_end, 1)))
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


def _search(grid: _Grid, pq_xyz, pq_b, pq_self, r_flat, n_ref, k, chunk_elements):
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
    # Sort cells by (bucket of queries in the cell, candidates) so that chunks pad little.
    tc_pad = tc.clamp_min(k)
    bucket = _nq_bucket(q_counts)
    cell_sort = torch.argsort(bucket * (int(tc_pad.max()) + 1) + tc_pad)
    res_d2 = torch.full((Qs, k), math.inf, dtype=dtype, device=device)
    res_idx = torch.full((Qs, k), -1, dtype=torch.int64, device=device)
    seen_all = torch.zeros(Qs, dtype=torch.bool, device=device)
    nq_s = q_counts[cell_sort]
    tc_s = tc_pad[cell_sort]
    for s, e in _chunks(bucket[cell_sort], nq_s, tc_s, chunk_elements):
        cs = cell_sort[s:e]
        nqm = int(nq_s[s:e].max())
        tcm = int(tc_s[s:e].max())
        jq = torch.arange(nqm, device=device)
        q_slot = q_starts[cs, None] + jq  # (C,nqm) positions in q_order
        q_ok = jq < q_counts[cs, None]
        q_loc = q_order[torch.where(q_ok, q_slot, torch.zeros_like(q_slot))]  # index into this query set
        jc = torch.arange(tcm, device=device).expand(cs.numel(), tcm).contiguous()
        c_cnt = cnt[cs]
        cum = torch.cumsum(c_cnt, 1)
        o = torch.searchsorted(cum, jc, right=True).clamp_max(26)
        c_pos = st[cs].gather(1, o) + jc - (cum - c_cnt).gather(1, o)
        c_ok = jc < tc[cs, None]
        c_pos = torch.where(c_ok, c_pos, torch.zeros_like(c_pos))
        # Candidate distances by one batched matmul on coordinates centred on each cell: well
        # conditioned, as all lie within ~2h of the centre; the k selected are recomputed exactly.
        centre = grid.lo[cell_b[cs]] + (cells[cs].to(dtype) + 0.5) * grid.h[cell_b[cs], None]  # (C,3)
        C = cs.numel()
        qx = pq_xyz.index_select(0, q_loc.reshape(-1)).view(C, nqm, 3) - centre[:, None]
        cx = grid.coords_sorted.index_select(0, c_pos.reshape(-1)).view(C, tcm, 3) - centre[:, None]
        d2 = torch.baddbmm(qx.square().sum(-1, keepdim=True), qx, cx.transpose(1, 2), beta=1.0, alpha=-2.0)
        d2.add_(cx.square().sum(-1)[:, None, :]).clamp_min_(0)
        c_gid = grid.gid_sorted.index_select(0, c_pos.reshape(-1)).view(C, tcm)  # global ref ids
        d2.masked_fill_(~c_ok[:, None, :], math.inf)
        if pq_self is not None:
            d2.masked_fill_(c_gid[:, None, :] == pq_self.index_select(0, q_loc.reshape(-1)).view(C, nqm, 1), math.inf)
        vals, arg = torch.topk(d2, k, dim=-1, largest=False, sorted=False)
        ids = torch.gather(c_gid[:, None, :].expand(-1, nqm, -1), 2, arg)
        # the k selected, recomputed by coordinate differences (exact zeros for duplicates)
        pos_k = torch.gather(c_pos[:, None, :].expand(-1, nqm, -1), 2, arg)
        ck = grid.coords_sorted.index_select(0, pos_k.reshape(-1)).view(C, nqm, k, 3)
        qk = pq_xyz.index_select(0, q_loc.reshape(-1)).view(C, nqm, 1, 3)
        vals = torch.where(torch.isfinite(vals), (ck - qk).square().sum(-1), vals)
        vals, o2 = torch.sort(vals, dim=-1)
        ids = torch.gather(ids, 2, o2)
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
    """Per-sample cell side so that a point's own cell holds about ``k/3`` points.

    Occupancy is measured point-weighted (sum of squared cell counts over N),
    so the dense regions, which dominate the work, set the size; sparse points
    fall through to larger cells. Three fixed-point steps assuming occupancy
    grows as h^2 (a surface; exact there in one step, and converging for
    curves and volumes too).
    """
    nf = n.clamp_min(1).to(xyz.dtype)
    target = max(k / 3.0, 1.0)
    h = extent * (k / nf).sqrt()  # about the k-th neighbour distance of a surface spanning the box
    if xyz.numel() == 0:
        return h
    for _ in range(3):
        h = torch.maximum(h, extent / 65536.0)
        dims = torch.floor(ext3 / h[:, None]).to(torch.int64) + 1
        grid = _Grid(xyz, b, lo, h, dims)
        cell_b = b[grid.order][grid.starts]
        sq = torch.zeros(B, dtype=xyz.dtype, device=xyz.device)
        sq = sq.index_add_(0, cell_b, grid.counts.to(xyz.dtype).square())
        occ = (sq / nf).clamp_min(1.0)
        h = h * (target / occ).clamp(1 / 64, 64).sqrt()
    return h


def knn_self(points: Tensor, k: int, valid: Tensor | None = None, **kwargs) -> tuple[Tensor, Tensor]:
    """kNN of every point of ``points`` ``(B,N,3)`` among the others (itself excluded).

    See :func:`knn`; returns ``dist`` ``(B,N,k)`` and ``idx`` ``(B,N,k)``.
    """
    _check_cloud("points", points, valid)
    return knn(points, points, k, valid, valid, exclude_self=True, **kwargs)


# ----------------------------------------------------------------------------------------------------
# Organized clouds (one point per pixel): exact kNN distance sums from an image window, certified per
# pixel, with the grid search above for the pixels the certificate does not cover.


def _window_order(window: int) -> list[int]:
    """Flat indices into the ``window x window`` square of its cells, centre excluded, nearest first."""
    R = window // 2
    offs = [(dy, dx) for dy in range(-R, R + 1) for dx in range(-R, R + 1) if (dy, dx) != (0, 0)]
    offs.sort(key=lambda o: (o[0] ** 2 + o[1] ** 2, o))
    return [(dy + R) * window + (dx + R) for dy, dx in offs]


def _padded_planes(cloud: Tensor, pad: int) -> tuple[Tensor, Tensor, float]:
    """``(3,B,H+2p,W+2p)`` contiguous coordinate planes; invalid and off-image pixels are moved far away.

    The far point is ``(F,F,F)`` with ``F = 1000 (1 + max |coordinate|)``: it lies more than ``F``
    from every valid point, while two valid points are less than ``F / 100`` apart, so a distance
    above ``F / 2`` marks a neighbour that does not exist. Returns the planes, the ``(B,H,W)`` bool
    validity and ``F``.
    """
    B, H, W, _ = cloud.shape
    valid = torch.isfinite(cloud).all(-1)
    m = float(cloud.detach().nan_to_num(0.0, 0.0, 0.0).abs().amax()) if cloud.numel() else 0.0
    far = 1000.0 * (1.0 + m)
    planes = cloud.new_full((3, B, H + 2 * pad, W + 2 * pad), far)
    inner = planes[:, :, pad : pad + H, pad : pad + W]
    inner.copy_(cloud.permute(3, 0, 1, 2))
    inner.masked_fill_(~valid[None].expand(3, -1, -1, -1), far)
    return planes, valid, far


def _shifted(plane: Tensor, pad: int, r0: int, r1: int, W: int, R: int) -> Tensor:
    """``(2R+1,2R+1,B,r1-r0,W)`` strided view of one padded plane ``(B,Hp,Wp)``: entry ``[dy+R, dx+R, b, r, u]``
    is the plane at pixel ``(r0 + r + dy, u + dx)`` (no copy)."""
    B, Hp, Wp = plane.shape
    s = plane.stride()
    return plane.as_strided(
        (2 * R + 1, 2 * R + 1, B, r1 - r0, W),
        (s[1], s[2], s[0], s[1], s[2]),
        plane.storage_offset() + (pad + r0 - R) * s[1] + (pad - R) * s[2],
    )


class _RayBounds:
    """Lower bounds on the distance from a pixel's point to every point ``m`` or more rows or columns away.

    Derived from the data, with no camera model: the points of the columns ``>= u + m`` all satisfy
    ``x / z >= a``, ``a`` the smallest ``x / z`` there, so they lie in the half-space ``x - a z >= 0``,
    whose distance from a point is ``max(0, a z - x) / sqrt(1 + a^2)``; likewise to the left (largest
    ``x / z`` of the columns ``<= u - m``) and for the rows with ``y / z``. The bound is the smallest of
    the four. It needs ``z > 0`` for every valid point: a sample with any other point gets 0 (nothing
    is certified there, the grid search takes over).
    """

    def __init__(self, cloud: Tensor, valid: Tensor):
        B, H, W, _ = cloud.shape
        self.H, self.W = H, W
        x, y, z = cloud.unbind(-1)
        zs = torch.where(valid, z, torch.ones_like(z))
        inf = math.inf
        lines = []
        for slope, dim in ((x / zs, 1), (y / zs, 2)):  # columns (reduce over rows), then rows
            lo = torch.where(valid, slope, torch.full_like(slope, inf)).amin(dim)  # (B,n)
            hi = torch.where(valid, slope, torch.full_like(slope, -inf)).amax(dim)
            suf = torch.flip(torch.cummin(torch.flip(lo, [1]), 1).values, [1])  # min over lines >= i
            pre = torch.cummax(hi, 1).values  # max over lines <= i
            lines.append((suf, pre))
        self.lines = lines
        self.bad = (valid & ~(z > 0)).flatten(1).any(1)  # (B,)
        self.eps = torch.finfo(cloud.dtype).eps

    def radius(self, p: Tensor, b: Tensor, row: Tensor, col: Tensor, m: Tensor | int) -> Tensor:
        """The bound for points ``p`` (Q,3) at pixels ``(row, col)`` of samples ``b`` (Q,), offset ``m``."""
        x, y, z = p.unbind(-1)
        g = torch.full_like(x, math.inf)
        for (suf, pre), pos, n, coord in ((self.lines[0], col, self.W, x), (self.lines[1], row, self.H, y)):
            for side in (1, -1):
                j = pos + side * m
                inside = (j >= 0) & (j < n)
                jc = j.clamp(0, n - 1)
                a = (suf if side > 0 else pre)[b, jc]
                fin = inside & torch.isfinite(a)
                af = torch.where(fin, a, torch.zeros_like(a))
                d = (side * (af * z - coord) / torch.sqrt(1 + af * af)).clamp_min(0)
                g = torch.minimum(g, torch.where(fin, d, torch.full_like(d, math.inf)))
        g = torch.where(self.bad[b], torch.zeros_like(g), g)
        # round-off margin: computed coordinates and distances are a few ulps off
        return g * (1 - 64 * self.eps) - 64 * self.eps * (x.abs() + y.abs() + z.abs())


def _window_pass(planes: Tensor, far: float, H: int, W: int, pad: int, k: int, window: int, depth: int, rows: int):
    """The k-distance sum of each pixel's point among its window's points, with an exact count check.

    Per band of rows: the distances to all ``n = window^2 - 1`` window points (strided views, a few
    large ops); a guess ``t`` of the k-th smallest by a streaming pass over them, nearest pixels first,
    that keeps the ``depth`` largest of the k smallest seen so far (each update a median of three, one
    ``clamp``); then the exact check ``#{d < t} < k <= #{d <= t}`` (``t`` is the k-th smallest), under
    which ``t`` maximizes the concave ``F(t) = sum_i min(d_i, t) - (n - k) t`` and ``F(t)`` is the sum
    of the k smallest.

    Returns ``t`` (B,H,W) (where the check holds, the k-th smallest), the sum ``F(t)``
    (B,H,W), ``ok`` (B,H,W) bool (the check held and ``t`` is a real distance) and ``ub`` (B,H,W), an
    upper bound on the true k-th distance (the largest of the first k window distances; ``inf`` if
    one of them is missing).
    """
    B = planes.shape[1]
    R = window // 2
    n_all = window * window
    order = _window_order(window)
    centre = R * window + R
    D = min(depth, k)
    X, Y, Z = planes.unbind(0)
    t_out = planes.new_empty((B, H, W))
    s_out = planes.new_empty((B, H, W))
    ok_out = torch.empty((B, H, W), dtype=torch.bool, device=planes.device)
    ub_out = planes.new_empty((B, H, W))
    rows = max(1, min(rows, H))
    dbuf = planes.new_empty((window, window, B, rows, W))
    tbuf = torch.empty_like(dbuf)
    slots = planes.new_empty((D, B, rows, W))
    for r0 in range(0, H, rows):
        r1 = min(H, r0 + rows)
        h = r1 - r0
        d, tmp = dbuf[:, :, :, :h], tbuf[:, :, :, :h]
        for plane, first in ((X, True), (Y, False), (Z, False)):
            c = plane[:, pad + r0 : pad + r1, pad : pad + W]
            torch.sub(_shifted(plane, pad, r0, r1, W, R), c, out=d if first else tmp)
            if first:
                d.square_()
            else:
                d.addcmul_(tmp, tmp)
        d.sqrt_()
        d = d.view(n_all, B, h, W)
        tmp = tmp.view(n_all, B, h, W)
        d[centre] = math.inf  # the point itself
        t = list(slots[:, :, :h].unbind(0))
        for x in t:
            x.fill_(-math.inf)
        for i in order[:k]:  # the D largest of the first k, sorted: insert v, drop the smallest
            v = d[i]
            for level in range(D - 1, 0, -1):
                torch.clamp(v, min=t[level], max=t[level - 1], out=t[level])
            torch.maximum(t[0], v, out=t[0])
        ub = t[0].clone()
        for i in order[k:]:  # a nearer one replaces the largest kept: keep the D largest of the k smallest
            v = d[i]
            for level in range(D - 1):
                torch.clamp(v, min=t[level + 1], max=t[level], out=t[level])
            torch.minimum(t[D - 1], v, out=t[D - 1])
        g = t[0]
        torch.sub(g, d, out=tmp).sign_()
        p = tmp.sum(0)
        q = tmp.abs_().sum(0)
        n_lt, n_gt = (q + p) * 0.5, (q - p) * 0.5
        torch.minimum(d, g, out=tmp)
        total = tmp.sum(0).sub_(g, alpha=n_all - k)
        t_out[:, r0:r1] = g
        s_out[:, r0:r1] = total
        ok_out[:, r0:r1] = (n_lt < k) & (n_gt <= n_all - k) & (g < 0.5 * far)
        ub_out[:, r0:r1] = torch.where(ub < 0.5 * far, ub, math.inf)
    return t_out, s_out, ok_out, ub_out


def _window_brute_force(
    flat_p: Tensor, b: Tensor, row: Tensor, col: Tensor, M: int, H: int, W: int, k: int, budget: int
) -> tuple[Tensor, Tensor, Tensor]:
    """k nearest among the points of the ``(2M+1)^2`` window around each query pixel (itself excluded).

    ``flat_p`` is the cloud as coordinate planes ``(3,B*H*W)`` (NaN invalid). Returns the sum of the
    distances, their count (finite ones) and the k-th distance (``inf`` if fewer), each ``(Q,)``.
    """
    L = 2 * M + 1
    Q = b.numel()
    dev = flat_p.device
    s_out = flat_p.new_empty(Q)
    n_out = torch.empty(Q, dtype=torch.int64, device=dev)
    t_out = flat_p.new_empty(Q)
    off = torch.arange(-M, M + 1, device=dev)
    per = max(1, budget // (L * L))
    kk = min(k, L * L)
    for s in range(0, Q, per):
        e = min(Q, s + per)
        rr = row[s:e, None, None] + off[None, :, None]  # (q,L,1)
        cc = col[s:e, None, None] + off[None, None, :]  # (q,1,L)
        inside = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        me = (rr == row[s:e, None, None]) & (cc == col[s:e, None, None])
        pix = (b[s:e, None, None] * H + rr.clamp(0, H - 1)) * W + cc.clamp(0, W - 1)
        q = flat_p.index_select(1, ((b[s:e] * H + row[s:e]) * W + col[s:e]))
        d2 = _dist2_p(_take_p(flat_p, pix.view(e - s, L * L)), q[..., None])
        d2 = d2.masked_fill((~inside | me).reshape(e - s, L * L), math.inf).nan_to_num_(nan=math.inf, posinf=math.inf)
        v = torch.topk(d2, kk, dim=1, largest=False).values.sqrt_()
        fin = torch.isfinite(v)
        s_out[s:e] = torch.where(fin, v, torch.zeros_like(v)).sum(1)
        n_out[s:e] = fin.sum(1)
        t_out[s:e] = v[:, -1] if kk == k else math.inf
    return s_out, n_out, t_out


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
