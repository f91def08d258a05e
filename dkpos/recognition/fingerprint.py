"""A behavioural fingerprint of the feature extraction: what a trained classifier's inputs depend on.

A model is stale when the code that turns an image into the 7 shape features
would now give it different numbers. Rather than hashing source files (any
edit, even a comment, would then count as a change), :func:`feature_fingerprint`
runs the feature extraction on a fixed set of probe inputs, drawn in closed
form without any simulator code, and returns their features. The training
script stores it in the checkpoint; loading the shipped model recomputes it and
compares (:func:`fingerprint_matches`), so only an edit that changes the
features warns.

The probes (:func:`probe_masks`, 96 x 96): rotated rectangles and box-like
hexagons (the silhouettes of boxes), stadiums (cylinders seen from above the
table), ellipses and discs (spheres), at sizes of 10-80 pixels and at angles
that include the ties the azimuth rule breaks (axis-aligned and 45 degrees),
a mask of two regions (the largest-component rule), a single pixel and an
empty mask. :func:`probe_images` paints them dark on a light, lightly textured
table with fixed noise, for the sources that segment the target from RGB.

What the fingerprint does not see: the simulator that renders the training
set (a renderer change alters what a model would be trained on, not what the
features of a given image are; the feature cache still keys on the source
digest, :func:`dkpos.recognition.datamodule.source_digest`, so a retraining
uses fresh data).
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor

__all__ = ["PROBE_SIZE", "probe_masks", "probe_images", "feature_fingerprint", "fingerprint_matches"]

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


@functools.lru_cache(maxsize=4)
def _fingerprint(source: str) -> tuple[tuple[float, ...], ...]:
    # one thread: the probes are small, and a thread pool on a busy machine costs 10-30x the work itself
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _measure(source)
    finally:
        torch.set_num_threads(threads)


def _measure(source: str) -> tuple[tuple[float, ...], ...]:
    from dkpos.vision import shape_features

    if source == "mask":
        mask, found = probe_masks(), None
    elif source == "segmented":  # what simulated_shape_features(source="segmented") segments with
        from dkpos.vision import TargetSegmenter

        mask, found = TargetSegmenter(invert=True)(probe_images()), None
    elif source == "pipeline":  # what perceive_target hands the classifier, under the pipeline's defaults
        from dkpos.pipeline.perception import segment_target
        from dkpos.pipeline.positioning import PipelineConfig

        cfg = PipelineConfig()
        mask, found, _ = segment_target(probe_images(), cfg.vision.segment, cfg.target)
    else:
        raise ValueError(f"source: expected 'mask', 'segmented' or 'pipeline', got {source!r}")
    f, valid = shape_features(mask)
    valid = valid.to(torch.bool) if found is None else valid.to(torch.bool) & found
    f = torch.where(valid[:, None], f.to(torch.float64), torch.zeros_like(f, dtype=torch.float64))
    rows = torch.cat([valid.to(torch.float64)[:, None], f], dim=1)
    return tuple(tuple(float(x) for x in row) for row in rows.tolist())


def feature_fingerprint(source: str = "mask") -> Tensor:
    """Features of the probe inputs under the current code: ``(K, 8)`` float64, column 0 the valid flag.

    Args:
        source: ``"mask"`` (``dkpos.vision.shape_features`` of :func:`probe_masks`: the paper-protocol
            model's inputs), ``"segmented"`` (the masks ``TargetSegmenter(invert=True)`` cuts from
            :func:`probe_images`) or ``"pipeline"`` (``dkpos.pipeline.perception.segment_target`` under
            ``PipelineConfig()``, then the shape features: what the shipped model sees).

    Rows whose mask is empty or not found are all zeros after the flag. Computed once per process
    and source, on one thread (30-120 ms).
    """
    return torch.tensor(_fingerprint(source), dtype=torch.float64)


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
