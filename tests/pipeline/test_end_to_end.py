"""The end-to-end objective on the pipeline's own stage modules (dkpos.pipeline.end_to_end) and its training
(dkpos.pipeline.e2e_training).

The pieces it is built of are tested where they live: se3_exp and pose_error in tests/geometry/test_se3.py,
the sphere fit in tests/geometry/test_spheres.py, the soft threshold, the soft component choice and the soft
target region in tests/vision/test_target.py, the stages in tests/pipeline/test_stages.py.
"""

import copy
import dataclasses
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import torch

from dkpos.config import load_config, to_dict
from dkpos.geometry.camera import raw_to_depth
from dkpos.geometry.transforms import pose_error, skew, transform_points
from dkpos.pipeline.config import PipelineConfig
from dkpos.pipeline.e2e_training import (
    DataConfig,
    E2EDataModule,
    ExperimentConfig,
    MiscalibrationConfig,
    SimulatedSequences,
    TrainingConfig,
    batch_to_sequence,
    camera_for,
    miscalibrated_pipeline_config,
    miscalibration,
    train_end_to_end,
)
from dkpos.pipeline.end_to_end import EndToEndConfig, EndToEndPositioning
from dkpos.pipeline.positioning import PipelineOutput, PositioningPipeline
from dkpos.pipeline.soft import SoftOutput
from dkpos.tracking import ParticleFilterConfig
from dkpos.vision import TargetSegmenter, morphology, preprocess_gray, three_frame_difference

ROOT = Path(__file__).resolve().parents[2]


def _twist_matrix(xi: np.ndarray) -> np.ndarray:
    v, w = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = skew(torch.from_numpy(w)).numpy()
    M[:3, 3] = v
    return M


# --------------------------------------------------------------------------- configs


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="target_temperature"):
        EndToEndConfig(target_temperature=0.0)
    with pytest.raises(ValueError, match="resampling"):
        EndToEndConfig(resampling="systematic")
    with pytest.raises(ValueError, match="dh_offset_joints"):
        EndToEndConfig(dh_offset_joints=(0, 7))
    with pytest.raises(ValueError, match="sphere_iterations"):
        EndToEndConfig(sphere_iterations=0)
    with pytest.raises(ValueError, match="num_particles"):
        EndToEndConfig(num_particles=0)


def test_the_per_class_offset_rule_is_gone():
    names = {f.name for f in dataclasses.fields(EndToEndConfig)}
    assert not {n for n in names if "class_offset" in n}
    with pytest.raises(TypeError, match="learn_class_offsets"):
        EndToEndConfig(learn_class_offsets=False)


def test_yaml_mirrors_the_dataclass_defaults():
    cfg = load_config(ExperimentConfig, ROOT / "configs" / "end_to_end.yaml", [])
    assert to_dict(cfg) == to_dict(ExperimentConfig())


def test_miscalibration_has_the_asked_size():
    m = MiscalibrationConfig(translation_m=0.03, rotation_deg=3.0, threshold_factor=1.5)
    D = miscalibration(m)
    dt, dr = pose_error(torch.eye(4, dtype=torch.float64), D)
    # exp of (v, w): |t| = |V v|, and V is a rotation-like near-identity map for a small angle
    assert abs(float(dt) - 0.03) < 0.03 * 0.01
    assert abs(math.degrees(float(dr)) - 3.0) < 1e-9
    base = PipelineConfig()
    bad = miscalibrated_pipeline_config(base, m)
    assert bad.vision.segment.fixed_threshold == pytest.approx(1.5 * base.vision.segment.fixed_threshold)
    assert bad.vision.motion.threshold == pytest.approx(1.5 * base.vision.motion.threshold)
    assert base.vision.segment.fixed_threshold == 68.0  # the original is untouched
    # a pipeline built from it starts from the scaled thresholds
    p = PositioningPipeline(bad, classifier=_classifier())
    assert float(p.target.segmentation.level) == pytest.approx(1.5 * 68.0)
    assert float(p.motion.threshold) == pytest.approx(1.5 * base.vision.motion.threshold)


# --------------------------------------------------------------------------- the chain on rendered data


@pytest.fixture(scope="module")
def small_data():
    """Two scenes of 5 frames at 320x240 (every 6th frame of the approach)."""
    cam = camera_for(2)
    return SimulatedSequences(2, seed=5, camera=cam, num_frames=5, stride=6, sensor_seed=0)


_CLASSIFIER = []


