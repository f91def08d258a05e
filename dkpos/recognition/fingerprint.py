"""What a trained classifier's inputs depend on: a behavioural fingerprint and a digest of the feature code.

:func:`feature_fingerprint` runs the feature extraction on fixed probe inputs (:func:`probe_masks`,
:func:`probe_images`: closed-form silhouettes of boxes, cylinders and spheres at several sizes and
angles, two regions, a single pixel, an empty mask; :func:`probe_clouds`: closed-form organized
clouds of a ball, an upright cylinder and boxes, for the RGB-D features) and returns their features. The training run
stores it in the checkpoint; loading the shipped model recomputes it and compares
(:func:`fingerprint_matches`), so only an edit that changes the features counts as stale.

:func:`source_digest` hashes the source files the features depend on (:func:`feature_source_files`):
it keys the training-feature cache (a renderer change alters the training data, which the
fingerprint does not see) and is the stale check of checkpoints written without a fingerprint.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
import importlib.util
import math
from pathlib import Path

import torch
from torch import Tensor

from dkpos import vision
from dkpos.recognition import features3d
from dkpos.vision.config import SegmentConfig

__all__ = [
    "PROBE_SIZE",
    "probe_masks",
    "probe_images",
    "probe_clouds",
    "feature_fingerprint",
    "fingerprint_matches",
    "FEATURE_ROOTS",
    "feature_source_files",
    "source_digest",
]

#: Side (pixels) of every probe image.
PROBE_SIZE = 96

# (kind, half-length a, half-width b, angle in degrees, centre offset (du, dv)) in pixels
_PROBES: tuple[tuple[str, float, float, float, tuple[float, float]], ...] = (
    ("rect", 30.0, 12.0, 0.0, (0.0, 0.0)),
    ("rect", 30.0, 12.0, 90.0, (0.3, -0.2)),
    ("rect", 24.0, 24.0, 45.0, (0.0, 0.0)),
    ("rect", 28.0, 9.0, 17.0, (0.4, 0.1)),
    ("rect", 10.0, 6.0, -33.0, (0.2, 0.3)),
    ("hexagon", 26.0, 16.0, 8.0, (0.0, 0.0)),
    ("hexagon", 20.0, 18.0, -71.0, (0.25, 0.15)),
    ("stadium", 30.0, 11.0, 90.0, (0.0, 0.0)),
    ("stadium", 22.0, 14.0, 62.0, (0.1, 0.4)),
    ("ellipse", 36.0, 20.0, 25.0, (0.0, 0.0)),
    ("ellipse", 18.0, 17.0, 0.0, (0.5, 0.5)),
    ("ellipse", 40.0, 40.0, 0.0, (0.0, 0.0)),
    ("ellipse", 5.5, 5.5, 0.0, (0.0, 0.0)),
    ("two", 14.0, 9.0, 30.0, (0.0, 0.0)),
    ("pixel", 0.0, 0.0, 0.0, (0.0, 0.0)),
    ("empty", 0.0, 0.0, 0.0, (0.0, 0.0)),
)


def _shape(kind: str, a: float, b: float, deg: float, du: float, dv: float, u: Tensor, v: Tensor) -> Tensor:
    """``(H,W)`` bool: pixel centres ``(u, v)`` inside the shape centred in the image (plus ``(du, dv)``)."""
    c = (PROBE_SIZE - 1) / 2
    t = math.radians(deg)
    x = (u - c - du) * math.cos(t) + (v - c - dv) * math.sin(t)  # along the long axis
    y = -(u - c - du) * math.sin(t) + (v - c - dv) * math.cos(t)
    if kind == "rect":
        return (x.abs() <= a) & (y.abs() <= b)
    if kind == "hexagon":  # a box seen from above and in front: a rectangle with two cut corners
        return (x.abs() <= a) & (y.abs() <= b) & ((x + y).abs() <= a + 0.45 * b)
    if kind == "stadium":  # a cylinder's side with its elliptic top and bottom
        core = (x.abs() <= a - b) & (y.abs() <= b)
        caps = ((x.abs() - (a - b)) / b) ** 2 + (y / b) ** 2 <= 1.0
        return core | caps
    if kind == "ellipse":
        return (x / a) ** 2 + (y / b) ** 2 <= 1.0
    if kind == "two":  # a larger ellipse and a smaller disc apart from it
        big = ((x + 12) / (1.6 * a)) ** 2 + (y / (1.3 * b)) ** 2 <= 1.0
        small = (u - c - 30) ** 2 + (v - c - 28) ** 2 <= 36.0
        return big | small
    if kind == "pixel":
        return (u == 40) & (v == 52)
    return torch.zeros_like(u, dtype=torch.bool)  # "empty"


def probe_masks() -> Tensor:
    """The probe silhouettes: ``(K,1,96,96)`` bool, fixed (no randomness), K = 16."""
    r = torch.arange(PROBE_SIZE, dtype=torch.float64)
    v, u = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([_shape(k, a, b, d, du, dv, u, v) for k, a, b, d, (du, dv) in _PROBES])[:, None]


def probe_images() -> Tensor:
    """The probes as RGB frames: ``(K,3,96,96)`` uint8, dark saturated targets on a light textured table.

    Deterministic: the table texture and the sensor-like noise come from a fixed generator.
    """
    m = probe_masks()
    k = m.shape[0]
    g = torch.Generator().manual_seed(20190301)
    table = torch.tensor([0.80, 0.68, 0.52], dtype=torch.float64)[None, :, None, None]
    r = torch.arange(PROBE_SIZE, dtype=torch.float64)
    grain = 0.04 * torch.sin(0.9 * r[None, :] + 0.3 * r[:, None]) * torch.cos(0.21 * r[None, :])  # wood-like rows
    hue = torch.linspace(0.0, 1.0, k + 1, dtype=torch.float64)[:k]
    target = torch.stack(
        [
            0.18 + 0.12 * torch.cos(2 * math.pi * hue),
            0.18 + 0.12 * torch.cos(2 * math.pi * (hue - 1 / 3)),
            0.18 + 0.12 * torch.cos(2 * math.pi * (hue - 2 / 3)),
        ],
        -1,
    )[:, :, None, None]
    img = torch.where(m, target, table * (1.0 + grain))
    img = img + 0.015 * torch.randn(img.shape, generator=g, dtype=torch.float64)
    return (img.clamp(0, 1) * 255).round().to(torch.uint8)


def probe_clouds() -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The RGB-D probes: ``(cloud (K,64,64,3) float64, mask (K,1,64,64) bool, up (K,3), support (K,))``, K = 6.

    Closed-form visible surfaces, one point per pixel of a pinhole camera (focal length 600 px,
    centre (31.5, 31.5)), the table plane ``up . p = support``: a ball (r = 5 cm at 1 m), an upright
    cylinder (r = 3 cm, h = 12 cm) and a box turned by 30 degrees (6 x 4 x 10 cm), seen level; the
    ball and the cylinder seen from 35 degrees above with a deterministic ripple on the depth; the box
    with its right half cut off (an occluder). Fixed: no randomness.
    """
    n, f, c = 64, 600.0, 31.5
    r = torch.arange(n, dtype=torch.float64)
    v, u = torch.meshgrid(r, r, indexing="ij")
    ray = torch.stack([(u - c) / f, (v - c) / f, torch.ones_like(u)], -1)  # (n,n,3), z = 1
    clouds, masks, ups, supports = [], [], [], []

    def add(t: Tensor, up: Tensor, support: float, ripple: float = 0.0, keep: Tensor | None = None) -> None:
        hit = torch.isfinite(t) if keep is None else torch.isfinite(t) & keep
        z = torch.where(hit, t, torch.nan) + ripple * torch.sin(0.9 * u + 0.4 * v)
        clouds.append(ray * z[..., None])
        masks.append(hit[None])
        ups.append(up)
        supports.append(support)

    def tilt(deg: float) -> Tensor:  # a camera looking down by deg: the world up in its frame
        a = math.radians(deg)
        return torch.tensor([0.0, -math.cos(a), -math.sin(a)], dtype=torch.float64)

    def rotx(p: Tensor, deg: float) -> Tensor:  # camera-frame directions of a camera tilted down by deg
        a = math.radians(deg)
        y, z = p[..., 1], p[..., 2]
        return torch.stack([p[..., 0], math.cos(a) * y - math.sin(a) * z, math.sin(a) * y + math.cos(a) * z], -1)

    def sphere(d: Tensor, centre: Tensor, rad: float) -> Tensor:
        b = (d * centre).sum(-1)
        disc = b * b - (d * d).sum(-1) * ((centre * centre).sum() - rad * rad)
        return torch.where(disc >= 0, (b - disc.clamp_min(0).sqrt()) / (d * d).sum(-1), torch.inf)

    def cylinder(d: Tensor, centre: Tensor, rad: float, half: float, axis: Tensor) -> Tensor:
        # side only (the cap is seen edge-on or from above); axis: unit, camera frame
        dp = d - (d * axis).sum(-1, keepdim=True) * axis
        cp = centre - (centre * axis).sum() * axis
        a, b = (dp * dp).sum(-1), (dp * cp).sum(-1)
        disc = b * b - a * ((cp * cp).sum() - rad * rad)
        t = torch.where(disc >= 0, (b - disc.clamp_min(0).sqrt()) / a.clamp_min(1e-12), torch.inf)
        along = (d * t.nan_to_num(0, 0, 0)[..., None] * torch.isfinite(t)[..., None] * axis).sum(-1)
        along = along - (centre * axis).sum()
        return torch.where(along.abs() <= half, t, torch.inf)

    level = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    add(sphere(ray, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), 0.05), level, -0.05)
    add(cylinder(ray, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), 0.03, 0.06, -level), level, -0.06)
    # a box turned by 30 degrees about the vertical, seen level: the nearest of its two front faces
    yaw = math.radians(30.0)
    half = (0.03, 0.02, 0.05)
    t_box = torch.full_like(u, -torch.inf)
    t_out = torch.full_like(u, torch.inf)
    slabs = (
        ((math.cos(yaw), 0.0, math.sin(yaw)), half[0]),
        ((0.0, 1.0, 0.0), half[2]),
        ((-math.sin(yaw), 0.0, math.cos(yaw)), half[1]),
    )
    for axis, hw in slabs:  # the slab method along the box's three axes
        ax = torch.tensor(axis, dtype=torch.float64)
        dn, on = (ray * ax).sum(-1), (torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) * ax).sum()
        t1, t2 = (on - hw) / dn, (on + hw) / dn
        t_box, t_out = torch.maximum(t_box, torch.minimum(t1, t2)), torch.minimum(t_out, torch.maximum(t1, t2))
    t_box = torch.where(t_box <= t_out, t_box, torch.inf)
    add(t_box, level, -0.05)
    up35 = tilt(35.0)
    centre = 1.0 * torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    add(sphere(ray, centre, 0.05), up35, float((up35 * centre).sum()) - 0.05, ripple=0.0008)
    add(cylinder(ray, centre, 0.03, 0.06, up35), up35, float((up35 * centre).sum()) - 0.06, ripple=0.0008)
    add(t_box, level, -0.05, keep=u < 34)
    return torch.stack(clouds), torch.stack(masks), torch.stack(ups), torch.tensor(supports, dtype=torch.float64)


