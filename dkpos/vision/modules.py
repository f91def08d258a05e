"""``nn.Module`` wrappers of the vision chains; they hold configuration only (the logic is in the functions)."""

from __future__ import annotations

from dataclasses import asdict

import torch
from torch import Tensor, nn

from dkpos._checks import check_tensor
from dkpos.paper import MOTION_THRESHOLD
from dkpos.vision.color import to_gray
from dkpos.vision.components import largest_component
from dkpos.vision.config import MotionConfig, SegmentConfig
from dkpos.vision.filters import canny, fuse_edges, median_blur
from dkpos.vision.morphology import morphology
from dkpos.vision.motion import motion_masks
from dkpos.vision.segment import adaptive_threshold, threshold
from dkpos.vision.shape import region_properties

__all__ = ["MotionDetector", "TargetSegmenter", "ShapeFeatures", "target_front_end", "target_region"]


def _check_pixels(name: str, x: Tensor) -> None:
    if x.dtype != torch.uint8 and not x.is_floating_point():
        raise TypeError(f"{name}: expected uint8 or a floating dtype, got {x.dtype}")


def _gray(x: Tensor, name: str) -> Tensor:
    """``(N,C,H,W)`` with C = 1 or 3 -> ``(N,1,H,W)`` grey of the same kind."""
    if x.shape[-1] < 1 or x.shape[-2] < 1:
        raise ValueError(f"{name}: expected a non-empty image, got shape {tuple(x.shape)}")
    if x.shape[1] == 3:
        return to_gray(x)
    if x.shape[1] == 1:
        return x
    raise ValueError(f"{name}: expected 1 (grey) or 3 (RGB) channels, got shape {tuple(x.shape)}")


def _as_float_if_soft(x: Tensor, soft: bool) -> Tensor:
    if soft and x.dtype == torch.uint8:
        return x.to(torch.get_default_dtype()) / 255.0
    return x


def target_front_end(image: Tensor, cfg: SegmentConfig, tau: float | None) -> tuple[Tensor, Tensor, Tensor | None]:
    """The target chain up to the threshold: gray -> median -> morphology -> Canny -> fusion.

    Args:
        image: ``(B,3,H,W)`` RGB or ``(B,1,H,W)`` grey, uint8 or floating in [0,1].
        cfg: the segmentation settings.
        tau: ``None`` (hard) or the temperature of the soft steps (``image`` is then made floating).

    Returns:
        ``(gray, fused, missing)``: the filtered grey ``(B,1,H,W)``, the fused image ``(B,1,H,W)`` (grey
        units of the image), and the ``(B,1,H,W)`` bool NaN pixels of a floating grey (None if there are none).
    """
    check_tensor("image", image)
    if image.dim() != 4:
        raise ValueError(f"image: expected (B,C,H,W), got {tuple(image.shape)}")
    _check_pixels("image", image)
    g = _gray(_as_float_if_soft(image, tau is not None), "image")
    if cfg.median_ksize > 1:
        g = median_blur(g, cfg.median_ksize)
    for op in cfg.morphology:
        g = morphology(g, op, cfg.morph_ksize, temperature=tau)
    # a NaN grey pixel (no reading) is never target, also when the mask is inverted
    missing = torch.isnan(g) if g.is_floating_point() else None
    if missing is not None and not bool(missing.any()):
        missing = None
    scale = 1.0 if g.dtype == torch.uint8 else 1.0 / 255.0
    edges = canny(g, cfg.canny_low * scale, cfg.canny_high * scale, cfg.l2_gradient, temperature=tau)
    return g, fuse_edges(g, edges, cfg.fusion_alpha, cfg.fusion_beta), missing


def target_region(image: Tensor, cfg: SegmentConfig) -> Tensor:
    """The paper's target segmentation of ``(B,C,H,W)`` images -> ``(B,1,H,W)`` mask (see :class:`TargetSegmenter`)."""
    tau = cfg.temperature
    g, fused, missing = target_front_end(image, cfg, tau)
    scale = 1.0 if g.dtype == torch.uint8 else 1.0 / 255.0
    if cfg.threshold == "otsu":
        m = threshold(fused, "otsu", temperature=tau)
    elif cfg.threshold == "fixed":
        m = threshold(fused, cfg.fixed_threshold * scale, temperature=tau)
    else:
        m = adaptive_threshold(fused, cfg.adaptive_block, cfg.adaptive_c * scale, temperature=tau)
    if cfg.invert:
        m = ~m if m.dtype == torch.bool else 1.0 - m
    if missing is not None:
        m = m & ~missing if m.dtype == torch.bool else torch.where(missing, torch.zeros_like(m), m)
    if cfg.largest:
        m = largest_component(m)
    return m


