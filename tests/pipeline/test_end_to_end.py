"""The differentiable chain (dkpos.pipeline.end_to_end) and its training (dkpos.pipeline.e2e_training)."""

import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.ndimage
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.config import load_config, to_dict
from dkpos.geometry.camera import raw_to_depth
from dkpos.geometry.transforms import skew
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
from dkpos.pipeline.end_to_end import (
    EndToEndConfig,
    EndToEndPositioning,
    camera_error,
    se3_exp,
    soft_component_weights,
    soft_threshold,
    weighted_sphere_fit,
)
from dkpos.pipeline.positioning import PipelineConfig, PositioningPipeline

ROOT = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------- small pieces


def _twist_matrix(xi: np.ndarray) -> np.ndarray:
    v, w = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = skew(torch.from_numpy(w)).numpy()
    M[:3, 3] = v
    return M


@pytest.mark.parametrize("scale", [0.0, 1e-5, 0.3, 2.5])
def test_se3_exp_matches_scipy_expm(rng, scale):
    xi = rng.normal(size=(4, 6)) * scale
    ours = se3_exp(torch.from_numpy(xi)).numpy()
    ref = np.stack([scipy.linalg.expm(_twist_matrix(x)) for x in xi])
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_se3_exp_gradcheck_at_and_away_from_zero():
    for xi in (torch.zeros(2, 6, dtype=torch.float64), torch.randn(2, 6, dtype=torch.float64) * 0.4):
        assert torch.autograd.gradcheck(se3_exp, (xi.requires_grad_(),))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-4, 4), min_size=6, max_size=6))
def test_se3_exp_is_a_rigid_motion(values):
    T = se3_exp(torch.tensor(values, dtype=torch.float64))
    R = T[:3, :3]
    np.testing.assert_allclose((R.T @ R).numpy(), np.eye(3), atol=1e-10)
    assert abs(float(torch.linalg.det(R)) - 1) < 1e-10
    np.testing.assert_array_equal(T[3].numpy(), [0, 0, 0, 1])


def test_se3_exp_rejects_bad_input():
    with pytest.raises(ValueError, match="xi"):
        se3_exp(torch.zeros(5, dtype=torch.float64))
    with pytest.raises(TypeError, match="xi"):
        se3_exp(torch.zeros(6, dtype=torch.int64))


def test_camera_error_closed_form():
    T = torch.eye(4, dtype=torch.float64).expand(3, 4, 4)
    angle = torch.tensor([0.0, 0.1, 1.0], dtype=torch.float64)
    xi = torch.zeros(3, 6, dtype=torch.float64)
    xi[:, 5] = angle
    D = se3_exp(xi)
    D[:, :3, 3] = torch.tensor([0.03, 0.0, 0.04], dtype=torch.float64)
    dt, dr = camera_error(T, D)
    np.testing.assert_allclose(dt.numpy(), [0.05] * 3, atol=1e-12)
    np.testing.assert_allclose(dr.numpy(), angle.numpy(), atol=1e-7)


def test_soft_threshold_tends_to_the_step():
    x = torch.linspace(0, 255, 511, dtype=torch.float64)
    level = torch.tensor(68.3, dtype=torch.float64)
    soft = soft_threshold(x, level, torch.tensor(1e-3, dtype=torch.float64), below=True)
    np.testing.assert_array_equal(soft.numpy() > 0.5, x.numpy() < 68.3)
    far = (x - 68.3).abs() > 0.1
    np.testing.assert_allclose(soft[far].numpy(), (x[far] < 68.3).double().numpy(), atol=1e-12)


def test_soft_threshold_gradcheck():
    x = torch.rand(3, 4, dtype=torch.float64) * 100
    lv = torch.tensor(50.0, dtype=torch.float64, requires_grad=True)
    tau = torch.tensor(7.0, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: soft_threshold(x, a, b, below=True), (lv, tau))


def test_soft_component_weights_tend_to_the_largest_component(rng):
    mask = rng.random((3, 1, 20, 24)) > 0.55
    labels = np.stack([scipy.ndimage.label(m[0], structure=np.ones((3, 3)))[0] for m in mask])[:, None]
    soft = torch.from_numpy(mask.astype(np.float64))
    w = soft_component_weights(torch.from_numpy(labels).long(), soft, temperature=1e-3).numpy()
    for b in range(3):
        areas = np.bincount(labels[b].ravel())[1:]
        best = np.argmax(areas) + 1
        if np.sort(areas)[-2] < areas.max():  # a unique largest component
            np.testing.assert_allclose(w[b], (labels[b] == best).astype(float), atol=1e-9)


