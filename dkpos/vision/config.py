"""Settings of the vision stage (``configs/vision.yaml``); the paper's values are the defaults."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

__all__ = ["MotionConfig", "SegmentConfig", "VisionConfig"]


@dataclass
class MotionConfig:
    """End-effector motion masks (paper, "End-effector motion estimation")."""

    #: binary threshold T on [0,1] grey differences (paper, "Experiments": "The binary threshold T is set to 0.0118")
    threshold: float = 0.0118
    #: median window before differencing (paper, "Image preprocessing": median filtering; size not stated, 3x3)
    median_ksize: int = 3
    #: square structuring element of the clean-up (paper: erosion and dilation; element not stated, 3x3)
    morph_ksize: int = 3
    #: clean-up operations in order (paper: "erosion and the dilation are applied to the binary image to remove
    #: holes": an opening against specks, then a closing against holes)
    morphology: tuple[str, ...] = ("open", "close")
    #: None = hard masks; a temperature gives differentiable masks (our extension)
    temperature: float | None = None

    def __post_init__(self) -> None:
        for op in self.morphology:
            if op not in ("erode", "dilate", "open", "close"):
                raise ValueError(f"morphology: unknown operation {op!r} (erode, dilate, open, close)")


@dataclass
class SegmentConfig:
    """Target region (paper, "Image preprocessing": gray -> median -> morphology -> Canny fusion -> threshold)."""

    median_ksize: int = 3  # paper: median filtering (size not stated)
    morph_ksize: int = 3  # paper: dilation and erosion (element not stated)
    #: grey morphology before edge detection (paper: "mathematical morphology operations"; order not stated)
    morphology: tuple[str, ...] = ("open",)
    #: Canny hysteresis thresholds in 8-bit Sobel units (not stated in the paper; the common 1:3 ratio)
    canny_low: float = 50.0
    canny_high: float = 150.0
    l2_gradient: bool = False
    #: weights of the fusion image = alpha * gray + beta * edges (paper: "weighted fusion"; weights not stated)
    fusion_alpha: float = 0.5
    fusion_beta: float = 0.5
    #: threshold segmentation of the fused image (paper: "threshold segmentation"; the method is not stated)
    threshold: Literal["otsu", "fixed", "adaptive"] = "otsu"
    fixed_threshold: float = 127.0  # 8-bit grey levels, for threshold = "fixed"
    adaptive_block: int = 11  # for threshold = "adaptive"
    adaptive_c: float = 2.0
    #: the target is darker than the background (segment the low side)
    invert: bool = False
    #: keep the largest 8-connected component (the target region)
    largest: bool = True
    temperature: float | None = None


@dataclass
class VisionConfig:
    """All vision settings."""

    motion: MotionConfig = field(default_factory=MotionConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    #: target centroid: "auto" | "bright" | "dark" (paper's TC equation, adaptive threshold T = Otsu in the box)
    centroid_polarity: Literal["auto", "bright", "dark"] = "auto"
