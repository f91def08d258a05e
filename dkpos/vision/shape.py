"""Outer contour and the paper's 7 shape features (paper, "Object recognition", features I-VII).

Batched, without tracing chains one pixel at a time. The outer 8-connected
boundary chain that ``cv2.findContours(RETR_EXTERNAL, CHAIN_APPROX_NONE)``
follows (Suzuki-Abe / Moore tracing) is the crack loop between the region and
the outer background (the 4-connected background component that reaches
the image border), walked pixel by pixel. Each lattice corner where that
loop passes decides one step from its 2x2 neighbourhood alone:

- two region pixels side by side over two outer-background pixels: a side
  step (length 1);
- three region pixels around one outer-background pixel (a concave corner),
  or two diagonal region pixels with an outer-background pixel on a free
  diagonal (one visit per such pixel): a diagonal step (length sqrt(2));
- one region pixel (a convex corner): no step.

So the number of contour points (chain steps) and the perimeter
(``cv2.arcLength(contour, closed=True)``) are sums of 2x2 pattern counts over
the whole batch. The outer background is found by 4-connected components of
the complement on a canvas cropped to the union of the regions' boxes plus a
one-pixel ring. Longest axis and the boundary rectangle only need the
region's convex hull, whose vertices are among the pixels that are extreme
both in their row and in their column; those few candidates are compared
pairwise, per image, in one batched tensor.

The azimuth (feature V). The paper defines it as the angle between the
longest axis and the image x axis. That angle changes when the camera or the
object turns in the image plane, and for a near-circle (a sphere's disc) the
longest axis is any of many almost equal diameters, so the angle is arbitrary
pixel noise. Feature V here is the paper's angle measured from the region's
own principal axis instead of from the image x axis, weighted by how elongated
the region is::

    azimuth = e * |wrap(phi - theta)|,   e = 1 - sqrt(lambda_2 / lambda_1)

``phi`` is the paper's angle of the longest axis, ``theta`` the angle of the
major axis of the second central moments (``lambda_1 >= lambda_2`` their
eigenvalues, the moments of the union of the pixel squares), ``wrap`` folds an
angle difference into (-pi/2, pi/2]. So it is in [0, pi/2), 0 for a disc or a
square (``e = 0``: no axis) and for an ellipse (the longest axis is the major
axis), and ``(1 - r) atan(r)`` for an ``r : 1`` rectangle (the longest axis is
a diagonal). It does not change under translation or in-plane rotation beyond
pixelisation; the paper's angle is kept as ``axis_angle``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from dkpos.vision._util import as_hard_mask, check_mask
from dkpos.vision.components import component_runs, connected_components, largest_runs

__all__ = ["FEATURE_NAMES", "RegionProperties", "region_properties", "shape_features", "contour_counts"]

#: The paper's input vector order (features I-VII). ``azimuth`` (V) is the paper's angle of the longest axis
#: measured from the region's principal axis and weighted by its elongation (see the module docstring), so that
#: it is invariant to in-plane rotation and carries no weight for a near-circle.
FEATURE_NAMES: tuple[str, ...] = (
    "contour_points",
    "perimeter",
    "area",
    "longest_axis",
    "azimuth",
    "rectangle_flatness",
    "shape_coefficient",
)


class RegionProperties(NamedTuple):
    """Per-region measurements, each ``(B,)`` (lengths in pixels, angles in radians)."""

    contour_points: Tensor  #: steps of the closed outer 8-connected boundary chain (1 for a single pixel)
    perimeter: Tensor  #: sum of step lengths (1 side, sqrt(2) diagonal), loop closed
    area: Tensor  #: pixels of the region
    longest_axis: Tensor  #: largest distance between two boundary pixel centres
    #: feature V: ``elongation * |axis_angle - principal_angle|`` (folded into [0, pi/2)), rotation invariant
    azimuth: Tensor
    #: the paper's azimuth: angle of the longest axis to the image x axis (u right, v down), in (-pi/2, pi/2]
    axis_angle: Tensor
    principal_angle: Tensor  #: angle of the second moments' major axis to the image x axis, (-pi/2, pi/2]
    elongation: Tensor  #: ``1 - sqrt(lambda_2 / lambda_1)`` of the second moments (pixel squares), in [0, 1)
    rect_length: Tensor  #: side of the boundary rectangle along the longest axis (encloses the pixel squares)
    rect_width: Tensor  #: side of the boundary rectangle perpendicular to the longest axis
    rectangle_flatness: Tensor  #: short side / long side of the boundary rectangle, in (0, 1]
    shape_coefficient: Tensor  #: area / perimeter^2 (0 when the perimeter is 0, a single pixel)
    straight_steps: Tensor  #: side steps of the chain
    diagonal_steps: Tensor  #: diagonal steps of the chain
    box: Tensor  #: ``(B,4)`` int64 bounding rows/columns ``(row_min, row_max, col_min, col_max)``
    valid: Tensor  #: ``(B,)`` bool, False for an empty mask (all measurements 0 then)

    def features(self) -> Tensor:
        """``(B,7)`` in the paper's order (:data:`FEATURE_NAMES`)."""
        return torch.stack([getattr(self, n) for n in FEATURE_NAMES], dim=-1)


