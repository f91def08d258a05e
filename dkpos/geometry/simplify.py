"""The paper's average-distance simplification ("TPC data compression") of point clouds, batched."""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from dkpos._checks import check_number, check_same_device, check_shape
from dkpos.geometry.cloud import _check_cloud

__all__ = ["average_distance_simplify"]


def _cell_keys(points: Tensor, valid: Tensor, cell_size: Tensor) -> tuple[Tensor, Tensor]:
    """Flat cube-grid keys ``(B,N)`` over each sample's bounding cube (invalid points: key -1) and cells per side."""
    big = torch.finfo(points.dtype).max
    lo = torch.where(valid[..., None], points, torch.full_like(points, big)).amin(1)  # (B,3)
    hi = torch.where(valid[..., None], points, torch.full_like(points, -big)).amax(1)
    any_valid = valid.any(1)
    lo = torch.where(any_valid[:, None], lo, torch.zeros_like(lo))
    hi = torch.where(any_valid[:, None], hi, torch.zeros_like(hi))
    side = (hi - lo).amax(-1)  # the bounding cube's side: the largest coordinate difference
    n = (torch.floor(side / cell_size) + 1).clamp(1, 2**20).to(torch.int64)  # cells per side, (B,)
    c = torch.floor((points - lo[:, None]) / cell_size[:, None, None]).nan_to_num(0).to(torch.int64)
    c = torch.minimum(c.clamp_min(0), (n - 1)[:, None, None])
    nn = n[:, None]
    key = (c[..., 0] * nn + c[..., 1]) * nn + c[..., 2]
    size = n**3
    base = torch.cumsum(size, 0) - size
    key = key + base[:, None]
    return torch.where(valid, key, torch.full_like(key, -1)), n