_SOURCES = ("mask", "segmented", "pipeline", "rgbd")


def _segment_key(segment: SegmentConfig) -> tuple[tuple[str, object], ...]:
    """A hashable form of a :class:`~dkpos.vision.config.SegmentConfig` (its fields in order)."""
    if not isinstance(segment, SegmentConfig):
        raise TypeError(f"segment: expected a dkpos.vision.SegmentConfig, got {type(segment).__name__}")
    items = ((f.name, getattr(segment, f.name)) for f in dataclasses.fields(segment))
    return tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in items)


@functools.lru_cache(maxsize=8)
def _fingerprint(source: str, segment: tuple[tuple[str, object], ...] | None) -> tuple[tuple[float, ...], ...]:
    # one thread: the probes are small, and a thread pool on a busy machine costs 10-30x the work itself
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _measure(source, None if segment is None else SegmentConfig(**dict(segment)))
    finally:
        torch.set_num_threads(threads)


def _measure(source: str, segment: SegmentConfig | None) -> tuple[tuple[float, ...], ...]:
    # the vision functions are looked up on the package at each call, so that a patched one is measured
    if source == "rgbd":
        f, valid = features3d.rgbd_features(*probe_clouds())
        rows = torch.cat([valid.to(torch.float64)[:, None], f.to(torch.float64)], dim=1)
        return tuple(tuple(float(x) for x in row) for row in rows.tolist())
    if source == "mask":
        mask, found = probe_masks(), None
    elif source == "segmented":  # the protocol's "segmented" source: TargetSegmenter(invert=True) of the RGB
        mask, found = vision.TargetSegmenter(invert=True)(probe_images()), None
    else:  # "pipeline": what perceive_target hands the classifier
        mask, found, _ = vision.segment_target(probe_images(), segment)
    f, valid = vision.shape_features(mask)
    valid = valid.to(torch.bool) if found is None else valid.to(torch.bool) & found
    f = torch.where(valid[:, None], f.to(torch.float64), torch.zeros_like(f, dtype=torch.float64))
    rows = torch.cat([valid.to(torch.float64)[:, None], f], dim=1)
    return tuple(tuple(float(x) for x in row) for row in rows.tolist())


