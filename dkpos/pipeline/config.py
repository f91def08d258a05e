"""Settings of the positioning chain (``configs/pipeline.yaml``): one typed tree for a run.

:class:`PipelineConfig` holds every setting of ``dkpos run``: the Kinect (``camera``), the arm's model
(``arm``), the vision stage, the end-effector observation, the target chain, the particle filter and the
control law. Its defaults are ``configs/pipeline.yaml``, key by key (``tests/test_config.py``), so
``PositioningPipeline()`` in Python, ``dkpos run`` from a checkout and ``dkpos run`` from a wheel run the same
chain. Values from the paper use their names in :mod:`dkpos.paper`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Annotated, Literal

from dkpos.config import NON_EMPTY, RIGID_TRANSFORM, Count, Fraction, NonNegative, Positive, Range, Seed, check_fields
from dkpos.geometry.camera import KinectV1
from dkpos.geometry.tabletop import TabletopConfig
from dkpos.kinematics import ArmConfig
from dkpos.paper import PERMISSIBLE_MM, SOR_NEIGHBOURS, SOR_STD_MUL
from dkpos.pipeline.control import ControlConfig
from dkpos.tracking import ParticleFilterConfig
from dkpos.vision.config import SegmentConfig, VisionConfig

__all__ = ["PipelineConfig", "EndEffectorConfig", "TargetConfig"]


@dataclass
class EndEffectorConfig:
    """How the moving end-effector becomes an observation (ours; the paper gives no values)."""

    observation: Literal["motion_color", "motion"] = "motion_color"
    # the gripper marker's hue, degrees in [0, 360) (the simulator's gripper is orange)
    hue_deg: Annotated[float, Range(ge=0, lt=360)] = 25.0
    hue_tolerance_deg: Annotated[float, Range(gt=0, lt=180)] = 18.0  # half-width of the hue band
    min_saturation: Fraction = 0.55  # HSV saturation and value are in [0, 1]
    min_value: Fraction = 0.45
    # a colour blob counts as moving if motion lies within this many pixels (0: on the blob itself)
    motion_reach_px: Annotated[int, Range(ge=0, le=64)] = 4
    # gripper radius (the simulator's sphere): the visible surface lies about 2r/3 in front of its centre
    radius_m: Annotated[float, Range(gt=0, le=0.5)] = 0.03
    # blob area / expected area below this: occluded, not observed. The known-radius fit is unbiased on a
    # partial cap (an occluder only removes points); the forearm often hides half of the gripper from behind.
    min_visible_fraction: Fraction = 0.4
    min_blob_px: Count = 8
    # Both fit tolerances are at 1 m and grow with the square of the depth, as the Kinect's depth noise and
    # quantisation step do (~1.5 mm and ~3 mm at 1 m, four times that at 2 m).
    fit_inlier_m: Positive = 0.008  # sphere-fit inliers: within this of the surface
    fit_max_rms_m: Positive = 0.004  # a blob whose inliers fit worse than this is not the gripper
    fit_min_inliers: Fraction = 0.8  # share of the blob's points that must be inliers

    def __post_init__(self) -> None:
        check_fields(self)


#: The robot's table seen over a floor that fills more of the view: the support is the highest plane
#: (along the robot's up axis) that holds 5% of the sampled points. The table holds few of them, so the
#: RANSAC draws 500 hypotheses (100 missed the table top in 5-10 of 64 evaluation scenes, 500 in 1 of
#: 64, under two sensor-noise draws; about 1 ms per frame more).
_TARGET_TABLETOP = TabletopConfig(plane_select="highest", min_plane_fraction=0.05, num_iterations=500)


@dataclass
class TargetConfig:
    """Target region clean-up and its point cloud (paper, "Point cloud acquisition" to "TPC data compression").

    The segmentation itself is ``vision.segment`` (gray -> median -> morphology -> Canny fusion ->
    threshold -> largest component -> rim reclaimed, minimum area).
    """

    depth_frames: Count = 5  # frames whose depth is median-combined for the target cloud (static target)
    # drop the region's rim, where depth mixes target and background (0: keep it)
    mask_erode_px: Annotated[int, Range(ge=0, le=32)] = 1
    # paper: m = 25 neighbours (PCL semantics); at most 1000, the kNN search holds k distances per point
    sor_k: Annotated[int, Range(ge=1, le=1000)] = SOR_NEIGHBOURS
    sor_std_mul: NonNegative = SOR_STD_MUL  # paper: n = 4 (standard deviations above the mean distance)
    simplify_cell_m: Annotated[float, Range(gt=0, le=1)] = 0.01  # paper: cube mesh side L (value ours: 1 cm)
    # paper: rate xi (value ours), the share of points kept, in (0, 1] (0 would keep no cloud)
    simplify_keep_ratio: Annotated[float, Range(gt=0, le=1)] = 0.5
    centroid: Literal["class_aware", "surface"] = "class_aware"
    #: which primitive gives the class-aware centroid: the recognised class ("label"), or the one whose fit
    #: explains the cleaned cloud best, the recognised class favoured by ``label_margin`` ("residual")
    primitive: Literal["label", "residual"] = "residual"
    label_margin: Annotated[float, Range(ge=1)] = 1.5  # 1: no favour
    #: estimate the table plane the target stands on and use it as the target's bottom (the lowest rim is
    #: often hidden by the arm or lost at the depth edge); points under it are dropped from the fit
    support_plane: bool = True
    max_fit_offset_m: Positive = 0.06  # a fitted centre farther than this from the surface centroid is rejected
    #: the primitives are fitted to at most this many of the cleaned points, every n-th in raster order (a
    #: near object of 13k points costs the box fit's yaw search 0.1 s; 4096 leave its error far below the
    #: depth noise); null: all
    fit_max_points: Annotated[int, Range(ge=16)] | None = 4096
    #: how the target region is found: "paper" (``vision.segment``, the paper's grey-level chain) or "rgbd"
    #: (colour-agnostic: the support plane of the depth, the clusters standing on it, the most plausible
    #: one; :func:`dkpos.geometry.segment_tabletop` with ``tabletop``)
    segmentation: Literal["paper", "rgbd"] = "paper"
    tabletop: TabletopConfig = field(default_factory=lambda: replace(_TARGET_TABLETOP))
    #: the RGB-D path's recognizer (checkpoint path); null: the one shipped with dkpos
    rgbd_classifier: Annotated[str | None, NON_EMPTY] = None

    def __post_init__(self) -> None:
        check_fields(self)


#: The paper's segmentation chain with our choices for what it leaves open: the target is the dark object
#: (the simulator's targets are saturated and darker than table and wall), a fixed threshold between the
#: two, the Canny edges fused at full weight so object boundaries close the regions, the rim the edges
#: brightened reclaimed, and a region of fewer than 40 pixels not a target.
_TARGET_SEGMENT = SegmentConfig(
    threshold="fixed",
    fixed_threshold=68.0,
    invert=True,
    fusion_alpha=1.0,
    fusion_beta=1.0,
    reclaim_edges=40,
    min_area_px=40,
)


@dataclass
class PipelineConfig:
    """The whole chain (``configs/pipeline.yaml``, whose values these defaults are)."""

    # The Kinect v1 (intrinsics, image size, depth model): dkpos run and dkpos evaluate render their scenes
    # with it and convert its depth with it. A recording (--input) brings its own camera (configs/io.yaml).
    camera: KinectV1 = field(default_factory=KinectV1)
    # The arm's kinematic model (dkpos.kinematics.paper_arm): the simulated robot and the one the IK drives.
    arm: ArmConfig = field(default_factory=ArmConfig)
    # The run's segmentation (_TARGET_SEGMENT), not VisionConfig()'s generic one; the motion masks are the paper's.
    vision: VisionConfig = field(default_factory=lambda: VisionConfig(segment=replace(_TARGET_SEGMENT)))
    end_effector: EndEffectorConfig = field(default_factory=EndEffectorConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    # paper, "End-effector state estimation": M = 100, process noise covariance 10, measurement noise covariance
    # 1 (pixels^2), the state is the EEC position (ParticleFilterConfig's defaults; "position_velocity" adds a
    # constant-velocity state).
    tracking: ParticleFilterConfig = field(default_factory=ParticleFilterConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    # paper, "Positioning experiment": maximum permissible errors 20, 25, 20 mm along x, y, z (each > 0).
    permissible_mm: Annotated[tuple[float, float, float], Range(gt=0)] = PERMISSIBLE_MM
    # Camera pose T_base_cam (row-major 4x4 rigid transform, metres) when the data carries none; None: the data's.
    T_base_cam: Annotated[list[list[float]] | None, Range(), RIGID_TRANSFORM] = None
    classifier: Annotated[str | None, NON_EMPTY] = None  # checkpoint path; None: the model shipped with dkpos
    # What re-aims the control goal: the frame's measured EEC (fresh), or the particle centre (the paper's
    # EEC estimate, which lags a fast-moving arm). The particle centre is the reported EEC either way.
    goal_from: Literal["measurement", "particle_centre"] = "measurement"
    seed: Seed = 0

    def __post_init__(self) -> None:
        check_fields(self)