class MotionDetector(nn.Module):
    """Three-frame differencing of grey, median-filtered frames, then a morphological clean-up.

    ``forward(frames)``: ``(B,T,3,H,W)`` RGB or ``(B,T,1,H,W)`` grey (uint8 for
    the fast exact hard path, or floating in [0,1]), ``T >= 3`` ->
    ``(B,T-2,1,H,W)`` masks of frames ``1..T-2``: bool when hard, floating in
    [0,1] when ``temperature`` is set (uint8 input is then scaled to [0,1]).
    """

    def __init__(
        self,
        threshold: float = MOTION_THRESHOLD,
        median_ksize: int = 3,
        morph_ksize: int = 3,
        morphology: tuple[str, ...] = ("open", "close"),
        temperature: float | None = None,
    ) -> None:
        super().__init__()
        MotionConfig(threshold, median_ksize, morph_ksize, tuple(morphology), temperature)  # validates
        self.threshold = threshold
        self.median_ksize = median_ksize
        self.morph_ksize = morph_ksize
        self.morphology = tuple(morphology)
        self.temperature = temperature

    @classmethod
    def from_config(cls, cfg: MotionConfig) -> MotionDetector:
        return cls(**asdict(cfg))

    def forward(self, frames: Tensor) -> Tensor:
        check_tensor("frames", frames)
        if frames.dim() != 5:
            raise ValueError(f"frames: expected (B,T,C,H,W), got {tuple(frames.shape)}")
        b, t, c, h, w = frames.shape
        if t < 3:
            raise ValueError(f"frames: expected at least 3 frames (B,T>=3,C,H,W), got {tuple(frames.shape)}")
        _check_pixels("frames", frames)
        if c not in (1, 3):
            raise ValueError(f"frames: expected 1 (grey) or 3 (RGB) channels, got shape {tuple(frames.shape)}")
        soft = self.temperature is not None
        x = _as_float_if_soft(frames.reshape(b * t, c, h, w), soft)
        g = _gray(x, "frames")
        if self.median_ksize > 1:
            g = median_blur(g, self.median_ksize)
        masks = motion_masks(g.reshape(b, t, 1, h, w), self.threshold, self.temperature)
        m = masks.reshape(b * (t - 2), 1, h, w)
        for op in self.morphology:
            m = morphology(m, op, self.morph_ksize, temperature=self.temperature)
        return m.reshape(b, t - 2, 1, h, w)

    def extra_repr(self) -> str:
        return (
            f"threshold={self.threshold}, median_ksize={self.median_ksize}, morph_ksize={self.morph_ksize}, "
            f"morphology={self.morphology}, temperature={self.temperature}"
        )


class TargetSegmenter(nn.Module):
    """The paper's target segmentation: gray -> median -> morphology -> Canny fusion -> threshold -> region.

    ``forward(image)``: ``(B,3,H,W)`` RGB or ``(B,1,H,W)`` grey, uint8 (hard,
    exact OpenCV semantics at every step) or floating in [0,1] (a pixel whose
    grey value is NaN after the median and morphology is never target) -> ``(B,1,H,W)``
    target mask: bool when hard; floating in [0,1] when ``temperature`` is set
    (soft edges, soft threshold, soft morphology; the component choice stays
    hard and gates the soft values). Thresholds are in 8-bit grey levels and
    are scaled by 1/255 for floating images.
    """

    def __init__(self, config: SegmentConfig | None = None, **overrides) -> None:
        super().__init__()
        cfg = SegmentConfig(**{**asdict(config or SegmentConfig()), **overrides})
        self.config = cfg

    def forward(self, image: Tensor) -> Tensor:
        return target_region(image, self.config)

    def extra_repr(self) -> str:
        return repr(self.config)


class ShapeFeatures(nn.Module):
    """The 7 shape features of the target region: ``forward(mask (B,1,H,W)) -> (features (B,7), valid (B,))``."""

    def __init__(self, largest: bool = True) -> None:
        super().__init__()
        self.largest = largest

    def forward(self, mask: Tensor) -> tuple[Tensor, Tensor]:
        props = region_properties(mask, largest=self.largest)
        return props.features(), props.valid

    def extra_repr(self) -> str:
        return f"largest={self.largest}"
