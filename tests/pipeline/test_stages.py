"""The positioning chain's stage modules (dkpos.pipeline.end_effector, .target, .positioning), hard and soft."""

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
import torch

from dkpos.geometry.camera import KinectV1, depth_to_raw, project, raw_to_depth
from dkpos.geometry.transforms import invert, se3_exp, skew, transform_points
from dkpos.pipeline.config import EndEffectorConfig, PipelineConfig
from dkpos.pipeline.end_effector import EndEffectorObservation, EndEffectorStage, MotionStage, check_raw_range
from dkpos.pipeline.positioning import PipelineOutput, PositioningPipeline
from dkpos.pipeline.soft import SoftOutput
from dkpos.pipeline.target import TargetEstimate, TargetStage
from dkpos.tracking import ParticleFilterConfig
from dkpos.vision import MotionConfig, morphology, preprocess_gray, segment_target, three_frame_difference

CAM = KinectV1(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)
ORANGE = torch.tensor([200, 120, 40], dtype=torch.uint8)
R = 0.03


@pytest.fixture(scope="module")
def classifier():
    from dkpos.recognition import load_default_classifier

    return load_default_classifier()


# --------------------------------------------------------------------------- MotionStage


def _gray_frames(seed=0, N=2, H=30, W=40):
    g = torch.Generator().manual_seed(seed)
    base = torch.randint(60, 200, (N, 1, H, W), generator=g, dtype=torch.uint8)
    patch = torch.randint(0, 256, (N, 1, 12, 12), generator=g, dtype=torch.uint8)
    frames = []
    for t in range(3):  # a textured patch moving right by 4 px per frame, and a little sensor noise
        f = base.clone()
        f[..., 8:20, 4 + 4 * t : 16 + 4 * t] = patch
        noise = torch.randint(-3, 4, f.shape, generator=g)
        frames.append((f.to(torch.int16) + noise).clamp(0, 255).to(torch.uint8))
    return frames


def test_motion_stage_hard_is_the_three_frame_difference_and_its_clean_up():
    prev, cur, nxt = _gray_frames()
    for cfg in (MotionConfig(), MotionConfig(threshold=0.05, morphology=("close",), morph_ksize=5)):
        stage = MotionStage(cfg)
        m = stage(prev, cur, nxt)
        ref = three_frame_difference(prev, cur, nxt, threshold=cfg.threshold)
        for op in cfg.morphology:
            ref = morphology(ref, op, cfg.morph_ksize)
        assert m.dtype == torch.bool and torch.equal(m, ref)
        assert bool(m.any())
    assert stage.threshold.dtype == torch.float64 and not stage.threshold.requires_grad
    assert float(stage.threshold) == 0.05


def test_motion_stage_cold_soft_mode_is_the_hard_mask():
    prev, cur, nxt = _gray_frames()
    # a level between integers (3.5 levels): the uint8 test and the sigmoid agree exactly there
    stage = MotionStage(MotionConfig(threshold=3.5 / 255))
    hard = stage(prev, cur, nxt)
    stage.soft = True
    stage.min_temperature = 1e-6
    with torch.no_grad():
        stage.log_temperature.fill_(math.log(1e-4))
    soft = stage(prev, cur, nxt)
    assert soft.is_floating_point()
    np.testing.assert_array_equal((soft > 0.5).numpy(), hard.numpy())
    assert float((soft - hard.float()).abs().max()) < 1e-6


def test_motion_stage_soft_mode_is_differentiable_in_threshold_and_temperature():
    prev, cur, nxt = _gray_frames()
    stage = MotionStage(MotionConfig())
    stage.soft = True
    stage.threshold.requires_grad_(True)
    stage.log_temperature.requires_grad_(True)
    m = stage(prev, cur, nxt)
    assert float(m.min()) >= 0 and float(m.max()) <= 1
    m.sum().backward()
    for p in (stage.threshold, stage.log_temperature):
        assert p.grad is not None and bool(torch.isfinite(p.grad)) and float(p.grad) != 0.0
    assert float(stage.threshold.grad) < 0  # a higher threshold: less motion
    assert float(stage.temperature) == pytest.approx(1.0)  # exp(0), kept above min_temperature


# --------------------------------------------------------------------------- EndEffectorStage on a rendered sphere


