"""Colour-agnostic tabletop segmentation of organized RGB-D frames: the support plane, the clusters above it,
their sizes and plausibility, and the target.

:func:`segment_tabletop` runs, for a batch of organized clouds ``(B,H,W,3)``:

1. the support plane (:func:`~dkpos.geometry.plane.segment_plane`: RANSAC on a subsample, least-squares
   refits), optionally with the robot's up axis as a prior;
2. the points above it: height along the normal in ``(min_height_m, max_height_m)``, and above the depth
   step at their depth (``depth_step_m2``);
3. clusters on the image grid (:mod:`~dkpos.geometry.tabletop_clusters`): 4-connected components of those
   pixels in which two neighbours join only if their depths differ by less than
   ``max(jump_abs_m, jump_rel * z)`` (the depth-jump comparator of PCL's
   ``OrganizedConnectedComponentSegmentation``); isolated flying pixels form their own tiny clusters,
   which ``min_pixels`` drops, so no outlier removal is needed. A horizontal run of joined pixels whose
   end points' feet on the plane do not both lie in the plane's footprint (the convex hull of its flat
   inliers, grown by a margin: the polygonal prism of PCL's tabletop pipeline) is left out, so a wall or
   a person beyond the table's edge is not joined to an object on it;
4. per cluster (the ``max_candidates`` largest per frame): its pixel count, the centroid of its points,
   its extents in the plane's frame (top height, footprint width and depth), the height of its lowest
   point, and plausibility flags;
5. the target: the best plausible candidate (:class:`TabletopResult` states the rule), or a status saying
   why there is none. Per-frame failures never raise.

Everything is batched (no loop over the batch or over pixels) and runs on the input's device and dtype.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Annotated, Literal

import torch
from torch import Tensor

from dkpos._checks import check_same_device, check_shape, check_tensor
from dkpos.config import Count, Fraction, NonNegative, Positive, Range, check_fields, check_rule
from dkpos.geometry.plane import _segment_plane, plane_basis
from dkpos.geometry.tabletop_clusters import Runs, cluster_flat, link_runs, runs

__all__ = ["TabletopConfig", "TabletopResult", "TabletopStatus", "segment_tabletop"]


class TabletopStatus(IntEnum):
    """Per-frame outcome of :func:`segment_tabletop` (``TabletopResult.status``)."""

    FOUND = 0  #: a plausible target was chosen
    NO_PLANE = 1  #: no support plane: too few valid points, none within the up prior, or too few inliers
    NO_CANDIDATE = 2  #: a plane, but no cluster of ``min_pixels`` above it
    NO_PLAUSIBLE = 3  #: clusters above the plane, none of them a plausible target


@dataclass
class TabletopConfig:
    """Settings of :func:`segment_tabletop` (SI units; angles in degrees where the name says so).

    The size ranges are a generous margin around the paper's targets (radius or side 2-15 cm, height
    2-30 cm): a footprint 2 cm to 35 cm across, a top 2 cm to 35 cm above the plane.
    """

    #: m, a point this close to the plane is its inlier (Open3D ``segment_plane``'s distance_threshold)
    distance_threshold_m: Annotated[float, Range(gt=0, le=0.2)] = 0.01
    #: RANSAC hypotheses per frame (Open3D's num_iterations)
    num_iterations: Annotated[int, Range(ge=1, le=100_000)] = 100
    #: every n-th row and column draw and score the hypotheses
    sample_stride: Annotated[int, Range(ge=1, le=64)] = 16
    #: every n-th row and column carry the least-squares refits and the footprint
    refine_stride: Annotated[int, Range(ge=1, le=64)] = 4
    refine_iterations: Annotated[int, Range(ge=0, le=50)] = 3
    #: deg, with an ``up`` prior: the plane's normal within this of it
    max_tilt_deg: Annotated[float, Range(ge=0, le=90)] = 30.0
    #: "dominant": the plane with most inliers; "lowest" / "highest": the farthest from / nearest to the
    #: camera among planes holding at least ``min_plane_fraction`` of the sampled points (the floor under a
    #: table / the table over a floor)
    plane_select: Literal["dominant", "lowest", "highest"] = "dominant"
    min_plane_fraction: Fraction = 0.1
    #: fewer inliers on the refit grid: no plane
    min_plane_inliers: Annotated[int, Range(ge=3)] = 50
    #: m, heights above the plane of the points that may belong to an object (the lower bound keeps the
    #: plane's noise out); a point higher than ``max_height_m`` (a shelf, the arm) is not considered
    min_height_m: Positive = 0.01
    max_height_m: Positive = 1.0
    #: m per m^2: a point at depth z counts as above the plane only if higher than ``depth_step_m2 * z^2``
    #: too, the Kinect v1's depth step there (2.85e-3 z^2 m per disparity code: 2.9 mm at 1 m, 2.6 cm at
    #: 3 m), so a far floor's quantisation and the plane's small error there raise no patch of it; 0: off
    depth_step_m2: NonNegative = 2.85e-3
    #: leave out the runs of pixels whose ends' feet on the plane lie outside its footprint grown by
    #: ``footprint_margin_m`` (m)
    footprint: bool = True
    footprint_margin_m: NonNegative = 0.03
    #: depth-jump criterion: 4-neighbours join if |dz| < max(jump_abs_m, jump_rel * z)
    jump_abs_m: Positive = 0.01
    jump_rel: Annotated[float, Range(ge=0, lt=1)] = 0.02
    #: smaller clusters are not candidates (flying pixels, speckle)
    min_pixels: Count = 30
    #: candidates kept per frame, the largest first
    max_candidates: Annotated[int, Range(ge=1, le=1024)] = 16
    #: m, plausible footprint width (across the view; the depth along the view must not exceed the maximum)
    width_range_m: Annotated[tuple[float, float], Range(gt=0)] = (0.02, 0.35)
    #: m, plausible height of a candidate's top above the plane
    height_range_m: Annotated[tuple[float, float], Range(gt=0)] = (0.02, 0.35)
    #: m, a candidate stands on the plane if its lowest point is at most this high
    max_gap_m: Positive = 0.03
    #: m, with an expected position: a candidate farther than this is not the target (None: no limit)
    expected_radius_m: Positive | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, self.min_height_m < self.max_height_m, ("min_height_m", "max_height_m"), "min < max")
        for name in ("width_range_m", "height_range_m"):
            lo, hi = getattr(self, name)
            check_rule(self, lo <= hi, (name,), "(low, high) with low <= high")


@dataclass(eq=False)
class TabletopResult:
    """The output of :func:`segment_tabletop`. ``K`` is ``max_candidates``; candidate tensors are padded,
    ``valid`` says which slots hold a candidate (the others hold 0 / NaN / False).

    The target is, among the plausible candidates, the one nearest the expected position when one is
    given (within ``expected_radius_m``); otherwise the one not cut off with the largest front area
    ``width * height``, a cut-off one only when no whole one is plausible.
    """

    plane: Tensor  #: ``(B,4)`` support plane ``(n, d)``, unit ``n`` toward the camera, ``n.x + d = 0``; NaN if none
    plane_ok: Tensor  #: ``(B,)`` bool, a plane was found
    plane_height: Tensor  #: ``(B,H,W)`` m, height of every pixel above the plane (NaN: invalid or no plane)
    distance_threshold: float  #: m, the plane's inlier band (``TabletopConfig.distance_threshold_m``)
    #: ``(P,)`` int64 the pixels above the plane that were clustered, flat indices into ``(B*H*W,)`` in raster
    #: order (``labels`` is built from them)
    pixel_index: Tensor
    pixel_slot: Tensor  #: ``(P,)`` int64 the candidate slot of each of them, -1 for none
    valid: Tensor  #: ``(B,K)`` bool, the slot holds a candidate; slots are ordered by pixel count, largest first
    pixels: Tensor  #: ``(B,K)`` int64 pixel count
    centroid: Tensor  #: ``(B,K,3)`` m, mean of the candidate's points (camera frame; its visible surface)
    height: Tensor  #: ``(B,K)`` m, height of its highest point above the plane
    bottom: Tensor  #: ``(B,K)`` m, height of its lowest point above the plane
    #: ``(B,K)`` m, extent along the plane's e1 (:func:`~dkpos.geometry.plane.plane_basis`: across the view)
    width: Tensor
    depth: Tensor  #: ``(B,K)`` m, extent along e2 (along the view; a lower bound: the back is hidden)
    size_ok: Tensor  #: ``(B,K)`` bool, width, depth and height within the configured ranges
    on_plane: Tensor  #: ``(B,K)`` bool, its lowest point within ``max_gap_m`` of the plane (it stands there)
    in_workspace: Tensor  #: ``(B,K)`` bool, its centroid inside the workspace box (True when none is given)
    #: ``(B,K)`` bool, it may continue out of sight (a flag, not a rejection): some pixel lies within about a
    #: refit-grid cell (``refine_stride`` px) of the image border or of an invalid area connected to it (the
    #: Kinect's blind margins, an area nearer than its minimum range)
    cut_off: Tensor
    plausible: Tensor  #: ``(B,K)`` bool, ``valid & size_ok & on_plane & in_workspace``
    target: Tensor  #: ``(B,)`` int64, slot of the target, -1 if none
    status: Tensor  #: ``(B,)`` int64, a :class:`TabletopStatus`
    num_clusters: Tensor  #: ``(B,)`` int64 clusters of ``min_pixels`` or more (may exceed K: the rest are dropped)

    @functools.cached_property
    def labels(self) -> Tensor:
        """``(B,H,W)`` int64: the candidate slot ``0..K-1`` of each pixel, -1 elsewhere (built on first use)."""
        out = torch.full((self.plane_height.numel(),), -1, dtype=torch.int64, device=self.pixel_index.device)
        out[self.pixel_index] = self.pixel_slot
        return out.view(self.plane_height.shape)

    @functools.cached_property
    def plane_inliers(self) -> Tensor:
        """``(B,H,W)`` bool: the pixels within ``distance_threshold`` of the plane (built on first use)."""
        return self.plane_height.abs() < self.distance_threshold

    def masks(self) -> Tensor:
        """``(B,K,H,W)`` bool: the pixels of each candidate."""
        K = self.valid.shape[1]
        return self.labels[:, None] == torch.arange(K, device=self.labels.device)[None, :, None, None]

    def target_mask(self) -> Tensor:
        """``(B,H,W)`` bool: the pixels of the target (all False where there is none)."""
        B, H, W = self.plane_height.shape
        out = torch.zeros(B * H * W, dtype=torch.bool, device=self.pixel_index.device)
        if self.pixel_index.numel():
            hit = (self.pixel_slot == self.target[self.pixel_index // (H * W)]) & (self.pixel_slot >= 0)
            out[self.pixel_index[hit]] = True
        return out.view(self.plane_height.shape)


# ------------------------------------------------------------------------------------------ footprint

_DIRECTIONS = 32  # support directions of the footprint polygon
_BINS = 1024  # angular bins of its radial function (a bin spans 0.35 deg: 6 mm at 1 m)


def _support_region(fit) -> Tensor:
    """``(B,Hr,Wr)`` bool: the refit grid's inliers that make up the support surface.

    Other surfaces cross the plane too: a wall behind the table cuts it in a band a few centimetres high,
    whose inliers would stretch the footprint along the whole wall. An inlier is kept where the steps to
    all four of its grid neighbours run within 45 deg of the plane (it lies inside a flat patch, not on a
    crease) and so are its four neighbours (specks of one or two cells go too). The footprint's margin
    makes up for the cell the erosion takes off the rim.
    """
    B = fit.plane.shape[0]
    Hr = fit.ref_rows
    Wr = fit.ref_cols
    p = fit.ref.view(B, 3, Hr, Wr)
    ok = fit.ref_valid.view(B, Hr, Wr)
    flat = ok.clone()
    n = fit.plane[:, :3, None, None]
    for dim in (2, 3):  # rows, columns
        m = p.shape[dim] - 1
        d = p.narrow(dim, 1, m) - p.narrow(dim, 0, m)  # (B,3,..) from each cell to its next neighbour
        dn = (d * n).sum(1)
        slope_ok = (2 * dn * dn < (d * d).sum(1)) & ok.narrow(dim - 1, 1, m) & ok.narrow(dim - 1, 0, m)
        flat.narrow(dim - 1, 0, m).logical_and_(slope_ok)  # the neighbour after
        flat.narrow(dim - 1, 1, m).logical_and_(slope_ok)  # the neighbour before
        flat.narrow(dim - 1, m, 1).zero_()
        flat.narrow(dim - 1, 0, 1).zero_()
    w = fit.ref_inliers.view(B, Hr, Wr) & flat
    inner = w.clone()  # eroded by one cell: a cell on the rim may straddle the edge and what lies beyond
    for dim in (1, 2):
        m = w.shape[dim] - 1
        inner.narrow(dim, 0, m).logical_and_(w.narrow(dim, 1, m))
        inner.narrow(dim, 1, m).logical_and_(w.narrow(dim, 0, m))
    return inner


def _footprint(fit, support: Tensor, coords_ref: Tensor, margin: float) -> tuple[Tensor, Tensor]:
    """The plane's footprint as a radial function: centre ``(B,2)`` in (e1, e2) and ``(B,_BINS)`` squared
    radii (m^2).

    The convex hull of the ``support`` cells ``(B,Hr,Wr)`` of the refit grid is the polygon of its support
    lines in ``_DIRECTIONS`` directions; its vertices are among each grid row's leftmost and rightmost
    cell (a plane maps to the image by a homography, which keeps convex hulls), so only those are
    projected. The radius of each bin is the largest of the polygon's radii at the bin's two edges, plus
    ``margin``.
    """
    B = fit.plane.shape[0]
    w = support
    Hr, Wr = w.shape[1:]
    cols = torch.arange(Wr, device=w.device)
    first = torch.where(w, cols, Wr).amin(-1).clamp_max(Wr - 1)  # (B,Hr)
    last = torch.where(w, cols, -1).amax(-1).clamp_min(0)
    has = w.any(-1)
    uv = coords_ref.view(B, 2, Hr, Wr)
    ends = torch.stack([first, last], 2)[:, None].expand(B, 2, Hr, 2)
    ext = uv.gather(3, ends).reshape(B, 2, 2 * Hr)  # (u, v) of each row's two ends
    ok = has[..., None].expand(B, Hr, 2).reshape(B, 2 * Hr)
    dt = coords_ref.dtype
    n_ok = ok.sum(1).clamp_min(1).to(dt)
    centre = (ext * ok[:, None]).sum(2) / n_ok[:, None]  # (B,2), inside the hull
    th = torch.arange(_DIRECTIONS, device=w.device, dtype=dt) * (2 * math.pi / _DIRECTIONS)
    dirs = torch.stack([th.cos(), th.sin()], 1)  # (D,2)
    proj = torch.einsum("dc,bcn->bdn", dirs, ext - centre[..., None])
    sup = torch.where(ok[:, None], proj, torch.full_like(proj, -math.inf)).amax(2).clamp_min(0)  # (B,D)
    # bin edges, equally spaced in the pseudo-angle of _inside_footprint, as unit directions
    a = torch.arange(_BINS + 1, device=w.device, dtype=dt) * (4.0 / _BINS)
    p = torch.where(a < 2, 1 - a, a - 3)
    edge = torch.stack([p, torch.where(a < 2, 1 - p.abs(), p.abs() - 1)], 1)
    edge = edge / edge.norm(dim=1, keepdim=True)
    cosd = edge @ dirs.t()  # (G+1,D)
    ratio = sup[:, None] / cosd[None].clamp_min(1e-9)
    rho = torch.where(cosd[None] > 1e-9, ratio, torch.full_like(ratio, math.inf)).amin(2)  # (B,G+1)
    return centre, (torch.maximum(rho[:, :-1], rho[:, 1:]) + margin).square()


def _inside_footprint(du: Tensor, dv: Tensor, b: Tensor, rho2: Tensor) -> Tensor:
    """Whether the feet ``(du, dv)`` ``(M,)`` (m, from the footprint's centre) of points of frames ``b`` lie
    within the radial function ``rho2`` ``(B,_BINS)`` (squared radii). The bin comes from the pseudo-angle
    ``1 - p`` (``dv >= 0``) or ``3 + p`` with ``p = du / (|du| + |dv|)``, monotonic in the angle, in [0, 4):
    no trigonometry per point."""
    s = du.abs() + dv.abs()
    p = du / s.clamp_min(torch.finfo(du.dtype).tiny)
    a = torch.where(dv >= 0, 1 - p, 3 + p)
    g = (a * (_BINS / 4)).long().clamp_(0, _BINS - 1)
    return du * du + dv * dv <= rho2.view(-1)[b * _BINS + g]


def _runs_outside(F: Tensor, b: Tensor, r: Runs, frame: tuple) -> Tensor:
    """``(R,)`` bool: the runs with an end point whose foot lies outside the footprint.

    The feet of a run's points are a short curve between those of its ends, and the footprint is convex:
    a run with both ends inside lies inside, up to that curve's bulge. A run with one end outside (a
    stretch of a wall beyond the table, or an object and the wall it touches at the same depth) is left
    out whole.
    """
    e1, e2, centre, rho2 = frame
    R = r.start.numel()
    ends = torch.cat([r.start, r.start + r.length - 1])
    p, bb = F[:3].index_select(1, ends), b[ends]
    basis = torch.cat([e1, e2, centre], 1).t().index_select(1, bb)  # (8,2R)
    du = (p * basis[:3]).sum(0).sub_(basis[6])
    dv = (p * basis[3:6]).sum(0).sub_(basis[7])
    inside = _inside_footprint(du, dv, bb, rho2)
    return ~(inside[:R] & inside[R:])


# ------------------------------------------------------------------------------------------ the stage


def segment_tabletop(
    cloud: Tensor,
    valid: Tensor | None = None,
    config: TabletopConfig | None = None,
    *,
    up: Tensor | None = None,
    workspace: Tensor | None = None,
    expected: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> TabletopResult:
    """Segment the objects standing on the support plane of each frame and choose the target.

    Args:
        cloud: ``(B,H,W,3)`` organized cloud, metres, camera frame (NaN: no reading).
        valid: ``(B,H,W)`` bool pixels to use (default: every finite one).
        config: :class:`TabletopConfig` (default: its defaults).
        up: ``(3,)`` or ``(B,3)`` the robot's up axis in the camera frame, when known: the plane's normal
            must lie within ``max_tilt_deg`` of it.
        workspace: ``(2,3)`` or ``(B,2,3)`` corners ``(low, high)`` (m) of an axis-aligned box in the camera
            frame; a candidate whose centroid is outside is not plausible.
        expected: ``(3,)`` or ``(B,3)`` an expected target position (m, camera frame): the target is the
            plausible candidate nearest to it.
        generator: the RANSAC draws (:func:`~dkpos.geometry.plane.segment_plane`).

    Returns:
        :class:`TabletopResult`.
    """
    cfg = TabletopConfig() if config is None else config
    if not isinstance(cfg, TabletopConfig):
        raise TypeError(f"config: expected a TabletopConfig, got {type(cfg).__name__}")
    fit = _segment_plane(
        cloud,
        valid,
        distance_threshold=cfg.distance_threshold_m,
        num_iterations=cfg.num_iterations,
        stride=cfg.sample_stride,
        refine_stride=cfg.refine_stride,
        up=up,
        max_angle=math.radians(cfg.max_tilt_deg),
        select=cfg.plane_select,
        min_fraction=cfg.min_plane_fraction,
        min_inliers=cfg.min_plane_inliers,
        refine_iterations=cfg.refine_iterations,
        generator=generator,
        dense_inliers=False,
    )
    B, H, W, _ = cloud.shape
    N = H * W
    dev, dt = cloud.device, cloud.dtype
    K = cfg.max_candidates
    box = _box(workspace, B, cloud)
    exp = _point("expected", expected, B, cloud)

    # ---- the points above the plane, compacted (in frame order: each frame's points are one slice)
    h = fit.height.view(-1)
    above = h > cfg.min_height_m
    if cfg.depth_step_m2 > 0:
        above &= h > cfg.depth_step_m2 * cloud[..., 2].reshape(-1).square()
    idx = above.nonzero().squeeze(1)
    hi = h[idx]
    low = (hi < cfg.max_height_m).nonzero().squeeze(1)  # few points are higher: tested on the compacted ones
    idx = idx[low]
    F = torch.empty((4, idx.numel()), dtype=dt, device=dev)  # x, y, z, height above the plane
    torch.stack(cloud.reshape(-1, 3).index_select(0, idx).unbind(1), out=F[:3])
    torch.index_select(hi, 0, low, out=F[3])
    b = idx // N
    pix = idx - b * N
    row = pix // W
    col = pix - row * W
    r = runs(idx, F[2], col, cfg.jump_abs_m, cfg.jump_rel)
    e1, e2, _ = plane_basis(fit.plane.nan_to_num(0.0))
    dead = None  # runs left out: some end's foot outside the footprint
    if cfg.footprint and idx.numel():
        ref_uv = torch.stack([(fit.ref * e1[..., None]).sum(1), (fit.ref * e2[..., None]).sum(1)], 1)
        centre, rho2 = _footprint(fit, _support_region(fit), ref_uv, cfg.footprint_margin_m)
        dead = _runs_outside(F, b, r, (e1, e2, centre, rho2))
    M = idx.numel()

    # ---- clusters and the K largest per frame
    root = link_runs(idx, F[2], row, r, W, cfg.jump_abs_m, cfg.jump_rel, dead)
    start, length = r.start, r.length
    R = start.numel()
    size = torch.zeros(R, dtype=torch.int64, device=dev).index_add_(0, root, length)
    b_run = b[start]
    cand = (root == torch.arange(R, device=dev)) & (size >= cfg.min_pixels)
    if dead is not None:
        cand &= ~dead  # a dead run is linked to nothing: its own root
    cand = cand.nonzero().squeeze(1)
    b_c, size_c = b_run[cand], size[cand]
    order = torch.argsort(b_c * (N + 1) + (N - size_c), stable=True)  # per frame, largest first
    num = torch.bincount(b_c, minlength=B)
    rank = torch.arange(cand.numel(), device=dev) - (torch.cumsum(num, 0) - num)[b_c[order]]
    root_slot = torch.full((R,), -1, dtype=torch.int64, device=dev)
    root_slot[cand[order]] = torch.where(rank < K, rank, -1)
    run_slot = root_slot[root]  # (R,)

    # ---- per-candidate statistics: per run (runs are contiguous slices), then per slot
    S = B * K
    seg_run = torch.where(run_slot >= 0, b_run * K + run_slot, S)  # S: the bin of dropped clusters
    ext = torch.full((S + 1, 6), -math.inf, dtype=dt, device=dev)
    sums = torch.zeros((S + 1, 3), dtype=torch.float64, device=dev)
    if M:
        basis = torch.cat([e1, e2], 1).t().index_select(1, b)  # (6,M) each point's frame's e1, e2
        uv = torch.empty((2, M), dtype=dt, device=dev)  # coordinates along the plane
        for j in (0, 1):
            torch.mul(F[0], basis[3 * j], out=uv[j]).addcmul_(F[1], basis[3 * j + 1]).addcmul_(F[2], basis[3 * j + 2])
        for j, q in enumerate((F[3], uv[0], uv[1])):  # height, u, v: largest and smallest
            ext[:, j].scatter_reduce_(0, seg_run, torch.segment_reduce(q, "max", lengths=length), reduce="amax")
            mn = torch.segment_reduce(q, "min", lengths=length)
            ext[:, 3 + j].scatter_reduce_(0, seg_run, mn.neg_(), reduce="amax")
        for j in range(3):
            sums[:, j].index_add_(0, seg_run, torch.segment_reduce(F[j], "sum", lengths=length).double())
    ext = ext[:S].view(B, K, 6)
    pixels = torch.zeros(S + 1, dtype=torch.int64, device=dev).index_add_(0, seg_run, length)[:S].view(B, K)
    occupied = pixels > 0
    centroid = (sums[:S] / pixels.view(-1, 1).clamp_min(1)).to(dt).view(B, K, 3)
    nan = torch.full_like(centroid[..., 0], math.nan)
    centroid = torch.where(occupied[..., None], centroid, nan[..., None])
    height = torch.where(occupied, ext[..., 0], nan)
    bottom = torch.where(occupied, -ext[..., 3], nan)
    width = torch.where(occupied, ext[..., 1] + ext[..., 4], nan)
    depth = torch.where(occupied, ext[..., 2] + ext[..., 5], nan)

    # ---- cut off: a run of the candidate lies next to the image border or an invalid area reaching it
    st = cfg.refine_stride
    near = _near_outside(fit.ref_valid.view(B, fit.ref_rows, fit.ref_cols))  # (B,Hr,Wr) on the refit grid
    Hr, Wr = near.shape[1:]
    cs = torch.zeros((B * Hr, Wr + 1), dtype=torch.int32, device=dev)
    cs[:, 1:] = torch.cumsum(near.view(B * Hr, Wr), 1)
    g_row = b_run * Hr + ((row[start] + st // 2) // st).clamp_max(Hr - 1)  # the nearest grid row
    c_lo = col[start] // st
    c_hi = (col[start + length - 1] + st - 1) // st
    edge_run = (cs[g_row, (c_hi + 1).clamp_max(Wr)] - cs[g_row, c_lo]) > 0
    cut = torch.zeros(S + 1, dtype=torch.int64, device=dev).index_add_(0, seg_run, edge_run.long())
    cut_off = (cut[:S] > 0).view(B, K) & occupied

    # ---- plausibility and the target
    (w_lo, w_hi), (h_lo, h_hi) = cfg.width_range_m, cfg.height_range_m
    size_ok = (width >= w_lo) & (width <= w_hi) & (depth <= w_hi) & (height >= h_lo) & (height <= h_hi)
    on_plane = bottom <= cfg.max_gap_m
    if box is None:
        in_ws = occupied.clone()
    else:
        in_ws = ((centroid >= box[:, None, 0]) & (centroid <= box[:, None, 1])).all(-1)
    plausible = occupied & size_ok & on_plane & in_ws
    if exp is None:
        key = torch.where(cut_off, 0.0, 1e3) + width * height  # plausible sizes give areas far below 1e3 m^2
    else:
        dist = (centroid - exp[:, None]).norm(dim=-1)
        key = -dist
        if cfg.expected_radius_m is not None:
            plausible_near = dist <= cfg.expected_radius_m
            key = torch.where(plausible_near, key, torch.full_like(key, -math.inf))
    key = torch.where(plausible, key, torch.full_like(key, -math.inf))
    best = key.argmax(1)
    has_target = torch.isfinite(key.gather(1, best[:, None])[:, 0])
    target = torch.where(has_target, best, -1)
    status = torch.full((B,), int(TabletopStatus.FOUND), dtype=torch.int64, device=dev)
    status = torch.where(~has_target, int(TabletopStatus.NO_PLAUSIBLE), status)
    status = torch.where(num == 0, int(TabletopStatus.NO_CANDIDATE), status)
    status = torch.where(~fit.ok, int(TabletopStatus.NO_PLANE), status)
    return TabletopResult(
        plane=fit.plane,
        plane_ok=fit.ok,
        plane_height=fit.height,
        distance_threshold=cfg.distance_threshold_m,
        pixel_index=idx,
        pixel_slot=run_slot[r.run],
        valid=occupied,
        pixels=pixels,
        centroid=centroid,
        height=height,
        bottom=bottom,
        width=width,
        depth=depth,
        size_ok=size_ok & occupied,
        on_plane=on_plane & occupied,
        in_workspace=in_ws & occupied,
        cut_off=cut_off,
        plausible=plausible,
        target=target,
        status=status,
        num_clusters=num,
    )


def _near_outside(valid: Tensor) -> Tensor:
    """``(B,h,w)`` bool cells of a validity grid next to the outside: the grid's border, or invalid cells
    4-connected to it (a Kinect's blind margins, an area nearer than its minimum range), grown by one cell."""
    B, h, w = valid.shape
    idx = (~valid).view(-1).nonzero().squeeze(1)
    out = torch.zeros(B * h * w, dtype=torch.bool, device=valid.device)
    if idx.numel():
        r, root = cluster_flat(torch.zeros_like(out, dtype=torch.float32), idx, h, w, 1.0, 0.0)
        p, q = idx[r.start], idx[r.start + r.length - 1]
        row = (p // w) % h
        touches = (row == 0) | (row == h - 1) | (p % w == 0) | (q % w == w - 1)
        comp = torch.zeros(r.start.numel(), dtype=torch.bool, device=valid.device)
        comp[root[touches]] = True
        out[idx] = comp[root][r.run]
    pad = torch.ones((B, h + 2, w + 2), dtype=torch.bool, device=valid.device)  # beyond the border: outside
    pad[:, 1:-1, 1:-1] = out.view(B, h, w)
    rows = pad[:, :-2] | pad[:, 1:-1] | pad[:, 2:]
    return rows[..., :-2] | rows[..., 1:-1] | rows[..., 2:]


def _point(name: str, x: Tensor | None, B: int, ref: Tensor) -> Tensor | None:
    if x is None:
        return None
    x = check_tensor(name, x)
    if not x.is_floating_point():
        raise TypeError(f"{name}: expected a floating-point tensor, got {x.dtype}")
    check_same_device("cloud", ref, **{name: x})
    if x.shape == (3,):
        x = x.expand(B, 3)
    check_shape(name, x, [B, 3], expected=f"(3,) or ({B},3)")
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: expected finite coordinates")
    return x.to(ref.dtype)


def _box(box: Tensor | None, B: int, ref: Tensor) -> Tensor | None:
    if box is None:
        return None
    box = check_tensor("workspace", box)
    if not box.is_floating_point():
        raise TypeError(f"workspace: expected a floating-point tensor, got {box.dtype}")
    check_same_device("cloud", ref, workspace=box)
    if box.shape == (2, 3):
        box = box.expand(B, 2, 3)
    check_shape("workspace", box, [B, 2, 3], expected=f"(2,3) or ({B},2,3)")
    if not bool(torch.isfinite(box).all()) or bool((box[:, 0] > box[:, 1]).any()):
        raise ValueError("workspace: expected finite corners (low, high) with low <= high")
    return box.to(ref.dtype)