def _classifier():
    """The shipped classifier, loaded once; each pipeline gets its own copy (training changes it in place)."""
    if not _CLASSIFIER:
        from dkpos.recognition import load_default_classifier

        _CLASSIFIER.append(load_default_classifier())
    return copy.deepcopy(_CLASSIFIER[0])


def _pipeline(cfg: PipelineConfig | None = None) -> PositioningPipeline:
    return PositioningPipeline(cfg or PipelineConfig(), classifier=_classifier())


@pytest.fixture
def pipeline():
    """A fresh pipeline per test: EndToEndPositioning changes the one it is given (soft mode, unfrozen values)."""
    return _pipeline()


def _all_learnable():
    return EndToEndConfig(
        learn_motion_threshold=True,
        learn_dh_offsets=True,
        learn_link_lengths=True,
        w_kinematic=1.0,
        class_temperature=0.1,
        num_particles=16,
    )


def _ids(params) -> set[int]:
    return {id(q) for q in params}


def test_every_learnable_parameter_gets_a_finite_nonzero_gradient(small_data):
    # a constant-velocity state, so that the velocity noise takes part too
    p = _pipeline(PipelineConfig(tracking=ParticleFilterConfig(motion_model="position_velocity")))
    e2e = EndToEndPositioning(p, _all_learnable())
    seq, T_bel = batch_to_sequence(dict(small_data.data), small_data.camera)
    out = e2e(seq, T_base_cam=T_bel @ miscalibration(MiscalibrationConfig()))
    assert isinstance(out, SoftOutput)
    assert bool(out.eec_obs_valid.any()) and bool(out.tc_valid.all())
    terms = e2e.loss(out, seq.ground_truth)
    terms["total"].backward()
    names = []
    for name, q in e2e.named_parameters():
        assert name.startswith("pipeline."), name  # the objective holds nothing of its own
        name = name.removeprefix("pipeline.")
        assert q.requires_grad, name
        assert q.grad is not None, name
        assert bool(torch.isfinite(q.grad).all()), name
        g = q.grad
        if name.startswith("arm."):  # only the learnable DH entries (the others are frozen by a mask)
            mask = e2e._dh_masks[name.split(".")[1]].bool()
            assert bool((g[~mask] == 0).all()), name
            g = g[mask]
        if ".classifier." in name:
            assert float(g.abs().sum()) > 0, name  # a weight matrix: some entries, not necessarily all
        else:
            assert bool((g != 0).all()), (name, g)
        names.append(name)
    expected = {
        "motion.threshold",
        "motion.log_temperature",
        "target.segmentation.level",
        "target.segmentation.log_temperature",
        "camera_xi",
        "arm.offset",
        "arm.a",
        "arm.d",
        "tracker.log_process_noise_var",
        "tracker.log_measurement_noise_var",
        "tracker.log_velocity_noise_var",
    }
    assert expected <= set(names)
    assert any(n.startswith("target.recognition.classifier.") for n in names)
    # every one of them is the pipeline's own parameter: nothing was copied
    assert e2e.pipeline is p
    assert _ids(e2e.parameters()) == _ids(p.parameters())
    assert p.camera_xi.grad is not None and p.target.segmentation.level.grad is not None
    groups = e2e.parameter_groups()
    assert _ids(q for g in groups for q in g["params"]) == _ids(q for q in p.parameters() if q.requires_grad)
    assert {g["name"] for g in groups} == {
        "motion_threshold", "target_threshold", "temperatures", "camera", "dh", "noise", "classifier",
    }  # fmt: skip


def test_soft_path_matches_the_truth_with_the_true_camera(small_data, pipeline):
    e2e = EndToEndPositioning(pipeline, EndToEndConfig())
    seq, T_true = batch_to_sequence(dict(small_data.data), small_data.camera)
    with torch.no_grad():
        out = e2e(seq, T_base_cam=T_true)
        terms = e2e.loss(out, seq.ground_truth)
    # the gripper fit is the hard pipeline's sphere fit, weighted: a few mm at ~1 m
    assert float(terms["observation_mm"]) < 5.0
    assert float(terms["tc_mm"]) < 25.0
    # a 3 cm / 3 degree camera error shows in every base-frame estimate
    with torch.no_grad():
        bad = e2e.loss(e2e(seq, T_base_cam=T_true @ miscalibration(MiscalibrationConfig())), seq.ground_truth)
    assert float(bad["observation_mm"]) > 20.0


