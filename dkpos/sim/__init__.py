"""dkpos.sim: the embedded default data, a simulated Kinect v1 watching the paper's arm.

- :mod:`~dkpos.sim.primitives`: closed-form ray intersections (plane, sphere, box, cylinder, capsule).
- :mod:`~dkpos.sim.scene`: :class:`Scene`, :class:`SceneBatch`, :func:`default_scene` (the paper's
  experiment), :func:`sample_scenes`, camera placement.
- :mod:`~dkpos.sim.trajectory`: the end-effector approaching the target.
- :mod:`~dkpos.sim.sensor`: the Kinect sensor model (:class:`SensorModel`).
- :mod:`~dkpos.sim.arm`: the arm as drawn (:func:`arm_segments`, radii from the robot; :class:`ArmStyle`).
- :mod:`~dkpos.sim.static_layer`: the scene without the arm, cast once per batch.
- :mod:`~dkpos.sim.renderer`: the batched ray-cast :class:`Renderer`.
- :mod:`~dkpos.sim.datasets`: torch datasets (sequences; the paper's 1000-sample shape protocol).
"""

from dkpos.sim.arm import ArmStyle, arm_segments
from dkpos.sim.datasets import SequenceDataset, ShapeSampleConfig, ShapeSampleDataset, shape_kinds
from dkpos.sim.renderer import RenderedFrame, Renderer, camera_rays, downscaled_camera
from dkpos.sim.scene import (
    DEFAULT_CAMERA_EYE,
    PAPER_TC_PIXEL,
    Instance,
    Scene,
    SceneBatch,
    default_scene,
    place_camera,
    sample_scenes,
)
from dkpos.sim.sensor import SensorModel
from dkpos.sim.trajectory import approach_trajectory, cosine_profile, solve_pose

__all__ = [
    "ArmStyle",
    "DEFAULT_CAMERA_EYE",
    "Instance",
    "PAPER_TC_PIXEL",
    "RenderedFrame",
    "Renderer",
    "Scene",
    "SceneBatch",
    "SensorModel",
    "SequenceDataset",
    "ShapeSampleConfig",
    "ShapeSampleDataset",
    "approach_trajectory",
    "arm_segments",
    "camera_rays",
    "cosine_profile",
    "default_scene",
    "downscaled_camera",
    "place_camera",
    "sample_scenes",
    "shape_kinds",
    "solve_pose",
]
