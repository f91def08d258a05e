"""Probes of configuration validation: every key is checked against its type and range when it loads
(``load_config``) and when a config dataclass is built in Python, and the error names the full dotted key.

The load probes use the dataclass defaults (no YAML file), so they test the declarations themselves; the
shipped files are loaded by ``tests/reliability/test_config_ranges.py``.
"""

from __future__ import annotations

from tests.reliability._probe import register


def _load(cls_path: str, *overrides: str):
    import importlib

    from dkpos.config import load_config

    module, name = cls_path.rsplit(".", 1)
    return load_config(getattr(importlib.import_module(module), name), None, list(overrides))


PIPELINE = "dkpos.pipeline.config.PipelineConfig"
EVALUATION = "dkpos.pipeline.evaluate.EvaluationConfig"
EXPERIMENT = "dkpos.pipeline.e2e_training.ExperimentConfig"
SIM = "dkpos.sim.config.SimConfig"
CLASSIFIER = "dkpos.recognition.config.ClassifierTrainConfig"
RECORDING = "dkpos.io.config.RecordingConfig"
CAMERA = "dkpos.geometry.camera.KinectV1"
ARM = "dkpos.kinematics.robots.ArmConfig"
DISTAL = "dkpos.studies.distal.DistalTrackerConfig"