def test_soft_target_centroid_is_the_hard_pipelines(small_data, pipeline):
    """The soft TC's value is the hard chain's fitted-primitive centre (no per-class offset rule)."""
    seq, T_true = batch_to_sequence(dict(small_data.data), small_data.camera)
    hard = pipeline(seq, T_base_cam=T_true)
    e2e = EndToEndPositioning(pipeline, EndToEndConfig())
    with torch.no_grad():
        out = e2e(seq, T_base_cam=T_true)
    assert out.tc_valid.tolist() == hard.target.ok.tolist() == [True, True]
    torch.testing.assert_close(out.tc_cam, hard.target.centroid.to(torch.float64), rtol=0, atol=1e-12)
    torch.testing.assert_close(out.tc_base, hard.tc_base, rtol=0, atol=1e-12)
    assert out.class_logits.argmax(-1).tolist() == hard.target_label.tolist()


def test_frozen_groups_stay_frozen(pipeline):
    cfg = EndToEndConfig(
        learn_motion_temperature=False,
        learn_target_threshold=False,
        learn_target_temperature=False,
        learn_camera=False,
        learn_noise=False,
        learn_classifier=False,
    )
    e2e = EndToEndPositioning(pipeline, cfg)
    assert [n for n, q in e2e.named_parameters() if q.requires_grad] == []
    assert e2e.parameter_groups() == []
    assert e2e.pipeline is pipeline and pipeline.soft


def test_training_changes_the_pipelines_own_parameters(small_data, pipeline):
    """An optimiser step moves the pipeline's camera correction, and the hard pipeline then uses it."""
    seq, T_bel = batch_to_sequence(dict(small_data.data), small_data.camera)
    T_bel = T_bel @ miscalibration(MiscalibrationConfig())
    before_hard = pipeline(seq, T_base_cam=T_bel)
    cfg = EndToEndConfig(
        learn_motion_temperature=False,
        learn_target_temperature=False,
        learn_noise=False,
        learn_classifier=False,
        num_particles=16,
    )
    e2e = EndToEndPositioning(pipeline, cfg)
    assert e2e.pipeline is pipeline
    assert not hasattr(e2e, "apply_to")  # nothing to write back: the objective holds no copy
    assert _ids(e2e.modules()) == _ids(pipeline.modules()) | {id(e2e)}
    assert _ids(e2e.parameters()) == _ids(pipeline.parameters())
    level0 = float(pipeline.target.segmentation.level)
    opt = torch.optim.Adam(e2e.parameter_groups())
    terms = e2e.loss(e2e(seq, T_base_cam=T_bel), seq.ground_truth)
    terms["total"].backward()
    opt.step()
    xi = pipeline.camera_xi.detach().clone()
    assert bool((xi != 0).any())
    assert float(pipeline.target.segmentation.level) != level0  # the threshold group moved too
    # the objective reports the pipeline's values
    lv = e2e.learned_values()
    assert lv["camera_xi"] == xi.tolist() and lv["target_threshold"] == float(pipeline.target.segmentation.level)
    ref = scipy.linalg.expm(_twist_matrix(xi.numpy()))
    np.testing.assert_allclose(e2e.camera_correction().detach().numpy(), ref, atol=1e-12)
    # back in hard mode: the same modules, the learned correction applied
    pipeline.set_soft(False)
    T_used = pipeline.camera_pose(T_bel)
    assert not torch.equal(T_used, T_bel)
    np.testing.assert_allclose(T_used.detach().numpy(), T_bel.numpy() @ ref, atol=1e-12)
    torch.testing.assert_close(e2e.corrected_camera(T_bel), T_used.detach())
    assert pipeline.target.segmentation.settings().fixed_threshold == float(pipeline.target.segmentation.level)
    after_hard = pipeline(seq, T_base_cam=T_bel)
    assert isinstance(after_hard, PipelineOutput)
    np.testing.assert_allclose(after_hard.extras["T_base_cam"].numpy(), T_bel.numpy() @ ref, atol=1e-12)
    assert not torch.equal(after_hard.extras["T_base_cam"], before_hard.extras["T_base_cam"])
    # the hard path lifts its camera-frame TC to the base frame through the corrected pose
    T_ref = torch.from_numpy(T_bel.numpy() @ ref)
    tc_cam = after_hard.target.centroid.to(torch.float64)
    torch.testing.assert_close(after_hard.tc_base, transform_points(T_ref, tc_cam), rtol=0, atol=1e-9)
    assert not torch.allclose(after_hard.tc_base, before_hard.tc_base)