def feature_fingerprint(source: str = "mask", segment: SegmentConfig | None = None) -> Tensor:
    """Features of the probe inputs under the current code: ``(K, 1 + F)`` float64, column 0 the valid flag.

    Args:
        source: ``"mask"`` (``dkpos.vision.shape_features`` of :func:`probe_masks`: the paper-protocol
            model's inputs), ``"segmented"`` (the masks ``TargetSegmenter(invert=True)`` cuts from
            :func:`probe_images`), ``"pipeline"`` (``dkpos.vision.segment_target`` of
            :func:`probe_images` under ``segment``, then the shape features: what the shipped model sees)
            or ``"rgbd"`` (``dkpos.recognition.features3d.rgbd_features`` of :func:`probe_clouds`: the
            RGB-D recognizer's inputs).
        segment: the segmentation settings of the ``"pipeline"`` source (required there, unused by the
            others): the positioning pipeline's, ``PipelineConfig().vision.segment``, or the
            ``features_segment`` a checkpoint records.

    Rows whose mask is empty or not found are all zeros after the flag. Computed once per process,
    source and segmentation, on one thread (30-120 ms).
    """
    if source not in _SOURCES:
        raise ValueError(f"source: expected 'mask', 'segmented', 'pipeline' or 'rgbd', got {source!r}")
    if source == "pipeline" and segment is None:
        raise ValueError(
            "segment: the 'pipeline' source segments the probe images under the pipeline's settings; pass "
            "them (PipelineConfig().vision.segment, or the features_segment a checkpoint records)"
        )
    key = _segment_key(segment) if source == "pipeline" else None
    return torch.tensor(_fingerprint(source, key), dtype=torch.float64)


