"""Perception: the end-effector and the target, from Kinect frames to camera-frame points.

Two chains, both batched over any number of frames ``N`` (the open loop
flattens ``B*T``; the closed loop passes one frame of ``B`` sequences):

- **End-effector** (paper, "End-effector motion estimation"): gray -> median
  -> three-frame difference -> morphology gives the moving regions. The
  paper takes the moving region as the observation; the whole arm moves,
  though, so its blob centroid is not the end-effector centre. We therefore
  gate the motion by the gripper's appearance (a colour marker, as a
  tracking target usually is): the observation is the colour blob that the
  motion touches, valid only when the arm moved there and the blob is not
  occluded. Its pixels' depth, pushed back by the gripper's visible-cap
  offset, gives the EEC in the camera frame. ``observation="motion"`` keeps
  the paper's plain largest-blob centroid.
- **Target** (paper, "Image preprocessing", "Object recognition", "Point cloud
  acquisition/processing"): gray -> median -> morphology -> Canny fusion ->
  threshold -> largest component -> 7 shape features -> BP classification;
  the grey-weighted TC in pixels; the target point cloud cleaned by
  statistical outlier removal and average-distance simplification, and its
  centroid (class-aware: the fitted primitive's centre, since the camera sees
  only the front surface).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.config import Count, Fraction, NonNegative, Positive, Range, check_fields
from dkpos.geometry import camera as cam_mod
from dkpos.geometry.camera import KinectV1
from dkpos.vision import (
    connected_components,
    dilate,
    largest_component,
    mask_centroid,
    median_blur,
    morphology,
    three_frame_difference,
    to_gray,
)
from dkpos.vision.config import MotionConfig, SegmentConfig, VisionConfig

__all__ = [
    "EndEffectorConfig",
    "TargetConfig",
    "EndEffectorObservation",
    "TargetEstimate",
    "color_mask",
    "fit_sphere_known_radius",
    "fit_sphere_robust",
    "lift_pixel",
    "preprocess_gray",
    "motion_mask",
    "observe_end_effector",
    "segment_target",
    "perceive_target",
]


@dataclass
class EndEffectorConfig:
    """How the moving end-effector becomes an observation (ours; the paper gives no values)."""

    observation: Literal["motion_color", "motion"] = "motion_color"
    # the gripper marker's hue, degrees in [0, 360) (the simulator's gripper is orange)
    hue_deg: Annotated[float, Range(ge=0, lt=360)] = 25.0
    hue_tolerance_deg: Annotated[float, Range(gt=0, lt=180)] = 18.0  # half-width of the hue band
    min_saturation: Fraction = 0.55  # HSV saturation and value are in [0, 1]
    min_value: Fraction = 0.45
    # a colour blob counts as moving if motion lies within this many pixels (0: on the blob itself)
    motion_reach_px: Annotated[int, Range(ge=0, le=64)] = 4
    # gripper radius (the simulator's sphere): the visible surface lies about 2r/3 in front of its centre
    radius_m: Annotated[float, Range(gt=0, le=0.5)] = 0.03
    # blob area / expected area below this: occluded, not observed. The known-radius fit is unbiased on a
    # partial cap (an occluder only removes points); the forearm often hides half of the gripper from behind.
    min_visible_fraction: Fraction = 0.4
    min_blob_px: Count = 8
    # Both fit tolerances are at 1 m and grow with the square of the depth, as the Kinect's depth noise and
    # quantisation step do (~1.5 mm and ~3 mm at 1 m, four times that at 2 m).
    fit_inlier_m: Positive = 0.008  # sphere-fit inliers: within this of the surface
    fit_max_rms_m: Positive = 0.004  # a blob whose inliers fit worse than this is not the gripper
    fit_min_inliers: Fraction = 0.8  # share of the blob's points that must be inliers

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class TargetConfig:
    """Target region clean-up and its point cloud (paper, "Point cloud acquisition" to "TPC data compression").

    The segmentation itself is ``VisionConfig.segment`` (gray -> median -> morphology -> Canny fusion ->
    threshold -> largest component).
    """

    # grey levels: pixels next to the region and below threshold + this rejoin it (0: none)
    reclaim_edges: Annotated[int, Range(ge=0, le=255)] = 40
    min_area_px: Count = 40  # a smaller region is "target not found"
    depth_frames: Count = 5  # frames whose depth is median-combined for the target cloud (static target)
    # drop the region's rim, where depth mixes target and background (0: keep it)
    mask_erode_px: Annotated[int, Range(ge=0, le=32)] = 1
    # paper: m = 25 neighbours (PCL semantics); at most 1000, the kNN search holds k distances per point
    sor_k: Annotated[int, Range(ge=1, le=1000)] = 25
    sor_std_mul: NonNegative = 4.0  # paper: n = 4 (standard deviations above the mean distance)
    simplify_cell_m: Annotated[float, Range(gt=0, le=1)] = 0.01  # paper: cube mesh side L (value ours: 1 cm)
    # paper: rate xi (value ours), the share of points kept, in (0, 1] (0 would keep no cloud)
    simplify_keep_ratio: Annotated[float, Range(gt=0, le=1)] = 0.5
    centroid: Literal["class_aware", "surface"] = "class_aware"
    #: which primitive gives the class-aware centroid: the recognised class ("label"), or the one whose fit
    #: explains the cleaned cloud best, the recognised class favoured by ``label_margin`` ("residual")
    primitive: Literal["label", "residual"] = "residual"
    label_margin: Annotated[float, Range(ge=1)] = 1.5  # 1: no favour
    #: estimate the table plane the target stands on and use it as the target's bottom (the lowest rim is
    #: often hidden by the arm or lost at the depth edge); points under it are dropped from the fit
    support_plane: bool = True
    max_fit_offset_m: Positive = 0.06  # a fitted centre farther than this from the surface centroid is rejected

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class EndEffectorObservation:
    """Per-frame end-effector observation.

    Attributes:
        uv: ``(N,2)`` pixels of the observed EEC (0 where not valid).
        valid: ``(N,)`` bool, observed this frame.
        blob: ``(N,1,H,W)`` bool, the pixels used.
        point: ``(N,3)`` the EEC in the camera frame (m, NaN where not valid).
    """

    uv: Tensor
    valid: Tensor
    blob: Tensor
    point: Tensor


@dataclass
class TargetEstimate:
    """What the target chain found, per sequence.

    Attributes:
        mask: ``(B,1,H,W)`` bool target region.
        found: ``(B,)`` bool, a region was segmented.
        features: ``(B,7)`` shape features (paper order).
        label: ``(B,)`` int64 class index (TARGET_CLASSES), ``score`` ``(B,)``, ``recognised`` ``(B,)``.
        tc_px: ``(B,2)`` grey-weighted target centroid (u, v).
        points: ``(B,N,3)`` camera-frame target cloud (m) and ``valid`` ``(B,N)`` (raw TPC),
        kept: ``(B,N)`` bool after outlier removal and simplification.
        surface_centroid: ``(B,3)`` centroid of the kept points (front surface).
        centroid: ``(B,3)`` the TC used downstream (class-aware or surface), camera frame.
        ok: ``(B,)`` bool, everything above succeeded.
        shape: ``(B,)`` the primitive whose fit gave ``centroid`` (index into TARGET_CLASSES; -1: the
            surface centroid).
        support: ``(B,)`` height of the table plane along ``up_cam`` (m, camera frame; NaN: not found).
    """

    mask: Tensor
    found: Tensor
    features: Tensor
    label: Tensor
    score: Tensor
    recognised: Tensor
    tc_px: Tensor
    points: Tensor
    valid: Tensor
    kept: Tensor
    surface_centroid: Tensor
    centroid: Tensor
    ok: Tensor
    shape: Tensor | None = None
    support: Tensor | None = None
    extras: dict = field(default_factory=dict)


def color_mask(
    rgb: Tensor, hue_deg: float, hue_tolerance_deg: float, min_saturation: float, min_value: float
) -> Tensor:
    """Pixels of a given hue, saturated and bright enough (the HSV cone test), ``(N,3,H,W)`` -> ``(N,1,H,W)`` bool.

    ``rgb`` is uint8 or float in [0,1]. Hue in degrees (0 red, 120 green, 240
    blue); saturation ``(max - min) / max`` and value ``max`` in [0,1].

    A scene is mostly unsaturated (table, wall, a grey arm), so a uint8
    prefilter first keeps only pixels that can pass: bright enough, and
    ``min <= max >> j`` with ``2^-j >= 1 - min_saturation`` (a necessary
    condition of the saturation test). The exact test then runs on those
    pixels alone, without a division: with ``d = max - min`` the hue times
    ``d`` is a linear form of the channels in each of the three sectors,
    compared against ``(hue_deg +- tolerance) * d``.
    """
    check_shape("rgb", rgb, ["N", 3, "H", "W"], expected="(N,3,H,W)")
    if not 0 < hue_tolerance_deg < 180:
        raise ValueError(f"hue_tolerance_deg: expected in (0, 180), got {hue_tolerance_deg}")
    x = rgb if not rgb.is_floating_point() else (rgb.clamp(0, 1) * 255).round().to(torch.uint8)
    if x.dtype != torch.uint8:
        x = x.clamp(0, 255).to(torch.uint8)
    N, _, H, W = x.shape
    r, g, b = x.unbind(1)
    mx = torch.maximum(torch.maximum(r, g), b)
    mn = torch.minimum(torch.minimum(r, g), b)
    cand = mx > mn
    cand &= mx >= max(0, math.ceil(min_value * 255.0 - 1e-6))
    j = int(math.floor(-math.log2(max(1.0 - min_saturation, 1e-6)))) if min_saturation > 0 else 0
    if j > 0:
        cand &= mn <= (mx >> min(j, 7))
    idx = cand.reshape(-1).nonzero()[:, 0]
    out = torch.zeros(N * H * W, dtype=torch.bool, device=x.device)
    if idx.numel():
        flat = x.permute(1, 0, 2, 3).reshape(3, -1)
        out[idx] = _hsv_test(flat[:, idx].to(torch.int32), hue_deg, hue_tolerance_deg, min_saturation, min_value)
    return out.reshape(N, 1, H, W)


def _hsv_test(rgb: Tensor, hue_deg: float, tol_deg: float, min_saturation: float, min_value: float) -> Tensor:
    """The exact HSV cone test of int32 pixels ``(3,P)`` in 0..255 -> ``(P,)`` bool."""
    r, g, b = rgb.unbind(0)
    mx = torch.maximum(torch.maximum(r, g), b)
    mn = torch.minimum(torch.minimum(r, g), b)
    d = mx - mn
    ok = (d > 0) & (mx.float() >= min_value * 255.0) & (d.float() >= min_saturation * mx.float())
    # hue * d per sector (R max: 60(g-b), G max: 120d + 60(b-r), B max: 240d + 60(r-g)), in [0, 360 d)
    hd = torch.where(mx == r, 60 * (g - b), torch.where(mx == g, 120 * d + 60 * (b - r), 240 * d + 60 * (r - g)))
    hd = torch.where(hd < 0, hd + 360 * d, hd).float()
    df = d.float()
    lo, hi = (hue_deg - tol_deg) % 360.0, (hue_deg + tol_deg) % 360.0
    in_hue = (hd >= lo * df) & (hd <= hi * df) if lo <= hi else (hd >= lo * df) | (hd <= hi * df)
    return ok & in_hue


def preprocess_gray(rgb: Tensor, median_ksize: int) -> Tensor:
    """uint8 gray ``(N,1,H,W)`` of ``(N,3,H,W)`` frames, median-filtered (the hard path stays integer)."""
    g = to_gray(rgb if not rgb.is_floating_point() else (rgb.clamp(0, 1) * 255).round().to(torch.uint8))
    return median_blur(g, median_ksize) if median_ksize > 1 else g


def motion_mask(prev: Tensor, cur: Tensor, nxt: Tensor, cfg: MotionConfig) -> Tensor:
    """Cleaned three-frame-difference mask of ``cur`` from gray frames ``(N,1,H,W)`` (already median-filtered)."""
    m = three_frame_difference(prev, cur, nxt, threshold=cfg.threshold, temperature=cfg.temperature)
    for op in cfg.morphology:
        m = morphology(m, op, cfg.morph_ksize, temperature=cfg.temperature)
    return m


def _component_touching(labels: Tensor, touch: Tensor) -> Tensor:
    """The largest labelled component of each image that intersects ``touch`` ``(N,1,H,W)``."""
    N = labels.shape[0]
    flat = labels.reshape(N, -1)
    L = int(flat.max()) + 1 if flat.numel() else 1
    area = torch.zeros(N, L, dtype=torch.int64, device=labels.device).scatter_add_(1, flat, torch.ones_like(flat))
    hit = torch.zeros(N, L, dtype=torch.int64, device=labels.device).scatter_add_(
        1, flat, touch.reshape(N, -1).to(torch.int64)
    )
    area[:, 0] = 0
    score = torch.where(hit > 0, area, torch.zeros_like(area))
    best = score.argmax(1)
    has = score.gather(1, best[:, None])[:, 0] > 0
    return (labels == best[:, None, None, None]) & has[:, None, None, None]


def _blob_points(
    blob: Tensor, depth: Tensor, camera: KinectV1, offset: tuple[int, int] = (0, 0)
) -> tuple[Tensor, Tensor]:
    """Camera-frame points ``(N,P,3)`` float64 and validity ``(N,P)`` of the pixels of small masks ``(N,1,H,W)``.

    Packs only the selected pixels (a blob is a few hundred of 307,200), so
    it costs O(pixels selected) rather than a sort of the whole frame. The
    masks may cover an image window whose top-left pixel is ``offset`` (u, v).
    """
    N, _, H, W = blob.shape
    n, pix = blob.reshape(N, H * W).nonzero(as_tuple=True)
    counts = torch.bincount(n, minlength=N)
    P = max(int(counts.max()) if n.numel() else 0, 1)
    start = torch.cumsum(counts, 0) - counts
    slot = torch.arange(n.numel(), device=blob.device) - start[n]
    z = depth.reshape(N, H * W)[n, pix].to(torch.float64)
    u = (pix % W).to(torch.float64) + offset[0]
    v = torch.div(pix, W, rounding_mode="floor").to(torch.float64) + offset[1]
    xyz = torch.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], -1)
    pts = torch.zeros(N, P, 3, dtype=torch.float64, device=blob.device)
    valid = torch.zeros(N, P, dtype=torch.bool, device=blob.device)
    pts[n, slot] = xyz
    valid[n, slot] = True
    return pts, valid


def fit_sphere_known_radius(
    points: Tensor, valid: Tensor, radius: float, init: Tensor, iterations: int = 8
) -> tuple[Tensor, Tensor]:
    """Centre of a sphere of known ``radius`` through visible surface points (Gauss-Newton).

    With the radius fixed the fit is well conditioned even on the small cap a
    camera sees, and occluders do not bias it (they only remove points).

    Args:
        points: ``(N,P,3)`` metres; valid: ``(N,P)`` bool.
        radius: metres.
        init: ``(N,3)`` starting centres (e.g. the cap's mean pushed back along the view).
        iterations: Gauss-Newton steps.

    Returns:
        ``(centre (N,3), ok (N,))``; ok needs at least 4 valid points.
    """
    w = valid.to(points.dtype)
    c = init.clone()
    eye = torch.eye(3, dtype=points.dtype, device=points.device)
    for _ in range(iterations):
        d = points - c[:, None]
        n = d.norm(dim=-1).clamp_min(1e-9)
        res = (n - radius) * w
        J = -d / n[..., None] * w[..., None]
        JtJ = J.transpose(1, 2) @ J + 1e-9 * eye
        Jtr = (J * res[..., None]).sum(1)
        c = c - torch.linalg.solve(JtJ, Jtr[..., None])[..., 0]
    ok = valid.sum(1) >= 4
    return c, ok


def fit_sphere_robust(
    points: Tensor,
    valid: Tensor,
    radius: float,
    init: Tensor,
    inlier_m: float | Tensor,
    max_rms_m: float | Tensor,
    min_inliers: float,
) -> tuple[Tensor, Tensor]:
    """:func:`fit_sphere_known_radius`, refitted on the points within ``inlier_m`` of the first sphere.

    ``ok`` also needs the inliers' RMS distance to the sphere below ``max_rms_m`` and at least a
    ``min_inliers`` share of the points inliers: a blob that is not a sphere of that radius (another
    object of the marker's colour, pixels of an occluder) is not an observation. ``inlier_m`` and
    ``max_rms_m`` are metres, scalars or ``(N,)`` per blob.
    """
    inlier_m = torch.as_tensor(inlier_m, dtype=points.dtype, device=points.device).reshape(-1)
    max_rms_m = torch.as_tensor(max_rms_m, dtype=points.dtype, device=points.device).reshape(-1)
    centre, ok = fit_sphere_known_radius(points, valid, radius, init)
    resid = ((points - centre[:, None]).norm(dim=-1) - radius).abs()
    inl = valid & (resid < inlier_m[:, None])
    centre, ok2 = fit_sphere_known_radius(points, inl, radius, centre)
    resid = (points - centre[:, None]).norm(dim=-1) - radius
    n_in = inl.sum(1).clamp_min(1)
    rms = ((resid**2) * inl).sum(1).div(n_in).sqrt()
    share = inl.sum(1) / valid.sum(1).clamp_min(1)
    return centre, ok & ok2 & (rms < max_rms_m) & (share >= min_inliers)


def observe_end_effector(
    motion: Tensor,
    rgb: Tensor,
    depth: Tensor,
    camera: KinectV1,
    cfg: EndEffectorConfig,
    depth_lut: Tensor | None = None,
) -> EndEffectorObservation:
    """The end-effector observation of frames whose motion masks are known.

    Args:
        motion: ``(N,1,H,W)`` bool motion masks.
        rgb: ``(N,3,H,W)`` the same frames (uint8 or float).
        depth: ``(N,1,H,W)`` metric depth of those frames (m, NaN invalid), or
            their raw 11-bit readings when ``depth_lut`` is given.
        camera: depth camera intrinsics.
        cfg: observation settings.
        depth_lut: ``(2048,)`` metres of each raw reading (NaN invalid): only
            the pixels near the marker are converted, not whole frames.

    Returns:
        :class:`EndEffectorObservation`. With ``"motion_color"`` the 3-D
        point is the centre of the gripper sphere fitted to the blob's
        points, and ``uv`` its projection; with ``"motion"``, the blob's
        centroid and its mean depth.
    """
    N, _, H, W = motion.shape
    if depth_lut is not None:
        if depth.is_floating_point():
            raise TypeError(f"depth: expected raw integer readings with depth_lut, got {depth.dtype}")
        depth = _Raw(depth, depth_lut)
    if cfg.observation == "motion":
        blob = largest_component(motion)
        depth = depth.metric() if isinstance(depth, _Raw) else depth
        return _observe_blob(blob, depth, camera, cfg)
    if cfg.observation != "motion_color":
        raise ValueError(f"observation: expected 'motion_color' or 'motion', got {cfg.observation!r}")
    marker = color_mask(rgb, cfg.hue_deg, cfg.hue_tolerance_deg, cfg.min_saturation, cfg.min_value)
    # The marker is a few hundred pixels of the frame: label and fit inside the box that holds every
    # marker pixel of the batch, grown by the motion reach (motion farther out cannot touch a marker).
    box = _bounding_box(marker, cfg.motion_reach_px)
    if box is None:
        empty = torch.zeros_like(marker[..., :1, :1])
        obs = _observe_blob(empty, torch.full(empty.shape, math.nan, device=marker.device), camera, cfg)
        obs.blob = torch.zeros_like(marker)
        return obs
    y0, y1, x0, x1 = box
    m_c, k_c = motion[..., y0:y1, x0:x1], marker[..., y0:y1, x0:x1]
    near_motion = dilate(m_c, 2 * cfg.motion_reach_px + 1) if cfg.motion_reach_px > 0 else m_c
    blob_c = _component_touching(connected_components(k_c), near_motion & k_c)
    d_c = depth[..., y0:y1, x0:x1]
    obs = _observe_blob(blob_c, d_c.metric() if isinstance(d_c, _Raw) else d_c, camera, cfg, offset=(x0, y0))
    blob = torch.zeros_like(marker)
    blob[..., y0:y1, x0:x1] = blob_c
    obs.blob = blob
    return obs


class _Raw:
    """Raw depth readings converted through a table on demand (slicing stays raw)."""

    def __init__(self, raw: Tensor, lut: Tensor):
        self.raw, self.lut = raw, lut

    def __getitem__(self, index) -> _Raw:
        return _Raw(self.raw[index], self.lut)

    def metric(self) -> Tensor:
        check_raw_range("raw_depth", self.raw, self.lut.numel() - 1)
        return torch.take(self.lut, self.raw)


def check_raw_range(name: str, raw: Tensor, top: int = 2047) -> None:
    """Refuse raw depth readings outside ``[0, top]`` (not a Kinect reading: a corrupt or foreign depth encoding)."""
    if raw.numel():
        lo, hi = torch.aminmax(raw)
        if int(lo) < 0 or int(hi) > top:
            raise ValueError(
                f"{name}: expected raw 11-bit readings in [0, {top}], got values in [{int(lo)}, {int(hi)}]"
            )


def _bounding_box(mask: Tensor, margin: int) -> tuple[int, int, int, int] | None:
    """Rows ``[y0, y1)`` and columns ``[x0, x1)`` holding every set pixel of ``(N,1,H,W)``, grown by ``margin``."""
    H, W = mask.shape[-2:]
    rows = mask.any(dim=-1).flatten(0, 1).any(0).nonzero()[:, 0]
    if rows.numel() == 0:
        return None
    cols = mask.any(dim=-2).flatten(0, 1).any(0).nonzero()[:, 0]
    y0, y1 = max(int(rows[0]) - margin, 0), min(int(rows[-1]) + 1 + margin, H)
    x0, x1 = max(int(cols[0]) - margin, 0), min(int(cols[-1]) + 1 + margin, W)
    return y0, y1, x0, x1


def _observe_blob(
    blob: Tensor, depth: Tensor, camera: KinectV1, cfg: EndEffectorConfig, offset: tuple[int, int] = (0, 0)
) -> EndEffectorObservation:
    """The observation of blobs ``(N,1,h,w)`` of an image window whose top-left pixel is ``offset`` (u, v)."""
    N = blob.shape[0]
    uv, valid = mask_centroid(blob)
    uv = uv.to(torch.float64) + torch.tensor(offset, dtype=torch.float64, device=uv.device)
    area = blob.reshape(N, -1).sum(1)
    finite = blob & torch.isfinite(depth)
    n_d = finite.reshape(N, -1).sum(1)
    d = torch.where(finite, depth, torch.zeros_like(depth)).reshape(N, -1).to(torch.float64)
    mean_depth = torch.where(n_d > 0, d.sum(1) / n_d.clamp_min(1), torch.full_like(d[:, 0], math.nan))
    valid = valid & (area >= cfg.min_blob_px) & (n_d > 0)
    color = cfg.observation == "motion_color"
    point = end_effector_point(uv, mean_depth, camera, cfg.radius_m if color else 0.0)
    if color:
        z = torch.where(torch.isfinite(mean_depth), mean_depth, torch.ones_like(mean_depth))
        expected = math.pi * (camera.fx * cfg.radius_m / z) * (camera.fy * cfg.radius_m / z)
        valid = valid & (area >= cfg.min_visible_fraction * expected)
        pts, pvalid = _blob_points(finite, depth, camera, offset)
        noise = z.square().clamp_min(1.0)  # depth noise ~ z^2, the tolerances are set at 1 m
        centre, ok = fit_sphere_robust(
            pts,
            pvalid,
            cfg.radius_m,
            torch.nan_to_num(point),
            cfg.fit_inlier_m * noise,
            cfg.fit_max_rms_m * noise,
            cfg.fit_min_inliers,
        )
        valid = valid & ok & torch.isfinite(centre).all(-1)
        point = centre
        uv = cam_mod.project(centre, camera)
    valid = valid & torch.isfinite(uv).all(-1)
    uv = torch.where(valid[:, None], uv, torch.zeros_like(uv))
    point = torch.where(valid[:, None], point, torch.full_like(point, math.nan))
    return EndEffectorObservation(uv=uv, valid=valid, blob=blob, point=point)


def end_effector_point(uv: Tensor, mean_depth: Tensor, camera: KinectV1, radius_m: float) -> Tensor:
    """EEC in the camera frame ``(N,3)`` from its pixel ``(N,2)`` and the blob's mean depth ``(N,)``.

    The mean depth of a sphere's pixels lies ``2r/3`` in front of its centre
    (the visible cap averaged over the image disc), so the point is pushed
    back along the viewing ray by that much.
    """
    ray = torch.stack(
        [(uv[:, 0] - camera.cx) / camera.fx, (uv[:, 1] - camera.cy) / camera.fy, torch.ones_like(uv[:, 0])], -1
    )
    surface = ray * mean_depth[:, None]
    return surface + ray / ray.norm(dim=-1, keepdim=True) * (2.0 * radius_m / 3.0)


def lift_pixel(uv: Tensor, z: Tensor, camera: KinectV1) -> Tensor:
    """Camera-frame point ``(N,3)`` of pixels ``(N,2)`` at depth ``z`` ``(N,)`` (m)."""
    return torch.stack([(uv[:, 0] - camera.cx) / camera.fx * z, (uv[:, 1] - camera.cy) / camera.fy * z, z], -1)


def segment_target(rgb: Tensor, segment: SegmentConfig, cfg: TargetConfig) -> tuple[Tensor, Tensor, Tensor]:
    """The target region of ``(B,3,H,W)`` frames: ``(mask (B,1,H,W) bool, found (B,), gray (B,1,H,W) uint8)``.

    :class:`~dkpos.vision.TargetSegmenter` (gray -> median -> morphology ->
    Canny fusion -> threshold -> largest component), then the region's rim,
    which the fused edges brightened past the threshold, is reclaimed: the
    neighbours of the region within ``reclaim_edges`` grey levels of the
    threshold rejoin it, so the shape features see the whole silhouette.
    """
    from dkpos.vision import TargetSegmenter

    gray = preprocess_gray(rgb, segment.median_ksize)
    mask = TargetSegmenter(segment)(rgb)
    if cfg.reclaim_edges > 0 and segment.threshold == "fixed":
        level = segment.fixed_threshold + cfg.reclaim_edges
        near = gray.float() < level if segment.invert else gray.float() > segment.fixed_threshold - cfg.reclaim_edges
        mask = mask | (dilate(mask, 3) & near)
    found = mask.flatten(1).sum(1) >= cfg.min_area_px
    return mask & found[:, None, None, None], found, gray


def _target_depth(depth: Tensor, mask: Tensor, margin: int) -> Tensor:
    """``(B,1,H,W)`` depth for the target chain: the per-pixel median of the K frames ``(B,K,H,W)`` inside
    the box around every target mask (its cloud), the first frame elsewhere (the table around it)."""
    if depth.shape[1] == 1:
        return depth
    z = depth[:, :1].clone()
    box = _bounding_box(mask, margin)
    if box is not None:
        y0, y1, x0, x1 = box
        z[..., y0:y1, x0:x1] = torch.nanmedian(depth[..., y0:y1, x0:x1], dim=1, keepdim=True).values
    return z


def perceive_target(
    rgb: Tensor,
    depth: Tensor,
    camera: KinectV1,
    classifier,
    vision: VisionConfig,
    cfg: TargetConfig,
    up_cam: Tensor | None = None,
) -> TargetEstimate:
    """Segment, recognise and locate the static target.

    Args:
        rgb: ``(B,3,H,W)`` one frame per sequence (before the arm covers the target).
        depth: ``(B,K,H,W)`` metric depth of K frames (m, NaN invalid), median-combined over the target.
        camera: depth intrinsics.
        classifier: a :class:`dkpos.recognition.Classifier`.
        vision: segmentation settings (``vision.segment``) and the TC polarity.
        cfg: clean-up and cloud settings.
        up_cam: ``(B,3)`` the base frame's up axis in the camera frame (for the
            class-aware fit of upright cylinders and boxes).
    """
    from dkpos.geometry import (
        average_distance_simplify,
        cloud_centroid,
        primitive_centroid,
        statistical_outlier_removal,
        support_height,
        target_cloud,
    )
    from dkpos.vision import erode, shape_features, target_centroid

    check_shape("rgb", rgb, ["B", 3, "H", "W"], expected="(B,3,H,W)")
    B = rgb.shape[0]
    check_shape("depth", depth, [B, None, rgb.shape[-2], rgb.shape[-1]], expected="(B,K,H,W)")
    mask, found, gray = segment_target(rgb, vision.segment, cfg)
    features, feat_ok = shape_features(mask)
    out = classifier.classify(features.to(torch.float64), valid=feat_ok & found)
    recognised = out.recognised & feat_ok & found
    tc_px, tc_ok = target_centroid(gray, mask, polarity=vision.centroid_polarity)

    z = _target_depth(depth, mask, margin=cfg.mask_erode_px + 1)
    cloud = cam_mod.backproject(z, camera)
    inner = erode(mask, 2 * cfg.mask_erode_px + 1) if cfg.mask_erode_px > 0 else mask
    points, valid = target_cloud(cloud, inner)
    keep = statistical_outlier_removal(points, valid, k=cfg.sor_k, std_mul=cfg.sor_std_mul) & valid
    kept = average_distance_simplify(points, keep, cell_size=cfg.simplify_cell_m, keep_ratio=cfg.simplify_keep_ratio)
    kept = kept & keep
    surface, surf_ok = cloud_centroid(points, kept)
    B_ = points.shape[0]
    shape = torch.full((B_,), -1, dtype=torch.int64, device=points.device)
    support = torch.full((B_,), math.nan, dtype=points.dtype, device=points.device)
    if cfg.centroid == "class_aware":
        if cfg.support_plane and up_cam is not None:
            support = support_height(cloud, mask, up_cam.to(cloud.dtype)).to(points.dtype)
        fit = primitive_centroid(
            points,
            keep,
            out.label,
            up=up_cam,
            support=support if cfg.support_plane else None,
            select=cfg.primitive,
            label_margin=cfg.label_margin,
            max_offset_m=cfg.max_fit_offset_m,
        )
        centroid, cent_ok, shape = fit["centroid"], fit["ok"], fit["shape"]
    else:
        centroid, cent_ok = surface, surf_ok
    # An unrecognised target is still positioned on (its label is -1, so its centroid is the surface one).
    ok = found & tc_ok & surf_ok & cent_ok
    return TargetEstimate(
        mask=mask,
        found=found,
        features=features,
        label=out.label,
        score=out.score,
        recognised=recognised,
        tc_px=tc_px,
        points=points,
        valid=valid,
        kept=kept,
        surface_centroid=surface,
        centroid=centroid,
        ok=ok,
        shape=shape,
        support=support,
    )