def _in_cell_mean_distance(xyz: Tensor, counts: Tensor, starts: Tensor, budget: int = 1 << 22) -> Tensor:
    """Mean distance of each point to the other points of its cell (points sorted by cell); inf if alone."""
    M = counts.numel()
    out = torch.full((xyz.shape[0],), math.inf, dtype=xyz.dtype, device=xyz.device)
    order = torch.argsort(counts)
    cs_sorted = counts[order]
    s = 0
    while s < M:
        n = int(cs_sorted[s])
        # cells with up to 2x this occupancy share one padded chunk
        hi_n = 2 * n
        e_lim = int(torch.searchsorted(cs_sorted, torch.tensor(hi_n, device=counts.device), right=True))
        nmax = int(cs_sorted[e_lim - 1])
        per = max(1, budget // max(nmax * nmax, 1))
        e = min(e_lim, s + per)
        cells = order[s:e]
        nmax = int(cs_sorted[e - 1])
        j = torch.arange(nmax, device=xyz.device)
        ok = j < counts[cells, None]
        pos = torch.where(ok, starts[cells, None] + j, torch.zeros_like(j))
        p = xyz[pos]  # (C,n,3)
        d = torch.cdist(p, p) if nmax > 1 else p.new_zeros((p.shape[0], 1, 1))
        pair = ok[:, :, None] & ok[:, None, :]
        d = torch.where(pair, d, torch.zeros_like(d))
        nc = counts[cells].to(xyz.dtype)
        mean = d.sum(-1) / (nc[:, None] - 1).clamp_min(1)
        mean = torch.where((nc > 1)[:, None], mean, torch.full_like(mean, math.inf))
        out[pos[ok]] = mean[ok]
        s = e
    return out


def _largest_remainder(quota: Tensor, cell_b: Tensor, target: Tensor, B: int) -> Tensor:
    """Integer per-cell counts from real quotas, summing exactly to ``target`` ``(B,)`` per sample."""
    base = torch.floor(quota)
    frac = quota - base
    short = target - torch.zeros(B, dtype=quota.dtype, device=quota.device).index_add_(0, cell_b, base)
    # rank cells inside each sample by decreasing remainder; ties in a scrambled (hashed) cell order,
    # so that the extra points do not pile up at one end of the grid
    scramble = torch.argsort((torch.arange(quota.numel(), device=quota.device) * 2654435761) % 2147483647)
    order = scramble[torch.argsort((cell_b.to(quota.dtype) * 4.0 - frac)[scramble], stable=True)]
    rank = torch.empty_like(order)
    counts = torch.bincount(cell_b, minlength=B)
    first = torch.cumsum(counts, 0) - counts
    rank[order] = torch.arange(order.numel(), device=order.device) - first[cell_b[order]]
    return (base + (rank < short[cell_b]).to(quota.dtype)).to(torch.int64)


def average_distance_simplify(
    points: Tensor,
    valid: Tensor | None = None,
    cell_size: float | Tensor = 0.01,
    keep_ratio: float = 0.5,
    allocation: Literal["proportional", "equalize"] = "proportional",
) -> Tensor:
    """The paper's average-distance simplification ("TPC data compression"), batched.

    A cube grid of side ``cell_size`` (the paper's L) covers each sample's
    bounding cube (side: the largest coordinate difference of its points).
    In each cube, the average distance of every point to the other points of
    the cube is computed (step III), and the points with the smallest average
    distance (the most surrounded ones) are dropped first (step IV) until
    the cube holds its quota. Quotas keep ``round(keep_ratio * n_valid)``
    points per sample exactly:

    - ``"proportional"`` (the paper): each cube keeps ``keep_ratio`` of its
      points (largest-remainder rounding), so a dense cube loses more points
      than a sparse one in proportion to its size.
    - ``"equalize"``: every cube keeps at most a common cap ``t`` (solved so
      the total is met), so dense cubes lose a larger *fraction* and sparse
      cubes keep everything: the output density evens out.

    Args:
        points: ``(B,N,3)`` metres. valid: ``(B,N)`` bool (default: finite).
        cell_size: L in metres, scalar or ``(B,)``.
        keep_ratio: the paper's xi in ``[0, 1]``.
        allocation: see above.

    Returns:
        ``keep`` ``(B,N)`` bool (False for invalid points).
    """
    valid = _check_cloud(points, valid)
    keep_ratio = check_number("keep_ratio", keep_ratio, low=0.0, high=1.0)
    if allocation not in ("proportional", "equalize"):
        raise ValueError(f"allocation: expected 'proportional' or 'equalize', got {allocation!r}")
    B, N, _ = points.shape
    if N == 0:
        return torch.zeros(B, 0, dtype=torch.bool, device=points.device)
    if isinstance(cell_size, Tensor):
        check_same_device("points", points, cell_size=cell_size)
    elif isinstance(cell_size, bool) or not isinstance(cell_size, (int, float)):
        raise TypeError(f"cell_size: expected a number or a tensor, got {type(cell_size).__name__}")
    L = torch.as_tensor(cell_size, dtype=points.dtype, device=points.device)
    if L.dim() == 0:
        L = L.expand(B)
    check_shape("cell_size", L, [B], expected=f"a scalar or ({B},)")
    if not bool((L > 0).all()) or not bool(torch.isfinite(L).all()):
        raise ValueError("cell_size: expected positive finite cube sides (m)")
    with torch.no_grad():
        key, _ = _cell_keys(points.detach(), valid, L)
        flat = key.reshape(-1)
        sel = (flat >= 0).nonzero().squeeze(1)
        keep = torch.zeros(B * N, dtype=torch.bool, device=points.device)
        if sel.numel() == 0:
            return keep.view(B, N)
        order = sel[torch.argsort(flat[sel], stable=True)]
        _, counts = torch.unique_consecutive(flat[order], return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        xyz = points.detach().reshape(-1, 3)[order]
        avg = _in_cell_mean_distance(xyz, counts, starts)
        cell_b = torch.div(order[starts], N, rounding_mode="floor")
        n_valid = valid.sum(1).to(points.dtype)
        target = torch.round(keep_ratio * n_valid)
        cf = counts.to(points.dtype)
        if allocation == "proportional":
            quota = cf * keep_ratio
        else:
            # water-filling: find t_b with sum_c min(n_c, t_b) = target_b (bisection, vectorized over samples)
            lo_t = torch.zeros(B, dtype=points.dtype, device=points.device)
            hi_t = torch.zeros(B, dtype=points.dtype, device=points.device).scatter_reduce(
                0, cell_b, cf, "amax", include_self=True
            )
            for _ in range(60):
                mid = 0.5 * (lo_t + hi_t)
                tot = torch.zeros_like(mid).index_add_(0, cell_b, torch.minimum(cf, mid[cell_b]))
                below = tot < target
                lo_t = torch.where(below, mid, lo_t)
                hi_t = torch.where(below, hi_t, mid)
            quota = torch.minimum(cf, hi_t[cell_b])
            # the cap can overshoot by round-off; the largest-remainder step fixes the total
            quota = quota * (target / torch.zeros_like(target).index_add_(0, cell_b, quota).clamp_min(1e-12))[cell_b]
            quota = torch.minimum(quota, cf)
        q_int = _largest_remainder(quota, cell_b, target, B)
        # within each cell, rank by decreasing average distance: the ones with the smallest go first
        cell_id = torch.repeat_interleave(torch.arange(counts.numel(), device=points.device), counts)
        big = float(avg[torch.isfinite(avg)].max()) + 1.0 if bool(torch.isfinite(avg).any()) else 1.0
        avg_f = torch.where(torch.isfinite(avg), avg, torch.full_like(avg, big))
        span = 2.0 * big + 1.0
        o2 = torch.argsort(cell_id.to(torch.float64) * span - avg_f.to(torch.float64), stable=True)
        rank = torch.empty_like(o2)
        rank[o2] = torch.arange(o2.numel(), device=o2.device) - starts[cell_id[o2]]
        kept = rank < q_int[cell_id]
        keep[order[kept]] = True
    return keep.view(B, N)
