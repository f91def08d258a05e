"""The target stages: segmentation, recognition and localisation of the static target (hard and soft).

Paper, "Image preprocessing", "Object recognition", "Point cloud
acquisition/processing": gray -> median -> morphology -> Canny fusion ->
threshold -> largest component -> 7 shape features -> BP classification; the
grey-weighted TC in pixels; the target cloud cleaned by statistical outlier
removal and average-distance simplification, and its centroid (class-aware:
the fitted primitive's centre, since the camera sees only the front surface).

- :class:`TargetSegmentation` holds the segmentation threshold (a frozen
  parameter) and, for the soft mode, its temperature;
- :class:`TabletopSegmentation` is the colour-agnostic alternative
  (``target.segmentation = "rgbd"``): the support plane of the depth, the
  clusters standing on it, the most plausible one (hard only);
- :class:`Recognition` wraps the classifier; soft, it also gives the class
  logits ``-d^2 / t`` (``d`` the distance of the net's output to each code);
- :class:`TargetLocalisation` turns the region into the cleaned cloud and the
  target centroid;
- :class:`TargetStage` composes them into a :class:`TargetEstimate`.

Soft mode runs the hard chain at the current threshold (the same region, cloud
and fitted-primitive centroid) and adds the soft region (a soft threshold and
a soft choice of the largest component): the centroid's value is the hard
rule's, its gradient that of the soft region's weighted surface centroid (a
straight-through estimate), so the threshold learns from the centroid error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import torch
from torch import Tensor, nn

from dkpos._checks import check_shape
from dkpos.geometry import (
    average_distance_simplify,
    backproject,
    cloud_centroid,
    cloud_extents,
    primitive_centroid,
    statistical_outlier_removal,
    target_cloud,
)
from dkpos.geometry.camera import KinectV1
from dkpos.geometry.support import support_height
from dkpos.geometry.tabletop import TabletopResult, TabletopStatus, segment_tabletop
from dkpos.pipeline.config import TargetConfig
from dkpos.pipeline.end_effector import frozen
from dkpos.recognition import Classifier, load_rgbd_classifier
from dkpos.vision import erode, segment_target, shape_features, soft_target_weights, target_centroid
from dkpos.vision.config import SegmentConfig, VisionConfig
from dkpos.vision.target import batch_box, preprocess_gray

__all__ = [
    "TargetEstimate",
    "TargetSegmentation",
    "TabletopSegmentation",
    "Recognition",
    "TargetLocalisation",
    "TargetStage",
    "region_plausible",
]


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
        ok: ``(B,)`` bool, everything above succeeded (and the target is plausible).
        implausible: ``(B,)`` bool, something was segmented but it cannot be a target: the RGB-D
            segmentation saw clusters above the plane, none of them plausible; the paper's segmentation gave a
            region whose cloud is larger than any plausible target (the floor, a carpet, a wall) or smaller
            than the smallest (:func:`region_plausible`). Such a target is not positioned on.
        shape: ``(B,)`` the primitive whose fit gave ``centroid`` (index into TARGET_CLASSES; -1: the
            surface centroid).
        support: ``(B,)`` height of the table plane along ``up_cam`` (m, camera frame; NaN: not found).
        candidates: the RGB-D segmentation's :class:`~dkpos.geometry.TabletopResult` (plane, candidate
            clusters, the chosen one, its status; ``segmentation="rgbd"`` only, else None).
        extras: soft mode: ``logits`` ``(B,K)``, ``weights`` ``(B,1,H,W)`` (the soft region),
            ``soft_surface`` ``(B,3)`` (its weighted surface centroid, m).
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
    implausible: Tensor | None = None
    shape: Tensor | None = None
    support: Tensor | None = None
    candidates: TabletopResult | None = None
    extras: dict = field(default_factory=dict)


class TargetSegmentation(nn.Module):
    """The target region of ``(B,3,H,W)`` frames (:func:`~dkpos.vision.segment_target`, and its soft form).

    Attributes:
        level: the fixed threshold, 8-bit grey levels (frozen parameter; used when ``threshold="fixed"``).
        log_temperature: log of the soft threshold's width, grey levels (soft mode).
        selection_temperature: the soft component choice's ``t`` (training anneals it).
    """

    def __init__(self, cfg: SegmentConfig):
        super().__init__()
        self.cfg = cfg
        self.level = frozen(cfg.fixed_threshold)
        self.log_temperature = frozen(math.log(4.0))
        self.min_temperature = 0.25
        self.selection_temperature = 0.2
        self.candidate_margin = 2.0
        self.soft = False

    @property
    def temperature(self) -> Tensor:
        return self.log_temperature.exp().clamp_min(self.min_temperature)

    def settings(self) -> SegmentConfig:
        """The segmentation settings at the current level."""
        level = float(self.level)
        return self.cfg if level == self.cfg.fixed_threshold else replace(self.cfg, fixed_threshold=level)

    def forward(self, rgb: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
        """``(mask (B,1,H,W) bool, found (B,), gray (B,1,H,W) uint8, weights (B,1,H,W) float32 | None)``.

        ``weights`` is the soft region (soft mode only), differentiable in ``level`` and ``log_temperature``.
        """
        with torch.no_grad():
            mask, found, gray = segment_target(rgb, self.settings())
        if not self.soft:
            return mask, found, gray, None
        weights, _ = soft_target_weights(
            rgb, self.cfg, self.level, self.temperature, self.selection_temperature, self.candidate_margin
        )
        return mask, found, gray, weights


class TabletopSegmentation(nn.Module):
    """The target region of RGB-D frames without colour: :func:`~dkpos.geometry.segment_tabletop` (the support
    plane, the clusters standing on it, the most plausible one).

    ``forward(rgb (B,3,H,W), cloud (B,H,W,3) m, up_cam (B,3) | None)`` (``cloud``: the depth frame back-projected,
    camera frame) returns ``(mask (B,1,H,W) bool, found (B,), gray (B,1,H,W) uint8, result)``: the chosen
    cluster, whether there is one, the
    median-filtered gray the target centroid weighs, and the whole :class:`~dkpos.geometry.TabletopResult`.
    Hard only: nothing in it is a threshold of the end-to-end objective.
    """

    def __init__(self, cfg, median_ksize: int, seed: int = 0):
        super().__init__()
        self.cfg = cfg
        self.median_ksize = median_ksize
        self.seed = seed
        self.soft = False

    def forward(self, rgb: Tensor, cloud: Tensor, up_cam: Tensor | None):
        if self.soft:
            raise ValueError("target.segmentation: the soft (end-to-end) mode needs 'paper', got 'rgbd'")
        up = None if up_cam is None else up_cam.to(cloud.dtype)
        g = torch.Generator(device=cloud.device).manual_seed(self.seed)  # the same planes on every run
        res = segment_tabletop(cloud, config=self.cfg, up=up, generator=g)
        found = res.status == int(TabletopStatus.FOUND)
        mask = res.target_mask()[:, None] & found[:, None, None, None]
        return mask, found, preprocess_gray(rgb, self.median_ksize), res


class RGBDRecognition(nn.Module):
    """The RGB-D recognizer (:func:`~dkpos.recognition.load_rgbd_classifier`, or the checkpoint ``path``) on the
    tabletop cluster: ``forward(mask (B,1,H,W), cloud (B,H,W,3) m, result, found (B,)) -> (Decision, valid
    (B,))``, the support plane from the tabletop ``result``. Hard only."""

    def __init__(self, path: str | None = None):
        super().__init__()
        self.classifier = Classifier.load(path) if path else load_rgbd_classifier()
        if self.classifier.feature_set != "rgbd":
            raise ValueError(f"target.rgbd_classifier: {path!r} holds a {self.classifier.feature_set!r} classifier")

    def forward(self, mask: Tensor, cloud: Tensor, result, found: Tensor):
        plane = result.plane.to(torch.float64)
        up = torch.nan_to_num(plane[:, :3], nan=0.0)
        up = torch.where(found[:, None], up, torch.tensor([0.0, -1.0, 0.0], dtype=up.dtype, device=up.device))
        features, valid = self.classifier.extract_features(mask, cloud, up, -plane[:, 3], dtype=torch.float64)
        valid = valid & found
        return self.classifier.classify(features, valid), valid


class Recognition(nn.Module):
    """The BP classifier on the 7 shape features: ``forward(features (B,7), valid (B,)) -> (Decision, logits)``.

    ``logits`` ``(B,K)`` (soft mode; None when hard) are ``-d^2 / class_temperature``, ``d`` the distance of
    the net's output to each class code: differentiable in the net's weights.
    """

    def __init__(self, classifier):
        super().__init__()
        self.classifier = classifier
        self.class_temperature = 0.01
        self.soft = False

    def forward(self, features: Tensor, valid: Tensor):
        decision = self.classifier.classify(features.to(torch.float64), valid=valid)
        if not self.soft:
            return decision, None
        f = torch.where(valid[:, None], features.to(torch.float64), torch.zeros_like(features, dtype=torch.float64))
        outputs = self.classifier(f).to(torch.float64)
        return decision, -(self.classifier.coding.distances(outputs) ** 2) / self.class_temperature


class TargetLocalisation(nn.Module):
    """The target region -> its cleaned camera-frame cloud and centroid (``cfg``: :class:`TargetConfig`).

    The paper's statistical outlier removal runs on the regions of the paper segmentation; a region of the
    RGB-D segmentation is one depth-continuous cluster, whose flying pixels already fell into clusters of
    their own (``cfg.segmentation == "rgbd"``: no removal, which would cost ~0.2 s on a 13k-point object).
    """

    def __init__(self, cfg: TargetConfig):
        super().__init__()
        self.cfg = cfg
        self.outlier_removal = cfg.segmentation == "paper"

    def forward(
        self, mask: Tensor, depth: Tensor, camera: KinectV1, label: Tensor, up_cam: Tensor | None
    ) -> dict[str, Tensor]:
        """Cloud and centroid of the regions ``mask (B,1,H,W)`` in the depth ``(B,K,H,W)`` (m) of K frames.

        Returns a dict: ``points (B,N,3)``, ``valid``, ``kept`` ``(B,N)``, ``surface (B,3)``, ``surface_ok``,
        ``centroid (B,3)``, ``centroid_ok (B,)``, ``shape (B,)``, ``support (B,)`` (camera frame, m) and
        ``plausible (B,)``: the paper segmentation's region has a target's size (:func:`region_plausible`; an
        implausible one gets no cloud); always True for the RGB-D segmentation, whose clusters were judged there.
        """
        cfg = self.cfg
        z = _target_depth(depth, mask, margin=cfg.mask_erode_px + 1)
        cloud = backproject(z, camera)
        inner = erode(mask, 2 * cfg.mask_erode_px + 1) if cfg.mask_erode_px > 0 else mask
        if not self.outlier_removal and depth.shape[1] > 1:
            # the RGB-D cluster was judged on the first frame's depth: a pixel whose median over the frames
            # jumped off it (a silhouette pixel that read the target once and the background after) left the
            # cluster, by the clustering's own depth-jump rule; no outlier removal would catch it otherwise
            z0 = depth[:, :1]
            tol = torch.clamp_min(cfg.tabletop.jump_rel * z0, cfg.tabletop.jump_abs_m)
            inner = inner & ((z - z0).abs() <= tol)
        points, valid = target_cloud(cloud, inner)
        plausible = torch.ones(points.shape[0], dtype=torch.bool, device=points.device)
        if self.outlier_removal:
            # a region that cannot be a target (the floor the paper's threshold took) gets no cloud: its outlier
            # removal would cost seconds on a frame-sized region and its centroid would be positioned on
            plausible = region_plausible(points, valid, cfg.tabletop, up_cam)
            if not bool(plausible.all()):
                points, valid = target_cloud(cloud, inner & plausible[:, None, None, None])
            keep = statistical_outlier_removal(points, valid, k=cfg.sor_k, std_mul=cfg.sor_std_mul) & valid
        else:
            keep = valid
        kept = average_distance_simplify(
            points, keep, cell_size=cfg.simplify_cell_m, keep_ratio=cfg.simplify_keep_ratio
        )
        kept = kept & keep
        surface, surf_ok = cloud_centroid(points, kept)
        B = points.shape[0]
        shape = torch.full((B,), -1, dtype=torch.int64, device=points.device)
        support = torch.full((B,), math.nan, dtype=points.dtype, device=points.device)
        centroid, cent_ok = surface, surf_ok
        if cfg.centroid == "class_aware":
            if cfg.support_plane and up_cam is not None:
                support = support_height(cloud, mask, up_cam.to(cloud.dtype)).to(points.dtype)
            fit_points, fit_keep = _every_nth(points, keep, cfg.fit_max_points)
            fit = primitive_centroid(
                fit_points,
                fit_keep,
                label,
                up=up_cam,
                support=support if cfg.support_plane else None,
                select=cfg.primitive,
                label_margin=cfg.label_margin,
                max_offset_m=cfg.max_fit_offset_m,
            )
            centroid, cent_ok, shape = fit["centroid"], fit["ok"], fit["shape"]
        return dict(
            points=points,
            valid=valid,
            kept=kept,
            surface=surface,
            surface_ok=surf_ok,
            centroid=centroid,
            centroid_ok=cent_ok,
            shape=shape,
            support=support,
            plausible=plausible,
        )


class TargetStage(nn.Module):
    """Segment, recognise and locate the static target: ``forward(rgb, depth, camera, up_cam) -> TargetEstimate``.

    Args of forward:
        rgb: ``(B,3,H,W)`` one frame per sequence (before the arm covers the target).
        depth: ``(B,K,H,W)`` metric depth of K frames (m, NaN invalid), median-combined over the target.
        camera: depth intrinsics.
        up_cam: ``(B,3)`` the base frame's up axis in the camera frame (for the class-aware fit of upright
            cylinders and boxes).
    """

    def __init__(self, vision: VisionConfig, cfg: TargetConfig, classifier):
        super().__init__()
        self.centroid_polarity = vision.centroid_polarity
        self.segmentation = TargetSegmentation(vision.segment)
        self.tabletop = (
            TabletopSegmentation(cfg.tabletop, vision.segment.median_ksize) if cfg.segmentation == "rgbd" else None
        )
        self.recognition = Recognition(classifier)
        #: the default recognizer of the RGB-D path (its 21 features of the cluster's cloud and silhouette)
        self.rgbd_recognition = RGBDRecognition(cfg.rgbd_classifier) if cfg.segmentation == "rgbd" else None
        self.localisation = TargetLocalisation(cfg)

    @property
    def soft(self) -> bool:
        return self.segmentation.soft

    def forward(self, rgb: Tensor, depth: Tensor, camera: KinectV1, up_cam: Tensor | None = None) -> TargetEstimate:
        check_shape("rgb", rgb, ["B", 3, "H", "W"], expected="(B,3,H,W)")
        B = rgb.shape[0]
        check_shape("depth", depth, [B, None, rgb.shape[-2], rgb.shape[-1]], expected="(B,K,H,W)")
        candidates = None
        if self.tabletop is not None:
            self.tabletop.soft = self.soft
            cloud = backproject(depth[:, :1], camera)  # (B,H,W,3): the segmentation's and the recognizer's
            mask, found, gray, candidates = self.tabletop(rgb, cloud, up_cam)
            weights = None
        else:
            mask, found, gray, weights = self.segmentation(rgb)
        features, feat_ok = shape_features(mask)
        if self.rgbd_recognition is not None:
            out, ok3d = self.rgbd_recognition(mask, cloud, candidates, found)
            logits, recognised = None, out.recognised & ok3d & found
        else:
            out, logits = self.recognition(features, feat_ok & found)
            recognised = out.recognised & feat_ok & found
        tc_px, tc_ok = target_centroid(gray, mask, polarity=self.centroid_polarity)
        with torch.no_grad():
            loc = self.localisation(mask, depth, camera, out.label, up_cam)
        if candidates is not None:
            implausible = ~found & (candidates.status == int(TabletopStatus.NO_PLAUSIBLE))
        else:
            implausible = found & ~loc["plausible"]
        # An unrecognised target is still positioned on (its label is -1, so its centroid is the surface one).
        ok = found & ~implausible & tc_ok & loc["surface_ok"] & loc["centroid_ok"]
        est = TargetEstimate(
            mask=mask,
            found=found,
            features=features,
            label=out.label,
            score=out.score,
            recognised=recognised,
            tc_px=tc_px,
            points=loc["points"],
            valid=loc["valid"],
            kept=loc["kept"],
            surface_centroid=loc["surface"],
            centroid=loc["centroid"],
            ok=ok,
            implausible=implausible,
            shape=loc["shape"],
            support=loc["support"],
            candidates=candidates,
        )
        if weights is not None:
            self._soft_centroid(est, weights, depth, camera, logits)
        return est

    def _soft_centroid(self, est: TargetEstimate, weights: Tensor, depth: Tensor, camera: KinectV1, logits) -> None:
        """The straight-through centroid: the hard rule's value, the soft region's surface-centroid gradient."""
        z = torch.nanmedian(depth, dim=1, keepdim=True).values if depth.shape[1] > 1 else depth
        pts = backproject(torch.nan_to_num(z, nan=0.0).to(torch.float64), camera)  # (B,H,W,3)
        w = weights[:, 0].to(torch.float64) * torch.isfinite(z[:, 0])
        wsum = w.sum((1, 2))
        surf = (pts * w[..., None]).sum((1, 2)) / wsum.clamp_min(1e-6)[:, None]
        valid = est.ok & (wsum > self.segmentation.cfg.min_area_px / 2) & (surf[:, 2] > 0.05)
        hard = torch.where(valid[:, None], est.centroid.to(torch.float64), torch.zeros_like(surf))
        est.centroid = hard + (surf - surf.detach())
        est.ok = valid
        est.extras.update(logits=logits, weights=w[:, None], soft_surface=surf)


def region_plausible(points: Tensor, valid: Tensor, cfg, up_cam: Tensor | None = None, trim: float = 0.05) -> Tensor:
    """Whether each segmented region's cloud has the size of a plausible target: ``(B,)`` bool.

    The size ranges are the tabletop segmentation's (``cfg``: a :class:`~dkpos.geometry.TabletopConfig`:
    ``width_range_m``, ``height_range_m``), so both segmentations accept the same objects. With the base frame's
    up axis ``up_cam (B,3)`` (camera frame) the trimmed extents (:func:`~dkpos.geometry.cloud_extents`, ``trim`` of
    the points left out at each end: the raw region's flying pixels at its rim do not count) are the
    footprint's (long, short) and the height: the footprint's long side at most the widest plausible target,
    the height at most the tallest. Without it, the largest principal extent at most the diagonal of the largest
    plausible box. Either way the largest extent is at least the smallest plausible width (less the trim). The
    visible surface of an object is never larger than the object, so only a region that is not one object (a
    floor, a carpet, a wall, a table top) or a speck fails. A region with fewer than 3 points with a reading is
    not judged (True): it has no cloud to be positioned on, and the stage reports its target not found.

    Args:
        points: ``(B,N,3)`` the region's camera-frame cloud (m); ``valid`` ``(B,N)`` bool.
    """
    (w_lo, w_hi), (_, h_hi) = cfg.width_range_m, cfg.height_range_m
    ext, ok = cloud_extents(points, valid, None if up_cam is None else up_cam.to(points.dtype), trim)
    largest = ext.amax(-1)
    if up_cam is None:
        fits = largest <= math.sqrt(2 * w_hi * w_hi + h_hi * h_hi)
    else:
        fits = (ext[:, 0] <= w_hi) & (ext[:, 2] <= h_hi)
    return ~ok | (fits & (largest >= w_lo * (1 - 2 * trim)))


def _every_nth(points: Tensor, keep: Tensor, cap: int | None) -> tuple[Tensor, Tensor]:
    """``points (B,N,3)`` and ``keep (B,N)`` thinned to at most ``cap`` kept points per row, packed: every n-th
    kept point in order, n = ceil(count / cap)."""
    count = keep.sum(1)
    if cap is None or keep.numel() == 0 or int(count.max()) <= cap:
        return points, keep
    n = (count + cap - 1) // cap  # (B,) >= 1
    rank = keep.long().cumsum(1) - 1
    sel = keep & (rank % n[:, None] == 0)
    m = int(sel.sum(1).max())
    order = torch.sort((~sel).to(torch.uint8), dim=1, stable=True).indices[:, :m]
    return torch.gather(points, 1, order[..., None].expand(-1, -1, 3)), torch.gather(sel, 1, order)


def _target_depth(depth: Tensor, mask: Tensor, margin: int) -> Tensor:
    """``(B,1,H,W)`` depth for the target chain: the per-pixel median of the K frames ``(B,K,H,W)`` inside
    the box around every target mask (its cloud), the first frame elsewhere (the table around it)."""
    if depth.shape[1] == 1:
        return depth
    z = depth[:, :1].clone()
    box = batch_box(mask, margin)
    if box is not None:
        y0, y1, x0, x1 = box
        z[..., y0:y1, x0:x1] = torch.nanmedian(depth[..., y0:y1, x0:x1], dim=1, keepdim=True).values
    return z
