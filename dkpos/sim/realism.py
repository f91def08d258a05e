"""How much a depth frame looks like a Kinect v1's: the artefacts of structured-light depth, measured.

Pure functions on one frame: a depth image ``(H,W)`` float metres (NaN, ``inf`` or ``<= 0`` = no
reading), an optional colour image ``(H,W,3)`` uint8, the intrinsics ``(fx, fy, cx, cy)`` (pixels; a
:class:`~dkpos.geometry.camera.KinectV1` works too) and whether colour is registered to depth. numpy
only. Every figure is a plain float, NaN when the frame holds nothing to measure (no strong jump, no
flat patch, no colour); no measure raises on an empty, constant or tiny frame.

The method is the one of the reviewer's note ``sim-realism.md`` ("How realistic is dkpos's Kinect v1
simulator?"):

1. :func:`invalid_fraction`: share of pixels without a reading (and, in :func:`frame_figures`, of those
   outside the runs that reach the image border: a registered stream's unmapped band).
2. :func:`invalid_by_incidence`: the same on surfaces away from depth edges and the image border, per
   incidence angle (0-60, 60-70, 70-80 degrees; 80-90 as well); also the note's variant, which counts
   the band along the border as missing surface.
3. :func:`projector_shadow`: the holes beside strong depth jumps along rows, against the shadow the
   projector's 7.5 cm baseline predicts, for each side (background on the left or on the right).
4. :func:`depth_noise`: the plane-fit residual of small fully valid patches: its std per distance bin
   and its lag-1 horizontal correlation.
5. :func:`silhouette_edges`: raggedness of silhouette edges, mixed-depth pixels, and how much wider
   the foreground is in depth than in colour (registered frames).
6. :func:`depth_range`: the nearest and farthest readings.
7. :func:`colour_stats`: per-channel level, noise (Immerkaer), gray-world balance, clipping.
8. :func:`registration_shift`: horizontal offset between the depth and the colour edges.

Each measure is split in two: its *samples* (per jump, per patch, per pixel count) and a *summary*
of them, so :func:`pooled_figures` can pool many frames (a simulator's views) as one sample instead
of averaging per-frame ratios. :func:`frame_figures` gives every figure of one frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = [
    "BASELINE_M",
    "DISTANCE_BINS",
    "INCIDENCE_BINS",
    "Frame",
    "colour_stats",
    "depth_noise",
    "depth_range",
    "fill_rows",
    "frame_figures",
    "incidence_angles",
    "invalid_by_incidence",
    "invalid_fraction",
    "pooled_figures",
    "projector_shadow",
    "registration_shift",
    "silhouette_edges",
]

#: The Kinect v1's projector-to-IR-camera baseline (m): a surface at depth z shadows ``fx b / z`` px.
BASELINE_M = 0.075
#: The distance bins (m) of the noise figures (the note's table).
DISTANCE_BINS: tuple[tuple[float, float], ...] = (
    (0.6, 0.8),
    (0.8, 1.0),
    (1.0, 1.25),
    (1.25, 1.5),
    (1.5, 2.0),
    (2.0, 2.5),
    (2.5, 3.0),
    (3.0, 4.0),
    (4.0, 5.0),
)
#: The incidence bins (degrees from the surface normal) of the missing-data figures.
INCIDENCE_BINS: tuple[tuple[float, float], ...] = ((0.0, 60.0), (60.0, 70.0), (70.0, 80.0), (80.0, 90.0))
#: K&E's axial noise law (1/m): sigma(z) = k z^2, the noise scale the mixed-pixel test uses.
_KE_SIGMA = 1.425e-3
#: The normals' scale (px): depth averaged over a 7x7 square, points differenced 5 px apart.
_NORMAL_SMOOTH, _NORMAL_STEP = 3, 5
_NAN = float("nan")


@dataclass(frozen=True)
class Frame:
    """One frame as the measures take it.

    Attributes:
        depth: ``(H,W)`` float metres; NaN, ``inf`` or ``<= 0`` = no reading.
        rgb: ``(H,W,3)`` uint8 colour, or ``None``.
        intrinsics: ``(fx, fy, cx, cy)`` of the depth image (pixels).
        registered: the colour image is registered to the depth image (same pixels).
    """

    depth: np.ndarray
    rgb: np.ndarray | None
    intrinsics: tuple[float, float, float, float]
    registered: bool = True


# ----------------------------------------------------------------------------- input and helpers


def _depth(depth) -> np.ndarray:
    """``depth`` as a 2-D float64 array with NaN for every pixel without a reading."""
    z = np.array(depth.detach().cpu() if hasattr(depth, "detach") else depth, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"depth: expected an (H,W) image, got shape {z.shape}")
    z[~np.isfinite(z) | (z <= 0)] = np.nan
    return z


def _rgb(rgb) -> np.ndarray | None:
    if rgb is None:
        return None
    a = np.asarray(rgb.detach().cpu() if hasattr(rgb, "detach") else rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"rgb: expected an (H,W,3) image, got shape {a.shape}")
    return a


def _intrinsics(intrinsics) -> tuple[float, float, float, float]:
    if hasattr(intrinsics, "fx"):
        return float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy)
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    return fx, fy, cx, cy


def _gray(rgb: np.ndarray) -> np.ndarray:
    """Rec. 601 luma (0-255 float) of an ``(H,W,3)`` image."""
    c = rgb.astype(np.float64)
    return 0.299 * c[..., 0] + 0.587 * c[..., 1] + 0.114 * c[..., 2]


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den > 0 else _NAN


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if x.size else _NAN


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if x.size else _NAN


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """``mask`` grown by a ``(2r+1)`` square (separable running maximum)."""
    if r <= 0 or mask.size == 0:
        return mask.copy()
    k = 2 * r + 1
    out = sliding_window_view(np.pad(mask, ((0, 0), (r, r))), k, axis=1).any(-1)
    return sliding_window_view(np.pad(out, ((r, r), (0, 0))), k, axis=0).any(-1)


def _box_mean(x: np.ndarray, r: int) -> np.ndarray:
    """Mean over the ``(2r+1)`` square of the finite values of ``x`` (NaN where there are none): a
    normalized convolution, so holes do not drag the mean towards zero."""
    ok = np.isfinite(x)
    vals = np.where(ok, x, 0.0)

    def box(a: np.ndarray) -> np.ndarray:
        c = np.pad(a, ((r + 1, r), (r + 1, r))).cumsum(0).cumsum(1)
        k = 2 * r + 1
        return c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]

    n = box(ok.astype(np.float64))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, box(vals) / n, np.nan)


def _shift_cols(a: np.ndarray, d: int, fill) -> np.ndarray:
    """``out[:, u] = a[:, u + d]`` (``fill`` outside the image)."""
    out = np.full_like(a, fill)
    W = a.shape[1]
    if abs(d) >= W:
        return out
    if d >= 0:
        out[:, : W - d] = a[:, d:]
    else:
        out[:, -d:] = a[:, : W + d]
    return out


def _valid_neighbours(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(prev, nxt)`` ``(H,W)`` int: the last valid column ``<= u`` of the row (-1 if none) and the
    first valid column ``>= u`` (``W`` if none)."""
    H, W = valid.shape
    cols = np.arange(W)
    prev = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)
    nxt = np.minimum.accumulate(np.where(valid, cols, W)[:, ::-1], axis=1)[:, ::-1]
    return prev, nxt


