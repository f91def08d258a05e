"""Configuration of the simulator (``configs/sim.yaml``), with the paper's values as defaults."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from dkpos.config import Count, Length, Range, Rule, check_fields
from dkpos.sim.datasets import ShapeSampleConfig
from dkpos.sim.scene import DEFAULT_CAMERA_EYE, PAPER_TC_PIXEL
from dkpos.sim.sensor import SensorModel

__all__ = ["SceneConfig", "SimConfig"]


@dataclass
class SceneConfig:
    """The default experiment (:func:`dkpos.sim.default_scene`)."""

    # "Positioning experiment": the video has 73 frames.
    num_frames: Count = 73
    # Camera centre in the base frame (m); ours (the paper gives no camera pose).
    camera_eye_m: Annotated[list[float], Range(), Length(3)] = field(default_factory=lambda: list(DEFAULT_CAMERA_EYE))
    # "Target recognition experiment": the TC appears at pixel (507, 306); the camera is aimed so.
    tc_pixel: Annotated[
        list[float],
        Range(ge=0),
        Length(2),
        Rule(lambda p: p[0] <= 639 and p[1] <= 479, "a pixel (u, v) of the 640x480 image"),
    ] = field(default_factory=lambda: list(PAPER_TC_PIXEL))
    # Where the end-effector starts (m, base frame); ours: above the table, beside the target.
    eec_start_m: Annotated[list[float], Range(), Length(3)] = field(default_factory=lambda: [0.25, 0.24, 0.89])

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class SimConfig:
    """Everything ``dkpos render`` and the datasets need."""

    # "Point cloud acquisition": d = K tan(H d_raw + L) - O with the paper's constants ("paper");
    # "magnenat" (unrounded fit) and "burrus" (1/(a raw + b)) are the alternatives.
    depth_model: Literal["paper", "magnenat", "burrus"] = "paper"
    sensor: SensorModel = field(default_factory=SensorModel)
    scene: SceneConfig = field(default_factory=SceneConfig)
    # "Object recognition": 30 cylinders, 10 boxes, 10 spheres, 20 views each.
    shapes: ShapeSampleConfig = field(default_factory=ShapeSampleConfig)
    fps: Annotated[float, Range(gt=0, le=1000)] = 30.0  # Kinect v1 frame rate (Hz)
    # Render at 1/image_scale of 640x480 (same field of view): 1 is the Kinect; 2 or 4 for previews; at most
    # 160 (a 4x3 image).
    image_scale: Annotated[int, Range(ge=1, le=160)] = 1

    def __post_init__(self) -> None:
        check_fields(self)