def test_soft_component_weights_gradcheck_and_empty():
    labels = torch.tensor([[[[1, 1, 0, 2], [0, 0, 0, 2], [3, 0, 0, 2]]]])
    soft = torch.rand(1, 1, 3, 4, dtype=torch.float64).clamp_min(0.05).requires_grad_()
    assert torch.autograd.gradcheck(lambda s: soft_component_weights(labels, s, 0.5), (soft,))
    empty = soft_component_weights(torch.zeros(2, 1, 3, 4, dtype=torch.long), torch.rand(2, 1, 3, 4), 0.1)
    assert float(empty.abs().sum()) == 0.0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 3.0))
def test_soft_component_weights_are_a_distribution(seed, t):
    g = np.random.default_rng(seed)
    mask = g.random((1, 1, 9, 11)) > 0.5
    labels = scipy.ndimage.label(mask[0, 0], structure=np.ones((3, 3)))[0][None, None]
    soft = torch.from_numpy(g.random((1, 1, 9, 11)) * mask)
    w = soft_component_weights(torch.from_numpy(labels).long(), soft, t)
    per = [float(w[0, 0][torch.from_numpy(labels[0, 0] == k)][0]) for k in range(1, labels.max() + 1)]
    assert all(0 <= p <= 1 for p in per)
    if per:
        assert abs(sum(per) - 1) < 1e-9
    assert float(w[0, 0][torch.from_numpy(labels[0, 0] == 0)].abs().sum()) == 0.0


def test_soft_component_weights_rejects_bad_input():
    with pytest.raises(ValueError, match="labels"):
        soft_component_weights(torch.zeros(3, 4, dtype=torch.long), torch.zeros(3, 4), 0.1)
    with pytest.raises(ValueError, match="temperature"):
        soft_component_weights(torch.zeros(1, 1, 3, 4, dtype=torch.long), torch.zeros(1, 1, 3, 4), 0.0)


def _cap(g, centre, r, n, noise):
    dirs = torch.randn(centre.shape[0], n, 3, generator=g, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    to_cam = -centre / centre.norm(dim=-1, keepdim=True)
    dirs = torch.where(((dirs * to_cam[:, None]).sum(-1) > 0.3)[..., None], dirs, -dirs)  # the visible half
    return centre[:, None] + r * dirs + noise * torch.randn(centre.shape[0], n, 3, generator=g, dtype=torch.float64)


def test_weighted_sphere_fit_recovers_the_centre_and_ignores_zero_weights():
    g = torch.Generator().manual_seed(0)
    centre = torch.tensor([[0.05, -0.02, 1.0], [-0.1, 0.05, 1.4]], dtype=torch.float64)
    pts = _cap(g, centre, 0.03, 400, 0.0005)
    junk = torch.rand(2, 100, 3, generator=g, dtype=torch.float64) + 0.5  # far outliers, weight 0
    allp = torch.cat([pts, junk], 1)
    w = torch.cat([torch.ones(2, 400), torch.zeros(2, 100)], 1).double()
    init = pts.mean(1) + torch.tensor([0, 0, 0.02], dtype=torch.float64)
    c = weighted_sphere_fit(allp, w, 0.03, init, iterations=8)
    np.testing.assert_allclose(c.numpy(), centre.numpy(), atol=1e-3)


def test_weighted_sphere_fit_gradcheck():
    g = torch.Generator().manual_seed(1)
    centre = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    pts = _cap(g, centre, 0.03, 12, 0.001).requires_grad_()
    w = torch.rand(1, 12, generator=g, dtype=torch.float64).add(0.5).requires_grad_()
    init = centre + 0.004

    def f(p, ww):
        return weighted_sphere_fit(p, ww, 0.03, init, iterations=3)

    assert torch.autograd.gradcheck(f, (pts, w))


def test_weighted_sphere_fit_rejects_bad_shapes():
    with pytest.raises(ValueError, match="weights"):
        weighted_sphere_fit(torch.zeros(2, 5, 3), torch.zeros(2, 4), 0.03, torch.zeros(2, 3))


# --------------------------------------------------------------------------- configs


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="target_temperature"):
        EndToEndConfig(target_temperature=0.0)
    with pytest.raises(ValueError, match="resampling"):
        EndToEndConfig(resampling="systematic")
    with pytest.raises(ValueError, match="dh_offset_joints"):
        EndToEndConfig(dh_offset_joints=(0, 7))
    with pytest.raises(ValueError, match="class_offset_init"):
        EndToEndConfig(class_offset_init=(1.0, 1.0))


def test_yaml_mirrors_the_dataclass_defaults():
    cfg = load_config(ExperimentConfig, ROOT / "configs" / "end_to_end.yaml", [])
    assert to_dict(cfg) == to_dict(ExperimentConfig())