def _sphere_frame(centre, N=1, occlude_right=False, arm=True):
    """``(rgb (N,3,H,W) uint8, depth (N,1,H,W) m, motion (N,1,H,W) bool, hit (N,1,H,W) bool)`` of the gripper
    sphere (orange) of radius ``R`` at ``centre (3,)`` before a wall at 1.6 m, the grey arm above it."""
    H, W = CAM.height, CAM.width
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    ray = torch.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, torch.ones_like(u)], -1)
    d = ray / ray.norm(dim=-1, keepdim=True)
    b = (d * centre).sum(-1)
    disc = b * b - (centre @ centre - R * R)
    hit = disc > 0
    t = b - disc.clamp_min(0).sqrt()
    depth = torch.where(hit, (t * d[..., 2]), torch.full_like(u, 1.6))
    if occlude_right:  # a link in front of the right part of the sphere
        uc = float(project(centre, CAM)[0])
        link = u > uc + 1
        depth = torch.where(link & hit, torch.full_like(depth, float(centre[2]) - 0.1), depth)
        hit = hit & ~link
    rgb = torch.full((3, H, W), 128, dtype=torch.uint8)
    rgb[:, hit] = ORANGE[:, None]
    motion = hit.clone()
    if arm:  # the moving grey forearm, above the gripper
        vc = int(float(project(centre, CAM)[1]))
        arm_px = (v < vc - 12) & (v > vc - 40) & ((u - float(project(centre, CAM)[0])).abs() < 6)
        motion |= arm_px
        rgb[:, arm_px] = 90
    rep = (N, 1, 1, 1)
    return (
        rgb[None].repeat(rep),
        depth[None, None].repeat(rep),
        motion[None, None].repeat(rep),
        hit[None, None].repeat(rep),
    )


CENTRE = torch.tensor([0.02, -0.01, 0.9], dtype=torch.float64)


def test_end_effector_stage_fits_the_gripper_sphere():
    rgb, depth, motion, hit = _sphere_frame(CENTRE, N=2)
    stage = EndEffectorStage(EndEffectorConfig())
    obs = stage(motion, rgb, depth, CAM)
    assert isinstance(obs, EndEffectorObservation)
    assert obs.valid.tolist() == [True, True]
    assert float((obs.point - CENTRE).norm(dim=-1).max()) < 1e-4  # exact points: the centre itself
    torch.testing.assert_close(obs.uv, project(obs.point, CAM))
    assert obs.blob.dtype == torch.bool and torch.equal(obs.blob, hit)  # the marker blob the motion touches


def test_end_effector_stage_from_raw_depth_is_the_metric_path():
    rgb, depth, motion, _ = _sphere_frame(CENTRE)
    raw = depth_to_raw(depth, CAM)
    lut = raw_to_depth(torch.arange(2048), CAM).to(torch.float32)
    stage = EndEffectorStage(EndEffectorConfig())
    a = stage(motion, rgb, raw, CAM, depth_lut=lut)
    b = stage(motion, rgb, torch.take(lut, raw), CAM)
    assert bool(a.valid[0])
    for f in ("uv", "valid", "blob", "point"):
        assert torch.equal(getattr(a, f), getattr(b, f)), f
    assert float((a.point[0] - CENTRE).norm()) < 3e-3  # within the raw quantisation at 0.9 m
    with pytest.raises(TypeError, match="depth"):
        stage(motion, rgb, depth, CAM, depth_lut=lut)
    bad = raw.clone()
    bad[0, 0, 60, 80] = 4000  # beside the marker: converted, and refused
    with pytest.raises(ValueError, match="raw_depth"):
        stage(motion, rgb, bad, CAM, depth_lut=lut)