def _region_canvas(m: Tensor, largest: bool) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Paint each image's region onto a small canvas: its box plus a 1-pixel background ring.

    Works from the mask's runs (no dense pass over the full images beyond
    finding the runs). Returns ``(canvas (B,Hc,Wc) bool, box (B,4) int64, valid (B,), area (B,) int64)``.
    """
    b, h, w = m.shape
    dev = m.device
    runs = component_runs(m[:, None], connectivity=8)
    r = runs.start.numel()
    if r == 0:
        z = torch.zeros(b, dtype=torch.int64, device=dev)
        canvas = torch.zeros(b, 2, 2, dtype=torch.bool, device=dev)
        return canvas, torch.zeros(b, 4, dtype=torch.int64, device=dev), z.bool(), z
    keep = largest_runs(runs, b) if largest else torch.ones(r, dtype=torch.bool, device=dev)
    start, end, img = runs.start[keep], runs.end[keep], runs.image[keep]
    row = (start // w) % h
    c0, c1 = start % w, end % w
    big = h + w + 1
    r0 = torch.full((b,), big, dtype=torch.int64, device=dev).scatter_reduce_(0, img, row, "amin")
    r1 = torch.full((b,), -1, dtype=torch.int64, device=dev).scatter_reduce_(0, img, row, "amax")
    k0 = torch.full((b,), big, dtype=torch.int64, device=dev).scatter_reduce_(0, img, c0, "amin")
    k1 = torch.full((b,), -1, dtype=torch.int64, device=dev).scatter_reduce_(0, img, c1, "amax")
    valid = r1 >= 0
    box = torch.stack([r0, r1, k0, k1], -1) * valid[:, None]
    area = torch.zeros(b, dtype=torch.int64, device=dev).scatter_add_(0, img, end - start + 1)
    hc = int((box[:, 1] - box[:, 0] + 1).amax()) + 2
    wc = int((box[:, 3] - box[:, 2] + 1).amax()) + 2
    # run -> canvas coordinates, then difference painting on the flat canvas (each run ends before the ring)
    cy = row - box[img, 0] + 1
    base = (img * hc + cy) * wc - box[img, 2] + 1
    d = torch.zeros(b * hc * wc + 1, dtype=torch.int8, device=dev)
    d.index_put_((base + c0,), torch.ones_like(c0, dtype=torch.int8), accumulate=True)
    d.index_put_((base + c1 + 1,), torch.full_like(c1, -1, dtype=torch.int8), accumulate=True)
    canvas = torch.cumsum(d[:-1], 0, dtype=torch.int8).view(b, hc, wc) > 0
    return canvas, box, valid, area


def contour_counts(region: Tensor, outer: Tensor) -> tuple[Tensor, Tensor]:
    """Side and diagonal steps of the outer boundary chain of each region.

    Args:
        region: ``(B,H,W)`` bool, one 8-connected region per image, not touching the border.
        outer: ``(B,H,W)`` bool, the outer background (4-connected to the border).

    Returns:
        ``(straight, diagonal)`` ``(B,)`` int64 step counts.
    """
    r, o = region, outer
    tl, tr, bl, br = r[:, :-1, :-1], r[:, :-1, 1:], r[:, 1:, :-1], r[:, 1:, 1:]
    otl, otr, obl, obr = o[:, :-1, :-1], o[:, :-1, 1:], o[:, 1:, :-1], o[:, 1:, 1:]
    straight = (
        (tl & tr & obl & obr) | (otl & otr & bl & br) | (tl & bl & otr & obr) | (otl & obl & tr & br)
    )  # the four side patterns are mutually exclusive
    concave = (otl & tr & bl & br) | (tl & otr & bl & br) | (tl & tr & obl & br) | (tl & tr & bl & obr)
    saddle_main = tl & br & ~tr & ~bl  # free diagonal: tr, bl
    saddle_anti = tr & bl & ~tl & ~br
    s = straight.sum((-2, -1))
    d = (
        concave.sum((-2, -1))
        + (saddle_main & otr).sum((-2, -1))
        + (saddle_main & obl).sum((-2, -1))
        + (saddle_anti & otl).sum((-2, -1))
        + (saddle_anti & obr).sum((-2, -1))
    )
    return s, d


def _hull_candidates(region: Tensor) -> Tensor:
    """Pixels extreme both in their row and in their column (a superset of the convex hull's vertices)."""
    r = region.to(torch.int32)
    row_c = r.cumsum(-1)
    col_c = r.cumsum(-2)
    row_n = r.sum(-1, keepdim=True)
    col_n = r.sum(-2, keepdim=True)
    row_ext = (row_c == 1) | (row_c == row_n)
    col_ext = (col_c == 1) | (col_c == col_n)
    return region & row_ext & col_ext


def _principal_axis(canvas: Tensor, area: Tensor) -> tuple[Tensor, Tensor]:
    """Major-axis angle ``(B,)`` in (-pi/2, pi/2] and elongation ``(B,)`` in [0, 1) of each canvas region.

    The second central moments of the union of the region's unit pixel squares (the pixel centres'
    moments plus 1/12 on the diagonal), from exact int64 sums, so the result does not depend on the
    batch or the summation order. Empty regions give (0, 0).
    """
    c = canvas.to(torch.int64)
    b, hc, wc = canvas.shape
    xs = torch.arange(wc, dtype=torch.int64, device=canvas.device)
    ys = torch.arange(hc, dtype=torch.int64, device=canvas.device)
    cols, rows = c.sum(1), c.sum(2)  # (B,Wc) pixels per column, (B,Hc) per row
    n = area
    sx, sy = (cols * xs).sum(-1), (rows * ys).sum(-1)
    sxx, syy = (cols * xs * xs).sum(-1), (rows * ys * ys).sum(-1)
    sxy = ((c * ys[:, None]).sum(1) * xs).sum(-1)
    n2 = (n * n).clamp(min=1).to(torch.float64)
    a = (n * sxx - sx * sx).to(torch.float64) / n2 + 1.0 / 12.0  # exact int64 before the one division
    d = (n * syy - sy * sy).to(torch.float64) / n2 + 1.0 / 12.0
    m = (n * sxy - sx * sy).to(torch.float64) / n2
    half = 0.5 * (a - d)
    root = torch.sqrt(half * half + m * m)
    lam1, lam2 = 0.5 * (a + d) + root, (0.5 * (a + d) - root).clamp(min=0)
    theta = 0.5 * torch.atan2(2.0 * m, a - d)
    theta = torch.where(theta <= -math.pi / 2, theta + math.pi, theta)
    elong = 1.0 - torch.sqrt(lam2 / lam1)
    ok = n > 0
    return torch.where(ok, theta, 0.0), torch.where(ok, elong, 0.0)


def region_properties(mask: Tensor, largest: bool = True) -> RegionProperties:
    """Contour and shape measurements of the target region of each mask.

    Args:
        mask: ``(B,1,H,W)`` bool (floating masks are taken as ``> 0.5``).
        largest: measure the largest 8-connected component (default). With
            ``False`` the mask must already hold one 8-connected region per
            image (several regions would be summed into one contour count).

    Returns:
        :class:`RegionProperties`, every field ``(B,)`` in the default float
        dtype (counts are exact integers), an empty mask giving zeros and
        ``valid = False``.
    """
    mask = check_mask("mask", mask)
    m = as_hard_mask(mask)[:, 0]
    dt = mask.dtype if mask.is_floating_point() else torch.get_default_dtype()
    dev = m.device
    b = m.shape[0]
    canvas, box, valid, area_i = _region_canvas(m, largest)  # (B,Hc,Wc) with a background ring
    bg_labels = connected_components(~canvas[:, None], connectivity=4)[:, 0]
    outer = bg_labels == bg_labels[:, :1, :1]
    s, d = contour_counts(canvas, outer)
    single = area_i == 1
    points = torch.where(single, torch.ones_like(s), s + d).to(dt)
    perimeter = s.to(dt) + math.sqrt(2.0) * d.to(dt)

    # convex-hull candidates, packed per image into (B,K)
    cand = _hull_candidates(canvas)
    bi, yi, xi = cand.nonzero(as_tuple=True)
    counts = torch.bincount(bi, minlength=b)
    k = int(counts.max()) if bi.numel() else 1
    k = max(k, 1)
    start = torch.cumsum(counts, 0) - counts
    slot = torch.arange(bi.numel(), device=dev) - start[bi]
    ys = torch.zeros(b, k, dtype=torch.int64, device=dev)
    xs = torch.zeros(b, k, dtype=torch.int64, device=dev)
    present = torch.zeros(b, k, dtype=torch.bool, device=dev)
    ys[bi, slot] = yi
    xs[bi, slot] = xi
    present[bi, slot] = True
    dy = ys[:, :, None] - ys[:, None, :]
    dx = xs[:, :, None] - xs[:, None, :]
    pair_ok = present[:, :, None] & present[:, None, :]
    d2 = torch.where(pair_ok, dx * dx + dy * dy, -1)
    best = d2.amax((-2, -1), keepdim=True)
    # the paper's azimuth of each pair, folded into (-pi/2, pi/2]; ties broken by the smallest |angle|, then the
    # positive one
    az = torch.atan2(dy.to(torch.float64), dx.to(torch.float64))
    az = torch.where(az > math.pi / 2, az - math.pi, az)
    az = torch.where(az <= -math.pi / 2, az + math.pi, az)
    tie_key = torch.where(d2 == best, az.abs() - 1e-9 * (az > 0), float("inf"))
    flat_idx = tie_key.reshape(b, k * k).argmin(-1)  # sizes spelled out: -1 is ambiguous for B = 0
    axis_angle = az.reshape(b, k * k).gather(1, flat_idx[:, None])[:, 0]
    longest = best.reshape(b).clamp(min=0).to(torch.float64).sqrt()
    axis_angle = torch.where(valid & (longest > 0), axis_angle, torch.zeros_like(axis_angle))
    principal, elongation = _principal_axis(canvas, area_i)
    rel = axis_angle - principal
    rel = rel - math.pi * torch.round(rel / math.pi)  # folded into [-pi/2, pi/2]: an axis has no sign
    feature_v = torch.where(valid, elongation * rel.abs(), torch.zeros_like(rel))

    # boundary rectangle along / across the longest axis, enclosing the pixel squares
    c, sn = torch.cos(axis_angle), torch.sin(axis_angle)
    yf, xf = ys.to(torch.float64), xs.to(torch.float64)
    pe = xf * c[:, None] + yf * sn[:, None]
    pn = -xf * sn[:, None] + yf * c[:, None]
    inf = torch.tensor(float("inf"), dtype=torch.float64, device=dev)

    def extent(p: Tensor) -> Tensor:
        return torch.where(present, p, -inf).amax(-1) - torch.where(present, p, inf).amin(-1)

    pad = c.abs() + sn.abs()  # a unit pixel square projects to this length on any unit direction
    rect_len = torch.where(valid, extent(pe) + pad, 0.0)
    rect_wid = torch.where(valid, extent(pn) + pad, 0.0)
    lo, hi = torch.minimum(rect_len, rect_wid), torch.maximum(rect_len, rect_wid)
    flatness = torch.where(valid, lo / torch.where(valid, hi, 1.0), 0.0)
    area = area_i.to(dt)
    shape_coef = torch.where(perimeter > 0, area / torch.where(perimeter > 0, perimeter, 1.0) ** 2, 0.0)
    z = torch.zeros(b, dtype=dt, device=dev)
    return RegionProperties(
        contour_points=torch.where(valid, points, z),
        perimeter=torch.where(valid, perimeter, z),
        area=area,
        longest_axis=longest.to(dt),
        azimuth=feature_v.to(dt),
        axis_angle=axis_angle.to(dt),
        principal_angle=principal.to(dt),
        elongation=elongation.to(dt),
        rect_length=rect_len.to(dt),
        rect_width=rect_wid.to(dt),
        rectangle_flatness=flatness.to(dt),
        shape_coefficient=shape_coef.to(dt),
        straight_steps=s,
        diagonal_steps=d,
        box=box,
        valid=valid,
    )


def shape_features(mask: Tensor, largest: bool = True) -> tuple[Tensor, Tensor]:
    """The paper's 7 shape features of the target region of each mask.

    Args:
        mask: ``(B,1,H,W)`` bool (floating masks are taken as ``> 0.5``).
        largest: measure the largest 8-connected component (default).

    Returns:
        ``(features, valid)``: ``features`` ``(B,7)`` in the paper's order
        (:data:`FEATURE_NAMES`: contour points, perimeter, area, longest axis,
        azimuth (the longest axis's angle to the principal axis, weighted by the
        elongation: see the module docstring), boundary-rectangle flatness, shape
        coefficient), zeros for an empty mask; ``valid`` ``(B,)`` bool.
    """
    props = region_properties(mask, largest=largest)
    return props.features(), props.valid
