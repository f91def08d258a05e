"""Configuration of the simulator (``configs/sim.yaml``), with the paper's values as defaults."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from dkpos.sim.datasets import ShapeSampleConfig
from dkpos.sim.scene import DEFAULT_CAMERA_EYE, PAPER_TC_PIXEL
from dkpos.sim.sensor import SensorModel

__all__ = ["SceneConfig", "SimConfig"]


@dataclass
class SceneConfig:
    """The default experiment (:func:`dkpos.sim.default_scene`)."""

    # "Positioning experiment": the video has 73 frames.
    num_frames: int = 73
    # Camera centre in the base frame (m); ours (the paper gives no camera pose).
    camera_eye_m: list[float] = field(default_factory=lambda: list(DEFAULT_CAMERA_EYE))
    # "Target recognition experiment": the TC appears at pixel (507, 306); the camera is aimed so.
    tc_pixel: list[float] = field(default_factory=lambda: list(PAPER_TC_PIXEL))
    # Where the end-effector starts (m, base frame); ours: above the table, beside the target.
    eec_start_m: list[float] = field(default_factory=lambda: [0.25, 0.24, 0.89])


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
    fps: float = 30.0  # Kinect v1 frame rate
    # Render at 1/image_scale of 640x480 (same field of view): 1 is the Kinect; 2 or 4 for previews.
    image_scale: int = 1