def test_end_effector_stage_refuses_what_is_not_the_gripper():
    stage = EndEffectorStage(EndEffectorConfig())
    rgb, depth, motion, hit = _sphere_frame(CENTRE)
    # no marker in view: not observed, nothing selected
    grey = torch.full_like(rgb, 128)
    obs = stage(motion, grey, depth, CAM)
    assert obs.valid.tolist() == [False] and not bool(obs.blob.any()) and obs.blob.shape == hit.shape
    assert obs.uv.tolist() == [[0.0, 0.0]] and bool(torch.isnan(obs.point).all())
    # the marker does not move (motion elsewhere, beyond the reach)
    still = torch.zeros_like(motion)
    still[..., :10, :10] = True
    assert stage(still, rgb, depth, CAM).valid.tolist() == [False]
    # a flat patch of the marker's colour is not a sphere of the gripper's radius
    flat = torch.full_like(depth, 0.9)
    assert stage(motion, rgb, flat, CAM).valid.tolist() == [False]
    # hidden under the visible fraction: occluded, not observed
    half = EndEffectorStage(EndEffectorConfig(min_visible_fraction=0.9))
    rgb_o, depth_o, motion_o, hit_o = _sphere_frame(CENTRE, occlude_right=True)
    assert 0.4 < float(hit_o.sum()) / float(hit.sum()) < 0.75
    assert half(motion_o, rgb_o, depth_o, CAM).valid.tolist() == [False]
    # ... but a partial cap above the fraction is observed, and its fit is unbiased
    obs = stage(motion_o, rgb_o, depth_o, CAM)
    assert obs.valid.tolist() == [True] and float((obs.point[0] - CENTRE).norm()) < 1e-3


def test_end_effector_stage_plain_motion_observation():
    rgb, depth, motion, _ = _sphere_frame(CENTRE, arm=False)
    stage = EndEffectorStage(EndEffectorConfig(observation="motion"))
    obs = stage(motion, rgb, depth, CAM)
    assert obs.valid.tolist() == [True]
    # the blob's centroid at its mean depth (no cap offset)
    v, u = motion[0, 0].nonzero().double().unbind(-1)
    uv = torch.stack([u.mean(), v.mean()])
    torch.testing.assert_close(obs.uv[0], uv)
    z = depth[0, 0][motion[0, 0]].double().mean()
    torch.testing.assert_close(obs.point[0, 2], z)


def test_end_effector_stage_soft_mode_is_the_weighted_fit():
    rgb, depth, motion, _ = _sphere_frame(CENTRE, N=2)
    stage = EndEffectorStage(EndEffectorConfig())
    hard = stage(motion, rgb, depth, CAM)
    stage.soft = True
    w = motion.to(torch.float32).requires_grad_()
    obs = stage(w, rgb, depth, CAM)
    assert obs.valid.tolist() == [True, True] and obs.blob.is_floating_point()
    # the same marker points, all of weight 1: the hard fit's centre (from another start)
    torch.testing.assert_close(obs.point, hard.point, rtol=0, atol=1e-6)
    torch.testing.assert_close(obs.uv, hard.uv, rtol=0, atol=1e-3)
    obs.point[:, 2].sum().backward()
    assert w.grad is not None and bool(torch.isfinite(w.grad).all()) and float(w.grad.abs().sum()) > 0


def test_soft_motion_observation_is_refused():
    rgb, depth, motion, _ = _sphere_frame(CENTRE)
    s = EndEffectorStage(EndEffectorConfig(observation="motion"))
    s.soft = True
    with pytest.raises(ValueError, match="observation"):
        s(motion.float(), rgb, depth, CAM)


def test_check_raw_range():
    check_raw_range("raw_depth", torch.tensor([0, 2047]))
    check_raw_range("raw_depth", torch.zeros(0, dtype=torch.int64))
    with pytest.raises(
        ValueError, match=r"raw_depth: expected raw 11-bit readings in \[0, 2047\], got values in \[-1, 5\]"
    ):
        check_raw_range("raw_depth", torch.tensor([-1, 5]))
    with pytest.raises(ValueError, match=r"\[0, 1023\]"):
        check_raw_range("raw", torch.tensor([1024]), top=1023)


# --------------------------------------------------------------------------- TargetStage on rendered frames


@pytest.fixture(scope="module")
def rendered():
    """One simulated scene (320x240), its first 5 frames: rgb, metric depth, the camera pose, the truth."""
    from dkpos.pipeline.e2e_training import SimulatedSequences, batch_to_sequence, camera_for

    data = SimulatedSequences(1, seed=5, camera=camera_for(2), num_frames=5, stride=6, sensor_seed=0)
    seq, T = batch_to_sequence(dict(data.data), data.camera)
    lut = raw_to_depth(torch.arange(2048), seq.camera).to(torch.float32)
    depth = torch.take(lut, seq.raw_depth.clamp(0, 2047))[:, :, 0]  # (B,T,H,W)
    return seq, T, depth