def fingerprint_matches(stored: object, current: Tensor, rtol: float = 1e-5, atol: float = 1e-6) -> bool:
    """Whether a stored fingerprint (nested list or tensor) equals ``current`` within the tolerance.

    The tolerance absorbs float32 rounding of the features (a sum in another order), not a change
    of definition: a different shape or count is a mismatch.
    """
    try:
        s = torch.as_tensor(stored, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        return False
    if s.shape != current.shape:
        return False
    return bool(torch.allclose(s, current.to(torch.float64), rtol=rtol, atol=atol))


#: The vision modules whose code turns an image into the 7 features, per source. The code that renders
#: the images (the simulator) is the data's, named by the caller (``data_modules`` below).
FEATURE_ROOTS = {
    "mask": ("dkpos.vision.shape",),
    "segmented": ("dkpos.vision.shape", "dkpos.vision.modules"),
    "pipeline": ("dkpos.vision.shape", "dkpos.vision.target"),
    "rgbd": ("dkpos.recognition.features3d",),
}
#: Stages (``dkpos.<stage>``) whose modules the walk does not enter, roots apart: imported along the way
#: (the view renderer knows the arm) but no part of rendering a target or measuring its silhouette.
_NOT_FEATURE_STAGES = ("kinematics", "tracking", "pipeline", "io", "viz", "recognition")


def _imported_dkpos_modules(source_file: Path, package: str) -> set[str]:
    """``dkpos`` modules that a file imports (``from dkpos.x import y`` / ``import dkpos.x`` / relative)."""
    out: set[str] = set()
    tree = ast.parse(source_file.read_bytes())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([mod] if mod else []))
            if mod.startswith("dkpos"):
                out.add(mod)
                out.update(f"{mod}.{a.name}" for a in node.names)  # "from dkpos.x import module"
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("dkpos"))
    return out


def _stage(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def feature_source_files(source: str = "mask", data_modules: tuple[str, ...] | list[str] = ()) -> list[Path]:
    """The source files the features depend on: the transitive ``dkpos`` imports of the source's
    :data:`FEATURE_ROOTS` and of ``data_modules`` (the modules that render the images, for a cache key)."""
    if source not in FEATURE_ROOTS:
        raise ValueError(f"source: expected one of {tuple(FEATURE_ROOTS)}, got {source!r}")
    roots = [*FEATURE_ROOTS[source], *data_modules]
    seen: dict[str, Path] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in seen or (_stage(name) in _NOT_FEATURE_STAGES and name not in roots):
            continue
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            continue  # a name imported from a module, not a module
        path = Path(spec.origin)
        seen[name] = path
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        todo.extend(_imported_dkpos_modules(path, pkg) - seen.keys())
    return [seen[k] for k in sorted(seen)]


def source_digest(source: str = "mask", data_modules: tuple[str, ...] | list[str] = ()) -> str:
    """A digest of :func:`feature_source_files`: with ``data_modules`` it keys the feature cache (a renderer
    change gives other training data); without, a checkpoint records it as its ``features_digest``, the stale
    check of checkpoints written without a fingerprint."""
    h = hashlib.sha256()
    for p in feature_source_files(source, data_modules):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]
