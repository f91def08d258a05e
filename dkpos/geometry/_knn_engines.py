"""The engines of :func:`~dkpos.geometry.knn`: a uniform grid, and Morton-sorted blocks for far points.

The grid hashes the reference points into cubic cells of side ``h`` (per sample) and compares each
query with the points of the 27 cells around its own. The result for a query is exact once its
k-th distance is no larger than the distance from the query to the outside of that 3x3x3 block (at
least ``h``); queries that fail are searched again with a larger cell, until the block holds the
whole sample, so the answer is the true kNN (ties aside) whatever the density.

Work is grouped by query cell: all queries of one cell share one candidate list, and cells of
similar size are padded together into chunks of bounded size (``chunk_elements`` distances), so
memory stays linear in N. Candidate distances come from one batched matrix product on coordinates
centred on each cell (well conditioned: all lie within about 2h of the centre); the k selected are
recomputed as coordinate differences, so returned distances are exact to rounding (0 for
duplicates). Queries far from everything else (whose grid block would hold most of the cloud) go
to :class:`_Blocks`: Morton-sorted blocks of 32 points and superblocks of 32 blocks with bounding
boxes, opened only where a box is nearer than an upper bound of the k-th distance.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

_OFFSETS = torch.tensor([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=torch.int64)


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