def test_target_stage_hard(rendered, classifier):
    seq, T, depth = rendered
    cfg = PipelineConfig()
    stage = TargetStage(cfg.vision, cfg.target, classifier)
    up = invert(T.to(torch.float64))[:, :3, 2]
    est = stage(seq.rgb[:, 0], depth, seq.camera, up_cam=up)
    assert isinstance(est, TargetEstimate) and est.extras == {}
    mask, found, _ = segment_target(seq.rgb[:, 0], cfg.vision.segment)
    assert torch.equal(est.mask, mask) and torch.equal(est.found, found)
    # the stage's decision is the classifier's on the stage's features (its accuracy and its confidence gate are
    # measured on many scenes in tests/recognition; one half-resolution scene need not clear the gate)
    decision = classifier.classify(est.features, est.found)
    assert torch.equal(est.label, decision.label) and torch.equal(est.score, decision.score)
    assert torch.equal(est.recognised, decision.recognised)
    assert est.ok.tolist() == [True] and int(est.label[0]) == int(seq.ground_truth["target_class"][0])
    tc_true = transform_points(invert(T.to(torch.float64)), seq.ground_truth["tc_base"].to(torch.float64))
    assert float((est.centroid.double() - tc_true).norm()) < 0.025
    # the frozen level is the segmentation's threshold: moving it moves the hard region
    with torch.no_grad():
        stage.segmentation.level.fill_(60.0)
    assert stage.segmentation.settings().fixed_threshold == 60.0
    moved = stage(seq.rgb[:, 0], depth, seq.camera, up_cam=up)
    assert torch.equal(moved.mask, segment_target(seq.rgb[:, 0], replace(cfg.vision.segment, fixed_threshold=60.0))[0])
    assert not torch.equal(moved.mask, mask)
    with pytest.raises(ValueError, match="depth"):
        stage(seq.rgb[:, 0], depth[..., :-1], seq.camera)
    with pytest.raises(ValueError, match="rgb"):
        stage(seq.rgb[:, 0, :1], depth, seq.camera)


def test_target_stage_soft_centroid_is_straight_through(rendered, classifier):
    seq, T, depth = rendered
    cfg = PipelineConfig()
    stage = TargetStage(cfg.vision, cfg.target, classifier)
    up = invert(T.to(torch.float64))[:, :3, 2]
    hard = stage(seq.rgb[:, 0], depth, seq.camera, up_cam=up)
    for m in (stage.segmentation, stage.recognition):
        m.soft = True
    stage.segmentation.level.requires_grad_(True)
    stage.segmentation.log_temperature.requires_grad_(True)
    soft = stage(seq.rgb[:, 0], depth, seq.camera, up_cam=up)
    assert stage.soft
    # the value is the hard rule's (the fitted primitive's centre), bit for bit
    assert torch.equal(soft.centroid.detach(), hard.centroid.to(torch.float64))
    assert torch.equal(soft.mask, hard.mask) and torch.equal(soft.label, hard.label)
    assert soft.ok.tolist() == [True]
    assert set(soft.extras) == {"logits", "weights", "soft_surface"}
    assert soft.extras["logits"].shape == (1, 3) and int(soft.extras["logits"].argmax()) == int(hard.label[0])
    # the soft region is close to the hard one, and its surface centroid near the hard surface centroid
    w = soft.extras["weights"][:, 0]
    assert float(((w > 0.5) ^ hard.mask[:, 0]).float().mean()) < 0.01
    assert float((soft.extras["soft_surface"] - hard.surface_centroid.double()).norm()) < 0.01
    # the gradient is the soft surface centroid's
    params = [stage.segmentation.level, stage.segmentation.log_temperature]
    g_c = torch.autograd.grad(soft.centroid.sum(), params, retain_graph=True)
    g_s = torch.autograd.grad(soft.extras["soft_surface"].sum(), params)
    for a, b in zip(g_c, g_s):
        assert torch.equal(a, b) and float(a.abs()) > 0


# --------------------------------------------------------------------------- PositioningPipeline


@pytest.fixture
def pipeline(classifier):
    return PositioningPipeline(PipelineConfig(), classifier=classifier)


def test_pipeline_holds_the_stages(pipeline, classifier):
    p = pipeline
    assert isinstance(p.motion, MotionStage) and isinstance(p.end_effector, EndEffectorStage)
    assert isinstance(p.target, TargetStage)
    assert p.classifier is classifier and p.target.recognition.classifier is classifier
    assert p.motion.cfg is p.cfg.vision.motion and p.end_effector.cfg is p.cfg.end_effector
    assert p.target.segmentation.cfg is p.cfg.vision.segment and p.target.localisation.cfg is p.cfg.target
    assert p.camera_xi.shape == (6,) and p.camera_xi.dtype == torch.float64 and not p.camera_xi.requires_grad
    # every learnable value but the classifier's weights is a frozen parameter until training unfreezes it
    assert [n for n, q in p.named_parameters() if q.requires_grad and "classifier" not in n] == []
    assert not p.soft and not p.motion.soft and not p.end_effector.soft and not p.target.soft


