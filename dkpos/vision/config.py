"""Settings of the vision stage; the paper's values are the defaults.

These are the stage's own, generic defaults (an Otsu threshold, fusion weights 0.5/0.5, the bright side), which
:class:`~dkpos.vision.TargetSegmenter` and the vision tests use. The positioning run segments its target with
the ``vision`` section of ``configs/pipeline.yaml``, which is ``PipelineConfig().vision``
(:class:`dkpos.pipeline.config.PipelineConfig`: a fixed threshold on the dark side, full-weight edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from dkpos.config import NonNegative, OddKernel, Positive, Range, check_fields, check_rule
from dkpos.paper import MOTION_THRESHOLD

__all__ = ["MotionConfig", "SegmentConfig", "VisionConfig"]


@dataclass
class MotionConfig:
    """End-effector motion masks (paper, "End-effector motion estimation")."""

    #: binary threshold T on [0,1] grey differences (paper, "Experiments": "The binary threshold T is set to 0.0118");
    #: in (0,1): at 0 every noise flicker is motion, at 1 nothing is
    threshold: Annotated[float, Range(gt=0, lt=1)] = MOTION_THRESHOLD
    #: median window before differencing (paper, "Image preprocessing": median filtering; size not stated, 3x3);
    #: odd, 1 = no median
    median_ksize: OddKernel = 3
    #: square structuring element of the clean-up (paper: erosion and dilation; element not stated, 3x3); odd, 1 = none
    morph_ksize: OddKernel = 3
    #: clean-up operations in order (paper: "erosion and the dilation are applied to the binary image to remove
    #: holes": an opening against specks, then a closing against holes)
    morphology: tuple[Literal["erode", "dilate", "open", "close"], ...] = ("open", "close")
    #: None = hard masks; a temperature gives differentiable masks (our extension), [0,1] grey units
    temperature: Positive | None = None

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class SegmentConfig:
    """Target region (paper, "Image preprocessing": gray -> median -> morphology -> Canny fusion -> threshold)."""

    median_ksize: OddKernel = 3  # paper: median filtering (size not stated); odd, 1 = no median
    morph_ksize: OddKernel = 3  # paper: dilation and erosion (element not stated); odd, 1 = none
    #: grey morphology before edge detection (paper: "mathematical morphology operations"; order not stated)
    morphology: tuple[Literal["erode", "dilate", "open", "close"], ...] = ("open",)
    #: Canny hysteresis thresholds in 8-bit Sobel units (not stated in the paper; the common 1:3 ratio);
    #: the L1 magnitude of 8-bit images is at most 2040, and low <= high
    canny_low: Annotated[float, Range(ge=0, le=2040)] = 50.0
    canny_high: Annotated[float, Range(ge=0, le=2040)] = 150.0
    l2_gradient: bool = False
    #: weights of the fusion image = alpha * gray + beta * edges (paper: "weighted fusion"; weights not stated);
    #: >= 0, not both 0
    fusion_alpha: NonNegative = 0.5
    fusion_beta: NonNegative = 0.5
    #: threshold segmentation of the fused image (paper: "threshold segmentation"; the method is not stated)
    threshold: Literal["otsu", "fixed", "adaptive"] = "otsu"
    fixed_threshold: Annotated[float, Range(gt=0, lt=255)] = 127.0  # 8-bit grey levels, for threshold = "fixed"
    adaptive_block: Annotated[int, Range(ge=3, le=255, odd=True)] = 11  # odd window side, for "adaptive"
    adaptive_c: Annotated[float, Range(ge=-255, le=255)] = 2.0  # grey levels below the local mean
    #: the target is darker than the background (segment the low side)
    invert: bool = False
    #: keep the largest 8-connected component (the target region)
    largest: bool = True
    #: grey levels: pixels next to the region and within this of a fixed threshold rejoin it (0: none; the fused
    #: edges brighten the region's rim past the threshold)
    reclaim_edges: Annotated[int, Range(ge=0, le=255)] = 0
    min_area_px: Annotated[int, Range(ge=0)] = 0  # a smaller region is "target not found"
    temperature: Positive | None = None  # None = hard; else the width of the soft steps (the image's units)

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, self.canny_low <= self.canny_high, ("canny_low", "canny_high"), "canny_low <= canny_high")
        check_rule(self, self.fusion_alpha + self.fusion_beta > 0, ("fusion_alpha", "fusion_beta"), "a non-zero weight")


@dataclass
class VisionConfig:
    """All vision settings (generic defaults; the run's are ``PipelineConfig().vision``, see the module)."""

    motion: MotionConfig = field(default_factory=MotionConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    #: target centroid: "auto" | "bright" | "dark" (paper's TC equation, adaptive threshold T = Otsu in the box)
    centroid_polarity: Literal["auto", "bright", "dark"] = "auto"

    def __post_init__(self) -> None:
        check_fields(self)
