"""Point-cloud processing: statistical outlier removal, the target point cloud (TPC), frames.

The paper's "Point cloud processing" (statistical outlier removal with m = 25
neighbours and n = 4 standard deviations) and the target point cloud (TPC) of a
segmented region with its centroid, as batched torch code; its "TPC data
compression" is :mod:`~dkpos.geometry.simplify`.

Unorganized clouds are ``(B,N,3)`` with a ``(B,N)`` bool validity mask;
organized clouds are ``(B,H,W,3)`` with NaN where invalid (DESIGN.md).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from dkpos._checks import (
    check_finite,
    check_floating,
    check_int,
    check_same_device,
    check_same_dtype,
    check_shape,
    check_tensor,
)
from dkpos.geometry._organized import _padded_planes, _shifted
from dkpos.geometry.neighbors import knn_self, organized_knn_sum
from dkpos.geometry.transforms import transform_points
from dkpos.paper import SOR_NEIGHBOURS, SOR_STD_MUL

__all__ = [
    "neighbour_mean_distance",
    "sor_threshold",
    "statistical_outlier_removal",
    "statistical_outlier_removal_organized",
    "organized_neighbour_distances",
    "target_cloud",
    "cloud_centroid",
    "cloud_extents",
    "masked_quantile",
    "transform_cloud",
    "camera_pose_on_arm",
]

Semantics = Literal["pcl", "open3d"]


def _check_cloud(points: Tensor, valid: Tensor | None, name: str = "points") -> Tensor:
    check_shape(name, points, ["B", "N", 3], expected="(B,N,3)")
    check_floating(name, points)
    finite = torch.isfinite(points).all(-1)
    if valid is None:
        return finite
    check_shape("valid", valid, [points.shape[0], points.shape[1]], expected=f"({points.shape[0]},{points.shape[1]})")
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    check_same_device("points", points, valid=valid)
    return valid & finite


def _check_sor_args(k: int, std_mul: float) -> None:
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k: expected an int >= 1 (PCL's setMeanK), got {k!r}")
    if isinstance(std_mul, bool) or not isinstance(std_mul, (int, float)) or not math.isfinite(std_mul):
        raise ValueError(f"std_mul: expected a finite number >= 0, got {std_mul!r}")
    if std_mul < 0:
        # below the mean: the rule would drop most inliers of any cloud
        raise ValueError(f"std_mul: expected a finite number >= 0, got {std_mul!r}")


def _organized_input(points: Tensor, valid: Tensor | None) -> Tensor:
    """An organized ``(B,H,W,3)`` cloud with the points outside ``valid`` (B,H,W) set to NaN."""
    check_floating("points", points)
    if valid is None:
        return points
    check_shape("valid", valid, list(points.shape[:3]), expected=str(tuple(points.shape[:3])))
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    check_same_device("points", points, valid=valid)
    return torch.where(valid[..., None], points, torch.full_like(points, math.nan))


def neighbour_mean_distance(points: Tensor, valid: Tensor | None = None, k: int = SOR_NEIGHBOURS) -> Tensor:
    """The paper's neighbourhood average distance (NAD) of each point, exact.

    Args:
        points: ``(B,N,3)`` metres, or an organized ``(B,H,W,3)`` cloud (a
            Kinect frame, NaN invalid), whose structure makes the exact search
            fast (:func:`dkpos.geometry.neighbors.organized_knn_sum`; same
            result, the neighbours still searched among all the sample's points).
        valid: ``(B,N)`` / ``(B,H,W)`` bool (default: finite points).
        k: neighbours, the point itself excluded (PCL's ``setMeanK``).

    Returns:
        ``(B,N)`` / ``(B,H,W)``: mean distance to the ``min(k, n_valid - 1)``
        nearest other points; NaN for invalid points and where a sample has no
        other point.
    """
    if isinstance(points, Tensor) and points.dim() == 4:
        check_shape("points", points, ["B", "H", "W", 3], expected="(B,N,3) or (B,H,W,3)")
        cloud = _organized_input(points, valid)
        _check_sor_args(k, 1.0)
        total, n, _ = organized_knn_sum(cloud, k)
        s = total / n.clamp_min(1).to(total.dtype)
        return torch.where(n > 0, s, torch.full_like(s, math.nan))
    valid = _check_cloud(points, valid)
    _check_sor_args(k, 1.0)
    dist, _ = knn_self(points, k, valid)
    finite = torch.isfinite(dist)
    n = finite.sum(-1)
    s = torch.where(finite, dist, torch.zeros_like(dist)).sum(-1) / n.clamp_min(1).to(dist.dtype)
    return torch.where(valid & (n > 0), s, torch.full_like(s, math.nan))


def sor_threshold(
    scores: Tensor, std_mul: float = SOR_STD_MUL, semantics: Semantics = "pcl", flatten_from: int = 1
) -> tuple[Tensor, Tensor]:
    """Keep mask and threshold ``mu + std_mul * sigma`` from per-point NAD scores.

    Args:
        scores: ``(B,...)`` scores; NaN marks points that take no part (invalid
            or no neighbours); ``+inf`` marks points that are outliers by
            construction (no neighbour found in an organized window) and are
            left out of the statistics.
        std_mul: the paper's n.
        semantics: ``"pcl"``: mean and sample std (n-1) over the scored
            points, keep ``score <= threshold``. ``"open3d"``: Open3D's
            ``remove_statistical_outlier``: points with score 0 (all
            neighbours duplicates) count in the mean's denominator but not in
            its sum and are dropped, keep ``0 < score < threshold``.
        flatten_from: dims from here on are one sample.

    Returns:
        ``keep`` (same shape as ``scores``, bool) and ``threshold`` ``(B,)``
        (float64; NaN when a sample has fewer than two scored points, in
        which case all its scored points are kept).
    """
    if semantics not in ("pcl", "open3d"):
        raise ValueError(f"semantics: expected 'pcl' or 'open3d', got {semantics!r}")
    check_tensor("scores", scores)
    if scores.dim() < 2:
        raise ValueError(f"scores: expected a (B,N,...) tensor, got {tuple(scores.shape)}")
    if not scores.is_floating_point():
        raise TypeError(f"scores: expected floating scores, got {scores.dtype}")
    _check_sor_args(1, std_mul)
    flatten_from = check_int("flatten_from", flatten_from, low=1, high=scores.dim() - 1)
    s = scores.flatten(flatten_from).to(torch.float64)
    part = torch.isfinite(s)
    n = part.sum(-1).to(torch.float64)
    s0 = torch.where(part, s, torch.zeros_like(s))
    if semantics == "pcl":
        mu = s0.sum(-1) / n.clamp_min(1)
        dev = torch.where(part, s - mu[:, None], torch.zeros_like(s))
    else:
        pos = part & (s > 0)
        mu = torch.where(pos, s, torch.zeros_like(s)).sum(-1) / n.clamp_min(1)
        dev = torch.where(pos, s - mu[:, None], torch.zeros_like(s))
    var = dev.square().sum(-1) / (n - 1).clamp_min(1)
    thr = mu + std_mul * var.sqrt()
    thr = torch.where(n >= 2, thr, torch.full_like(thr, math.nan))
    few = (n < 2)[:, None]
    if semantics == "pcl":
        keep = part & ((s <= thr[:, None]) | few)
    else:
        keep = part & (s > 0) & ((s < thr[:, None]) | few)
    return keep.view(scores.shape), thr


def statistical_outlier_removal(
    points: Tensor,
    valid: Tensor | None = None,
    k: int = SOR_NEIGHBOURS,
    std_mul: float = SOR_STD_MUL,
    semantics: Semantics = "pcl",
    return_scores: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Statistical outlier removal (paper, "Point cloud processing"), exact kNN.

    PCL's ``StatisticalOutlierRemoval`` with ``setMeanK(k)`` and
    ``setStddevMulThresh(std_mul)``: the mean distance ``s_i`` of each point to
    its k nearest other points; mean ``mu`` and sample standard deviation
    ``sigma`` of ``s`` over the sample's valid points; outliers have
    ``s_i > mu + std_mul * sigma``. Equals Open3D's
    ``remove_statistical_outlier(nb_neighbors=k + 1, std_ratio=std_mul)``
    (which counts the point itself), exactly so with ``semantics="open3d"``.
    Paper: k = 25, std_mul = 4.

    Args:
        points: ``(B,N,3)`` metres (any frame), or an organized ``(B,H,W,3)``
            cloud (NaN invalid): same exact result, much faster on Kinect
            frames (see :func:`neighbour_mean_distance`).
        valid: ``(B,N)`` / ``(B,H,W)`` bool (default: finite points).
        k, std_mul: see above. semantics: see :func:`sor_threshold`.
        return_scores: also return the scores ``s`` (NaN invalid).

    Returns:
        ``keep`` ``(B,N)`` / ``(B,H,W)`` bool (False for invalid points), and
        the scores if asked.

    Speed (``benchmarks/bench_geometry.py``, a 640x480 Kinect frame, 2-core
    CPU, one torch thread): the organized input runs an image-window search
    whose every result is certified exact, with grown windows and a
    bounding-box tree for the rest: 1.5 s against Open3D's KD-tree 1.8 s
    (1.1-1.2x) and SciPy's cKDTree 2.9 s, the same kept set. The unorganized
    input uses the grid search alone: 13 s (0.13x Open3D); use it for target
    clouds (thousands of points) and give whole frames organized. For a fast
    approximation see :func:`statistical_outlier_removal_organized`.
    """
    scores = neighbour_mean_distance(points, valid, k)
    _check_sor_args(k, std_mul)
    keep, _ = sor_threshold(scores, std_mul, semantics)
    return (keep, scores) if return_scores else keep


def _disk_offsets(window: int) -> list[tuple[int, int]]:
    """Offsets of the image disk of radius ``window // 2`` (centre excluded), nearest first."""
    R = window // 2
    offs = [(dy, dx) for dy in range(-R, R + 1) for dx in range(-R, R + 1) if 0 < dy * dy + dx * dx <= R * R]
    return sorted(offs, key=lambda o: (o[0] ** 2 + o[1] ** 2, o))


def organized_neighbour_distances(cloud: Tensor, window: int = 7) -> Tensor:
    """Squared distances from each pixel's point to the points of its image neighbourhood.

    The neighbourhood is the disk of radius ``window // 2`` pixels inside the
    ``window x window`` square (28 pixels for ``window = 7``), nearest first.

    Args:
        cloud: ``(B,H,W,3)`` organized cloud, NaN where invalid.
        window: odd window side (pixels), >= 3.

    Returns:
        ``(O,B,H,W)`` squared distances (m^2), one map per offset of
        :func:`_disk_offsets`; ``inf`` for invalid or off-image neighbours and
        for every neighbour of an invalid point. Each pair is computed once
        and shared by its two pixels.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    if not isinstance(window, int) or isinstance(window, bool) or window < 3 or window % 2 == 0:
        raise ValueError(f"window: expected an odd int >= 3, got {window!r}")
    B, H, W, _ = cloud.shape
    offs = _disk_offsets(window)
    index = {o: i for i, o in enumerate(offs)}
    c = cloud.permute(3, 0, 1, 2)  # (3,B,H,W)
    out = cloud.new_full((len(offs), B, H, W), math.inf)
    buf = cloud.new_empty((3, B, H, W))
    acc = cloud.new_empty((B, H, W))
    for dy, dx in offs:
        if (dy, dx) < (0, 0):
            continue  # the mirror offset fills it
        h, w = H - abs(dy), W - abs(dx)
        if h <= 0 or w <= 0:
            continue
        y0, x0 = max(0, -dy), max(0, -dx)  # pixel p
        y1, x1 = max(0, dy), max(0, dx)  # its neighbour p + (dy, dx)
        diff = torch.sub(c[:, :, y0 : y0 + h, x0 : x0 + w], c[:, :, y1 : y1 + h, x1 : x1 + w], out=buf[:, :, :h, :w])
        dd = torch.sum(diff.square_(), 0, out=acc[:, :h, :w])
        out[index[(dy, dx)], :, y0 : y0 + h, x0 : x0 + w] = dd
        out[index[(-dy, -dx)], :, y1 : y1 + h, x1 : x1 + w] = dd
    return out.nan_to_num_(nan=math.inf, posinf=math.inf)


def _sum_k_smallest(d2: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """Sum of the distances (sqrt of ``d2`` ``(O,...)``, consumed in place) to the k nearest, and their count.

    With few candidates to drop (``O - k <= 4``) the sum is the total minus
    the ``O - k`` largest, kept by a running insertion over the maps (pure
    elementwise min/max into preallocated buffers, no sort); otherwise a
    top-k. Infinite (missing) candidates are dropped first.
    """
    O = d2.shape[0]
    e = O - k
    if e > 4:
        vals = torch.topk(d2, k, dim=0, largest=False, sorted=False).values
        fin = torch.isfinite(vals)
        return torch.where(fin, vals, 0.0).sqrt_().sum(0), fin.sum(0)
    d = d2.sqrt_()
    fin = torch.isfinite(d)
    n_all = fin.sum(0)
    total = torch.where(fin, d, 0.0).sum(0)
    top = [torch.full_like(total, -math.inf) for _ in range(e)]
    hi = torch.empty_like(total)
    for i in range(O):
        v = d[i]
        for j in range(e):
            torch.maximum(top[j], v, out=hi)
            torch.minimum(top[j], v, out=v)
            top[j], hi = hi, top[j]
    n_inf = O - n_all
    for t in top:
        total -= torch.where(torch.isfinite(t), t, 0.0)
    n = (n_all - (e - n_inf).clamp_min(0)).clamp_min(0)
    return total, n


def _disk_window_sums(cloud: Tensor, k: int, window: int, band_elements: int | None = None) -> tuple[Tensor, Tensor]:
    """Sum of the ``min(k, n)`` smallest distances to the ``n`` valid points of each pixel's disk, and ``n``.

    Banded (a few rows at a time, so that the band's ``window^2`` distance maps stay in cache), the
    distances of a band to the whole square come from strided views of padded coordinate planes in
    a few large operations; the disk's valid distances are summed with a 0/1 weight (no branch), and
    the ``O - k`` largest disk distances (O the disk's size; missing neighbours sit at a far point, so
    they are the largest) are tracked by a running median-of-three insertion and subtracted where
    they are real. Needs ``O - k`` small (the default 28 - 25 = 3).
    """
    B, H, W, _ = cloud.shape
    R = window // 2
    offs = _disk_offsets(window)
    e = len(offs) - k
    planes, valid, far = _padded_planes(cloud, R)
    X, Y, Z = planes.unbind(0)
    V = torch.zeros((B, H + 2 * R, W + 2 * R), dtype=cloud.dtype, device=cloud.device)
    V[:, R : R + H, R : R + W] = valid.to(cloud.dtype)
    disk = torch.zeros((window, window), dtype=cloud.dtype, device=cloud.device)
    for dy, dx in offs:
        disk[dy + R, dx + R] = 1.0
    disk_idx = [(dy + R) * window + (dx + R) for dy, dx in offs]
    total = cloud.new_empty((B, H, W))
    count = cloud.new_empty((B, H, W))
    if band_elements is None:  # in cache, and small ops below torch's parallel grain (only big ops threaded)
        band_elements = 1 << 14
    rows = max(1, min(H, band_elements // max(B * W, 1)))
    dbuf = cloud.new_empty((window, window, B, rows, W))
    tbuf = torch.empty_like(dbuf)
    top = cloud.new_empty((max(e, 1), B, rows, W))
    for r0 in range(0, H, rows):
        r1 = min(H, r0 + rows)
        h = r1 - r0
        d, tmp = dbuf[:, :, :, :h], tbuf[:, :, :, :h]
        for plane, first in ((X, True), (Y, False), (Z, False)):
            c = plane[:, R + r0 : R + r1, R : R + W]
            torch.sub(_shifted(plane, R, r0, r1, W, R), c, out=d if first else tmp)
            if first:
                d.square_()
            else:
                d.addcmul_(tmp, tmp)
        d.sqrt_()
        torch.mul(_shifted(V, R, r0, r1, W, R), disk[:, :, None, None, None], out=tmp)
        count[:, r0:r1] = tmp.sum((0, 1))
        total[:, r0:r1] = tmp.mul_(d).sum((0, 1))
        if e > 0:
            dv = d.view(window * window, B, h, W)
            t = list(top[:, :, :h].unbind(0))
            for x in t:
                x.fill_(-math.inf)
            for i in disk_idx:  # the e largest, sorted: insert v, drop the smallest
                v = dv[i]
                for level in range(e - 1, 0, -1):
                    torch.clamp(v, min=t[level], max=t[level - 1], out=t[level])
                torch.maximum(t[0], v, out=t[0])
            for x in t:  # those that are real neighbours are not among the k nearest
                total[:, r0:r1] -= torch.where(x < 0.5 * far, x, 0.0)
    return total, count


def statistical_outlier_removal_organized(
    cloud: Tensor,
    k: int = SOR_NEIGHBOURS,
    std_mul: float = SOR_STD_MUL,
    window: int = 7,
    semantics: Semantics = "pcl",
    return_scores: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Statistical outlier removal on an organized (Kinect) cloud, neighbours from an image window (fast).

    The k nearest neighbours of a pixel's point are taken, by 3-D distance,
    among the points of its image neighbourhood: the disk of radius
    ``window // 2`` pixels (28 candidates for the default 7, so that the
    k = 25 nearest are the candidates less the 3 farthest, found without a
    sort). This is PCL's organized neighbour search, bounded. It agrees with
    the exact kNN where the true neighbours project inside the disk (smooth
    surfaces at Kinect resolution) and differs at depth edges, grazing
    surfaces and isolated pixels; the tests and ``bench_geometry.py`` report
    the agreement. A point with no valid neighbour in its window is an
    outlier (score inf, left out of the statistics); with fewer than k
    valid, the mean is over those found. On a 640x480 Kinect frame with
    planted flying pixels it keeps the same points as the exact mode for
    99.8% of them, in 0.15 s on one thread (10-12x Open3D's exact KD-tree
    removal, ``bench_geometry.py``): banded in cache, branch-free, with the
    3 farthest candidates kept by a median-of-three insertion (when the disk
    holds at most k + 4 candidates; otherwise a top-k).

    Args:
        cloud: ``(B,H,W,3)`` points (m, any frame), NaN invalid.
        k: neighbours (paper 25); at most the disk's size.
        std_mul: paper 4. window: odd side of the square holding the disk.
        semantics, return_scores: as in :func:`statistical_outlier_removal`.

    Returns:
        ``keep`` ``(B,H,W)`` bool, and the scores ``(B,H,W)`` if asked.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    _check_sor_args(k, std_mul)
    if not isinstance(window, int) or isinstance(window, bool) or window < 3 or window % 2 == 0:
        raise ValueError(f"window: expected an odd int >= 3, got {window!r}")
    n_cand = len(_disk_offsets(window))
    if k > n_cand:
        raise ValueError(f"k: expected at most {n_cand} (the window-{window} disk's size), got {k}")
    with torch.no_grad():
        cl = cloud.detach()
        if n_cand - k <= 4:
            sum_d, n = _disk_window_sums(cl, k, window)
            n = torch.minimum(n, torch.full_like(n, k))
        else:
            d2 = organized_neighbour_distances(cl, window)
            sum_d, n = _sum_k_smallest(d2, k)
            del d2
        valid = torch.isfinite(cl).all(-1)
        s = sum_d / n.clamp_min(1).to(sum_d.dtype)
        s = torch.where(n > 0, s, math.inf)
        s = torch.where(valid, s, math.nan)
        keep, _ = sor_threshold(s, std_mul, semantics)
    return (keep, s) if return_scores else keep


def target_cloud(cloud: Tensor, mask: Tensor, max_points: int | None = None) -> tuple[Tensor, Tensor]:
    """The target point cloud (TPC): the valid points of a segmented region, packed.

    Args:
        cloud: ``(B,H,W,3)`` organized cloud (m), NaN invalid.
        mask: ``(B,1,H,W)`` bool region (the recognised target, or the
            end-effector blob).
        max_points: cap on N (the first points in raster order are kept).

    Returns:
        ``points`` ``(B,N,3)`` (raster order; padding rows are 0) and
        ``valid`` ``(B,N)`` bool, N the largest count in the batch (at least
        1). Differentiable with respect to ``cloud``.
    """
    check_shape("cloud", cloud, ["B", "H", "W", 3], expected="(B,H,W,3)")
    check_floating("cloud", cloud)
    B, H, W, _ = cloud.shape
    check_shape("mask", mask, [B, 1, H, W], expected=f"({B},1,{H},{W})")
    if mask.dtype != torch.bool:
        raise TypeError(f"mask: expected a bool mask, got {mask.dtype}")
    check_same_device("cloud", cloud, mask=mask)
    if max_points is not None:
        max_points = check_int("max_points", max_points, low=1)
    if H * W == 0:  # no pixel: one padding row per sample
        return cloud.new_zeros((B, 1, 3)), torch.zeros((B, 1), dtype=torch.bool, device=cloud.device)
    # the rows and columns some sample's region touches, so the finiteness test and the packing read the
    # regions' union box, not whole frames; raster order inside the box is the frame's raster order
    m = mask[:, 0]
    rows, cols = m.any(2).any(0).nonzero(), m.any(1).any(0).nonzero()
    if rows.numel():
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        cloud, m = cloud[:, r0:r1, c0:c1], m[:, r0:r1, c0:c1]
        H, W = r1 - r0, c1 - c0
    sel = m & torch.isfinite(cloud).all(-1)
    flat = sel.reshape(B, H * W)
    counts = flat.sum(1)
    n = max(int(counts.max()) if B else 0, 1)
    if max_points is not None:
        n = min(n, max_points)
    # each selected pixel's slot is its rank in its row's raster order (nonzero walks rows in that order): a
    # linear pass, where sorting every pixel of the frame to move the selected ones first cost most of the time
    b, idx = flat.nonzero(as_tuple=True)
    slot = torch.arange(b.numel(), device=b.device) - (torch.cumsum(counts, 0) - counts)[b]
    if max_points is not None:
        b, idx, slot = b[slot < n], idx[slot < n], slot[slot < n]
    pts = cloud.new_zeros((B, n, 3)).index_put((b, slot), cloud.reshape(B, H * W, 3)[b, idx])
    valid = torch.zeros((B, n), dtype=torch.bool, device=cloud.device)
    valid[b, slot] = True
    return pts, valid


def cloud_centroid(points: Tensor, valid: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Centroid of the valid (or weighted) points of each cloud.

    Args:
        points: ``(B,N,3)`` (or organized ``(B,H,W,3)``) metres.
        valid: bool ``(B,N)`` / ``(B,H,W)`` mask, or float weights of that
            shape (a soft mask, differentiable). Default: finite points.

    Returns:
        ``centroid`` ``(B,3)`` (NaN where ``ok`` is False) and ``ok`` ``(B,)``
        bool: the sample had at least one valid point (positive weight). A
        non-finite point or weight takes no part.
    """
    check_floating("points", points)
    if points.dim() == 4:
        check_shape("points", points, ["B", "H", "W", 3], expected="(B,N,3) or (B,H,W,3)")
        if valid is not None:
            check_shape("valid", valid, list(points.shape[:3]), expected=str(tuple(points.shape[:3])))
            valid = valid.flatten(1, 2)
        points = points.flatten(1, 2)
    check_shape("points", points, ["B", "N", 3], expected="(B,N,3) or (B,H,W,3)")
    finite = torch.isfinite(points).all(-1)
    if valid is None:
        w = finite.to(points.dtype)
    else:
        check_shape("valid", valid, list(points.shape[:2]), expected=str(tuple(points.shape[:2])))
        check_same_device("points", points, valid=valid)
        if valid.dtype != torch.bool and not valid.is_floating_point():
            raise TypeError(f"valid: expected a bool mask or floating weights, got {valid.dtype}")
        w = valid.to(points.dtype) if valid.dtype == torch.bool else valid.to(points.dtype)
        w = torch.where(finite & torch.isfinite(w), w, torch.zeros_like(w))
    p = torch.where(finite[..., None], points, torch.zeros_like(points))
    s = w.sum(1)
    ok = s > 0
    c = (w[..., None] * p).sum(1) / torch.where(ok, s, torch.ones_like(s))[:, None]
    return torch.where(ok[:, None], c, torch.full_like(c, math.nan)), ok


def masked_quantile(x: Tensor, mask: Tensor, q: float) -> Tensor:
    """Per-row quantile ``q`` in [0,1] of ``x`` ``(B,N)`` over ``mask`` (nearest rank); NaN for empty rows."""
    if x.shape[1] == 0:
        return x.new_full((x.shape[0],), math.nan)
    big = torch.finfo(x.dtype).max
    xs = torch.sort(torch.where(mask, x, torch.full_like(x, big)), dim=1).values
    n = mask.sum(1)
    i = torch.round(q * (n - 1).clamp_min(0).to(x.dtype)).to(torch.int64)
    v = xs.gather(1, i[:, None])[:, 0]
    return torch.where(n > 0, v, torch.full_like(v, math.nan))


def cloud_extents(points: Tensor, valid: Tensor, up: Tensor | None = None, trim: float = 0.02) -> tuple[Tensor, Tensor]:
    """Trimmed extents (m) of each cloud along its principal axes: how big a segmented region is in 3-D.

    The extent along a direction is the spread of the points' projections between the ``trim`` and ``1 - trim``
    quantiles (nearest rank), so a few flying pixels do not count. Without ``up`` the directions are the
    eigenvectors of the points' covariance; with ``up`` (the support's normal, the base frame's up axis in the
    camera frame) they are the footprint's principal axes in the plane orthogonal to ``up`` and ``up`` itself,
    as the tabletop segmentation measures its candidates.

    Args:
        points: ``(B,N,3)`` metres.
        valid: ``(B,N)`` bool, the points that count.
        up: ``(B,3)`` or ``(3,)``, need not be unit length; None: the 3-D principal axes.
        trim: the share of the points left out at either end of each direction, in [0, 0.5).

    Returns:
        ``(extents (B,3), ok (B,))``: without ``up`` the three principal extents, largest first; with ``up``
        ``(footprint long, footprint short, along up)``. ``ok`` where a sample has at least 3 valid finite
        points (NaN extents elsewhere).
    """
    check_shape("points", points, ["B", "N", 3], expected="(B,N,3)")
    check_floating("points", points)
    B = points.shape[0]
    check_shape("valid", valid, [B, points.shape[1]], expected=f"({B},{points.shape[1]})")
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool mask, got {valid.dtype}")
    check_same_device("points", points, valid=valid)
    if isinstance(trim, bool) or not isinstance(trim, (int, float)) or not 0 <= trim < 0.5:
        raise ValueError(f"trim: expected a number in [0, 0.5), got {trim!r}")
    use = valid & torch.isfinite(points).all(-1)
    ok = use.sum(1) >= 3
    w = use.to(points.dtype)
    p = torch.where(use[..., None], points, torch.zeros_like(points))
    n = w.sum(1).clamp_min(1)
    mean = (p * w[..., None]).sum(1) / n[:, None]
    d = (p - mean[:, None]) * w[..., None]
    if up is None:
        cov = d.transpose(1, 2) @ d / n[:, None, None]
        axes = torch.linalg.eigh(cov).eigenvectors.flip(-1).transpose(1, 2)  # (B,3,3) rows, largest first
    else:
        check_same_device("points", points, up=up)
        up = up.to(points.dtype).expand(B, 3) if up.shape == (3,) else up.to(points.dtype)
        check_shape("up", up, [B, 3], expected=f"(3,) or ({B},3)")
        u = up / up.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        flat = d - (d * u[:, None]).sum(-1, keepdim=True) * u[:, None]  # the footprint: d without its up part
        cov = flat.transpose(1, 2) @ flat / n[:, None, None]
        ev = torch.linalg.eigh(cov).eigenvectors  # the smallest is ~up, the largest the footprint's long axis
        axes = torch.stack([ev[..., 2], torch.linalg.cross(u, ev[..., 2], dim=-1), u], 1)
    proj = p @ axes.transpose(1, 2)  # (B,N,3)
    ext = torch.stack(
        [masked_quantile(proj[..., i], use, 1 - trim) - masked_quantile(proj[..., i], use, trim) for i in range(3)], -1
    )
    return torch.where(ok[:, None], ext, torch.full_like(ext, math.nan)), ok


def transform_cloud(points: Tensor, T: Tensor) -> Tensor:
    """Map a cloud into another frame (paper, "Coordinate frames transforming").

    Args:
        points: ``(B,N,3)`` or organized ``(B,H,W,3)`` in frame b (NaN stays NaN).
        T: ``(B,4,4)`` ``T_a_b`` (e.g. ``T_base_cam``).

    Returns:
        the points in frame a, same shape.
    """
    check_shape("T", T, ["B", 4, 4], expected="(B,4,4)")
    check_shape("points", points, ["...", 3], expected="(B,N,3) or (B,H,W,3)")
    if points.dim() not in (3, 4):
        raise ValueError(f"points: expected (B,N,3) or (B,H,W,3), got {tuple(points.shape)}")
    if points.shape[0] != T.shape[0]:
        raise ValueError(f"T: expected batch {points.shape[0]} like points, got {T.shape[0]}")
    Tb = T.reshape(T.shape[0], *([1] * (points.dim() - 2)), 4, 4)
    return transform_points(Tb, points)


def camera_pose_on_arm(T_base_ee: Tensor, T_ee_cam: Tensor) -> Tensor:
    """``T_base_cam = T_base_ee @ T_ee_cam`` for an eye-in-hand camera (``(...,4,4)`` each, broadcast, finite)."""
    for name, T in (("T_base_ee", T_base_ee), ("T_ee_cam", T_ee_cam)):
        check_shape(name, T, ["...", 4, 4])
        check_floating(name, T)
        check_finite(name, T)
    check_same_dtype("T_base_ee", T_base_ee, T_ee_cam=T_ee_cam)
    check_same_device("T_base_ee", T_base_ee, T_ee_cam=T_ee_cam)
    return T_base_ee @ T_ee_cam