def _row_pairs(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Consecutive valid pixels of every row: row ``v``, left column ``i`` and right column ``j > i``,
    with only invalid pixels (``j - i - 1`` of them, possibly none) between them. A run of invalid
    pixels touching the border has no pair (it has no valid pixel on that side)."""
    H, W = z.shape
    if W < 2:
        e = np.zeros(0, dtype=np.int64)
        return e, e, e
    valid = np.isfinite(z)
    _, nxt = _valid_neighbours(valid)
    after = np.concatenate([nxt[:, 1:], np.full((H, 1), W)], 1)  # first valid column > u
    v, i = np.nonzero(valid & (after < W))
    return v, i, after[v, i]


def _side_slope(z: np.ndarray, v: np.ndarray, c: np.ndarray, step: int) -> np.ndarray:
    """Slope of 1/z per column at ``(v, c)`` from the pixel ``step`` columns away (``step < 0``: to
    the left); NaN where that pixel is outside or invalid."""
    W = z.shape[1]
    o = c + step
    inside = (o >= 0) & (o < W)
    zo = np.full(c.shape, np.nan)
    zo[inside] = z[v[inside], o[inside]]
    return (1.0 / zo - 1.0 / z[v, c]) / step


@dataclass(frozen=True)
class _Jumps:
    """Strong depth jumps along rows between consecutive valid pixels (see :func:`_row_jumps`)."""

    v: np.ndarray  # row
    i: np.ndarray  # left valid column
    j: np.ndarray  # right valid column
    z_near: np.ndarray  # depth of the nearer side (m)
    z_far: np.ndarray  # depth of the farther side (m)
    bg_left: np.ndarray  # bool: the far (background) side is the left one
    gap: np.ndarray  # invalid pixels between them
    width: np.ndarray  # the projector shadow predicted for the jump (px)


def _row_jumps(z: np.ndarray, fx: float, min_rel: float, max_gap_factor: float = 3.0) -> _Jumps:
    """Jumps between consecutive valid pixels of a row (:func:`_row_pairs`) where depth changes by more
    than ``min_rel`` (relative to the near side) and which are no continuation of a slanted surface.

    A long hole on a slanted surface (a floor at grazing incidence) separates two depths that differ
    without any occlusion; such a pair is no jump when the 1/z slope of either side, extrapolated across
    the hole, lands within 3% of the other side (1/z is linear along a row of a plane). A run longer
    than ``max_gap_factor`` times the predicted shadow (and 3 px) is not a shadow beside that jump.
    """
    v, i, j = _row_pairs(z)
    zl, zr = z[v, i], z[v, j]
    near, far = np.minimum(zl, zr), np.maximum(zl, zr)
    strong = far > near * (1.0 + min_rel)
    v, i, j, zl, zr, near, far = (a[strong] for a in (v, i, j, zl, zr, near, far))
    n = j - i
    with np.errstate(invalid="ignore", divide="ignore"):
        from_left = 1.0 / zl + _side_slope(z, v, i, -3) * n  # the left side's 1/z continued to j
        from_right = 1.0 / zr - _side_slope(z, v, j, 3) * n  # the right side's, back to i
        smooth = (np.abs(from_left * zr - 1.0) < 0.03) | (np.abs(from_right * zl - 1.0) < 0.03)
    width = fx * BASELINE_M * (1.0 / near - 1.0 / far)
    gap = n - 1
    keep = ~smooth & (gap <= np.maximum(max_gap_factor * width, 3.0))
    return _Jumps(
        v=v[keep],
        i=i[keep],
        j=j[keep],
        z_near=near[keep],
        z_far=far[keep],
        bg_left=(zl > zr)[keep],
        gap=gap[keep],
        width=width[keep],
    )


def fill_rows(depth, jump: float = 0.05, border: str = "keep") -> tuple[np.ndarray, np.ndarray]:
    """Holes of ``depth`` filled along rows, and the pixels of holes that sit at a depth jump.

    A run of invalid pixels between two valid pixels of a row whose depths agree within ``jump``
    (relative) lies on one surface: it is filled by interpolating 1/z linearly between them, which
    is exact along a row of a plane, so a hole gets the normal (and incidence) of the surface it
    interrupts. A run between depths that differ by more is at a jump (an occlusion, a shadow): it is
    filled with the farther depth (a shadow falls on the background) and flagged. A run touching the
    image border has only one end: with ``border="keep"`` it stays NaN (nothing says which surface it
    belongs to); ``"extend"`` fills it with that end's depth, as if it were on that surface.

    Args:
        depth: ``(H,W)`` metres, NaN (or ``inf``/``<= 0``) = no reading.
        jump: relative depth difference that separates two surfaces.
        border: ``"keep"`` or ``"extend"``, for runs touching the left or right border.

    Returns:
        ``filled (H,W)`` metres (NaN where unfillable) and ``at_jump (H,W)`` bool.
    """
    if border not in ("keep", "extend"):
        raise ValueError(f"border: expected 'keep' or 'extend', got {border!r}")
    z = _depth(depth)
    H, W = z.shape
    valid = np.isfinite(z)
    prev, nxt = _valid_neighbours(valid)
    hole = ~valid & (prev >= 0) & (nxt < W)
    vv, uu = np.nonzero(hole)
    p, q = prev[vv, uu], nxt[vv, uu]
    zl, zr = z[vv, p], z[vv, q]
    same = np.abs(zl - zr) <= jump * np.minimum(zl, zr)
    t = (uu - p) / (q - p)
    inv = (1.0 - t) / zl + t / zr
    filled = z.copy()
    filled[vv, uu] = np.where(same, 1.0 / inv, np.maximum(zl, zr))
    at_jump = np.zeros((H, W), dtype=bool)
    at_jump[vv[~same], uu[~same]] = True
    if border == "extend":
        left = ~valid & (prev < 0) & (nxt < W)
        right = ~valid & (prev >= 0) & (nxt >= W)
        rows = np.arange(H)[:, None].repeat(W, 1)
        filled[left] = z[rows[left], nxt[left]]
        filled[right] = z[rows[right], prev[right]]
    return filled, at_jump


def incidence_angles(depth, intrinsics, smooth: int = 3, step: int = 5) -> np.ndarray:
    """``(H,W)`` incidence angle (degrees, 0-90) between the surface normal and the pixel's ray.

    The normal is estimated at a coarse scale: ``depth`` (already hole-filled, :func:`fill_rows`) is
    averaged over the finite values of a ``(2 smooth + 1)`` square (a normalized convolution),
    back-projected, and the normal is the cross product of the point differences ``step`` pixels apart
    along the row and the column. NaN within ``step`` px of the border and where a differenced pixel
    has no finite value around it; a pixel near a hole or a jump gets a normal mixing its neighbours,
    which :func:`invalid_by_incidence` keeps out with its margin.

    Args:
        depth: ``(H,W)`` metres.
        intrinsics: ``(fx, fy, cx, cy)`` pixels.
    """
    fx, fy, cx, cy = _intrinsics(intrinsics)
    z = _box_mean(_depth(depth), smooth)
    H, W = z.shape
    out = np.full((H, W), np.nan)
    s = step
    if H <= 2 * s or W <= 2 * s:
        return out
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)
    P = ray * z[..., None]
    du = P[s:-s, 2 * s :] - P[s:-s, : -2 * s]
    dv = P[2 * s :, s:-s] - P[: -2 * s, s:-s]
    n = np.cross(du, dv)
    r = ray[s:-s, s:-s]
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.abs((n * r).sum(-1)) / (np.linalg.norm(n, axis=-1) * np.linalg.norm(r, axis=-1))
    out[s:-s, s:-s] = np.degrees(np.arccos(np.clip(c, 0.0, 1.0)))
    return out


# ----------------------------------------------------------------------------- 1. invalid, whole frame


def invalid_fraction(depth) -> float:
    """Share (0-1) of the ``(H,W)`` depth image without a reading (NaN, ``inf`` or ``<= 0``); NaN for an
    empty image."""
    z = _depth(depth)
    return float(np.isnan(z).mean()) if z.size else _NAN


def _border_runs(valid: np.ndarray) -> np.ndarray:
    """``(H,W)`` bool: the invalid pixels of a row or column run that reaches the image border (the
    band a registered stream leaves where the depth camera does not see what the colour camera does,
    the Kinect's dead right columns)."""
    H, W = valid.shape
    prev, nxt = _valid_neighbours(valid)
    rows = ~valid & ((prev < 0) | (nxt >= W))
    prev_c, nxt_c = _valid_neighbours(valid.T)
    cols = (~valid.T & ((prev_c < 0) | (nxt_c >= H))).T
    return rows | cols


def _invalid_samples(f: Frame) -> dict[str, np.ndarray]:
    z = _depth(f.depth)
    invalid = np.isnan(z)
    interior = invalid & ~_border_runs(~invalid) if z.size else invalid
    return {"invalid": np.array([invalid.sum()]), "interior": np.array([interior.sum()]), "pixels": np.array([z.size])}


def _invalid_summary(s: dict[str, np.ndarray]) -> dict[str, float]:
    n = s["pixels"].sum()
    return {"invalid_frac": _ratio(s["invalid"].sum(), n), "invalid_interior_frac": _ratio(s["interior"].sum(), n)}


# ----------------------------------------------------------------------------- 2. invalid by incidence


def _bin_key(lo: float, hi: float) -> str:
    return f"{lo:g}_{hi:g}"


def _incidence_masks(
    z: np.ndarray, intrinsics, jump: float, margin: int, border: str = "keep"
) -> tuple[np.ndarray, np.ndarray]:
    """``(angle (H,W) degrees, away (H,W) bool)`` of :func:`invalid_by_incidence`."""
    H, W = z.shape
    filled, at_jump = fill_rows(z, jump, border)
    ang = incidence_angles(filled, intrinsics, _NORMAL_SMOOTH, _NORMAL_STEP)
    # an edge: a 4-neighbour jump in the filled depth, a hole at a jump, or nothing to fill
    edge = at_jump | np.isnan(filled)
    with np.errstate(invalid="ignore"):
        dh = np.abs(np.diff(filled, axis=1)) > jump * np.fmin(filled[:, 1:], filled[:, :-1])
        dvv = np.abs(np.diff(filled, axis=0)) > jump * np.fmin(filled[1:], filled[:-1])
    edge[:, 1:] |= dh
    edge[:, :-1] |= dh
    edge[1:] |= dvv
    edge[:-1] |= dvv
    away = ~_dilate(edge, margin) & np.isfinite(ang)
    inner = np.zeros((H, W), dtype=bool)
    inner[margin : H - margin, margin : W - margin] = True
    return ang, away & inner


def _incidence_samples(
    f: Frame, jump: float = 0.05, margin: int | None = None, bins: Sequence[tuple[float, float]] = INCIDENCE_BINS
) -> dict[str, np.ndarray]:
    z = _depth(f.depth)
    # the margin covers the normal's stencil, so no normal mixes two surfaces
    margin = _NORMAL_SMOOTH + _NORMAL_STEP if margin is None else margin
    invalid = np.isnan(z)
    out = {}
    for border, tag in (("keep", "inc"), ("extend", "incb")):
        ang, away = _incidence_masks(z, f.intrinsics, jump, margin, border)
        for lo, hi in bins:
            inb = away & (ang >= lo) & (ang < hi)
            k = _bin_key(lo, hi)
            out[f"{tag}_invalid_{k}"] = np.array([(inb & invalid).sum()])
            out[f"{tag}_pixels_{k}"] = np.array([inb.sum()])
    return out


def _incidence_summary(s: dict[str, np.ndarray], bins=INCIDENCE_BINS) -> dict[str, float]:
    out = {}
    for tag, name in (("inc", "invalid_inc"), ("incb", "invalid_incb")):
        for lo, hi in bins:
            k = _bin_key(lo, hi)
            n = s[f"{tag}_pixels_{k}"].sum()
            out[f"{name}_{k}"] = _ratio(s[f"{tag}_invalid_{k}"].sum(), n)
            if tag == "inc":
                out[f"pixels_inc_{k}"] = float(n)
    return out


def invalid_by_incidence(
    depth,
    intrinsics,
    jump: float = 0.05,
    margin: int | None = None,
    bins: Sequence[tuple[float, float]] = INCIDENCE_BINS,
) -> dict[str, float]:
    """Share of pixels without a reading on surfaces away from depth edges, per incidence angle.

    Holes are filled along rows (:func:`fill_rows`): a hole inside a surface takes the surface's depth
    (1/z interpolated between the run's ends), so it gets the surface's normal and falls in the same
    incidence bin as the readings around it; nothing moves a hole from one bin to another, which is
    what keeps the figure unbiased. Holes at depth jumps (shadows, occlusions) and runs touching the
    left or right border are "edge" pixels, excluded with everything within ``margin`` px (default 8:
    the normal's stencil) of an edge (a 4-neighbour relative jump over ``jump`` in the filled depth) or
    of the image border. The normal comes from the filled depth averaged over 7x7 pixels and
    differenced 5 px apart (:func:`incidence_angles`), a scale at which the noise of a reading at 3 m
    barely tilts it.

    The ``invalid_incb_*`` variant counts the runs touching the border as surface (filled with their one
    end's depth, ``fill_rows(..., border="extend")``): the band a registered stream leaves along the
    border then counts as missing surface, as in the reviewer's note's figures.

    Args:
        depth: ``(H,W)`` metres, NaN = no reading.
        intrinsics: ``(fx, fy, cx, cy)`` pixels.
        jump: relative depth difference of an edge.
        margin: pixels kept clear of edges and the border.
        bins: incidence bins (degrees).

    Returns:
        ``invalid_inc_<lo>_<hi>`` (share 0-1, NaN for an empty bin), ``pixels_inc_<lo>_<hi>`` (the
        number of pixels measured) and ``invalid_incb_<lo>_<hi>`` for each bin, e.g. ``invalid_inc_0_60``.
    """
    f = Frame(_depth(depth), None, _intrinsics(intrinsics))
    return _incidence_summary(_incidence_samples(f, jump, margin, bins), bins)


# ----------------------------------------------------------------------------- 3. projector shadow


def _shadow_samples(f: Frame, min_width: float = 4.0, min_rel: float = 0.05) -> dict[str, np.ndarray]:
    z = _depth(f.depth)
    fx = _intrinsics(f.intrinsics)[0]
    jmp = _row_jumps(z, fx, min_rel)
    keep = jmp.width > min_width
    return {
        "shadow_width": jmp.width[keep],
        "shadow_gap": jmp.gap[keep].astype(np.float64),
        "shadow_bg_left": jmp.bg_left[keep],
    }


def _shadow_summary(s: dict[str, np.ndarray]) -> dict[str, float]:
    out = {}
    for side, sel in (("left", s["shadow_bg_left"]), ("right", ~s["shadow_bg_left"])):
        w, g = s["shadow_width"][sel], s["shadow_gap"][sel]
        out[f"shadow_{side}_jumps"] = float(w.size)
        out[f"shadow_{side}_hole_share"] = _mean((g >= 1).astype(np.float64))
        out[f"shadow_{side}_hole_px"] = _mean(g)
        out[f"shadow_{side}_predicted_px"] = _mean(w)
        out[f"shadow_{side}_width_ratio"] = _ratio(g.sum(), w.sum()) if w.size else _NAN
    return out


def projector_shadow(depth, intrinsics, min_width: float = 4.0, min_rel: float = 0.05) -> dict[str, float]:
    """The holes beside strong depth jumps along rows, against the projector shadow they predict.

    Along each row, every two consecutive valid pixels (with a possibly empty run of invalid pixels
    between them) whose depths differ by more than ``min_rel`` (relative) are a jump, unless the run
    touches the border (then there is no pair), is longer than 3 times the predicted shadow, or the
    two sides are one slanted surface (a 1/z slope continued across the run). The predicted shadow is
    ``w = fx * 0.075 * (1/z_near - 1/z_far)`` px (the 7.5 cm projector baseline); only jumps with
    ``w > min_width`` count. A hole between two surfaces at the same depth (a blob on a wall) has
    ``w`` near 0 and is no jump.

    Args:
        depth: ``(H,W)`` metres, NaN = no reading.
        intrinsics: ``(fx, fy, cx, cy)`` pixels (only ``fx`` is used).

    Returns:
        For ``side`` in ``left`` (the background, the far side, on the image left of the jump: the
        Kinect's shadow side) and ``right``: ``shadow_<side>_jumps`` (count), ``_hole_share`` (share of
        jumps with at least one invalid pixel), ``_hole_px`` (mean run length, px), ``_predicted_px``
        (mean ``w``) and ``_width_ratio`` (mean run / mean ``w``); NaN where there is no jump.
    """
    return _shadow_summary(_shadow_samples(Frame(_depth(depth), None, _intrinsics(intrinsics)), min_width, min_rel))


# ----------------------------------------------------------------------------- 4. noise structure


def _patch_design(p: int, order: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(pinv (k, p*p), X (p*p, k))``: the least-squares solver and design of a polynomial of ``order``
    1 (``a + b u + c v``) or 2 (plus ``u^2, u v, v^2``) on a ``p x p`` patch (row-major)."""
    v, u = np.mgrid[0:p, 0:p].astype(np.float64)
    u, v = u.ravel() - (p - 1) / 2, v.ravel() - (p - 1) / 2
    cols = [np.ones(p * p), u, v] + ([u * u, u * v, v * v] if order == 2 else [])
    X = np.stack(cols, 1)
    return np.linalg.pinv(X), X


def _noise_samples(f: Frame, patch: int = 9, max_jump: float = 0.06) -> dict[str, np.ndarray]:
    z = _depth(f.depth)
    p = int(patch)
    H, W = z.shape
    key = f"noise{p}"
    if H < p or W < p:
        e = np.zeros(0)
        return {f"{key}_z": e, f"{key}_std": e, f"{key}_rho": e}
    blocks = z[: H // p * p, : W // p * p].reshape(H // p, p, W // p, p).transpose(0, 2, 1, 3).reshape(-1, p, p)
    ok = np.isfinite(blocks).all((1, 2))
    b = blocks[ok]
    with np.errstate(invalid="ignore"):
        jh = np.abs(np.diff(b, axis=2)) > max_jump * np.minimum(b[:, :, 1:], b[:, :, :-1])
        jv = np.abs(np.diff(b, axis=1)) > max_jump * np.minimum(b[:, 1:], b[:, :-1])
    b = b[~(jh.any((1, 2)) | jv.any((1, 2)))]
    pinv, X = _patch_design(p)
    y = 1.0 / b.reshape(len(b), p * p)
    fit = (y @ pinv.T) @ X.T  # the fitted plane, in 1/z
    r = (b.reshape(len(b), p * p) - 1.0 / fit).reshape(-1, p, p) * 1000.0  # depth residual, mm
    std = np.sqrt((r**2).sum((1, 2)) / (p * p - 3))
    # lag-1 correlation as a ratio of means (pairs vs squares), so the patch width does not scale it
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = ((r[:, :, 1:] * r[:, :, :-1]).mean((1, 2))) / (r**2).mean((1, 2))
    # a patch whose readings all lie on the plane (a flat surface within one quantisation step) has a
    # std of 0, below a nanometre of round-off, and no noise to correlate: its rho is NaN
    quiet = std < 1e-6
    std[quiet] = 0.0
    rho[quiet] = np.nan
    return {f"{key}_z": b.mean((1, 2)), f"{key}_std": std, f"{key}_rho": rho}


def _noise_summary(s: dict[str, np.ndarray], patch: int = 9, bins=DISTANCE_BINS) -> dict[str, float]:
    key = f"noise{patch}"
    z, std, rho = s[f"{key}_z"], s[f"{key}_std"], s[f"{key}_rho"]
    ok = np.isfinite(rho)
    out = {f"{key}_rho": _median(rho[ok]), f"{key}_patches": float(z.size)}
    for lo, hi in bins:
        sel = (z >= lo) & (z < hi)
        out[f"{key}_std_mm_{_bin_key(lo, hi)}"] = _median(std[sel])
        out[f"{key}_rho_{_bin_key(lo, hi)}"] = _median(rho[sel & ok])
    return out


def depth_noise(
    depth, patch: int = 9, max_jump: float = 0.06, bins: Sequence[tuple[float, float]] = DISTANCE_BINS
) -> dict[str, float]:
    """The random depth error, from the residual of planes fitted to small patches.

    The image is cut into non-overlapping ``patch x patch`` blocks; a block counts when every pixel has
    a reading and no two 4-neighbours differ by more than ``max_jump`` (relative). In each, 1/z is fitted
    linear in ``(u, v)`` by least squares (a plane is linear in 1/z) and the residual is taken in
    depth (mm): its std (``p*p - 3`` degrees of freedom) and its lag-1 horizontal correlation, the
    mean product of horizontal neighbours over the mean square (0 for white noise, less a small
    negative bias of the fit).

    Args:
        depth: ``(H,W)`` metres, NaN = no reading.
        patch: block side (px): 9 or 21 in the note.

    Returns:
        ``noise<p>_std_mm_<lo>_<hi>`` (median std per distance bin, by the block's mean depth, m),
        ``noise<p>_rho_<lo>_<hi>`` (median correlation per bin), ``noise<p>_rho`` (median over all
        blocks) and ``noise<p>_patches``; NaN where no block qualifies.
    """
    f = Frame(_depth(depth), None, (1.0, 1.0, 0.0, 0.0))
    return _noise_summary(_noise_samples(f, patch, max_jump), patch, bins)


# ----------------------------------------------------------------------------- 5. silhouette edges


def _silhouette_samples(f: Frame, min_rel: float = 0.1, search: int = 5, min_grad: float = 10.0):
    z = _depth(f.depth)
    H, W = z.shape
    fx = _intrinsics(f.intrinsics)[0]
    jmp = _row_jumps(z, fx, min_rel)
    # the foreground boundary pixel of each jump, and its side (+1: the foreground is right of the jump)
    fg_right = jmp.bg_left
    fg_col = np.where(fg_right, jmp.j, jmp.i)
    pol = np.zeros((H, W), dtype=np.int8)
    pol[jmp.v, fg_col] = np.where(fg_right, 1, -1)
    d2 = _edge_second_difference(pol)
    # one silhouette pixel per row crossing (the jump's boundary): the share is per crossing
    out = {"sil_d2": d2, "sil_mixed": np.array([_mixed_pixels(z, jmp)]), "sil_pixels": np.array([jmp.v.size])}
    widen, side = np.zeros(0), np.zeros(0, dtype=bool)
    if f.rgb is not None and f.registered and jmp.v.size:
        widen, side = _widening(_gray(_rgb(f.rgb)), jmp.v, fg_col, fg_right, search, min_grad)
    out["sil_widening"] = widen
    out["sil_widening_bg_left"] = side
    out["sil_registered"] = np.array([f.rgb is not None and f.registered])
    return out


def _edge_second_difference(pol: np.ndarray, reach: int = 2) -> np.ndarray:
    """Second differences (px) of the column of silhouette edges tracked over three consecutive rows.

    ``pol (H,W)`` int8 marks each row's foreground boundary pixels with the side of the foreground
    (+1 right, -1 left). An edge in row ``v`` links to the nearest edge of the same side within
    ``reach`` columns in row ``v + 1`` (and ``v - 1``); where both links exist the second difference
    ``u(v+1) - 2 u(v) + u(v-1)`` is one sample.
    """
    H, W = pol.shape
    if H < 3 or W < 1:
        return np.zeros(0)

    def link(other: np.ndarray) -> np.ndarray:
        # offset (columns) of the nearest same-side edge in `other` (the adjacent row), NaN if none
        off = np.full(pol.shape, np.nan)
        for d in sorted(range(-reach, reach + 1), key=abs):
            hit = (_shift_cols(other, d, 0) == pol) & (pol != 0) & np.isnan(off)
            off[hit] = d
        return off

    below = np.concatenate([pol[1:], np.zeros((1, W), dtype=pol.dtype)])
    above = np.concatenate([np.zeros((1, W), dtype=pol.dtype), pol[:-1]])
    dn, up = link(below), link(above)
    both = np.isfinite(dn) & np.isfinite(up)
    return (dn + up)[both]  # (u + dn) - 2u + (u + up)


def _mixed_pixels(z: np.ndarray, jmp: _Jumps) -> int:
    """The number of mixed-depth pixels along rows: a valid pixel whose valid row neighbours (the
    nearest on each side, across holes shorter than 3 px) differ by a strong jump (10%) and whose own
    depth lies between theirs, more than 3 sigma (K&E's ``1.425e-3 z^2``) from both."""
    v, i, j = _row_pairs(z)
    # pixel c = j of pair k is between i_k and j_{k+1} when the next pair starts at c in the same row
    k = np.nonzero((v[:-1] == v[1:]) & (j[:-1] == i[1:]))[0]
    rv, a, c, b = v[k], i[k], j[k], j[k + 1]
    short = (c - a <= 3) & (b - c <= 3)
    rv, a, c, b = rv[short], a[short], c[short], b[short]
    za, zc, zb = z[rv, a], z[rv, c], z[rv, b]
    lo, hi = np.minimum(za, zb), np.maximum(za, zb)
    s3 = 3.0 * _KE_SIGMA * zc**2
    return int(((hi > lo * 1.1) & (zc > lo + s3) & (zc < hi - s3)).sum())


def _widening(
    gray: np.ndarray, v: np.ndarray, fg_col: np.ndarray, fg_right: np.ndarray, search: int, min_grad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per jump: how far (px) the depth foreground reaches past the colour edge (positive: wider in
    depth), and whether the background is on the left of that jump.

    The depth edge lies half a pixel outside the foreground boundary pixel; the colour edge is the
    largest gray-level step ``|g(u+1) - g(u)|`` (at ``u + 0.5``) within ``search`` px of it, refined by
    a parabola, and counts only when that step is at least ``min_grad`` levels.
    """
    H, W = gray.shape
    g = np.abs(np.diff(gray, axis=1))  # g[:, u] is the step between u and u+1, at u + 0.5
    edge = np.where(fg_right, fg_col - 0.5, fg_col + 0.5)  # depth edge position (px)
    base = np.floor(edge).astype(np.int64)  # its step index
    offs = np.arange(-search, search + 1)
    cols = base[:, None] + offs[None, :]
    inside = (cols >= 0) & (cols < W - 1)
    vals = np.where(inside, g[v[:, None], np.clip(cols, 0, W - 2)], -1.0)
    k = np.argmax(vals, axis=1)
    peak = vals[np.arange(len(k)), k]
    interior = (k > 0) & (k < len(offs) - 1)
    kk = np.clip(k, 1, len(offs) - 2)
    ym, y0, yp = (vals[np.arange(len(k)), kk + d] for d in (-1, 0, 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        den = ym - 2 * y0 + yp
        sub = np.where(interior & (den < 0) & (ym >= 0) & (yp >= 0), 0.5 * (ym - yp) / den, 0.0)
    colour_edge = base + offs[k] + 0.5 + sub
    d = np.where(fg_right, colour_edge - edge, edge - colour_edge)
    keep = (peak >= min_grad) & interior
    return d[keep], fg_right[keep]


def _silhouette_summary(s: dict[str, np.ndarray]) -> dict[str, float]:
    d2 = s["sil_d2"]
    w = s["sil_widening"]
    registered = bool(s["sil_registered"].any())
    return {
        "sil_raggedness_px": float(np.sqrt(np.mean(d2**2))) if d2.size else _NAN,
        "sil_edge_samples": float(d2.size),
        "sil_mixed_frac": _ratio(s["sil_mixed"].sum(), s["sil_pixels"].sum()),
        "sil_widening_px": _mean(w) if registered else _NAN,
        "sil_widening_median_px": _median(w) if registered else _NAN,
        "sil_widening_edges": float(w.size) if registered else _NAN,
        "sil_widening_bg_left_px": _mean(w[s["sil_widening_bg_left"]]) if registered else _NAN,
        "sil_widening_bg_right_px": _mean(w[~s["sil_widening_bg_left"]]) if registered else _NAN,
    }


def silhouette_edges(
    depth, intrinsics, rgb=None, registered: bool = True, min_rel: float = 0.1, search: int = 5
) -> dict[str, float]:
    """Silhouette edges: raggedness, mixed-depth pixels and the foreground's widening in depth.

    Silhouettes are the jumps of :func:`projector_shadow` with a relative depth change over
    ``min_rel`` (any predicted shadow width); each row's edge is its foreground boundary pixel.

    - raggedness: RMS (px) of the second difference over rows of the edge's column, edges tracked
      from row to row (same foreground side, within 2 columns). A straight edge drawn in pixels (a
      staircase) gives ``sqrt(2 f)`` for a fractional slope ``f <= 1/2`` px per row (0 vertical, 1 at
      half a pixel per row); jitter adds to it.
    - mixed-depth pixels: mixed pixels (depth between their row neighbours' across a strong jump, more
      than 3 sigma from each) per silhouette pixel, one per row crossing (per jump). A surface one
      pixel wide in the row (a table's edge seen from above, the limb of a thin cylinder) passes for
      one too: compare scenes of similar content.
    - widening (registered colour only): mean signed distance (px) from the colour edge (the largest
      gray step within ``search`` px) to the depth edge, positive when the foreground is wider in depth
      than in colour; also per side, since the projector shadow eats the widening on the side where
      the background is on the left (real registered captures: about 0 there, 0.8 px on the other).

    Args:
        depth: ``(H,W)`` metres, NaN = no reading.
        intrinsics: ``(fx, fy, cx, cy)`` pixels.
        rgb: ``(H,W,3)`` uint8 or ``None``.
        registered: colour and depth share pixels.

    Returns:
        ``sil_raggedness_px``, ``sil_edge_samples``, ``sil_mixed_frac`` (0-1), ``sil_widening_px``
        (mean), ``sil_widening_median_px``, ``sil_widening_edges`` and the mean widening at jumps with
        the background on the left (the object's left side) and on the right,
        ``sil_widening_bg_left_px`` / ``sil_widening_bg_right_px``; NaN where not measurable (widening:
        no registered colour).
    """
    f = Frame(_depth(depth), _rgb(rgb), _intrinsics(intrinsics), registered)
    return _silhouette_summary(_silhouette_samples(f, min_rel, search))


# ----------------------------------------------------------------------------- 6. range


def _range_samples(f: Frame) -> dict[str, np.ndarray]:
    z = _depth(f.depth)
    return {"range_z": z[np.isfinite(z)].astype(np.float32)}


def _range_summary(s: dict[str, np.ndarray]) -> dict[str, float]:
    z = s["range_z"].astype(np.float64)
    if not z.size:
        return {k: _NAN for k in ("range_min_m", "range_max_m", "range_q0001_m", "range_q9999_m")}
    q = np.quantile(z, [1e-4, 1 - 1e-4])
    return {
        "range_min_m": float(z.min()),
        "range_max_m": float(z.max()),
        "range_q0001_m": float(q[0]),
        "range_q9999_m": float(q[1]),
    }


def depth_range(depth) -> dict[str, float]:
    """The nearest and farthest readings of an ``(H,W)`` depth image (m): ``range_min_m``,
    ``range_max_m`` and the robust ``range_q0001_m`` / ``range_q9999_m`` (0.01% and 99.99%
    quantiles); NaN when there is no reading."""
    return _range_summary(_range_samples(Frame(_depth(depth), None, (1.0, 1.0, 0.0, 0.0))))


# ----------------------------------------------------------------------------- 7. colour

#: Immerkaer's Laplacian-difference mask: it cancels a locally linear image, leaving noise.
_IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


def _immerkaer_response(x: np.ndarray) -> np.ndarray:
    """``(H-2, W-2)`` response of the Immerkaer mask (valid positions)."""
    H, W = x.shape
    out = np.zeros((H - 2, W - 2))
    for dy in range(3):
        for dx in range(3):
            out += _IMMERKAER[dy, dx] * x[dy : dy + H - 2, dx : dx + W - 2]
    return out


def _clipped(c: np.ndarray) -> np.ndarray:
    """``(H,W)`` bool: a channel at 0 or at the top level: 255, or the frame's own maximum when that is
    254 or more (NYU's colour conversion tops out at 254)."""
    top = min(255.0, float(c.max())) if c.size and c.max() >= 254 else 255.0
    return ((c <= 0) | (c >= top)).any(-1)


def _colour_samples(f: Frame, block: int = 8, flattest: float = 0.3) -> dict[str, np.ndarray]:
    if f.rgb is None:
        return {"col_sum": np.zeros((0, 3)), "col_n": np.zeros(0)}
    c = _rgb(f.rgb).astype(np.float64)
    H, W, _ = c.shape
    n = float(H * W)
    out = {
        "col_sum": c.reshape(-1, 3).sum(0)[None],
        "col_n": np.array([n]),
        "col_clipped": np.array([_clipped(c).sum()]),
        "col_abs": np.zeros((0, 3)),
        "col_rho": np.zeros((0, 3)),
    }
    b = block
    if H < 2 * b or W < 2 * b:
        return out
    nb_y, nb_x = H // b, W // b
    absr, rhos = [], []
    for ch in range(3):
        x = c[: nb_y * b, : nb_x * b, ch]
        # flatness from the image smoothed over 2x2 pixels (whose response at the Nyquist frequency,
        # where the Immerkaer mask has its peak, is zero): blocks are ranked by their structure, not
        # by their noise, so picking the flattest does not pick the quietest
        s = 0.25 * (x[:-1, :-1] + x[1:, :-1] + x[:-1, 1:] + x[1:, 1:])
        gmag = np.abs(np.diff(s, axis=0))[:, :-1] + np.abs(np.diff(s, axis=1))[:-1, :]
        gm = np.pad(gmag, ((0, 2), (0, 2)), mode="edge")
        flat = gm.reshape(nb_y, b, nb_x, b).mean((1, 3)).ravel()
        resp = _immerkaer_response(x)  # resp[y-1, x-1] is centred on pixel (y, x)
        resp = np.pad(resp, 1)
        blocks = resp.reshape(nb_y, b, nb_x, b).transpose(0, 2, 1, 3).reshape(-1, b, b)[:, 1:-1, 1:-1]
        k = max(1, int(round(flattest * flat.size)))
        pick = np.argsort(flat, kind="stable")[:k]
        absr.append(np.abs(blocks[pick]).mean((1, 2)))
        # spatial smoothness of the noise: lag-1 correlation of the residual of a quadratic fit in the same
        # blocks (a quadratic, not a plane, so the shading left in a flat block does not pass for
        # correlated noise)
        pix = x.reshape(nb_y, b, nb_x, b).transpose(0, 2, 1, 3).reshape(-1, b * b)[pick]
        pinv, X = _patch_design(b, 2)
        r = (pix - (pix @ pinv.T) @ X.T).reshape(-1, b, b)
        with np.errstate(invalid="ignore", divide="ignore"):
            rhos.append((r[:, :, 1:] * r[:, :, :-1]).mean((1, 2)) / (r**2).mean((1, 2)))
    out["col_abs"] = np.stack(absr, 1)
    out["col_rho"] = np.stack(rhos, 1)
    return out


def _colour_summary(s: dict[str, np.ndarray]) -> dict[str, float]:
    names = ("r", "g", "b")
    n = s["col_n"].sum()
    out: dict[str, float] = {}
    mean = s["col_sum"].sum(0) / n if n > 0 else np.full(3, np.nan)
    for k, ch in enumerate(names):
        out[f"col_mean_{ch}"] = float(mean[k])
    out["col_mean"] = float(np.mean(mean))
    absr = s.get("col_abs", np.zeros((0, 3)))
    rho = s.get("col_rho", np.zeros((0, 3)))
    for k, ch in enumerate(names):
        # Immerkaer: sigma = sqrt(pi/2) / 6 * mean |response| (the mask's gain on white noise is 36)
        out[f"col_noise_{ch}"] = math.sqrt(math.pi / 2) / 6.0 * float(absr[:, k].mean()) if absr.size else _NAN
        finite = rho[:, k][np.isfinite(rho[:, k])] if rho.size else np.zeros(0)
        out[f"col_noise_rho_{ch}"] = _median(finite)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["col_rg"] = float(mean[0] / mean[1]) if mean[1] > 0 else _NAN
        out["col_bg"] = float(mean[2] / mean[1]) if mean[1] > 0 else _NAN
    out["col_clipped_frac"] = _ratio(s["col_clipped"].sum(), n) if "col_clipped" in s else _NAN
    return out


def colour_stats(rgb, block: int = 8, flattest: float = 0.3) -> dict[str, float]:
    """Level, noise and balance of an ``(H,W,3)`` uint8 colour image (8-bit levels).

    Noise is Immerkaer's estimate (J. Immerkaer, "Fast Noise Variance Estimation", CVIU 64(2), 1996):
    ``sigma = sqrt(pi/2) / 6 * mean |I * N|`` with ``N = [[1,-2,1],[-2,4,-2],[1,-2,1]]``, averaged over
    the interior of the flattest ``flattest`` share of ``block x block`` blocks, per channel. Flatness is
    the mean gradient of the channel smoothed over 2x2 pixels, a measure of structure the noise barely
    moves. It includes the 8-bit rounding (variance 1/12): white noise of std s reads
    ``sqrt(s^2 + 1/12)``.

    Returns:
        ``col_mean_r/g/b`` and ``col_mean`` (levels), ``col_noise_r/g/b`` (sigma, levels),
        ``col_noise_rho_r/g/b`` (median lag-1 horizontal correlation of the residual of a quadratic fit
        in those blocks: about -0.1 for white noise, 0.3-0.5 for demosaiced, smoothed noise), ``col_rg``,
        ``col_bg`` (gray-world ratios R/G, B/G) and ``col_clipped_frac`` (share of pixels with a channel
        at 0 or at the top level, 255 or the frame's maximum if 254); NaN for no image or one too small for two blocks.
    """
    a = _rgb(rgb)
    return _colour_summary(_colour_samples(Frame(np.zeros(a.shape[:2]), a, (1.0, 1.0, 0.0, 0.0)), block, flattest))


# ----------------------------------------------------------------------------- 8. registration


def _registration_samples(f: Frame, search: int = 10, min_rel: float = 0.03) -> dict[str, np.ndarray]:
    n = 2 * search + 1
    if f.rgb is None or not f.registered:
        return {"reg_corr": np.zeros((0, n)), "reg_weight": np.zeros(0)}
    z = _depth(f.depth)
    gray = _gray(_rgb(f.rgb))
    if z.shape != gray.shape or z.shape[0] == 0 or z.shape[1] < 2 * search + 3:
        return {"reg_corr": np.zeros((0, n)), "reg_weight": np.zeros(0)}
    filled, _ = fill_rows(z)
    with np.errstate(invalid="ignore", divide="ignore"):
        dl = np.abs(np.diff(np.log(filled), axis=1))
    # depth edges: relative jumps, capped so one huge jump does not outweigh the frame's other edges
    dd = np.where(np.isfinite(dl) & (dl > min_rel), np.minimum(dl, 0.3), 0.0)
    gg = np.abs(np.diff(gray, axis=1))
    gg = gg - gg.mean()  # remove the mean so the score does not favour the lag with the largest overlap
    W = dd.shape[1]
    corr = np.zeros(n)
    for k, s in enumerate(range(-search, search + 1)):
        # colour shifted by s: depth edge at u against the colour step at u + s
        a = dd[:, max(0, -s) : W - max(0, s)]
        b = gg[:, max(0, s) : W - max(0, -s)]
        corr[k] = (a * b).sum() / a.shape[1]
    return {"reg_corr": corr[None], "reg_weight": np.array([dd.sum()])}


def _registration_summary(s: dict[str, np.ndarray], search: int = 10) -> dict[str, float]:
    if not s["reg_corr"].size or s["reg_weight"].sum() <= 0:
        return {"reg_shift_px": _NAN}
    c = s["reg_corr"].sum(0)
    k = int(np.argmax(c))
    sub = 0.0
    if 0 < k < len(c) - 1:
        den = c[k - 1] - 2 * c[k] + c[k + 1]
        if den < 0:
            sub = 0.5 * (c[k - 1] - c[k + 1]) / den
    return {"reg_shift_px": float(k - search + sub)}


def registration_shift(depth, rgb, registered: bool = True, search: int = 10) -> float:
    """Horizontal offset (px) of the colour edges against the depth edges: positive when the colour
    image sits to the right of the depth image (``rgb[:, u + s]`` shows what ``depth[:, u]`` does).

    The lag in ``[-search, search]`` maximising the correlation of the depth edges (relative jumps over
    3% between row neighbours of the hole-filled depth, capped at 0.3) with the mean-removed gray-level
    step magnitude, refined by a parabola through the peak. Both are differences of the same pixel
    pair, so an aligned pair scores at lag 0 without a half-pixel bias. A foreground wider in depth on
    one side only moves the figure by about half that widening (the real registered captures, widened
    on the side away from the projector shadow, read about -1 px). NaN for unregistered streams
    (``registered=False``), no colour, or no depth edge.

    Args:
        depth: ``(H,W)`` metres, NaN = no reading.
        rgb: ``(H,W,3)`` uint8.
    """
    f = Frame(_depth(depth), _rgb(rgb), (1.0, 1.0, 0.0, 0.0), registered)
    return _registration_summary(_registration_samples(f, search), search)["reg_shift_px"]


# ----------------------------------------------------------------------------- all together

_MEASURES: tuple[tuple[Callable, Callable], ...] = (
    (_invalid_samples, _invalid_summary),
    (_incidence_samples, _incidence_summary),
    (_shadow_samples, _shadow_summary),
    (_noise_samples, _noise_summary),
    (lambda f: _noise_samples(f, 21), lambda s: _noise_summary(s, 21)),
    (_silhouette_samples, _silhouette_summary),
    (_range_samples, _range_summary),
    (_colour_samples, _colour_summary),
    (_registration_samples, _registration_summary),
)


def _frame(f: Frame) -> Frame:
    return Frame(_depth(f.depth), _rgb(f.rgb), _intrinsics(f.intrinsics), bool(f.registered))


def pooled_figures(frames: Iterable[Frame]) -> dict[str, float]:
    """Every figure of :func:`frame_figures`, with the samples of all ``frames`` pooled (jumps, patches,
    pixels counted together), as one large frame would give them. An empty iterable gives NaNs."""
    frames = [_frame(f) for f in frames]
    out: dict[str, float] = {}
    for samples, summary in _MEASURES:
        per = [samples(f) for f in frames]
        if not per:
            per = [samples(Frame(np.full((0, 0), np.nan), None, (1.0, 1.0, 0.0, 0.0)))]
        keys = set().union(*(p.keys() for p in per))
        pooled = {k: np.concatenate([np.asarray(p[k]) for p in per if k in p]) for k in keys}
        out.update(summary(pooled))
    out["frames"] = float(len(frames))
    return out


def frame_figures(
    depth, rgb=None, intrinsics=(525.0, 525.0, 319.5, 239.5), registered: bool = True
) -> dict[str, float]:
    """Every figure of one frame (the keys of each measure's function), as a flat dict of floats.

    Args:
        depth: ``(H,W)`` metres, NaN = no reading.
        rgb: ``(H,W,3)`` uint8, or ``None`` (colour figures NaN).
        intrinsics: ``(fx, fy, cx, cy)`` pixels of the depth image.
        registered: colour and depth share pixels (else widening and registration are NaN).
    """
    return pooled_figures([Frame(depth, rgb, _intrinsics(intrinsics), registered)])