def test_forward_rejects_what_is_not_a_sequence(small_data, pipeline):
    e2e = EndToEndPositioning(pipeline, EndToEndConfig())
    seq, _ = batch_to_sequence(dict(small_data.data), small_data.camera)
    with pytest.raises(TypeError, match="seq"):
        e2e(seq.rgb)


def test_forward_rejects_bad_input(small_data, pipeline):
    e2e = EndToEndPositioning(pipeline, EndToEndConfig())
    seq, T = batch_to_sequence(dict(small_data.data), small_data.camera)
    with pytest.raises(ValueError, match="T_base_cam"):
        e2e(seq, T_base_cam=T[:1])
    short = type(seq)(rgb=seq.rgb[:, :2], raw_depth=seq.raw_depth[:, :2], camera=seq.camera)
    with pytest.raises(ValueError, match="at least 3 frames"):
        e2e(short, T_base_cam=T)
    with pytest.raises(ValueError, match="q"):
        e2e(seq, T_base_cam=T, q=torch.zeros(2, 5, 4, dtype=torch.float64))
    cfg = PipelineConfig()
    cfg.vision = replace(cfg.vision, segment=replace(cfg.vision.segment, threshold="otsu"))
    otsu = PositioningPipeline(cfg, classifier=pipeline.classifier)
    with pytest.raises(ValueError, match="fixed"):
        EndToEndPositioning(otsu, EndToEndConfig())
    assert not otsu.soft  # refused before it changed anything


def test_lightning_training_moves_the_camera_towards_the_truth(tmp_path, pipeline, small_data):
    """A few steps of the Lightning loop on the camera alone reduce the base-frame EEC error."""
    D = miscalibration(MiscalibrationConfig())
    data = DataConfig(train_scenes=2, val_scenes=0, num_frames=5, stride=6, batch_size=2)
    dm = E2EDataModule(data, camera_error=D)
    dm.train_set = copy.copy(small_data)
    dm.train_set.data = dict(small_data.data, T_believed=small_data.data["T_base_cam"] @ D)
    cfg = EndToEndConfig(
        learn_motion_temperature=False,
        learn_target_threshold=False,
        learn_target_temperature=False,
        learn_noise=False,
        learn_classifier=False,
        lr_camera=0.01,
        num_particles=16,
    )
    model = EndToEndPositioning(pipeline, cfg)
    module = train_end_to_end(model, dm, TrainingConfig(max_epochs=3), out_dir=tmp_path, progress=False)
    hist = module.history
    assert len(hist) == 3
    assert hist[-1]["observation_mm"] < hist[0]["observation_mm"]
    assert hist[-1]["camera_error_mm"] < hist[0]["camera_error_mm"]
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file()
    assert any((tmp_path / "logs").rglob("metrics.csv"))
    # what was learned is the pipeline's: its hard mode now corrects the believed pose
    assert module.model.pipeline is pipeline
    assert bool((pipeline.camera_xi.detach() != 0).any())
    T_bel = dm.train_set.data["T_believed"]
    pipeline.set_soft(False)
    dt0, _ = pose_error(T_bel, small_data.data["T_base_cam"])
    dt1, _ = pose_error(pipeline.camera_pose(T_bel).detach(), small_data.data["T_base_cam"])
    assert float(dt1.mean()) < float(dt0.mean())


def test_cold_soft_path_equals_the_hard_masks(small_data):
    """At vanishing temperatures the soft motion mask and the soft target region are the hard pipeline's."""
    cfg = PipelineConfig()
    # a level between integers: the hard test on uint8 (x > T) and the sigmoid agree exactly there
    cfg.vision = replace(
        cfg.vision,
        motion=replace(cfg.vision.motion, threshold=3.5 / 255),
        segment=replace(cfg.vision.segment, fixed_threshold=68.5),
    )
    p = _pipeline(cfg)
    cold = EndToEndConfig(
        motion_temperature=1e-4,
        target_temperature=1e-4,
        min_temperature=1e-5,
        candidate_margin=0.0,
        selection_temperature=1e-4,
        selection_temperature_start=None,
        num_particles=8,
    )
    e2e = EndToEndPositioning(p, cold)
    seq, T = batch_to_sequence(dict(small_data.data), small_data.camera)
    with torch.no_grad():
        out = e2e(seq, T_base_cam=T)
    B, Tn = seq.rgb.shape[:2]
    gray = preprocess_gray(seq.rgb.flatten(0, 1), 3).unflatten(0, (B, Tn))
    mc = cfg.vision.motion
    for t in range(1, Tn - 1):
        hard = three_frame_difference(gray[:, t - 1], gray[:, t], gray[:, t + 1], threshold=mc.threshold)
        for op in mc.morphology:
            hard = morphology(hard, op, mc.morph_ksize)
        assert bool(hard.any())
        soft = out.extras["motion"][:, t - 1]
        np.testing.assert_array_equal(soft.numpy() > 0.5, hard.numpy())
        assert float(((soft - hard.float()).abs()).max()) < 1e-6
    region = TargetSegmenter(cfg.vision.segment)(seq.rgb[:, 0])[:, 0]
    depth = raw_to_depth(seq.raw_depth[:, : cfg.target.depth_frames, 0], small_data.camera)
    expected = region & torch.isfinite(torch.nanmedian(depth, dim=1).values)
    w = out.extras["target_weights"][:, 0]
    assert bool(expected.any())
    np.testing.assert_array_equal((w > 0.5).numpy(), expected.numpy())
    assert float((w - expected.double()).abs().max()) < 1e-6