def test_miscalibration_has_the_asked_size():
    m = MiscalibrationConfig(translation_m=0.03, rotation_deg=3.0, threshold_factor=1.5)
    D = miscalibration(m)
    dt, dr = camera_error(torch.eye(4, dtype=torch.float64), D)
    # exp of (v, w): |t| = |V v|, and V is a rotation-like near-identity map for a small angle
    assert abs(float(dt) - 0.03) < 0.03 * 0.01
    assert abs(math.degrees(float(dr)) - 3.0) < 1e-9
    base = PipelineConfig()
    bad = miscalibrated_pipeline_config(base, m)
    assert bad.vision.segment.fixed_threshold == pytest.approx(1.5 * base.vision.segment.fixed_threshold)
    assert bad.vision.motion.threshold == pytest.approx(1.5 * base.vision.motion.threshold)
    assert base.vision.segment.fixed_threshold == 68.0  # the original is untouched


# --------------------------------------------------------------------------- the chain on rendered data


@pytest.fixture(scope="module")
def small_data():
    """Two scenes of 5 frames at 320x240 (every 6th frame of the approach)."""
    cam = camera_for(2)
    return SimulatedSequences(2, seed=5, camera=cam, num_frames=5, stride=6, sensor_seed=0)


@pytest.fixture(scope="module")
def pipeline():
    return PositioningPipeline(PipelineConfig())


def _all_learnable():
    return EndToEndConfig(
        learn_motion_threshold=True,
        learn_dh_offsets=True,
        learn_link_lengths=True,
        w_kinematic=1.0,
        class_temperature=0.1,
        num_particles=16,
    )


def test_every_learnable_parameter_gets_a_finite_nonzero_gradient(small_data, pipeline):
    e2e = EndToEndPositioning(pipeline, _all_learnable())
    seq, T_bel = batch_to_sequence(dict(small_data.data), small_data.camera)
    out = e2e(seq, T_base_cam=T_bel @ miscalibration(MiscalibrationConfig()))
    assert bool(out.eec_obs_valid.any()) and bool(out.tc_valid.all())
    terms = e2e.loss(out, seq.ground_truth)
    terms["total"].backward()
    names = []
    for name, p in e2e.named_parameters():
        assert p.requires_grad
        assert p.grad is not None, name
        assert bool(torch.isfinite(p.grad).all()), name
        g = p.grad
        if name.startswith("arm."):  # only the learnable DH entries (the others are frozen by a mask)
            mask = e2e._dh_masks[name.split(".")[1]].bool()
            assert bool((g[~mask] == 0).all()), name
            g = g[mask]
        if name.startswith("classifier."):
            assert float(g.abs().sum()) > 0, name  # a weight matrix: some entries, not necessarily all
        else:
            assert bool((g != 0).all()), (name, g)
        names.append(name)
    expected = {
        "motion_threshold",
        "log_motion_temperature",
        "target_threshold",
        "log_target_temperature",
        "camera_xi",
        "class_offsets",
        "arm.offset",
        "arm.a",
        "arm.d",
        "tracker.log_process_noise_var",
        "tracker.log_measurement_noise_var",
        "tracker.log_velocity_noise_var",
    }
    assert expected <= set(names)
    assert any(n.startswith("classifier.") for n in names)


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


def test_frozen_groups_are_buffers(pipeline):
    cfg = EndToEndConfig(
        learn_motion_temperature=False,
        learn_target_threshold=False,
        learn_target_temperature=False,
        learn_camera=False,
        learn_noise=False,
        learn_classifier=False,
        learn_class_offsets=False,
    )
    e2e = EndToEndPositioning(pipeline, cfg)
    assert [n for n, p in e2e.named_parameters() if p.requires_grad] == []
    assert e2e.parameter_groups() == []


