"""The target and marker chains of the positioning system, as functions of images.

- :func:`preprocess_gray`: RGB -> uint8 gray -> median (the front end both chains share);
- :func:`segment_target`: the paper's target segmentation (gray -> median ->
  morphology -> Canny fusion -> threshold -> largest component) with the
  region's rim reclaimed and a minimum area, hard;
- :func:`soft_target_weights`: its soft form for end-to-end training (the
  same fused image, a soft threshold with a tensor level and temperature, a
  soft choice of the largest component);
- :func:`color_mask`: the HSV cone test that finds the gripper's marker;
- :func:`batch_box`: the window holding every set pixel of a batch of masks.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.vision.color import to_gray
from dkpos.vision.components import connected_components, soft_component_weights
from dkpos.vision.config import SegmentConfig
from dkpos.vision.filters import median_blur
from dkpos.vision.modules import target_front_end, target_region
from dkpos.vision.morphology import dilate
from dkpos.vision.segment import threshold

__all__ = ["preprocess_gray", "segment_target", "soft_target_weights", "color_mask", "batch_box"]


def preprocess_gray(rgb: Tensor, median_ksize: int) -> Tensor:
    """uint8 gray ``(N,1,H,W)`` of ``(N,3,H,W)`` frames, median-filtered (the hard path stays integer)."""
    g = to_gray(rgb if not rgb.is_floating_point() else (rgb.clamp(0, 1) * 255).round().to(torch.uint8))
    return median_blur(g, median_ksize) if median_ksize > 1 else g


def segment_target(rgb: Tensor, cfg: SegmentConfig) -> tuple[Tensor, Tensor, Tensor]:
    """The target region of ``(B,3,H,W)`` frames: ``(mask (B,1,H,W) bool, found (B,), gray (B,1,H,W) uint8)``.

    :func:`~dkpos.vision.modules.target_region` (gray -> median -> morphology
    -> Canny fusion -> threshold -> largest component), then the region's rim,
    which the fused edges brightened past the threshold, is reclaimed: the
    neighbours of the region within ``cfg.reclaim_edges`` grey levels of the
    threshold rejoin it, so the shape features see the whole silhouette. A
    region smaller than ``cfg.min_area_px`` is not found (its mask is empty).
    ``gray`` is the median-filtered gray the target centroid weighs.
    """
    gray = preprocess_gray(rgb, cfg.median_ksize)
    mask = target_region(rgb, cfg)
    if cfg.reclaim_edges > 0 and cfg.threshold == "fixed":
        level = cfg.fixed_threshold + cfg.reclaim_edges
        near = gray.float() < level if cfg.invert else gray.float() > cfg.fixed_threshold - cfg.reclaim_edges
        mask = mask | (dilate(mask, 3) & near)
    area = mask.flatten(1).sum(1)
    found = (area >= cfg.min_area_px) & (area > 0)
    return mask & found[:, None, None, None], found, gray


def soft_target_weights(
    rgb: Tensor,
    cfg: SegmentConfig,
    level: Tensor,
    temperature: Tensor,
    selection_temperature: float,
    candidate_margin: float = 2.0,
) -> tuple[Tensor, Tensor]:
    """The soft target region of ``(B,3,H,W)`` uint8 frames, differentiable in ``level`` and ``temperature``.

    The fused image of the hard chain (:func:`~dkpos.vision.modules.target_front_end`; nothing upstream of
    the threshold is learned, so it is data), a soft threshold ``sigmoid((level - fused) / temperature)``
    (``cfg.invert``: the dark side), and a soft choice of the largest component
    (:func:`~dkpos.vision.components.soft_component_weights`) among the candidates, the components of
    ``fused`` within ``candidate_margin * temperature`` of the level.

    Args:
        rgb: ``(B,3,H,W)`` uint8 frames.
        cfg: the segmentation settings (``cfg.threshold`` must be ``"fixed"``).
        level, temperature: scalar tensors, 8-bit grey levels (temperature > 0).
        selection_temperature: the component choice's ``t`` (> 0; ``t -> 0``: the largest).
        candidate_margin: grey levels, in units of ``temperature``.

    Returns:
        ``(weights (B,1,H,W) float32 in [0,1], labels (B,1,H,W) int64)``: the soft region and the candidate
        components it was chosen among.
    """
    check_shape("rgb", rgb, ["B", 3, "H", "W"], expected="(B,3,H,W)")
    if cfg.threshold != "fixed":
        raise ValueError(f"cfg.threshold: the soft target region needs 'fixed', got {cfg.threshold!r}")
    _, fused, _ = target_front_end(rgb, cfg, None)
    fused = fused.to(torch.float32)
    level = level.to(torch.float32)
    temperature = temperature.to(torch.float32)
    soft = threshold(fused, level, temperature=temperature)
    if cfg.invert:
        soft = 1.0 - soft
    with torch.no_grad():
        margin = candidate_margin * temperature
        cand = fused <= level + margin if cfg.invert else fused > level - margin
        labels = connected_components(cand)
    return soft * soft_component_weights(labels, soft, selection_temperature), labels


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


def batch_box(mask: Tensor, margin: int) -> tuple[int, int, int, int] | None:
    """Rows ``[y0, y1)`` and columns ``[x0, x1)`` holding every set pixel of ``(N,1,H,W)``, grown by ``margin``."""
    H, W = mask.shape[-2:]
    rows = mask.any(dim=-1).flatten(0, 1).any(0).nonzero()[:, 0]
    if rows.numel() == 0:
        return None
    cols = mask.any(dim=-2).flatten(0, 1).any(0).nonzero()[:, 0]
    y0, y1 = max(int(rows[0]) - margin, 0), min(int(rows[-1]) + 1 + margin, H)
    x0, x1 = max(int(cols[0]) - margin, 0), min(int(cols[-1]) + 1 + margin, W)
    return y0, y1, x0, x1