def test_command_line_config_and_bad_keys(capsys):
    import argparse

    from dkpos.pipeline import commands_train

    cfg = commands_train.load_experiment_config(None, ["training.max_epochs=3"], quick=True)
    assert cfg.training.max_epochs == 3 and cfg.data.train_scenes == 4 and cfg.eval_scenes == 3
    parser = argparse.ArgumentParser()
    commands_train.add_arguments(parser)
    args = parser.parse_args(["--quick", "e2e.no_such_key=1"])
    assert commands_train.main(args) == 2
    assert "no_such_key" in capsys.readouterr().err


def test_format_report_lists_the_three_pipelines():
    from dkpos.pipeline.commands_train import format_report

    row = {"eec_open_loop_mm": 1.0, "tc_open_loop_mm": 2.0, "final_error_mm": 3.0, "success_rate": 1.0}
    s = {
        "well_calibrated": row,
        "miscalibrated": dict(row, final_error_mm=30.0),
        "trained": dict(row, final_error_mm=3.2),
        "learned": {"target_threshold": 70.0, "motion_threshold": 0.0177},
        "true_values": {"target_threshold": 68.0, "motion_threshold": 0.0118},
        "ratio_final_error": 3.2 / 3.0,
        "camera_error_before": {"translation_mm": 30.0, "rotation_deg": 3.0},
        "camera_error_after": {"translation_mm": 5.0, "rotation_deg": 0.5},
        "train_seconds": 100.0,
    }
    text = format_report(s)
    for name in ("well-calibrated", "mis-calibrated", "after training"):
        assert name in text
    assert "30.0" in text and "1.07" in text


def test_soft_mode_is_selected_by_set_soft(small_data):
    """``set_soft(True)`` makes ``pipeline(seq)`` the soft chain; ``set_soft(False)`` gives the hard path back."""
    from torch.utils.data import default_collate

    seq, believed = batch_to_sequence(default_collate([small_data[0], small_data[1]]), small_data.camera)
    p = _pipeline()
    soft = EndToEndPositioning(p, EndToEndConfig(num_particles=16))
    assert p.soft and p.tracker.cfg.resampling == "ot" and p.tracker.cfg.num_particles == 16
    out = p(seq, T_base_cam=believed)
    assert isinstance(out, SoftOutput)
    terms = soft.loss(out, seq.ground_truth)
    terms["total"].backward()
    assert p.camera_xi.grad is not None and torch.isfinite(p.camera_xi.grad).all()
    hard = p.set_soft(False)(seq, T_base_cam=believed)
    assert isinstance(hard, PipelineOutput)
    assert p.tracker.cfg is p.cfg.tracking  # the hard tracking settings are back
    assert isinstance(_pipeline()(seq, T_base_cam=believed), PipelineOutput)  # a new pipeline is hard
    # the objective switches its pipeline back to soft mode, with its own (differentiable) tracking settings
    out = soft(seq, T_base_cam=believed)
    assert isinstance(out, SoftOutput) and p.soft
    assert (p.tracker.cfg.resampling, p.tracker.cfg.num_particles) == ("ot", 16)


def test_pipeline_configs_do_not_share_the_segmentation_settings():
    a, b = PipelineConfig(), PipelineConfig()
    a.vision.segment.fixed_threshold = 99.0
    assert b.vision.segment.fixed_threshold == 68.0
