"""The table plane a target stands on, found in the depth around its region.

:func:`support_height` gives, per sample, the height of the supporting plane
along ``up``; :func:`~dkpos.geometry.fitting.primitive_centroid` uses it as the
target's bottom (the lowest rim is often hidden by the arm or lost at the depth
edge).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_int, check_number, check_same_device, check_shape
from dkpos.geometry.fitting import _vec

__all__ = ["support_height"]


def support_height(
    cloud: Tensor,
    mask: Tensor,
    up: Tensor,
    radius_m: float = 0.3,
    below_m: float = 0.2,
    bin_m: float = 0.002,
    min_points: int = 50,
    exclude_px: int = 3,
    stride: int = 2,
) -> Tensor:
    """Height along ``up`` of the plane an object stands on (a table top), from the organized cloud.

    A horizontal support is the most populated height around the object: of
    the points within ``radius_m`` of the object horizontally (its own
    pixels, grown by ``exclude_px``, left out), from ``below_m`` under its
    lowest point to 5 mm above it, the histogram of heights (bins of
    ``bin_m``) peaks at the support; the peak is refined to the median of
    the heights within two bins of it. A wall or the arm spread over many
    heights and do not make a peak. This is the table-plane step of tabletop
    perception (PCL's tabletop detectors fit the plane first), restricted
    to planes orthogonal to the known ``up``.

    Args:
        cloud: ``(B,H,W,3)`` organized cloud (m, NaN invalid).
        mask: ``(B,1,H,W)`` bool object region.
        up: ``(3,)`` or ``(B,3)`` the support's normal in the cloud's frame.
        min_points: fewer points in the peak: no support found.
        stride: every ``stride``-th row and column is used (a plane has points to spare).

    Returns:
        ``(B,)`` support height (m) along the unit ``up``; NaN where none was found.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    B, H, W, _ = cloud.shape
    check_shape("mask", mask, [B, 1, H, W], expected=f"({B},1,{H},{W})")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask: expected bool, got {mask.dtype}")
    check_same_device("cloud", cloud, mask=mask)
    radius_m = check_number("radius_m", radius_m, low=0.0, low_open=True)
    below_m = check_number("below_m", below_m, low=0.0, low_open=True)
    bin_m = check_number("bin_m", bin_m, low=0.0, low_open=True)
    if (below_m + 0.005) / bin_m > _MAX_BINS:
        raise ValueError(f"bin_m: expected at most {_MAX_BINS} bins over below_m + 5 mm, got bin_m = {bin_m}")
    min_points = check_int("min_points", min_points, low=1)
    exclude_px = check_int("exclude_px", exclude_px, low=0)
    stride = check_int("stride", stride, low=1)
    u = _vec("up", up, B, cloud, (0.0, 0.0, 1.0), nonzero=True)
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-30)
    obj_pts = cloud[mask[:, 0]]  # the object at full resolution: its lowest point matters
    counts_obj = mask.flatten(1).sum(1)
    cloud_full = cloud
    cloud = cloud[:, ::stride, ::stride]
    grown = _grow(mask[:, 0, ::stride, ::stride], -(-exclude_px // stride))
    n_px = cloud.shape[1] * cloud.shape[2]  # spelled out: -1 is ambiguous for an empty batch
    pts = cloud.reshape(B, n_px, 3)
    finite = torch.isfinite(pts).all(-1)
    p = torch.where(finite[..., None], pts, torch.zeros_like(pts))
    h = (p * u[:, None]).sum(-1)
    around = finite & ~grown.reshape(B, n_px)
    # the object's centre and its lowest height (1% quantile) from its own points, packed per sample
    owner = torch.repeat_interleave(torch.arange(B, device=cloud.device), counts_obj)
    ok_pts = torch.isfinite(obj_pts).all(-1)
    h_obj = (torch.nan_to_num(obj_pts) * u[owner]).sum(-1)
    obj = mask[:, 0] & torch.isfinite(cloud_full).all(-1)
    n_obj = obj.flatten(1).sum(1).clamp_min(1).to(torch.float64)
    centre = _ordered_sum(torch.where(obj[..., None], cloud_full, 0.0).flatten(1, 2).to(torch.float64), 1)
    centre = (centre / n_obj[:, None]).to(cloud.dtype)
    low = _packed_low_quantile(h_obj, ok_pts, owner, B, 0.01)
    horiz = (p - centre[:, None]) - ((p - centre[:, None]) * u[:, None]).sum(-1, keepdim=True) * u[:, None]
    lo = low - below_m
    n_bins = int(math.ceil((below_m + 0.005) / bin_m))
    k = torch.floor((h - lo[:, None]) / bin_m)
    sel = around & (horiz.norm(dim=-1) <= radius_m) & (k >= 0) & (k < n_bins) & torch.isfinite(low)[:, None]
    k = torch.where(sel, k, torch.zeros_like(k)).to(torch.int64)
    counts = torch.zeros(B, n_bins, dtype=torch.int64, device=cloud.device).scatter_add_(1, k, sel.to(torch.int64))
    peak = counts.argmax(1)
    found = counts.gather(1, peak[:, None])[:, 0] >= min_points
    near = sel & ((k - peak[:, None]).abs() <= 2)
    height = _ordered_sum(torch.where(near, h, 0.0).to(torch.float64), 1) / near.sum(1).clamp_min(1)
    height = height.to(h.dtype)
    return torch.where(found, height, torch.full_like(height, math.nan))


#: bins of the support-height histogram at most (a tiny ``bin_m`` would ask for memory without bound)
_MAX_BINS = 1 << 20


def _ordered_sum(x: Tensor, dim: int) -> Tensor:
    """Sum along ``dim`` in a fixed order (a scan): the result does not depend on the thread count, so runs
    with 1 and with N threads per process (e.g. 1 vs 2 DDP processes) give the same bits."""
    return torch.cumsum(x, dim).select(dim, -1) if x.shape[dim] else x.sum(dim)


def _grow(mask: Tensor, r: int) -> Tensor:
    """Binary dilation of ``(B,H,W)`` bool masks by a ``(2r+1)^2`` square (separable shifted ORs)."""
    out = mask.clone()
    for axis in (1, 2):
        src = out.clone()
        n = src.shape[axis]
        for k in range(1, min(r, n - 1) + 1):
            out.narrow(axis, k, n - k).logical_or_(src.narrow(axis, 0, n - k))
            out.narrow(axis, 0, n - k).logical_or_(src.narrow(axis, k, n - k))
    return out


def _packed_low_quantile(h: Tensor, ok: Tensor, owner: Tensor, B: int, q: float) -> Tensor:
    """Per-sample ``q`` quantile (nearest rank) of packed values ``h`` ``(P,)`` owned by ``owner``; NaN if none."""
    big = torch.finfo(h.dtype).max
    key = torch.where(ok, h, torch.full_like(h, big))
    # sort by (owner, value): one sort of the object's pixels, not of whole frames
    order = torch.argsort(key, stable=True)
    order = order[torch.argsort(owner[order], stable=True)]
    n = torch.zeros(B, dtype=torch.int64, device=h.device).index_add_(0, owner, ok.to(torch.int64))
    total = torch.bincount(owner, minlength=B)
    start = torch.cumsum(total, 0) - total
    rank = torch.round(q * (n - 1).clamp_min(0).to(h.dtype)).to(torch.int64)
    idx = (start + rank).clamp(max=max(h.numel() - 1, 0))
    v = key[order][idx] if h.numel() else torch.zeros(B, dtype=h.dtype, device=h.device)
    return torch.where(n > 0, v, torch.full_like(v, math.nan))
