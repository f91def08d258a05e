"""Clusters of organized clouds on the image grid: connected components with a depth-jump criterion.

Two 4-neighbours join if ``|z_a - z_b| < max(jump_abs, jump_rel * min(z_a, z_b))``: PCL's
``OrganizedConnectedComponentSegmentation`` with a depth-dependent Euclidean comparator (a Kinect's depth
noise and step grow with depth). The tabletop segmentation (:mod:`dkpos.geometry.tabletop`) clusters the
points above the support plane with it.

Algorithm, on the sorted flat indices of the pixels to cluster (every frame's pixels one slice): horizontal
runs first (consecutive pixels of a row that pass the criterion, so a run is a contiguous slice); then each
pixel whose upper neighbour lies in a run (a binary search among the runs' starts) and passes the
criterion links the two runs (one link per stretch of pixels linking the same two runs); union-find joins
the runs (hooking the larger root onto the smaller, pointer jumping, rounds until every link shares a
root). Past the input mask, only the pixels clustered are touched: the cost follows their number.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from dkpos._checks import check_same_device, check_shape, check_tensor

__all__ = ["organized_clusters"]


class Runs(NamedTuple):
    """Horizontal runs of a sorted set of pixels (positions are into the set, not the image)."""

    run: Tensor  #: ``(M,)`` int64 run of each pixel
    start: Tensor  #: ``(R,)`` int64 position of each run's first pixel
    length: Tensor  #: ``(R,)`` int64 pixels of each run
    joined: Tensor  #: ``(M-1,)`` bool pixel ``i+1`` continues the run of pixel ``i``


def _jump_ok(za: Tensor, zb: Tensor, jump_abs: float, jump_rel: float) -> Tensor:
    tol = torch.minimum(za, zb).mul_(jump_rel).clamp_min_(jump_abs)
    return (za - zb).abs_() < tol


def runs(idx: Tensor, zi: Tensor, col: Tensor, jump_abs: float, jump_rel: float) -> Runs:
    """Runs of the pixels at sorted flat indices ``idx`` ``(M,)`` with depths ``zi`` and columns ``col``."""
    M = idx.numel()
    dev = idx.device
    joined = (idx[1:] - idx[:-1] == 1) & (col[1:] != 0) & _jump_ok(zi[1:], zi[:-1], jump_abs, jump_rel)
    new_run = torch.ones(M, dtype=torch.bool, device=dev)
    new_run[1:] = ~joined
    run = torch.cumsum(new_run, 0).sub_(1)
    start = new_run.nonzero().squeeze(1)
    length = torch.diff(start, append=start.new_tensor([M]))
    return Runs(run, start, length, joined)


def link_runs(
    idx: Tensor,
    zi: Tensor,
    row: Tensor,
    r: Runs,
    W: int,
    jump_abs: float,
    jump_rel: float,
    dead: Tensor | None = None,
) -> Tensor:
    """``(R,)`` int64 root of every run: the first run of its component (see the module). Runs marked in
    ``dead`` ``(R,)`` bool link to nothing (each is its own component)."""
    R = r.start.numel()
    dev = idx.device
    if R == 0:
        return torch.zeros(0, dtype=torch.int64, device=dev)
    first = idx[r.start]  # flat index of each run's first pixel, increasing
    q = idx - W  # the upper neighbour
    above = (torch.searchsorted(first, q, right=True) - 1).clamp_min_(0)  # the last run starting at or before q
    off = q - first[above]
    link = (row > 0) & (off >= 0) & (off < r.length[above])
    pos = (r.start[above] + off).clamp_(0, idx.numel() - 1)
    link &= _jump_ok(zi, zi[pos], jump_abs, jump_rel)
    dup = torch.zeros_like(link)
    dup[1:] = r.joined & link[:-1] & (above[1:] == above[:-1])
    keep = (link & ~dup).nonzero().squeeze(1)
    u, v = r.run[keep], above[keep]
    if dead is not None:
        alive = ~(dead[u] | dead[v])
        u, v = u[alive], v[alive]
    return _union_find(torch.arange(R, device=dev), u, v)


def _union_find(parent: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """Every node's root (the smallest node of its component) of the graph on ``parent``'s nodes with edges
    ``(u, v)``: each round hooks the larger root of every unjoined pair onto the smaller one, then jumps
    pointers to the roots; rounds repeat until every pair shares a root."""
    while u.numel():
        pu, pv = parent[u], parent[v]
        differ = pu != pv
        if not bool(differ.any()):
            break
        pu, pv, u, v = pu[differ], pv[differ], u[differ], v[differ]
        parent.scatter_reduce_(0, torch.maximum(pu, pv), torch.minimum(pu, pv), reduce="amin")
        while True:
            gp = parent[parent]
            if torch.equal(gp, parent):
                break
            parent = gp
    return parent


def cluster_flat(z: Tensor, idx: Tensor, H: int, W: int, jump_abs: float, jump_rel: float) -> tuple[Runs, Tensor]:
    """Runs and run roots of the pixels ``idx`` (sorted flat indices into ``(B*H*W,)`` depths ``z``)."""
    pix = idx % (H * W)
    row = pix // W
    col = pix - row * W
    zi = z[idx]
    r = runs(idx, zi, col, jump_abs, jump_rel)
    return r, link_runs(idx, zi, row, r, W, jump_abs, jump_rel)


def organized_clusters(
    cloud: Tensor, mask: Tensor, jump_abs: float = 0.01, jump_rel: float = 0.02, min_pixels: int = 1
) -> tuple[Tensor, Tensor]:
    """Clusters of an organized cloud: 4-connected components of ``mask`` whose neighbours join only across
    a small depth step (see the module).

    Args:
        cloud: ``(B,H,W,3)`` organized cloud (m; NaN invalid) or ``(B,H,W)`` depth z (m).
        mask: ``(B,H,W)`` bool pixels to cluster (invalid points are left out).
        jump_abs: m; jump_rel: dimensionless: neighbours join if ``|dz| < max(jump_abs, jump_rel * z)``.
        min_pixels: smaller components get no label.

    Returns:
        ``labels`` ``(B,H,W)`` int64: ``0..C_b-1`` per frame, numbered by the raster order of their first
        pixel, -1 outside; ``counts`` ``(B,)`` int64 ``C_b``.
    """
    check_tensor("cloud", cloud)
    if not cloud.is_floating_point():
        raise TypeError(f"cloud: expected a floating-point tensor, got {cloud.dtype}")
    if cloud.dim() == 4 and cloud.shape[-1] == 3:
        z = cloud[..., 2]
    elif cloud.dim() == 3:
        z = cloud
    else:
        raise ValueError(f"cloud: expected (B,H,W,3) or (B,H,W), got {tuple(cloud.shape)}")
    B, H, W = z.shape
    check_shape("mask", mask, [B, H, W], expected=str((B, H, W)))
    if mask.dtype != torch.bool:
        raise TypeError(f"mask: expected a bool mask, got {mask.dtype}")
    check_same_device("cloud", cloud, mask=mask)
    jump_abs, jump_rel = _nonneg("jump_abs", jump_abs), _nonneg("jump_rel", jump_rel)
    if isinstance(min_pixels, bool) or not isinstance(min_pixels, int) or min_pixels < 1:
        raise ValueError(f"min_pixels: expected an int >= 1, got {min_pixels!r}")
    zf = z.reshape(-1)
    idx = (mask.reshape(-1) & torch.isfinite(zf)).nonzero().squeeze(1)
    labels = torch.full((B * H * W,), -1, dtype=torch.int64, device=z.device)
    counts = torch.zeros(B, dtype=torch.int64, device=z.device)
    if idx.numel():
        r, root = cluster_flat(zf, idx, H, W, jump_abs, jump_rel)
        R = r.start.numel()
        size = torch.zeros(R, dtype=torch.int64, device=z.device).index_add_(0, root, r.length)
        keep = (root == torch.arange(R, device=z.device)) & (size >= min_pixels)
        b_run = idx[r.start] // (H * W)
        counts = torch.bincount(b_run[keep], minlength=B)
        rank = torch.cumsum(keep, 0) - 1 - (torch.cumsum(counts, 0) - counts)[b_run]  # per-frame raster rank
        run_label = torch.where(keep, rank, -1)[root]
        labels[idx] = torch.where(keep[root], run_label, -1)[r.run]
    return labels.view(B, H, W), counts


def _nonneg(name: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {v!r}")
    return float(v)
