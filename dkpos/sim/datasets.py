"""Torch datasets rendered by the simulator.

- :class:`ShapeSampleDataset`: the paper's classifier sample protocol ("Object
  recognition", Figure 3): 30 kinds of cylinders, 10 of boxes ("square
  objects") and 10 of spheres, each seen from 20 viewing angles, 600 + 200 +
  200 = 1000 images with their target masks and labels. Only the target and
  the table under it are cast, in a small window around the target (the
  crop a Kinect image would give), so the 1000 samples render in seconds.
- :func:`shape_sample_features`: the 7 shape features of that protocol's
  silhouettes, or of the masks the vision stage segments from its images.
- :class:`SequenceDataset`: random scenes (:func:`~dkpos.sim.scene.sample_scenes`)
  rendered as RGB-D sequences with their ground truth, one scene per item.

All are reproducible from their seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import torch
from torch import Tensor
from torch.utils.data import Dataset

from dkpos.config import Count, Range, check_fields, check_rule
from dkpos.geometry.camera import KinectV1
from dkpos.sim.primitives import intersect_box, intersect_cylinder, intersect_plane, intersect_sphere
from dkpos.sim.scene import dark_saturated_color
from dkpos.sim.sensor import SensorModel
from dkpos.sim.texture import value_noise_2d
from dkpos.types import TARGET_CLASSES
from dkpos.vision.modules import TargetSegmenter
from dkpos.vision.shape import shape_features

__all__ = ["ShapeSampleConfig", "ShapeSampleDataset", "SequenceDataset", "shape_kinds", "shape_sample_features"]


@dataclass(frozen=True)
class ShapeSampleConfig:
    """The sample protocol (paper, "Object recognition" and "Target recognition experiment").

    The paper photographs 30 cylinders, 10 "square" objects (boxes) and 10 spheres with a Kinect
    above and in front of a table, each "from 20 different viewing angles" (Figure 3(d)-(f)),
    at the Kinect's 640x480 (its example target centroid is pixel (507, 306)). Ranges and why:

    Attributes:
        kinds_per_class: cylinders, boxes, spheres (paper: 30, 10, 10).
        views: viewing angles per object (paper: 20).
        window: side of the square image window (pixels) around the target (192 holds the
            largest kind, a 22 cm cylinder, at the nearest distance with the full focal length).
        focal_scale: the window's focal lengths are the camera's times this (1.0: the Kinect's
            full 640x480 resolution, as the paper's images; 0.5 would be its 320x240 mode).
        distance_m: camera-to-target distance range (m), drawn per object: from just past the
            Kinect's 0.8 m near limit to the 1.3 m the positioning scenes see the target at.
        elevation_deg: camera elevation range above the table (degrees), drawn per object: a
            Kinect above and in front of a table looks down at the objects at 25-55 degrees
            (the positioning scenes' camera: about 35-50); lower, the side of a box and of a
            cylinder look alike (a rectangle), which no silhouette feature separates.
        table_color: the table's albedo seen behind the target.
        views_mode: ``"turntable"``: one Kinect pose per object (distance and elevation drawn
            per object) and the object turned 360/``views`` degrees between views, the camera
            re-aimed with a small jitter; ``"orbit"``: session 1's protocol (the camera around
            the object at 5 elevations spread over ``elevation_deg``, a random distance per view).
        elevation_jitter_deg, distance_jitter_m: turntable jitter per view (uniform +-): the
            object, put back on the table for each view, sits within about 1 cm of the spot the
            Kinect aims at, which at 1 m moves the view by about 1 degree and 1 cm.
    """

    kinds_per_class: Annotated[tuple[int, int, int], Range(ge=0)] = (30, 10, 10)  # at least one kind in all
    views: Count = 20
    window: Annotated[int, Range(ge=8, le=1024)] = 192
    focal_scale: Annotated[float, Range(gt=0, le=4)] = 1.0
    distance_m: Annotated[tuple[float, float], Range(gt=0, le=10)] = (0.9, 1.3)  # (near, far)
    elevation_deg: Annotated[tuple[float, float], Range(gt=0, lt=90)] = (25.0, 55.0)  # (low, high)
    table_color: Annotated[tuple[float, float, float], Range(ge=0, le=1)] = (0.80, 0.68, 0.52)
    views_mode: Literal["turntable", "orbit"] = "turntable"
    elevation_jitter_deg: Annotated[float, Range(ge=0, le=45)] = 1.0
    distance_jitter_m: Annotated[float, Range(ge=0, le=1)] = 0.01

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, sum(self.kinds_per_class) >= 1, "kinds_per_class", "at least one object kind")
        for name in ("distance_m", "elevation_deg"):
            lo, hi = getattr(self, name)
            check_rule(self, lo <= hi, name, f"{name}[0] <= {name}[1]")


def shape_kinds(seed: int = 0, config: ShapeSampleConfig = ShapeSampleConfig()) -> list[dict]:
    """The object kinds of the protocol: ``[{label, size (sx,sy,sz) m, color (r,g,b)}]``, class-major."""
    g = torch.Generator().manual_seed(int(seed))
    kinds = []
    for label, count in enumerate(config.kinds_per_class):
        for _ in range(count):
            u = torch.rand(6, generator=g, dtype=torch.float64).tolist()
            if TARGET_CLASSES[label] == "cylinder":
                r = 0.015 + 0.03 * u[0]
                h = max(0.05, (1.3 + 3.2 * u[1]) * 2 * r * (0.8 + 0.4 * u[2]))  # from squat to slender
                size = (2 * r, 2 * r, min(h, 0.22))
            elif TARGET_CLASSES[label] == "box":
                size = (0.035 + 0.07 * u[0], 0.035 + 0.07 * u[1], 0.035 + 0.09 * u[2])
            else:
                r = 0.02 + 0.035 * u[0]
                size = (2 * r, 2 * r, 2 * r)
            rgb = dark_saturated_color(u[3], 0.7 + 0.3 * u[4], 0.3 + 0.25 * u[5])
            kinds.append({"label": label, "size": size, "color": rgb})
    return kinds


_SHAPE_CACHE: dict = {}


def _look_at_origin(azimuth: Tensor, elevation: Tensor, distance: Tensor) -> Tensor:
    """``T_obj_cam (N,4,4)``: camera on a sphere around the origin, looking at it, image x horizontal."""
    ce, se = torch.cos(elevation), torch.sin(elevation)
    ca, sa = torch.cos(azimuth), torch.sin(azimuth)
    eye = torch.stack([distance * ce * ca, distance * ce * sa, distance * se], -1)
    z = -eye / distance[:, None]
    x = torch.stack([-sa, ca, torch.zeros_like(sa)], -1)  # horizontal, so z x x points down in the image
    y = torch.linalg.cross(z, x)
    T = torch.zeros(azimuth.shape[0], 4, 4, dtype=azimuth.dtype)
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, eye
    T[:, 3, 3] = 1.0
    return T


class ShapeSampleDataset(Dataset):
    """The paper's 1000-sample shape protocol: images, target masks and labels.

    Item ``i`` is a dict: ``image`` uint8 ``(3,W,W)``, ``mask`` bool ``(1,W,W)`` (the target's true
    silhouette), ``label`` int (index into :data:`~dkpos.types.TARGET_CLASSES`), ``kind_id`` int
    (0..49, class-major: 0-29 cylinders, 30-39 boxes, 40-49 spheres) and ``view_id`` int (0..19).
    Items are ordered kind-major, view-minor. Everything is rendered on construction (about 150 MB
    at the default window of 192) and cached for the next construction with the same arguments
    (treat the tensors as read-only); the stacked tensors are available as ``images``,
    ``masks``, ``labels``, ``kind_ids``, ``view_ids``.

    Args:
        seed: the kinds (sizes, proportions, colours), the viewing jitter and the RGB noise.
        config: the protocol (:class:`ShapeSampleConfig`).
        sensor: RGB noise (its ``rgb`` step); default :class:`~dkpos.sim.sensor.SensorModel`.
        camera: intrinsics whose focal lengths the window uses (default Kinect v1).
        dtype: float type of the rendering.
    """

    def __init__(
        self,
        seed: int = 0,
        config: ShapeSampleConfig | None = None,
        sensor: SensorModel | None = None,
        camera: KinectV1 | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        config = config if config is not None else ShapeSampleConfig()
        sensor = sensor if sensor is not None else SensorModel()
        camera = camera if camera is not None else KinectV1()
        if len(config.kinds_per_class) != len(TARGET_CLASSES) or min(config.kinds_per_class) < 0:
            raise ValueError(f"config.kinds_per_class: expected 3 counts >= 0, got {config.kinds_per_class!r}")
        if config.views < 1 or config.window < 8:
            raise ValueError(f"config: expected views >= 1 and window >= 8, got {config.views}, {config.window}")
        self.config = config
        self.seed = int(seed)
        key = (self.seed, config, sensor, camera, dtype)
        if key not in _SHAPE_CACHE:
            _SHAPE_CACHE.clear()  # keep one rendered set at a time (about 150 MB)
            _SHAPE_CACHE[key] = self._render(config, sensor, camera, dtype)
        (self.images, self.masks, self.labels, self.kind_ids, self.view_ids, self.kinds) = _SHAPE_CACHE[key]

    def _render(self, config: ShapeSampleConfig, sensor: SensorModel, camera: KinectV1, dtype: torch.dtype):
        kinds = shape_kinds(self.seed, config)
        V = config.views
        n = len(kinds) * V
        g = torch.Generator().manual_seed(self.seed + 7)
        view = torch.arange(V, dtype=torch.float64).repeat(len(kinds))
        kind_offset = torch.rand(len(kinds), generator=g, dtype=torch.float64).repeat_interleave(V)
        lo, hi = (math.radians(v) for v in config.elevation_deg)
        if config.views_mode == "orbit":
            azimuth = 2 * math.pi * (view / V + kind_offset)
            steps = max(1, min(5, V) - 1)
            elevation = lo + (hi - lo) * ((view % 5) / steps).clamp(max=1.0)
            distance = config.distance_m[0] + (config.distance_m[1] - config.distance_m[0]) * torch.rand(
                n, generator=g, dtype=torch.float64
            )
            yaw = 2 * math.pi * torch.rand(n, generator=g, dtype=torch.float64)
        else:  # turntable: one Kinect pose per object, the object turned by 360/V degrees per view
            k_elev = lo + (hi - lo) * torch.rand(len(kinds), generator=g, dtype=torch.float64)
            k_dist = config.distance_m[0] + (config.distance_m[1] - config.distance_m[0]) * torch.rand(
                len(kinds), generator=g, dtype=torch.float64
            )
            jitter = 2 * torch.rand(2, n, generator=g, dtype=torch.float64) - 1
            elevation = k_elev.repeat_interleave(V) + math.radians(config.elevation_jitter_deg) * jitter[0]
            distance = k_dist.repeat_interleave(V) + config.distance_jitter_m * jitter[1]
            azimuth = torch.zeros(n, dtype=torch.float64)
            yaw = 2 * math.pi * (view / V + kind_offset)
        labels = torch.tensor([k["label"] for k in kinds], dtype=torch.int64).repeat_interleave(V)
        sizes = torch.tensor([k["size"] for k in kinds], dtype=torch.float64).repeat_interleave(V, 0)
        colors = torch.tensor([k["color"] for k in kinds], dtype=torch.float64).repeat_interleave(V, 0)
        T_obj_cam = _look_at_origin(azimuth - yaw, elevation, distance)  # object yaw = camera azimuth shift
        images, masks = [], []
        noise_gen = torch.Generator().manual_seed(self.seed + 11)
        # chunks of one class each (items are class-major), so each chunk casts one shape only
        bounds = [0]
        for count in config.kinds_per_class:
            bounds.append(bounds[-1] + count * V)
        for label, (b0, b1) in enumerate(zip(bounds[:-1], bounds[1:])):
            for start in range(b0, b1, 100):
                sl = slice(start, min(b1, start + 100))
                img, m = _render_targets(
                    label, sizes[sl], colors[sl], T_obj_cam[sl], camera, config, dtype, torch.arange(n)[sl]
                )
                images.append(sensor.rgb(img, noise_gen))
                masks.append(m)
        W = config.window
        images_t = torch.cat(images) if images else torch.zeros(0, 3, W, W, dtype=torch.uint8)
        masks_t = torch.cat(masks) if masks else torch.zeros(0, 1, W, W, dtype=torch.bool)
        kind_ids = torch.arange(len(kinds)).repeat_interleave(V)
        view_ids = torch.arange(V).repeat(len(kinds))
        return images_t, masks_t, labels, kind_ids, view_ids, kinds

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} samples")
        return {
            "image": self.images[i],
            "mask": self.masks[i],
            "label": int(self.labels[i]),
            "kind_id": int(self.kind_ids[i]),
            "view_id": int(self.view_ids[i]),
        }


def shape_sample_features(
    seed: int = 0,
    source: str = "mask",
    segmenter: dict | None = None,
    batch_size: int = 50,
    progress: bool = False,
    **dataset_kwargs,
) -> dict[str, Tensor]:
    """The 7 shape features (``dkpos.vision.shape_features``) of ``ShapeSampleDataset(seed, **dataset_kwargs)``.

    Args:
        seed: the dataset's seed (which objects, sizes, colours, poses, noise).
        source: ``"mask"``: the rendered target silhouettes (the paper's binary segmentation,
            Figure 3(d)-(f)); ``"segmented"``: the masks ``dkpos.vision.TargetSegmenter`` segments
            from the rendered RGB images (colours, texture and sensor noise then matter).
        segmenter: ``TargetSegmenter`` settings for ``"segmented"`` (default ``{"invert": True}``:
            the targets are darker than the table).
        batch_size: masks per ``shape_features`` call.
        progress: show a progress bar while extracting.
        dataset_kwargs: passed to :class:`ShapeSampleDataset`.

    Returns:
        ``features (N,7)`` float64, ``labels``, ``kind_id``, ``view_id`` ``(N,)`` int64 and ``valid (N,)``
        bool (the mask has a contour).
    """
    if source not in ("mask", "segmented"):
        raise ValueError(f"source: expected 'mask' or 'segmented', got {source!r}")
    ds = ShapeSampleDataset(seed=seed, **dataset_kwargs)
    seg = TargetSegmenter(**(segmenter if segmenter is not None else {"invert": True})) if source != "mask" else None
    n = int(ds.masks.shape[0])
    starts = range(0, n, batch_size)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="shape features", unit="batch")
    feats, valids = [], []
    for s in starts:
        m = ds.masks[s : s + batch_size] if seg is None else seg(ds.images[s : s + batch_size])
        f, v = shape_features(m)
        feats.append(f.to(torch.float64))
        valids.append(v.to(torch.bool))
    return {
        "features": torch.cat(feats) if feats else torch.zeros(0, 7, dtype=torch.float64),
        "labels": ds.labels.to(torch.int64).clone(),
        "valid": torch.cat(valids) if valids else torch.zeros(0, dtype=torch.bool),
        "kind_id": ds.kind_ids.to(torch.int64).clone(),
        "view_id": ds.view_ids.to(torch.int64).clone(),
    }


def _render_targets(
    label: int,
    sizes: Tensor,
    colors: Tensor,
    T_obj_cam: Tensor,
    camera: KinectV1,
    config: ShapeSampleConfig,
    dtype: torch.dtype,
    ids: Tensor,
) -> tuple[Tensor, Tensor]:
    """Render N targets standing on a table plane, each in its own window camera.

    Returns float RGB ``(N,3,W,W)`` in [0,1] and the target masks ``(N,1,W,W)`` bool.
    """
    N, W = sizes.shape[0], config.window
    c0 = (W - 1) / 2
    fx, fy = camera.fx * config.focal_scale, camera.fy * config.focal_scale
    v, u = torch.meshgrid(torch.arange(W, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    d_cam = torch.stack([(u - c0) / fx, (v - c0) / fy, torch.ones_like(u)], -1).reshape(1, -1, 3)
    T = T_obj_cam.to(dtype)
    R, t = T[:, :3, :3], T[:, :3, 3]
    d = (R[:, None] @ d_cam[..., None])[..., 0]  # rays in the object frame (N,P,3)
    o = t[:, None, :].expand_as(d)
    size = sizes.to(dtype)
    # the object is cast only inside the union (over the chunk) of its screen-space bounding disc
    radius = 0.5 * float(size.norm(dim=-1).max())
    dist = float(t.norm(dim=-1).min())
    half = min(c0 + 1, (fx * radius / math.sqrt(max(dist * dist - radius * radius, 1e-12))) + 2)
    lo, hi = max(0, math.floor(c0 - half)), min(W - 1, math.ceil(c0 + half))
    vv, uu = torch.meshgrid(torch.arange(lo, hi + 1), torch.arange(lo, hi + 1), indexing="ij")
    sub = (vv * W + uu).reshape(-1)
    o_s, d_s = o[:, sub], d[:, sub]
    eye4 = torch.eye(4, dtype=dtype).expand(N, 1, 4, 4)
    kind = TARGET_CLASSES[label]
    if kind == "cylinder":
        t_s, n_s = intersect_cylinder(o_s, d_s, eye4, size[:, None, 0] / 2, size[:, None, 2] / 2)
    elif kind == "box":
        t_s, n_s = intersect_box(o_s, d_s, eye4, size[:, None] / 2)
    else:
        t_s, n_s = intersect_sphere(o_s, d_s, torch.zeros(1, 1, 3, dtype=dtype), size[:, None, 0] / 2)
    t_obj = torch.full(d.shape[:-1], float("inf"), dtype=dtype)
    n_obj = torch.zeros_like(d)
    t_obj[:, sub] = t_s
    n_obj[:, sub] = n_s
    ez = torch.tensor([0.0, 0.0, 1.0], dtype=dtype)
    t_tab, n_tab = intersect_plane(o, d, ez, -size[:, None, 2] / 2)
    is_obj = t_obj < t_tab
    tt = torch.where(is_obj, t_obj, t_tab)
    nrm = torch.where(is_obj[..., None], n_obj, n_tab)
    p = o + torch.where(torch.isfinite(tt), tt, torch.zeros_like(tt))[..., None] * d
    seed = ids.to(torch.int64)[:, None]
    table = torch.tensor(config.table_color, dtype=dtype)
    wood = torch.tensor([1.0, 12.0, 1.0], dtype=dtype)
    tex_table = 1.0 + 0.10 * (value_noise_2d(p * wood, 0.25, seed) - 0.5)
    albedo = torch.where(is_obj[..., None], colors.to(dtype)[:, None], table * tex_table[..., None])
    light = torch.tensor([0.3, -0.5, 0.8], dtype=dtype)
    light = light / light.norm()
    lam = (nrm * light).sum(-1).clamp(min=0)
    img = (albedo * (0.45 + 0.55 * lam)[..., None]).clamp(0, 1)
    img = torch.where(torch.isfinite(tt)[..., None], img, torch.zeros_like(img))
    return img.reshape(N, W, W, 3).permute(0, 3, 1, 2), is_obj.reshape(N, 1, W, W)


class SequenceDataset(Dataset):
    """Random simulated sequences: item ``i`` renders scene ``i`` of ``sample_scenes(n, seed)``.

    Each item is a dict: ``rgb`` uint8 ``(T,3,H,W)``, ``raw_depth`` int64 ``(T,1,H,W)``, and the
    ground truth of :meth:`~dkpos.sim.renderer.Renderer.render_sequence` for that scene
    (``"q" (T,n)``, ``"eec_base" (T,3)``, ``"eec_px" (T,2)``, ``"tc_base" (3,)``, ``"tc_px" (2,)``,
    ``"target_class" ()``, ``"T_base_cam" (4,4)``, ``"depth" (T,1,H,W)``, ``"instance" (T,1,H,W)``).
    Rendering happens on access (deterministic: the noise of item ``i`` is seeded by
    ``seed`` and ``i``), so the dataset is cheap to create and works with a ``DataLoader``.

    Args:
        n: number of sequences.
        seed: scene sampling and noise seed.
        num_frames: T per sequence.
        renderer: a :class:`~dkpos.sim.renderer.Renderer` (default: Kinect v1 at 640x480).
        ground_truth: include the per-pixel ground truth (``depth``, ``instance``); off saves memory.
    """

    def __init__(self, n: int, seed: int = 0, num_frames: int = 73, renderer=None, ground_truth: bool = True):
        from dkpos.sim.renderer import Renderer
        from dkpos.sim.scene import sample_scenes

        self.renderer = renderer if renderer is not None else Renderer()
        if not isinstance(num_frames, int) or num_frames < 1:
            raise ValueError(f"num_frames: expected an int >= 1, got {num_frames!r}")
        self.seed = int(seed)
        self.scenes = sample_scenes(
            n, seed, camera=self.renderer.camera, num_frames=num_frames, chain=self.renderer.arm
        )
        self.ground_truth = ground_truth

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, i: int) -> dict:
        from dkpos.sim.scene import SceneBatch

        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} sequences")
        i = i % len(self)
        batch = SceneBatch.from_scenes([self.scenes[i]])
        g = torch.Generator().manual_seed(self.seed * 100003 + i)
        seq = self.renderer.render_sequence(batch, generator=g)
        item = {"rgb": seq.rgb[0], "raw_depth": seq.raw_depth[0]}
        for k, v in seq.ground_truth.items():
            if not self.ground_truth and k in ("depth", "instance"):
                continue
            item[k] = v[0]
        return item