#: (config, override, the key the error must name); each value is outside the key's domain.
LOAD_CASES = [
    # refused before any work: the reliability probe's examples
    (PIPELINE, "control.max_frames=0", "control.max_frames"),
    (PIPELINE, "control.gain=.nan", "control.gain"),
    (PIPELINE, "target.sor_k=0", "target.sor_k"),
    (PIPELINE, "vision.motion.median_ksize=4", "vision.motion.median_ksize"),
    (PIPELINE, "vision.motion.median_ksize=0", "vision.motion.median_ksize"),
    (PIPELINE, "tracking.process_noise_var=.inf", "tracking.process_noise_var"),
    (PIPELINE, "vision.motion.threshold=-1", "vision.motion.threshold"),
    (PIPELINE, "vision.motion.threshold=0", "vision.motion.threshold"),
    (PIPELINE, "permissible_mm=[.nan,.nan,.nan]", "permissible_mm"),
    (PIPELINE, "T_base_cam=[[1,0],[0,1]]", "T_base_cam"),
    (EVALUATION, "count=0", "count"),
    (EVALUATION, "batch_size=-1", "batch_size"),
    (EVALUATION, "devices=0", "devices"),
    # the rest of each fault class: vision
    (PIPELINE, "vision.motion.threshold=1", "vision.motion.threshold"),
    (PIPELINE, "vision.motion.morph_ksize=2", "vision.motion.morph_ksize"),
    (PIPELINE, "vision.motion.temperature=0", "vision.motion.temperature"),
    (PIPELINE, "vision.motion.morphology=[blur]", "vision.motion.morphology"),
    (PIPELINE, "vision.segment.median_ksize=-3", "vision.segment.median_ksize"),
    (PIPELINE, "vision.segment.morph_ksize=0", "vision.segment.morph_ksize"),
    (PIPELINE, "vision.segment.canny_high=.inf", "vision.segment.canny_high"),
    (PIPELINE, "vision.segment.canny_low=-1", "vision.segment.canny_low"),
    (PIPELINE, "vision.segment.canny_low=151", "vision.segment.canny_low"),
    (PIPELINE, "vision.segment.fixed_threshold=300", "vision.segment.fixed_threshold"),
    (PIPELINE, "vision.segment.adaptive_block=1", "vision.segment.adaptive_block"),
    (PIPELINE, "vision.segment.adaptive_block=12", "vision.segment.adaptive_block"),
    (PIPELINE, "vision.segment.fusion_alpha=.nan", "vision.segment.fusion_alpha"),
    (PIPELINE, "vision.segment.morphology=[erode, blur]", "vision.segment.morphology"),
    # end effector and target
    (PIPELINE, "end_effector.min_saturation=1.5", "end_effector.min_saturation"),
    (PIPELINE, "end_effector.hue_tolerance_deg=0", "end_effector.hue_tolerance_deg"),
    (PIPELINE, "end_effector.radius_m=0", "end_effector.radius_m"),
    (PIPELINE, "end_effector.motion_reach_px=-1", "end_effector.motion_reach_px"),
    (PIPELINE, "end_effector.fit_min_inliers=2", "end_effector.fit_min_inliers"),
    (PIPELINE, "target.depth_frames=0", "target.depth_frames"),
    (PIPELINE, "target.simplify_keep_ratio=0", "target.simplify_keep_ratio"),
    (PIPELINE, "target.simplify_cell_m=.inf", "target.simplify_cell_m"),
    (PIPELINE, "target.sor_std_mul=.nan", "target.sor_std_mul"),
    # the segmentation's rim reclaim and minimum area (moved from target to vision.segment)
    (PIPELINE, "vision.segment.min_area_px=-1", "vision.segment.min_area_px"),
    (PIPELINE, "vision.segment.reclaim_edges=256", "vision.segment.reclaim_edges"),
    (PIPELINE, "vision.segment.reclaim_edges=-1", "vision.segment.reclaim_edges"),
    # keys that moved or went: refused as unknown, not silently dropped
    (PIPELINE, "target.min_area_px=40", "target.min_area_px"),
    (PIPELINE, "target.reclaim_edges=40", "target.reclaim_edges"),
    # tracking
    (PIPELINE, "tracking.num_particles=0", "tracking.num_particles"),
    (PIPELINE, "tracking.measurement_noise_var=0", "tracking.measurement_noise_var"),
    (PIPELINE, "tracking.init_velocity_var=.inf", "tracking.init_velocity_var"),
    (PIPELINE, "tracking.resample_threshold=1.5", "tracking.resample_threshold"),
    (PIPELINE, "tracking.gate=.inf", "tracking.gate"),
    (PIPELINE, "tracking.prior_position=[.nan, 0]", "tracking.prior_position"),
    # control
    (PIPELINE, "control.gain=0", "control.gain"),
    (PIPELINE, "control.max_step_m=-0.1", "control.max_step_m"),
    (PIPELINE, "control.settle_frames=0", "control.settle_frames"),
    (PIPELINE, "control.tolerance_fraction=.inf", "control.tolerance_fraction"),
    (PIPELINE, "control.preferred_pitch_deg=.nan", "control.preferred_pitch_deg"),
    (PIPELINE, "control.ik=newton", "control.ik"),
    # pipeline top level
    (PIPELINE, "permissible_mm=[0, 25, 20]", "permissible_mm"),
    (PIPELINE, "permissible_mm=[20, 25]", "permissible_mm"),
    (PIPELINE, "T_base_cam=[[1,0,0,.nan],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "T_base_cam"),
    (PIPELINE, "T_base_cam=[[0,1,0,0],[1,0,0,0],[0,0,1,0],[0,0,0,1]]", "T_base_cam"),  # a reflection
    (PIPELINE, "seed=-1", "seed"),
    (PIPELINE, "classifier=''", "classifier"),
    # evaluation
    (EVALUATION, "devices=-2", "devices"),
    (EVALUATION, "sensor_seed=-5", "sensor_seed"),
    (EVALUATION, "pipeline.control.max_frames=-1", "pipeline.control.max_frames"),
    # end-to-end experiment
    (EXPERIMENT, "data.num_frames=2", "data.num_frames"),
    (EXPERIMENT, "data.batch_size=0", "data.batch_size"),
    (EXPERIMENT, "data.downscale=0", "data.downscale"),
    (EXPERIMENT, "e2e.lr_camera=.nan", "e2e.lr_camera"),
    (EXPERIMENT, "e2e.w_tc=-1", "e2e.w_tc"),
    (EXPERIMENT, "e2e.num_particles=0", "e2e.num_particles"),
    (EXPERIMENT, "e2e.dh_offset_joints=[0, 7]", "e2e.dh_offset_joints"),
    (EXPERIMENT, "e2e.sphere_iterations=0", "e2e.sphere_iterations"),
    (EXPERIMENT, "e2e.learn_class_offsets=false", "e2e.learn_class_offsets"),  # the per-class offset rule is gone
    (EXPERIMENT, "miscalibration.rotation_deg=.inf", "miscalibration.rotation_deg"),
    (EXPERIMENT, "training.max_epochs=0", "training.max_epochs"),
    (EXPERIMENT, "training.final_lr_fraction=2", "training.final_lr_fraction"),
    (EXPERIMENT, "eval_batch=0", "eval_batch"),
    # simulator
    (SIM, "image_scale=0", "image_scale"),
    (SIM, "fps=0", "fps"),
    (SIM, "scene.num_frames=0", "scene.num_frames"),
    (SIM, "scene.camera_eye_m=[1, 2]", "scene.camera_eye_m"),
    (SIM, "scene.eec_start_m=[.nan, 0, 0]", "scene.eec_start_m"),
    (SIM, "sensor.edge_dropout_prob=1.5", "sensor.edge_dropout_prob"),
    (SIM, "sensor.depth_noise_coeff=.inf", "sensor.depth_noise_coeff"),
    (SIM, "shapes.views=0", "shapes.views"),
    (SIM, "shapes.distance_m=[1.3, 0.9]", "shapes.distance_m"),
    (SIM, "shapes.table_color=[2, 0, 0]", "shapes.table_color"),
    # classifier training
    (CLASSIFIER, "net.sizes=[7, 200000, 3]", "net.sizes"),
    (CLASSIFIER, "net.sizes=[7]", "net.sizes"),
    (CLASSIFIER, "net.transfer=[logsig, purelin]", "net.transfer"),
    (CLASSIFIER, "net.class_values=[0.1, .nan, 1.0]", "net.class_values"),
    (CLASSIFIER, "net.min_score=2", "net.min_score"),
    (CLASSIFIER, "optim.lr=-1", "optim.lr"),
    (CLASSIFIER, "optim.momentum=1.5", "optim.momentum"),
    (CLASSIFIER, "optim.epochs=0", "optim.epochs"),
    (CLASSIFIER, "data.test_fraction=1.5", "data.test_fraction"),
    (CLASSIFIER, "data.kinds_per_class=[30, 10]", "data.kinds_per_class"),
    (CLASSIFIER, "num_threads=0", "num_threads"),
    # recordings and the camera
    (RECORDING, "fps=-1", "fps"),
    (RECORDING, "depth_scale=.inf", "depth_scale"),
    (RECORDING, "num_workers=0", "num_workers"),
    (RECORDING, "max_time_difference=-0.01", "max_time_difference"),
    (RECORDING, "camera={fx: 0}", "camera.fx"),
    (CAMERA, "width=-1", "width"),
    (CAMERA, "depth.min_depth=6", "depth.min_depth"),
    (CAMERA, "depth.K=.nan", "depth.K"),
    (ARM, "arm_length_m=.inf", "arm_length_m"),
    (ARM, "qlim_low_deg=[0, 0, 0, 0]", "qlim_low_deg"),
    (ARM, "qlim_low_deg=[190, 0, -150, -135, -180]", "qlim_low_deg"),
    (ARM, "home_deg=[0, 200, -90, 0, 0]", "home_deg"),
    (DISTAL, "gate=.inf", "gate"),
    (DISTAL, "num_particles=0", "num_particles"),
]

for _cls, _override, _key in LOAD_CASES:
    register("config", f"{_cls.rsplit('.', 1)[1]}: {_override}", names=_key)(lambda c=_cls, o=_override: _load(c, o))


# --------------------------------------------------------------------------- direct construction in Python


@register("config", "ParticleFilterConfig(process_noise_var=inf)", names="process_noise_var")
def _pf_inf():
    from dkpos.tracking import ParticleFilterConfig

    return ParticleFilterConfig(process_noise_var=float("inf"))


@register("config", "ParticleFilterConfig(init_position_var=nan)", names="init_position_var")
def _pf_nan():
    from dkpos.tracking import ParticleFilterConfig

    return ParticleFilterConfig(init_position_var=float("nan"))


@register("config", "ParticleFilterConfig(num_particles=2.5)", names="num_particles")
def _pf_float_count():
    from dkpos.tracking import ParticleFilterConfig

    return ParticleFilterConfig(num_particles=2.5)


@register("config", "MotionConfig(median_ksize=4)", names="median_ksize")
def _motion_even():
    from dkpos.vision.config import MotionConfig

    return MotionConfig(median_ksize=4)


@register("config", "MotionConfig(threshold=0)", names="threshold")
def _motion_zero():
    from dkpos.vision.config import MotionConfig

    return MotionConfig(threshold=0.0)


@register("config", "SegmentConfig(canny_low=200, canny_high=100)", names="canny_low")
def _canny_order():
    from dkpos.vision.config import SegmentConfig

    return SegmentConfig(canny_low=200.0, canny_high=100.0)


@register("config", "ControlConfig(max_frames=0)", names="max_frames")
def _control_frames():
    from dkpos.pipeline.control import ControlConfig

    return ControlConfig(max_frames=0)


@register("config", "ControlConfig(ik='newton')", names="ik")
def _control_ik():
    from dkpos.pipeline.control import ControlConfig

    return ControlConfig(ik="newton")


@register("config", "TargetConfig(sor_k=0)", names="sor_k")
def _target_k():
    from dkpos.pipeline.config import TargetConfig

    return TargetConfig(sor_k=0)


@register("config", "SegmentConfig(min_area_px=-1)", names="min_area_px")
def _segment_area():
    from dkpos.vision.config import SegmentConfig

    return SegmentConfig(min_area_px=-1)


@register("config", "SegmentConfig(reclaim_edges=300)", names="reclaim_edges")
def _segment_reclaim():
    from dkpos.vision.config import SegmentConfig

    return SegmentConfig(reclaim_edges=300)


@register("config", "PipelineConfig(T_base_cam=2x2)", names="T_base_cam")
def _pipeline_pose():
    from dkpos.pipeline.config import PipelineConfig

    return PipelineConfig(T_base_cam=[[1.0, 0.0], [0.0, 1.0]])


@register("config", "PipelineConfig(permissible_mm=(nan, nan, nan))", names="permissible_mm")
def _pipeline_permissible():
    from dkpos.pipeline.config import PipelineConfig

    return PipelineConfig(permissible_mm=(float("nan"),) * 3)


@register("config", "EvaluationConfig(devices=0)", names="devices")
def _evaluation_devices():
    from dkpos.pipeline.evaluate import EvaluationConfig

    return EvaluationConfig(devices=0)


@register("config", "replace(EndEffectorConfig(), radius_m=-1)", names="radius_m")
def _replace_checks():
    from dataclasses import replace

    from dkpos.pipeline.config import EndEffectorConfig

    return replace(EndEffectorConfig(), radius_m=-1.0)


@register("config", "SensorModel(grazing_angle_deg=nan)", names="grazing_angle_deg")
def _sensor_nan():
    from dkpos.sim.sensor import SensorModel

    return SensorModel(grazing_angle_deg=float("nan"))


@register("config", "KinectV1(fx=inf)", names="fx")
def _camera_inf():
    from dkpos.geometry.camera import KinectV1

    return KinectV1(fx=float("inf"))


@register("config", "NetConfig(sizes=[7, 200000, 200000, 3])", names="sizes")
def _net_huge():
    from dkpos.recognition.config import NetConfig

    return NetConfig(sizes=[7, 200000, 200000, 3])


@register("config", "EndToEndConfig(lr_threshold=inf)", names="lr_threshold")
def _e2e_inf():
    from dkpos.pipeline.end_to_end import EndToEndConfig

    return EndToEndConfig(lr_threshold=float("inf"))


@register("config", "ShapeSampleConfig(kinds_per_class=(0, 0, 0))", names="kinds_per_class")
def _shapes_zero():
    from dkpos.sim.datasets import ShapeSampleConfig

    return ShapeSampleConfig(kinds_per_class=(0, 0, 0))


@register("config", "ShapeSampleConfig(kinds_per_class=(30, -1, 10))", names="kinds_per_class")
def _shapes_negative():
    from dkpos.sim.datasets import ShapeSampleConfig

    return ShapeSampleConfig(kinds_per_class=(30, -1, 10))


# --------------------------------------------------------------------------- overrides that are not plain YAML


def _one_line(e: Exception) -> bool:
    return "\n" not in str(e)


@register("config", "override with a python tag", names="seed:")
def _override_tag():
    from dkpos.config import ConfigError

    try:
        _load(PIPELINE, 'seed=!!python/object/apply:os.system ["true"]')
    except ConfigError as e:
        if not _one_line(e):
            raise RuntimeError(f"a multi-line message: {e}") from e
        raise
    return None


@register("config", "override with malformed YAML", names="control.gain:")
def _override_malformed():
    from dkpos.config import ConfigError

    try:
        _load(PIPELINE, "control.gain=[1")
    except ConfigError as e:
        if not _one_line(e):
            raise RuntimeError(f"a multi-line message: {e}") from e
        raise
    return None


@register("config", "override with a YAML alias bomb", names="control.gain:")
def _override_alias():
    return _load(PIPELINE, "control.gain=[&a [1, 1], *a, *a]")


@register("config", "shipped defaults still load", ok=lambda cfgs: len(cfgs) == 9)
def _defaults_load():
    return [_load(c) for c in (PIPELINE, EVALUATION, EXPERIMENT, SIM, CLASSIFIER, RECORDING, CAMERA, ARM, DISTAL)]
