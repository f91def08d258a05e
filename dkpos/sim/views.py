"""Rendered target views: the classifiers' training data.

:class:`TargetViewDataset` renders the first frame of random scenes
(:func:`~dkpos.sim.scene.sample_scenes`, the arm at its start pose) through the
pipeline's own camera, cropped to a window around the target;
:func:`target_view_features` segments the target from those frames with
``dkpos.vision.segment_target``, as the pipeline does, and measures the 7 shape
features of the region: the inputs the pipeline hands its paper-mode classifier.

The RGB-D target views (:class:`RGBDViewConfig`, :func:`sample_rgbd_views`,
:func:`render_rgbd_views`, :func:`iter_rgbd_views`, :class:`RGBDTargetDataset`) are the
default recognizer's: one object (a ball, a cylinder or a bottle with a shoulder and a
neck, a box or a milk carton; sizes and proportions past the paper's range) standing on a
textured table, any colour, texture and light, seen by the full Kinect camera from
0.6-2.5 m and 0-70 degrees above the table, anywhere in its 640x480 frame, rolled, often
partly hidden by an occluder; only a window around the object is cast. Depth goes through
the sensor model (raw disparity noise, quantisation, edge and grazing dropout); each view
comes with its ground truth (``instance``, ``depth``), the measured organized cloud, the
target's cluster (its visible pixels with a reading, less the bottom a plane segmentation
takes for the table) and the support plane as a plane fit would hand it over.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Annotated

import torch
from torch import Tensor
from torch.utils.data import Dataset

from dkpos.config import Fraction, Range, check_fields, check_rule
from dkpos.geometry.camera import KinectV1, project, raw_to_depth
from dkpos.geometry.transforms import invert, transform_points
from dkpos.kinematics import paper_arm
from dkpos.sim.primitives import intersect_box, intersect_capsule, intersect_cylinder, intersect_plane, intersect_sphere
from dkpos.sim.renderer import Renderer
from dkpos.sim.scene import Instance, SceneBatch, sample_scenes, scene_seed
from dkpos.sim.sensor import REFERENCE_WIDTH, SensorModel, correlate_noise
from dkpos.sim.texture import value_noise, value_noise_2d
from dkpos.vision.config import SegmentConfig
from dkpos.vision.shape import shape_features
from dkpos.vision.target import segment_target

__all__ = [
    "TargetViewDataset",
    "target_view_features",
    "RGBDViewConfig",
    "sample_rgbd_views",
    "render_rgbd_views",
    "iter_rgbd_views",
    "RGBDTargetDataset",
]


class TargetViewDataset(Dataset):
    """The target as the positioning pipeline first sees it: frame 0 of random scenes, cropped.

    Scene ``i`` of ``sample_scenes(n, seed)`` (or of ``scenes``) is rendered with the arm at its
    start pose (``trajectory[0]``, the closed loop's first frame) by a :class:`~dkpos.sim.Renderer`
    whose camera is the full Kinect camera cropped to a ``window x window`` block centred on
    the target centroid's pixel (clamped inside the frame): the same pixels, sensor noise and
    arm the full frame holds there, at a small fraction of the cost. Item ``i`` is a dict:
    ``image`` uint8 ``(3,W,W)``, ``mask`` bool ``(1,W,W)`` (the target's true visible pixels),
    ``label`` int (index into :data:`~dkpos.types.TARGET_CLASSES`) and ``origin`` ``(2,)`` int64,
    the crop's top-left pixel ``(u0, v0)`` in the full frame. Everything is rendered on
    construction; the stacked tensors are ``images``, ``masks``, ``labels``, ``origins``.

    What the crop leaves out: anything outside the window (a darker region elsewhere in the
    frame that the pipeline's largest-component rule would prefer).

    Args:
        n: number of scenes (ignored when ``scenes`` is given).
        seed: ``sample_scenes`` seed; the sensor noise of item ``i`` is seeded by ``seed`` and ``i``.
        window: crop side in pixels (160 holds the largest target of ``sample_scenes`` at its
            nearest, about 100 pixels across, with the median/morphology margins).
        scenes: explicit scenes (e.g. the evaluation's one-scene-per-seed draws) instead.
        camera: the full camera (default Kinect v1 at 640x480).
        sensor: the sensor model (default :class:`~dkpos.sim.sensor.SensorModel`).
        arm: the arm chain (default the paper's).
        progress: show a progress bar.
    """

    def __init__(
        self,
        n: int = 1000,
        seed: int = 0,
        window: int = 160,
        scenes: list | None = None,
        camera: KinectV1 | None = None,
        sensor: SensorModel | None = None,
        arm=None,
        progress: bool = False,
    ) -> None:
        camera = camera if camera is not None else KinectV1()
        side = min(camera.width, camera.height)
        if isinstance(window, bool) or not isinstance(window, int) or not 16 <= window <= side:
            raise ValueError(f"window: expected an int in [16, {side}], got {window!r}")
        if scenes is None:
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ValueError(f"n: expected an int >= 1, got {n!r}")
            if arm is None:
                arm = paper_arm()
            scenes = sample_scenes(n, seed, camera=camera, chain=arm)
        elif len(scenes) == 0:
            raise ValueError("scenes: expected at least one scene")
        if any(s.trajectory is None or s.T_base_cam is None for s in scenes):
            raise ValueError("scenes: every scene needs a camera pose and a trajectory (its start pose)")
        self.seed = int(seed)
        self.window = window
        self.scenes = list(scenes)
        batch = SceneBatch.from_scenes(self.scenes)
        tc = project(transform_points(invert(batch.T_base_cam), batch.tc_base), camera)  # (N,2)
        half = window // 2
        u0 = (tc[:, 0].round().long() - half).clamp(0, camera.width - window)
        v0 = (tc[:, 1].round().long() - half).clamp(0, camera.height - window)
        self.origins = torch.stack([u0, v0], -1)
        self.labels = batch.target_class.to(torch.int64).clone()
        images, masks = [], []
        it = range(len(self.scenes))
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="target views", unit="scene")
        # One crop camera per scene: a Python loop over scenes while building the data set, not a hot path.
        for i in it:
            crop = replace(
                camera,
                width=window,
                height=window,
                cx=camera.cx - float(u0[i]),
                cy=camera.cy - float(v0[i]),
            )
            renderer = Renderer(camera=crop, sensor=sensor, arm=arm)
            one = SceneBatch.from_scenes([self.scenes[i]])
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + i)
            frame = renderer.render(one, one.trajectory[:, 0], generator=g)
            images.append(frame.rgb)
            masks.append(frame.ground_truth["instance"] == int(Instance.TARGET))
        self.images = torch.cat(images)
        self.masks = torch.cat(masks)

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        return {
            "image": self.images[i],
            "mask": self.masks[i],
            "label": int(self.labels[i]),
            "origin": self.origins[i],
        }


def target_view_features(
    n: int,
    seed: int,
    segment: SegmentConfig,
    style: str = "batch",
    window: int = 160,
    progress: bool = False,
) -> dict[str, Tensor]:
    """The 7 shape features of targets segmented the way the positioning pipeline segments them.

    Renders the :class:`TargetViewDataset` views of ``n`` scenes, segments the target with
    ``dkpos.vision.segment_target`` under ``segment`` (the pipeline's: ``PipelineConfig().vision.segment``)
    and measures the region with ``dkpos.vision.shape_features``, 50 views at a time. A view where
    nothing is segmented is invalid.

    Args:
        n: number of scenes.
        seed: the scenes' seed.
        segment: the segmentation settings.
        style: ``"batch"``: the scenes of ``sample_scenes(n, seed)``; ``"evaluate"``: scene ``i`` is
            ``sample_scenes(1, seed=scene_seed(seed, i))[0]``, as ``dkpos evaluate`` draws them.
        window: crop side (pixels).
        progress: show a progress bar while rendering.

    Returns:
        ``features (N,7)`` float64, ``labels (N,)`` int64, ``valid (N,)`` bool and ``kind_id (N,)``
        int64, the scene index.
    """
    if style not in ("batch", "evaluate"):
        raise ValueError(f"style: expected 'batch' or 'evaluate', got {style!r}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    if not isinstance(segment, SegmentConfig):
        raise TypeError(f"segment: expected a dkpos.vision.SegmentConfig, got {type(segment).__name__}")
    scenes = [sample_scenes(1, seed=scene_seed(seed, i))[0] for i in range(n)] if style == "evaluate" else None
    ds = TargetViewDataset(n, seed, window=window, scenes=scenes, progress=progress)
    feats, valids = [], []
    for s in range(0, len(ds), 50):
        mask, found, _ = segment_target(ds.images[s : s + 50], segment)
        f, v = shape_features(mask)
        feats.append(f.to(torch.float64))
        valids.append(v.to(torch.bool) & found)
    return {
        "features": torch.cat(feats),
        "labels": ds.labels.clone(),
        "valid": torch.cat(valids),
        "kind_id": torch.arange(len(ds), dtype=torch.int64),
    }


# ------------------------------------------------------------------------------------------------------------------
# RGB-D target views: one object on a table plane, seen by the Kinect anywhere in its frame


@dataclass(frozen=True)
class RGBDViewConfig:
    """The variety of the RGB-D target views (:func:`sample_rgbd_views`, :func:`iter_rgbd_views`).

    One object stands on a table plane; the Kinect looks at it from ``distance_m`` (to the object's
    centre) and ``elevation_deg`` above the table, turned about its centre so that the object lands
    anywhere in the 640x480 frame, rolled by up to ``roll_deg``. Sizes span the paper's objects and
    beyond (milk cartons, bottles with a shoulder and a neck, flat boxes, large balls).

    Attributes:
        distance_m: camera-to-object distance range (m).
        elevation_deg: camera elevation range above the table (degrees).
        roll_deg: largest camera roll (degrees, either way).
        face_on_fraction: share of the views whose camera faces one side of the object squarely (its
            azimuth a multiple of 90 degrees, within ``face_on_jitter_deg``): a box set square to the camera.
        face_on_jitter_deg: how far from square those views are.
        cylinder_radius_m, cylinder_height_m: plain cylinders (cans, tubes, jars).
        bottle_fraction: share of the cylinders that are bottles (body, a spherical shoulder, a neck).
        bottle_radius_m, bottle_body_m: a bottle's body radius and height (m).
        box_side_m, box_height_m: boxes (two footprint sides drawn apart, the height).
        carton_fraction: share of the boxes that are milk cartons (a square footprint, tall).
        sphere_radius_m: balls.
        occluder_prob: chance of an occluder (a capsule, like an arm link) between camera and object.
        max_occluded: the most of the object's silhouette an occluder may take the depth of, hiding it or
            casting its projector shadow on it (share; else it is left out).
        bottom_cut_m: the cluster loses its points up to a random height in this range above the table
            (a plane segmentation takes them for the table).
        plane_noise_deg, plane_noise_m: error of the support plane handed to the features (its
            normal tilted by about this much, its height shifted by about this much).
        margin_px: the object's bounding circle stays this far inside the frame.
    """

    distance_m: Annotated[tuple[float, float], Range(gt=0.3, le=6)] = (0.6, 2.5)
    elevation_deg: Annotated[tuple[float, float], Range(ge=0, lt=90)] = (0.0, 70.0)
    roll_deg: Annotated[float, Range(ge=0, le=90)] = 15.0
    face_on_fraction: Fraction = 0.15
    face_on_jitter_deg: Annotated[float, Range(ge=0, le=45)] = 4.0
    cylinder_radius_m: Annotated[tuple[float, float], Range(gt=0, le=0.5)] = (0.015, 0.05)
    cylinder_height_m: Annotated[tuple[float, float], Range(gt=0, le=1)] = (0.04, 0.30)
    bottle_fraction: Fraction = 0.35
    bottle_radius_m: Annotated[tuple[float, float], Range(gt=0, le=0.5)] = (0.025, 0.05)
    bottle_body_m: Annotated[tuple[float, float], Range(gt=0, le=1)] = (0.10, 0.22)
    box_side_m: Annotated[tuple[float, float], Range(gt=0, le=1)] = (0.025, 0.16)
    box_height_m: Annotated[tuple[float, float], Range(gt=0, le=1)] = (0.03, 0.28)
    carton_fraction: Fraction = 0.25
    sphere_radius_m: Annotated[tuple[float, float], Range(gt=0, le=0.5)] = (0.02, 0.08)
    occluder_prob: Fraction = 0.35
    max_occluded: Fraction = 0.45
    bottom_cut_m: Annotated[tuple[float, float], Range(ge=0, le=0.1)] = (0.0, 0.012)
    plane_noise_deg: Annotated[float, Range(ge=0, le=10)] = 1.0
    plane_noise_m: Annotated[float, Range(ge=0, le=0.05)] = 0.002
    margin_px: Annotated[int, Range(ge=0, le=100)] = 4

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("distance_m", "elevation_deg", "cylinder_radius_m", "cylinder_height_m", "bottle_radius_m",
                     "bottle_body_m", "box_side_m", "box_height_m", "sphere_radius_m", "bottom_cut_m"):  # fmt: skip
            lo, hi = getattr(self, name)
            check_rule(self, lo <= hi, name, f"{name}[0] <= {name}[1]")


def _u(g: torch.Generator, n: int, lo: float, hi: float) -> Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g, dtype=torch.float64)


def _hsv(h: Tensor, s: Tensor, v: Tensor) -> Tensor:
    """``(N,3)`` RGB of HSV colours (all ``(N,)`` in [0,1])."""
    k = torch.stack([torch.full_like(h, 5.0), torch.full_like(h, 3.0), torch.full_like(h, 1.0)], -1)
    k = (k + 6 * h[:, None]) % 6
    return v[:, None] - v[:, None] * s[:, None] * torch.clamp(torch.minimum(k, 4 - k), 0, 1)


def _rot(axis: Tensor, angle: Tensor) -> Tensor:
    """``(N,3,3)`` rotations by ``angle (N,)`` about unit ``axis (N,3)`` (Rodrigues)."""
    K = torch.zeros(axis.shape[0], 3, 3, dtype=axis.dtype)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K = K - K.transpose(1, 2)
    s, c = torch.sin(angle)[:, None, None], torch.cos(angle)[:, None, None]
    return torch.eye(3, dtype=axis.dtype) + s * K + (1 - c) * (K @ K)


def sample_rgbd_views(n: int, seed: int = 0, config: RGBDViewConfig | None = None, camera: KinectV1 | None = None):
    """The objects, cameras, occluders, colours and lights of ``n`` RGB-D target views, reproducible from ``seed``.

    The object's frame has the table plane at ``z = 0`` and the object's axis along ``z`` (its
    yaw is the camera's azimuth about it). Returns a dict of float64 tensors (``(n,)`` unless
    stated): ``label`` (int64, :data:`~dkpos.types.TARGET_CLASSES`), ``kind`` (int64: 0 plain,
    1 bottle for cylinders, 1 carton for boxes), ``size (n,3)`` (the extents: ``2r, 2r, h`` for
    cylinders and bottles, the sides for boxes, ``2r`` for balls), the bottle's ``body_h``,
    ``shoulder_r``, ``neck_r``, ``R_obj_cam (n,3,3)`` and ``eye (n,3)`` (the camera pose in the object
    frame: columns are the camera axes x right, y down, z forward), ``pixel (n,2)`` (where the
    object's centre is seen), ``occluder`` (bool), ``occ_a``, ``occ_b (n,3)`` and ``occ_r`` (its
    capsule), ``color``, ``table_color (n,3)``, ``texture`` (int64: 0 plain, 1 noise, 2 stripes),
    ``texture_amp``, ``light (n,3)`` (towards the light, object frame), ``ambient``, ``bottom_cut``,
    ``up_noise (n,3)`` (a small rotation vector, rad) and ``support_noise`` (m).
    """
    config = config if config is not None else RGBDViewConfig()
    camera = camera if camera is not None else KinectV1()
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    c = config
    g = torch.Generator().manual_seed(int(seed))
    label = torch.randint(3, (n,), generator=g)
    r_cyl, h_cyl = _u(g, n, *c.cylinder_radius_m), _u(g, n, *c.cylinder_height_m)
    bottle = (label == 0) & (torch.rand(n, generator=g, dtype=torch.float64) < c.bottle_fraction)
    r_bot, h_body = _u(g, n, *c.bottle_radius_m), _u(g, n, *c.bottle_body_m)
    shoulder = r_bot * _u(g, n, 1.0, 2.0)
    neck = (r_bot * _u(g, n, 0.3, 0.5)).clamp_min(0.009)
    cap = shoulder - (shoulder**2 - r_bot**2).clamp_min(0).sqrt()
    h_bot = h_body + cap + _u(g, n, 0.03, 0.08)
    sides = torch.stack([_u(g, n, *c.box_side_m), _u(g, n, *c.box_side_m), _u(g, n, *c.box_height_m)], -1)
    carton = (label == 1) & (torch.rand(n, generator=g, dtype=torch.float64) < c.carton_fraction)
    foot = _u(g, n, 0.06, 0.10)
    sides = torch.where(
        carton[:, None], torch.stack([foot, foot * _u(g, n, 0.95, 1.05), _u(g, n, 0.15, 0.26)], -1), sides
    )
    r_sph = _u(g, n, *c.sphere_radius_m)
    r = torch.where(bottle, r_bot, r_cyl)
    size = torch.where(
        (label == 0)[:, None],
        torch.stack([2 * r, 2 * r, torch.where(bottle, h_bot, h_cyl)], -1),
        torch.where((label == 1)[:, None], sides, (2 * r_sph)[:, None].expand(n, 3)),
    )
    kind = torch.where(bottle | carton, 1, 0)
    # the camera: distance, elevation, azimuth about the object (its yaw), roll; then turned about its centre
    dist, elev = _u(g, n, *c.distance_m), torch.deg2rad(_u(g, n, *c.elevation_deg))
    azim, roll = _u(g, n, -math.pi, math.pi), torch.deg2rad(_u(g, n, -c.roll_deg, c.roll_deg))
    square = torch.rand(n, generator=g, dtype=torch.float64) < c.face_on_fraction
    quarter = torch.randint(4, (n,), generator=g).to(torch.float64) * (math.pi / 2)
    azim = torch.where(square, quarter + torch.deg2rad(_u(g, n, -c.face_on_jitter_deg, c.face_on_jitter_deg)), azim)
    centre = torch.stack([torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64), size[:, 2] / 2], -1)
    eye = centre + dist[:, None] * torch.stack(
        [torch.cos(elev) * torch.cos(azim), torch.cos(elev) * torch.sin(azim), torch.sin(elev)], -1
    )
    zc = (centre - eye) / dist[:, None]
    ez = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(n, 3)
    xc = torch.linalg.cross(zc, ez, dim=-1)
    xc = xc / xc.norm(dim=-1, keepdim=True)
    R0 = torch.stack([xc, torch.linalg.cross(zc, xc, dim=-1), zc], -1)  # level camera looking at the centre
    half = 0.5 * size.norm(dim=-1)
    rad_px = camera.fx * half / (dist**2 - half**2).clamp_min(1e-6).sqrt() + c.margin_px
    lo_u, hi_u = rad_px.clamp(max=camera.width / 2), (camera.width - rad_px).clamp(min=camera.width / 2)
    lo_v, hi_v = rad_px.clamp(max=camera.height / 2), (camera.height - rad_px).clamp(min=camera.height / 2)
    pixel = torch.stack([lo_u + (hi_u - lo_u) * torch.rand(n, generator=g, dtype=torch.float64),
                         lo_v + (hi_v - lo_v) * torch.rand(n, generator=g, dtype=torch.float64)], -1)  # fmt: skip
    ray = torch.stack([(pixel[:, 0] - camera.cx) / camera.fx, (pixel[:, 1] - camera.cy) / camera.fy,
                       torch.ones(n, dtype=torch.float64)], -1)  # fmt: skip
    ray = ray / ray.norm(dim=-1, keepdim=True)
    axis = torch.linalg.cross(ez, ray, dim=-1)  # the turn taking the optical axis onto the pixel's ray
    s_ang = axis.norm(dim=-1)
    axis = torch.where(s_ang[:, None] > 1e-12, axis / s_ang.clamp_min(1e-12)[:, None], ez)
    Q = _rot(axis, torch.atan2(s_ang, ray[:, 2]))
    R_obj_cam = R0 @ _rot(ez, roll) @ Q.transpose(1, 2)
    # occluder: a capsule across the line of sight, part of the way to the camera
    occ = torch.rand(n, generator=g, dtype=torch.float64) < c.occluder_prob
    frac = _u(g, n, 0.15, 0.6)
    occ_r = _u(g, n, 0.015, 0.045)
    ang = _u(g, n, 0.0, math.pi)
    d_occ = dist * (1 - frac)  # from the camera
    offset = _u(g, n, 0.2, 1.1) * half / dist * d_occ + occ_r
    side = torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0).to(torch.float64)
    cx_, cy_ = R_obj_cam[:, :, 0], R_obj_cam[:, :, 1]  # the image axes in the object frame
    dirn = torch.cos(ang)[:, None] * cx_ + torch.sin(ang)[:, None] * cy_
    perp = -torch.sin(ang)[:, None] * cx_ + torch.cos(ang)[:, None] * cy_
    mid = eye + (centre - eye) * (d_occ / dist)[:, None] + (side * offset)[:, None] * perp
    occ_a, occ_b = mid - 0.4 * dirn, mid + 0.4 * dirn
    # appearance
    color = _hsv(_u(g, n, 0, 1), _u(g, n, 0, 1), _u(g, n, 0.1, 1.0))
    table_color = _hsv(_u(g, n, 0, 1), _u(g, n, 0, 0.6), _u(g, n, 0.2, 0.95))
    texture = torch.randint(3, (n,), generator=g)
    texture_amp = _u(g, n, 0.0, 0.6)
    l_el, l_az = torch.deg2rad(_u(g, n, 20, 90)), _u(g, n, -math.pi, math.pi)
    light = torch.stack([torch.cos(l_el) * torch.cos(l_az), torch.cos(l_el) * torch.sin(l_az), torch.sin(l_el)], -1)
    ambient = _u(g, n, 0.2, 0.6)
    bottom_cut = _u(g, n, *c.bottom_cut_m)
    up_noise = torch.randn(n, 3, generator=g, dtype=torch.float64) * math.radians(c.plane_noise_deg) / math.sqrt(2)
    support_noise = torch.randn(n, generator=g, dtype=torch.float64) * c.plane_noise_m
    return {
        "label": label, "kind": kind, "size": size, "body_h": h_body, "shoulder_r": shoulder, "neck_r": neck,
        "R_obj_cam": R_obj_cam, "eye": eye, "pixel": pixel, "occluder": occ, "occ_a": occ_a, "occ_b": occ_b,
        "occ_r": occ_r, "color": color, "table_color": table_color, "texture": texture, "texture_amp": texture_amp,
        "light": light, "ambient": ambient, "bottom_cut": bottom_cut, "up_noise": up_noise,
        "support_noise": support_noise, "texture_seed": torch.randint(0, 2**20, (n,), generator=g),
        "max_occluded": torch.full((n,), float(c.max_occluded), dtype=torch.float64),
        "window": (2 * rad_px.ceil() + 1).clamp(max=max(camera.width, camera.height)),
    }  # fmt: skip


def _target_hits(p: dict, o: Tensor, d: Tensor) -> tuple[Tensor, Tensor]:
    """Nearest hit ``t (B,P)`` and normal ``(B,P,3)`` of each view's object (object frame)."""
    label, size = p["label"][:, None], p["size"]
    dt = o.dtype
    B = size.shape[0]
    inf = torch.full(d.shape[:-1], math.inf, dtype=dt)

    def shifted(z: Tensor) -> Tensor:  # T_obj_frame of a primitive centred at (0, 0, z)
        T = torch.eye(4, dtype=dt).repeat(B, 1, 1)
        T[:, 2, 3] = -z.to(dt)
        return T[:, None]

    hits = []
    bottle = (label == 0) & (p["kind"][:, None] == 1)
    plain_h = torch.where(bottle[:, 0], p["body_h"], size[:, 2]).to(dt)
    t, n = intersect_cylinder(o, d, shifted(plain_h / 2), size[:, None, 0].to(dt) / 2, plain_h[:, None] / 2)
    hits.append((torch.where(label == 0, t, inf), n))
    # the bottle's shoulder: the part of a sphere above the body, meeting its rim; then the neck
    rs, r = p["shoulder_r"].to(dt), size[:, 0].to(dt) / 2
    cz = p["body_h"].to(dt) - (rs**2 - r**2).clamp_min(0).sqrt()
    centre = torch.stack([torch.zeros_like(cz), torch.zeros_like(cz), cz], -1)[:, None]
    t, n = intersect_sphere(o, d, centre, rs[:, None])
    z_hit = o[..., 2] + torch.where(torch.isfinite(t), t, torch.zeros_like(t)) * d[..., 2]
    hits.append((torch.where(bottle & (z_hit >= p["body_h"].to(dt)[:, None]), t, inf), n))
    neck_lo = p["body_h"].to(dt)
    neck_h = (size[:, 2].to(dt) - neck_lo).clamp_min(1e-4)
    t, n = intersect_cylinder(o, d, shifted(neck_lo + neck_h / 2), p["neck_r"].to(dt)[:, None], neck_h[:, None] / 2)
    hits.append((torch.where(bottle, t, inf), n))
    t, n = intersect_box(o, d, shifted(size[:, 2] / 2), size[:, None].to(dt) / 2)
    hits.append((torch.where(label == 1, t, inf), n))
    rad = size[:, 0].to(dt) / 2
    centre = torch.stack([torch.zeros_like(rad), torch.zeros_like(rad), rad], -1)[:, None]
    t, n = intersect_sphere(o, d, centre, rad[:, None])
    hits.append((torch.where(label == 2, t, inf), n))
    ts = torch.stack([h[0] for h in hits], 0)
    best = ts.argmin(0)
    t = ts.gather(0, best[None])[0]
    n = torch.stack([h[1] for h in hits], 0).gather(0, best[None, ..., None].expand(1, *d.shape))[0]
    return t, n


def _view_noise(seed: int, i: int, own: int, side: int, dtype: torch.dtype) -> Tensor:
    """``(5, side*side)`` noise of view ``i`` (depth normal, dropout uniform, 3 RGB normals) in a ``side`` window.

    The view's own ``own x own`` window (centred, as the batch window is) is drawn first from a
    generator seeded by ``seed`` and ``i``, the rest of the larger batch window after it: the
    object's pixels get the same noise whatever batch the view is rendered in.
    """
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(i))
    core = torch.randn(5, own, own, generator=g, dtype=dtype)
    core[1] = torch.rand(own, own, generator=g, dtype=dtype)
    out = torch.randn(5, side, side, generator=g, dtype=dtype)
    out[1] = torch.rand(side, side, generator=g, dtype=dtype)
    o = side // 2 - own // 2
    out[:, o : o + own, o : o + own] = core
    return out.reshape(5, side * side)


def render_rgbd_views(
    p: dict, index: Tensor, side: int, seed: int, camera: KinectV1 | None = None, sensor: SensorModel | None = None
) -> dict:
    """Render the views ``index`` of the parameters ``p`` (:func:`sample_rgbd_views`) in ``side x side`` windows.

    Each window is centred on the pixel where its object's centre is seen, in the full Kinect camera
    (pixels outside the 640x480 frame have no reading). Depth goes through the sensor model (raw
    disparity noise, quantisation, edge and grazing dropout); the noise of view ``i`` is drawn from
    a generator seeded by ``seed`` and ``i`` only.

    Returns a dict: ``image (B,3,S,S)`` uint8, ``raw_depth (B,1,S,S)`` int64, ``ground_truth``
    ``{"instance" (B,1,S,S) int64 (:class:`~dkpos.sim.scene.Instance`: TARGET, TABLE, ARM for the
    occluder, NONE), "depth" (B,1,S,S) true depth (m, NaN none)}``, ``cloud (B,S,S,3)`` float32, the
    measured camera-frame points (m, NaN none), ``mask (B,1,S,S)`` the target's cluster (its visible
    pixels with a reading, above the bottom cut), ``up (B,3)`` and ``support (B,)`` the table plane as
    a plane segmentation would hand it over (with the configured error; ``up_true``, ``support_true``
    exact), ``label``, ``index (B,)``, ``origin (B,2)`` (the window's top-left pixel (u, v)) and
    ``occluded (B,)`` (the share of the object's silhouette whose depth the occluder takes: hidden by it or
    in its projector shadow).
    """
    camera = camera if camera is not None else KinectV1()
    sensor = sensor if sensor is not None else SensorModel()
    q = {k: v[index] for k, v in p.items()}
    B, S = int(index.numel()), int(side)
    dt = torch.float32
    u0 = q["pixel"][:, 0].round().long() - S // 2
    v0 = q["pixel"][:, 1].round().long() - S // 2
    jj = torch.arange(S)
    uu = (u0[:, None, None] + jj[None, None, :]).expand(B, S, S)
    vv = (v0[:, None, None] + jj[None, :, None]).expand(B, S, S)
    inside = ((uu >= 0) & (uu < camera.width) & (vv >= 0) & (vv < camera.height)).reshape(B, -1)
    d_cam = torch.stack([(uu - camera.cx) / camera.fx, (vv - camera.cy) / camera.fy, torch.ones(B, S, S)], -1).double()
    d_cam = d_cam.reshape(B, -1, 3)
    R = q["R_obj_cam"]
    d = (d_cam @ R.transpose(1, 2)).to(dt)  # object-frame directions; t stays the depth
    o = q["eye"].to(dt)[:, None].expand_as(d)
    t_obj, n_obj = _target_hits(q, o, d)
    ez = torch.tensor([0.0, 0.0, 1.0], dtype=dt)
    t_tab, n_tab = intersect_plane(o, d, ez, torch.zeros(B, 1, dtype=dt))
    t_occ, n_occ = intersect_capsule(
        o, d, q["occ_a"].to(dt)[:, None], q["occ_b"].to(dt)[:, None], q["occ_r"].to(dt)[:, None]
    )
    inf = torch.full_like(t_occ, math.inf)
    full = inside & (t_obj < t_tab)
    seen = full & (t_obj < t_occ)
    # the occluder takes the object's depth where it hides it and where its projector shadow falls on it (a
    # near occluder's shadow, f b (1/z_occ - 1/z_obj) pixels wide, can cover a far object whole): both count
    # against max_occluded; t is the depth along z (the rays have unit z)
    if sensor.projector_shadow:
        z_bare = torch.where(inside, torch.minimum(t_obj, t_tab), inf).reshape(B, S, S)
        z_occ = torch.minimum(z_bare, torch.where(inside, t_occ, inf).reshape(B, S, S))
        cast = (sensor.shadow_mask(z_occ, camera) & ~sensor.shadow_mask(z_bare, camera)).reshape(B, -1)
        seen = seen & ~cast
    hidden = 1 - seen.sum(1) / full.sum(1).clamp_min(1)
    use_occ = q["occluder"] & (hidden <= q["max_occluded"])
    t_occ = torch.where(use_occ[:, None], t_occ, inf)
    ts = torch.stack([t_obj, t_tab, t_occ], 0)
    which = ts.argmin(0)
    z = ts.gather(0, which[None])[0]
    z = torch.where(inside & torch.isfinite(z), z, inf)
    nrm = torch.where((which == 0)[..., None], n_obj, torch.where((which == 1)[..., None], n_tab, n_occ))
    hit = torch.isfinite(z)
    inst = torch.where(
        which == 0, int(Instance.TARGET), torch.where(which == 1, int(Instance.TABLE), int(Instance.ARM))
    )
    inst = torch.where(hit, inst, int(Instance.NONE))
    occluded = torch.where(use_occ, hidden, 0.0)
    # shading (object frame): albedo with its texture, Lambert with ambient light
    pt = o + torch.where(hit, z, torch.zeros_like(z))[..., None] * d
    tex = q["texture"][:, None]
    noise = value_noise(pt, 0.02, q["texture_seed"][:, None])
    stripes = (torch.sin(pt[..., 2] * 60.0 + 3.0 * torch.atan2(pt[..., 1], pt[..., 0])) > 0).to(dt)
    field = torch.where(tex == 1, noise, torch.where(tex == 2, stripes, torch.full_like(noise, 0.5)))
    amp = q["texture_amp"].to(dt)[:, None]
    obj_albedo = q["color"].to(dt)[:, None] * (1 + amp * (field - 0.5))[..., None]
    wood = value_noise_2d(pt * torch.tensor([1.0, 12.0, 1.0], dtype=dt), 0.25, 0)
    tab_albedo = q["table_color"].to(dt)[:, None] * (1 + 0.2 * (wood - 0.5))[..., None]
    occ_albedo = torch.full_like(obj_albedo, 0.55)
    albedo = torch.where((inst == int(Instance.TARGET))[..., None], obj_albedo,
                         torch.where((inst == int(Instance.TABLE))[..., None], tab_albedo, occ_albedo))  # fmt: skip
    lam = (nrm * q["light"].to(dt)[:, None]).sum(-1).clamp_min(0)
    amb = q["ambient"].to(dt)[:, None]
    img = (albedo * (amb + (1.05 - amb) * lam)[..., None]).clamp(0, 1)
    img = torch.where(hit[..., None], img, torch.zeros_like(img))
    # depth through the sensor (dkpos.sim.sensor): surface dropouts fixed to the object's surface, the
    # correlated disparity error, silhouettes and the projector shadow, the image's border band; every
    # draw is the view's own (a generator per view), so its pixels do not depend on the batch
    d_unit = d / d.norm(dim=-1, keepdim=True)
    cos = (nrm * d_unit).sum(-1).abs()
    speckle = sensor.speckle_field(pt, q["texture_seed"][:, None] + 97)
    raw_c, sigma, ok = sensor.raw_parameters(z, camera.depth, cos, speckle)
    noise = torch.stack([_view_noise(seed, i, int(w), S, dt) for i, w in zip(index.tolist(), q["window"].tolist())])
    scale = camera.width / REFERENCE_WIDTH
    n_depth = correlate_noise(noise[:, 0], S, sensor.noise_correlation_px * scale)
    x = raw_c + (sigma * n_depth if sensor.depth_noise else 0.0)
    windowed = replace(sensor, registered_border_px=(0, 0, 0, 0), raw_border_px=(0, 0, 0, 0))
    for b, i in enumerate(index.tolist()):
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(i) + 7)
        _, okb = windowed.frame_effects(
            x[b].view(1, S, S), ok[b].reshape(1, S, S).clone(), z[b].view(1, S, S), camera, g
        )
        ok[b] = okb.reshape(-1)
    left, right, top, bottom = (
        round(px * scale) for px in (sensor.raw_border_px if sensor.rgb_offset else sensor.registered_border_px)
    )
    band = (uu >= left) & (uu < camera.width - right) & (vv >= top) & (vv < camera.height - bottom)
    raw = sensor.to_raw(x, ok & band.reshape(B, -1), camera.depth)
    depth = raw_to_depth(raw, camera.depth)
    scaled = img.transpose(1, 2) * (255.0 * sensor.rgb_gain) + 0.5
    rgb_std = sensor.rgb_scale(dt, scaled.device)
    if bool((rgb_std > 0).any()):
        n_rgb = correlate_noise(noise[:, 2:].reshape(B * 3, -1), S, sensor.rgb_noise_correlation_px * scale)
        scaled = scaled + rgb_std[None, :, None] * n_rgb.reshape(B, 3, -1)
    image = scaled.clamp(0, 255).to(torch.uint8).reshape(B, 3, S, S)
    # the measured cloud, the plane and the cluster
    d_cam32 = d_cam.to(dt)
    cloud = d_cam32 * depth[..., None]
    up_true = R[:, 2, :].to(torch.float64)  # the object frame's z axis in camera coordinates
    support_true = -q["eye"][:, 2]
    height = (cloud.to(torch.float64) * up_true[:, None]).sum(-1) - support_true[:, None]
    mask = (inst == int(Instance.TARGET)) & torch.isfinite(depth) & (height > q["bottom_cut"][:, None])
    tilt = q["up_noise"] - (q["up_noise"] * up_true).sum(-1, keepdim=True) * up_true
    up = up_true + tilt
    up = up / up.norm(dim=-1, keepdim=True)
    return {
        "image": image,
        "raw_depth": raw.reshape(B, 1, S, S),
        "ground_truth": {
            "instance": inst.reshape(B, 1, S, S),
            "depth": torch.where(hit, z, math.nan).reshape(B, 1, S, S),
        },
        "cloud": cloud.reshape(B, S, S, 3),
        "mask": mask.reshape(B, 1, S, S),
        "up": up,
        "support": support_true + q["support_noise"],
        "up_true": up_true,
        "support_true": support_true,
        "label": q["label"].clone(),
        "index": index.clone(),
        "origin": torch.stack([u0, v0], -1),
        "occluded": occluded.to(torch.float64),
    }


def iter_rgbd_views(
    n: int,
    seed: int = 0,
    config: RGBDViewConfig | None = None,
    camera: KinectV1 | None = None,
    sensor: SensorModel | None = None,
    batch_size: int = 32,
    progress: bool = False,
) -> Iterator[dict]:
    """The ``n`` views of :func:`sample_rgbd_views` ``(n, seed, config)``, rendered in batches of similar size.

    Views are sorted by the side of their window (the object's bounding circle in pixels) and
    rendered ``batch_size`` at a time, each batch in windows of its largest side
    (:func:`render_rgbd_views`); ``index`` says which views a batch holds. The noise of a view does
    not depend on the batching, so a view renders the same whatever ``n`` and ``batch_size``.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size: expected an int >= 1, got {batch_size!r}")
    camera = camera if camera is not None else KinectV1()
    p = sample_rgbd_views(n, seed, config, camera)
    order = torch.argsort(p["window"], stable=True)
    starts = range(0, n, batch_size)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="rgbd views", unit="batch")
    for s in starts:
        idx = order[s : s + batch_size]
        yield render_rgbd_views(p, idx, int(p["window"][idx].max()), seed, camera, sensor)


class RGBDTargetDataset(Dataset):
    """The RGB-D target views of :func:`sample_rgbd_views` as a dataset, one view per item, rendered on access.

    Item ``i`` is :func:`render_rgbd_views` of view ``i`` alone in its own window, with the batch
    dimension dropped (``image (3,S,S)``, ``cloud (S,S,3)``, ``mask (1,S,S)``, ``ground_truth``, ``up (3,)``,
    ``support ()``, ``label ()``, ...): the same pixels a batch of :func:`iter_rgbd_views` holds for it,
    up to the window's size.
    """

    def __init__(self, n: int, seed: int = 0, config: RGBDViewConfig | None = None, camera: KinectV1 | None = None,
                 sensor: SensorModel | None = None) -> None:  # fmt: skip
        self.camera = camera if camera is not None else KinectV1()
        self.sensor = sensor
        self.seed = int(seed)
        self.params = sample_rgbd_views(n, seed, config, self.camera)
        self.labels = self.params["label"]

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} views")
        i = i % len(self)
        idx = torch.tensor([i])
        out = render_rgbd_views(self.params, idx, int(self.params["window"][i]), self.seed, self.camera, self.sensor)
        gt = {k: v[0] for k, v in out.pop("ground_truth").items()}
        item = {k: v[0] for k, v in out.items()}
        item["ground_truth"] = gt
        return item