def test_default_camera_pose_is_the_given_pose_exactly(pipeline):
    for dtype in (torch.float64, torch.float32):
        T = se3_exp(torch.randn(3, 6, dtype=torch.float64) * 0.5).to(dtype)
        out = pipeline.camera_pose(T)
        assert torch.equal(out, T) and out.dtype == dtype


def test_camera_pose_applies_the_correction(pipeline):
    T = se3_exp(torch.randn(2, 6, dtype=torch.float64) * 0.5)
    # unfrozen at zero: the identity correction (a differentiable product)
    pipeline.camera_xi.requires_grad_(True)
    out = pipeline.camera_pose(T)
    torch.testing.assert_close(out, T, rtol=0, atol=1e-15)
    assert out.requires_grad
    xi = np.array([0.01, -0.02, 0.005, 0.02, -0.01, 0.03])
    with torch.no_grad():
        pipeline.camera_xi.copy_(torch.from_numpy(xi))
    pipeline.camera_xi.requires_grad_(False)  # frozen again, but not at zero: still applied
    M = np.zeros((4, 4))
    M[:3, :3] = skew(torch.from_numpy(xi[3:])).numpy()
    M[:3, 3] = xi[:3]
    ref = T.numpy() @ scipy.linalg.expm(M)
    np.testing.assert_allclose(pipeline.camera_pose(T).numpy(), ref, atol=1e-12)


def test_set_soft_switches_every_stage_and_restores_the_hard_tracking(pipeline):
    p = pipeline
    hard = p.tracker.cfg
    assert hard is p.cfg.tracking
    soft_tracking = replace(hard, resampling="ot", num_particles=16, learnable_noise=True)
    assert p.set_soft(True, tracking=soft_tracking) is p
    assert p.soft and p.motion.soft and p.end_effector.soft and p.target.segmentation.soft
    assert p.target.recognition.soft and p.target.soft
    assert p.tracker.cfg is soft_tracking
    assert p.set_soft(False) is p
    assert not (p.soft or p.motion.soft or p.end_effector.soft or p.target.soft or p.target.recognition.soft)
    assert p.tracker.cfg is hard and p.tracker.cfg == ParticleFilterConfig(**{**vars(soft_tracking), **vars(hard)})
    p.set_soft(False)  # idempotent
    assert p.tracker.cfg is hard


def test_a_session_runs_the_hard_chain_only(pipeline, rendered):
    seq, T, _ = rendered
    pipeline.set_soft(True)
    with pytest.raises(RuntimeError, match="set_soft"):
        pipeline.start(1, seq.camera, T)
    out = pipeline(seq, T_base_cam=T)
    assert isinstance(out, SoftOutput)
    pipeline.set_soft(False)
    out = pipeline(seq, T_base_cam=T)
    assert isinstance(out, PipelineOutput)
    assert torch.equal(out.extras["T_base_cam"], T.to(torch.float64))  # no correction: the pose given
    assert isinstance(out.target, TargetEstimate) and out.target.ok.tolist() == [True]


def test_the_hard_session_sees_what_the_stages_see(pipeline, rendered):
    """Frame t-1's EEC observation in the session is the end-effector stage on the motion stage's mask."""
    seq, T, depth = rendered
    out = pipeline(seq, T_base_cam=T, keep_intermediates=True)
    gray = preprocess_gray(seq.rgb[0], pipeline.cfg.vision.motion.median_ksize)  # (T,1,H,W)
    masks = out.extras["motion_masks"][0]  # frames 1 .. T-2
    for t in range(1, seq.num_frames - 1):
        m = pipeline.motion(gray[t - 1 : t], gray[t : t + 1], gray[t + 1 : t + 2])
        assert torch.equal(masks[t - 1], m[0])
        obs = pipeline.end_effector(m, seq.rgb[:, t], depth[:, t : t + 1], seq.camera)
        assert bool(out.eec_observed[0, t]) == bool(obs.valid[0])