def test_apply_to_writes_the_learned_values(pipeline):
    p = PositioningPipeline(copy.deepcopy(pipeline.cfg), classifier=copy.deepcopy(pipeline.classifier))
    p.cfg.T_base_cam = torch.eye(4).tolist()
    e2e = EndToEndPositioning(p, _all_learnable())
    with torch.no_grad():
        e2e.motion_threshold.fill_(5.1)
        e2e.target_threshold.fill_(61.5)
        e2e.camera_xi.copy_(torch.tensor([0.01, 0, 0, 0, 0, 0.02], dtype=torch.float64))
        e2e.tracker.log_process_noise_var.fill_(math.log(20.0))
        e2e.arm.offset.add_(0.01)
        for q in e2e.classifier.parameters():
            q.mul_(0.5)
    corr = e2e.apply_to(p)
    assert p.cfg.vision.motion.threshold == pytest.approx(5.1 / 255)
    assert p.cfg.vision.segment.fixed_threshold == pytest.approx(61.5)
    assert float(p.tracker.process_noise_var) == pytest.approx(20.0)
    assert p.cfg.tracking.process_noise_var == pytest.approx(20.0)
    np.testing.assert_allclose(p.arm.offset.numpy(), e2e.arm.offset.detach().numpy())
    for a, b in zip(p.classifier.parameters(), e2e.classifier.parameters()):
        torch.testing.assert_close(a, b.detach())
    np.testing.assert_allclose(np.array(p.cfg.T_base_cam), corr.numpy(), atol=1e-12)
    ref = scipy.linalg.expm(_twist_matrix(np.array([0.01, 0, 0, 0, 0, 0.02])))
    np.testing.assert_allclose(corr.numpy(), ref, atol=1e-12)


def test_forward_rejects_bad_input(small_data, pipeline):
    e2e = EndToEndPositioning(pipeline, EndToEndConfig())
    seq, T = batch_to_sequence(dict(small_data.data), small_data.camera)
    with pytest.raises(TypeError, match="seq"):
        e2e(seq.rgb)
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
        learn_class_offsets=False,
        lr_camera=0.01,
        num_particles=16,
    )
    model = EndToEndPositioning(pipeline, cfg)
    module = train_end_to_end(model, dm, TrainingConfig(max_epochs=3), out_dir=tmp_path, progress=False)
    hist = module.history
    assert len(hist) == 3
    assert hist[-1]["observation_mm"] < hist[0]["observation_mm"]
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file()
    assert any((tmp_path / "logs").rglob("metrics.csv"))


def test_cold_soft_path_equals_the_hard_masks(small_data):
    """At vanishing temperatures the soft motion mask and the soft target region are the hard pipeline's."""
    from dkpos.pipeline.perception import motion_mask, preprocess_gray
    from dkpos.vision import TargetSegmenter

    cfg = PipelineConfig()
    # a level between integers: the hard test on uint8 (x > T) and the sigmoid agree exactly there
    cfg.vision = replace(
        cfg.vision,
        motion=replace(cfg.vision.motion, threshold=3.5 / 255),
        segment=replace(cfg.vision.segment, fixed_threshold=68.5),
    )
    p = PositioningPipeline(cfg)
    cold = EndToEndConfig(
        motion_temperature=1e-4,
        target_temperature=1e-4,
        min_temperature=1e-5,
        candidate_margin=0.0,
        selection_temperature=1e-4,
        num_particles=8,
    )
    e2e = EndToEndPositioning(p, cold)
    seq, T = batch_to_sequence(dict(small_data.data), small_data.camera)
    with torch.no_grad():
        out = e2e(seq, T_base_cam=T, keep_intermediates=True)
    B, Tn = seq.rgb.shape[:2]
    gray = preprocess_gray(seq.rgb.flatten(0, 1), 3).unflatten(0, (B, Tn))
    for t in range(1, Tn - 1):
        hard = motion_mask(gray[:, t - 1], gray[:, t], gray[:, t + 1], cfg.vision.motion)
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


def test_the_config_flag_selects_the_soft_path(small_data):
    """``PipelineConfig.differentiable`` makes ``pipeline(seq)`` the soft chain; the hard path is unchanged."""
    from torch.utils.data import default_collate

    from dkpos.pipeline.end_to_end import E2EOutput
    from dkpos.pipeline.positioning import PipelineOutput

    seq, believed = batch_to_sequence(default_collate([small_data[0], small_data[1]]), small_data.camera)
    soft_pipe = PositioningPipeline(PipelineConfig(differentiable=True))
    out = soft_pipe(seq, T_base_cam=believed)
    assert isinstance(out, E2EOutput)
    soft = soft_pipe.end_to_end()
    assert soft is soft_pipe.end_to_end()  # built once and kept
    assert not any(n.startswith("_soft") for n, _ in soft_pipe.named_parameters())  # not the pipeline's state
    terms = soft.loss(out, seq.ground_truth)
    terms["total"].backward()
    assert soft.camera_xi.grad is not None and torch.isfinite(soft.camera_xi.grad).all()
    hard = PositioningPipeline(PipelineConfig())(seq, T_base_cam=believed)
    assert isinstance(hard, PipelineOutput)


def test_pipeline_configs_do_not_share_the_segmentation_settings():
    a, b = PipelineConfig(), PipelineConfig()
    a.vision.segment.fixed_threshold = 99.0
    assert b.vision.segment.fixed_threshold == 68.0
