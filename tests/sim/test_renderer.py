"""The renderer: exact geometry against an independent sphere tracer, projections against the
pinhole formula, ground truth against forward kinematics, the sensor path, batching, caching."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.geometry.camera import RAW_INVALID, depth_to_raw, raw_to_depth
from dkpos.kinematics import paper_arm
from dkpos.sim import ArmStyle, Instance, Renderer, SceneBatch, SensorModel, sample_scenes
from dkpos.types import TARGET_CLASSES

from .conftest import scaled_camera


def scene_sdf(scene, link_pts, radii, grip_r, style=None):
    """NumPy signed distance to every surface of ``scene`` (world points (...,3)), built from the
    scene description and the arm's link-frame origins, independently of the renderer."""
    style = style or ArmStyle()
    eye3 = np.eye(3)
    x0, x1, y0, y1 = scene.table_extent
    top, th = scene.table_top, scene.table_thickness
    boxes = [(np.array([(x0 + x1) / 2, (y0 + y1) / 2, top - th / 2]), np.array([(x1 - x0) / 2, (y1 - y0) / 2, th / 2]))]
    leg_h = (top - th) / 2
    for lx, ly in ((x0 + 0.05, y0 + 0.05), (x0 + 0.05, y1 - 0.05), (x1 - 0.05, y0 + 0.05), (x1 - 0.05, y1 - 0.05)):
        boxes.append((np.array([lx, ly, leg_h]), np.array([0.025, 0.025, leg_h])))
    c = np.array(scene.target_centroid)
    sx, sy, sz = scene.target_size
    yaw = scene.target_yaw
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])

    def box(p, center, half, R=eye3):
        q = np.abs((p - center) @ R) - half
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)

    def cyl(p, center, r, hh, R=eye3):
        q = (p - center) @ R
        d = np.stack([np.hypot(q[..., 0], q[..., 1]) - r, np.abs(q[..., 2]) - hh], -1)
        return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(-1), 0)

    def capsule(p, a, b, r):
        ba = b - a
        h = np.clip(((p - a) * ba).sum(-1) / max(ba @ ba, 1e-300), 0, 1)
        return np.linalg.norm(p - a - h[..., None] * ba, axis=-1) - r

    def f(p):
        ds = [p[..., 2], scene.wall_y - p[..., 1], p[..., 0] - scene.wall_x]
        ds += [box(p, bc, bh) for bc, bh in boxes]
        ds.append(cyl(p, np.array([0, 0, style.base_height / 2]), style.base_radius, style.base_height / 2))
        if scene.target_class == "cylinder":
            ds.append(cyl(p, c, sx / 2, sz / 2, Rz))
        elif scene.target_class == "box":
            ds.append(box(p, c, np.array([sx, sy, sz]) / 2, Rz))
        else:
            ds.append(np.linalg.norm(p - c, axis=-1) - sx / 2)
        for i in range(len(link_pts) - 1):
            ds.append(capsule(p, link_pts[i], link_pts[i + 1], radii[i]))
        ds.append(np.linalg.norm(p - link_pts[-1], axis=-1) - grip_r)
        return np.min(np.stack(ds), 0)

    return f


def sphere_trace(f, o, d, t_max=8.0, tol=1e-9, iters=20000):
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.broadcast_to(o, d.shape)
    t = np.zeros(len(d))
    active = np.ones(len(d), bool)
    for _ in range(iters):
        if not active.any():
            break
        dist = f(o[active] + t[active, None] * d[active])
        t[active] += dist
        done = (dist < tol) | (t[active] > t_max)
        idx = np.nonzero(active)[0]
        active[idx[done]] = False
    t[t > t_max] = np.inf
    return t, d


def arm_points(q):
    """Distinct link-frame origins (from dkpos.kinematics) and the EEC, for the paper's arm."""
    arm = paper_arm()
    frames = arm.link_frames(q[None].double())[0, :, :3, 3].numpy()
    eec = arm.forward_kinematics(q[None].double())[0, :3, 3].numpy()
    pts = [frames[0]]
    for p in list(frames[1:]) + [eec]:
        if np.linalg.norm(p - pts[-1]) > 1e-6:
            pts.append(p)
    pts[-1] = eec
    return np.array(pts)


@pytest.mark.parametrize("frame", [0, 72])
def test_depth_equals_sphere_traced_scene(paper_scene, frame, rng):
    cam = scaled_camera(4)
    r = Renderer(camera=cam, sensor=SensorModel.ideal())
    batch = SceneBatch.from_scenes([paper_scene], dtype=torch.float64)
    q = paper_scene.trajectory[frame]
    f = r.render(batch, q[None])
    depth = f.ground_truth["depth"][0, 0].numpy()
    inst = f.ground_truth["instance"][0, 0].numpy()
    # sample pixels: a random half on the arm and target (the moving, thin parts), half anywhere
    special = np.argwhere(np.isin(inst, [Instance.ARM, Instance.GRIPPER, Instance.TARGET]))
    pick = np.concatenate(
        [
            special[rng.choice(len(special), 150, replace=False)],
            np.stack([rng.integers(0, 120, 150), rng.integers(0, 160, 150)], 1),
        ]
    )
    v, u = pick[:, 0], pick[:, 1]
    d_cam = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, dtype=float)], 1)
    T = paper_scene.T_base_cam.numpy()
    d_base = d_cam @ T[:3, :3].T
    o = np.broadcast_to(T[:3, 3], d_base.shape)
    sdf = scene_sdf(paper_scene, arm_points(q), r.style.link_radii, r.style.gripper_radius)
    t, d_unit = sphere_trace(sdf, o, d_base)
    z_ref = t * (d_unit @ T[:3, :3])[:, 2]  # depth = distance along the ray times its z component
    ours = depth[v, u]
    assert np.isfinite(z_ref).all() and np.isfinite(ours).all()
    np.testing.assert_allclose(ours, z_ref, atol=2e-7, rtol=0)


def test_projections_and_ground_truth(paper_scene):
    cam = scaled_camera(4)
    r = Renderer(camera=cam, sensor=SensorModel.ideal())
    batch = SceneBatch.from_scenes([paper_scene], dtype=torch.float64)
    q = paper_scene.trajectory[::24]
    B = q.shape[0]
    big = SceneBatch.from_scenes([paper_scene] * B, dtype=torch.float64)
    f = r.render(big, q)
    gt = f.ground_truth
    fk = paper_arm().forward_kinematics(q)[:, :3, 3]
    torch.testing.assert_close(gt["eec_base"], fk, rtol=0, atol=1e-12)
    # pinhole by hand: K (R^T (p - t))
    T = paper_scene.T_base_cam
    K = torch.tensor([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]], dtype=torch.float64)
    pc = (fk - T[:3, 3]) @ T[:3, :3]
    uvw = pc @ K.T
    torch.testing.assert_close(gt["eec_px"], uvw[:, :2] / uvw[:, 2:], rtol=0, atol=1e-9)
    tc = torch.tensor(paper_scene.target_centroid, dtype=torch.float64)
    uvw = ((tc - T[:3, 3]) @ T[:3, :3]) @ K.T
    torch.testing.assert_close(gt["tc_px"][0], uvw[:2] / uvw[2], rtol=0, atol=1e-9)
    torch.testing.assert_close(gt["tc_base"][0], tc)
    assert gt["target_class"].tolist() == [0] * B
    torch.testing.assert_close(gt["T_base_cam"][0], T)
    # the gripper's pixels sit around the projected EEC (it is a sphere centred there)
    for b in range(B - 1):  # the last frame has the gripper inside the target
        m = gt["instance"][b, 0] == Instance.GRIPPER
        vv, uu = torch.nonzero(m, as_tuple=True)
        assert m.sum() > 3
        c = torch.stack([uu.double().mean(), vv.double().mean()])
        assert float((c - gt["eec_px"][b]).norm()) < 1.5
    del batch


def test_raw_is_the_depth_model_inverse(paper_scene):
    cam = scaled_camera(4)
    batch = SceneBatch.from_scenes([paper_scene], dtype=torch.float64)
    f = Renderer(camera=cam, sensor=SensorModel.ideal()).render(batch, paper_scene.trajectory[:1])
    depth = f.ground_truth["depth"]
    torch.testing.assert_close(f.raw_depth, depth_to_raw(depth, cam.depth), rtol=0, atol=0)
    back = raw_to_depth(f.raw_depth, cam.depth)
    m = cam.depth
    ok = torch.isfinite(back)
    assert float(ok.double().mean()) > 0.95
    step = m.K * m.H / torch.cos(m.H * f.raw_depth[ok].double() + m.L) ** 2
    assert bool(((back[ok] - depth[ok]).abs() <= step).all())


def test_frame_effects_run_on_the_composited_frame(paper_scene):
    """The shadow and the silhouettes see the arm over the static layer: the rendered raw depth equals
    the sensor's frame effects applied to the frame's true depth (the arm shadows the table)."""
    cam = scaled_camera(2)
    sensor = replace(SensorModel.ideal(), projector_shadow=True, edge_effects=True, edge_jitter_px=0.0)
    batch = SceneBatch.from_scenes([paper_scene] * 2)
    f = Renderer(camera=cam, sensor=sensor).render(batch, paper_scene.trajectory[[10, 60]])
    depth = f.ground_truth["depth"]
    z = torch.where(torch.isfinite(depth), depth, torch.full_like(depth, float("inf")))[:, 0]
    raw_c, sigma, ok = sensor.raw_parameters(depth, cam.depth)
    x, ok = sensor.frame_effects(raw_c[:, 0], ok[:, 0], z, cam, torch.Generator().manual_seed(0))
    ref = sensor.to_raw(x, ok, cam.depth)[:, None]
    arm = f.ground_truth["instance"] >= Instance.ARM
    shadow = sensor.shadow_mask(z, cam)[:, None]
    assert int((shadow & ~arm).sum()) > 20  # the arm's shadow on what is behind it
    lost, ref_lost = f.raw_depth == RAW_INVALID, ref == RAW_INVALID
    assert torch.equal(lost & shadow, ref_lost & shadow)
    # the silhouettes' random ring (mixed or lost) differs with the draw; everything else is equal
    same = (f.raw_depth == ref) | (lost & ref_lost)
    assert float(same.double().mean()) > 0.99


def test_sequence_equals_per_frame_renders_and_batches_are_independent(small_camera):
    scenes = sample_scenes(3, seed=5, camera=small_camera, num_frames=4)
    r = Renderer(camera=small_camera, sensor=SensorModel.ideal())
    batch = SceneBatch.from_scenes(scenes)
    seq = r.render_sequence(batch, chunk=3)
    assert seq.rgb.shape == (3, 4, 3, 120, 160) and seq.rgb.dtype == torch.uint8
    assert seq.raw_depth.dtype == torch.int64
    for k in ("q", "eec_base", "eec_px", "tc_base", "tc_px", "target_class", "T_base_cam", "depth", "instance"):
        assert k in seq.ground_truth
    assert seq.ground_truth["depth"].shape == (3, 4, 1, 120, 160)
    for i in range(3):
        single = SceneBatch.from_scenes([scenes[i]])
        for t in (0, 3):
            f = r.render(single, scenes[i].trajectory[t : t + 1])
            assert torch.equal(f.rgb[0], seq.rgb[i, t])
            assert torch.equal(f.raw_depth[0], seq.raw_depth[i, t])
            assert torch.equal(f.ground_truth["instance"][0], seq.ground_truth["instance"][i, t])
    assert seq.ground_truth["target_class"].tolist() == [TARGET_CLASSES.index(s.target_class) for s in scenes]


def test_noise_is_seeded(paper_scene, small_camera):
    r = Renderer(camera=small_camera)
    batch = SceneBatch.from_scenes([paper_scene])
    q = paper_scene.trajectory[:1]
    a = r.render(batch, q, torch.Generator().manual_seed(3))
    b = r.render(batch, q, torch.Generator().manual_seed(3))
    c = r.render(batch, q, torch.Generator().manual_seed(4))
    assert torch.equal(a.rgb, b.rgb) and torch.equal(a.raw_depth, b.raw_depth)
    assert not torch.equal(a.rgb, c.rgb) and not torch.equal(a.raw_depth, c.raw_depth)


def test_static_layer_is_cached(paper_scene, small_camera):
    r = Renderer(camera=small_camera)
    batch = SceneBatch.from_scenes([paper_scene])
    assert r.static_layers(batch) is r.static_layers(batch)
    other = SceneBatch.from_scenes([paper_scene])
    assert r.static_layers(other) is not r.static_layers(batch)


def test_segmentable_colours(paper_scene, small_camera):
    """The target is clearly darker (gray) than everything else; the gripper is orange."""
    f = Renderer(camera=small_camera, sensor=SensorModel.ideal()).render(
        SceneBatch.from_scenes([paper_scene]), paper_scene.trajectory[:1]
    )
    rgb = f.rgb_float()[0]
    gray = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
    inst = f.ground_truth["instance"][0, 0]
    target = gray[inst == Instance.TARGET]
    rest = gray[(inst != Instance.TARGET) & (inst != Instance.NONE)]
    assert float(target.max()) + 0.05 < float(rest.quantile(0.002))
    grip = rgb[:, inst == Instance.GRIPPER].mean(1)
    assert grip[0] > 0.5 and grip[0] > 2 * grip[2]


def test_rgb_offset_shifts_rgb_only(paper_scene, small_camera):
    batch = SceneBatch.from_scenes([paper_scene])
    q = paper_scene.trajectory[:1]
    a = Renderer(camera=small_camera, sensor=SensorModel.ideal()).render(batch, q)
    s = replace(SensorModel.ideal(), rgb_offset=True)
    b = Renderer(camera=small_camera, sensor=s).render(batch, q)
    assert torch.equal(a.raw_depth, b.raw_depth)
    assert not torch.equal(a.rgb, b.rgb)


def test_float64(paper_scene, small_camera):
    batch = SceneBatch.from_scenes([paper_scene], dtype=torch.float64)
    f = Renderer(camera=small_camera).render(batch, paper_scene.trajectory[:1])
    assert f.ground_truth["depth"].dtype == torch.float64 and f.ground_truth["eec_base"].dtype == torch.float64


def test_bad_input(paper_scene, small_camera):
    r = Renderer(camera=small_camera)
    batch = SceneBatch.from_scenes([paper_scene])
    with pytest.raises(ValueError, match="q"):
        r.render(batch, torch.zeros(2, 5))
    with pytest.raises(ValueError, match="q"):
        r.render(batch, torch.zeros(1, 4))
    with pytest.raises(TypeError, match="q"):
        r.render(batch, torch.zeros(1, 5, dtype=torch.int64))
    with pytest.raises(ValueError, match="finite"):
        r.render(batch, torch.full((1, 5), float("nan")))
    with pytest.raises(TypeError, match="batch"):
        r.render([paper_scene], torch.zeros(1, 5))
    with pytest.raises(ValueError, match="T = 0"):
        r.render_sequence(batch, torch.zeros(1, 0, 5))
    with pytest.raises(TypeError, match="camera"):
        Renderer(camera="kinect")


_ARM = paper_arm()
_LIM = _ARM.qlim


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5))
def test_any_joint_configuration_renders_valid_frames(paper_scene, u):
    """Arbitrary joint angles within the limits (the arm may leave the view, cross the table or
    face away): outputs keep their types and ranges, ground truth stays consistent."""
    q = (_LIM[:, 0] + torch.tensor(u, dtype=torch.float64) * (_LIM[:, 1] - _LIM[:, 0]))[None]
    cam = scaled_camera(8)
    f = Renderer(camera=cam).render(SceneBatch.from_scenes([paper_scene]), q, torch.Generator().manual_seed(0))
    raw, depth, inst = f.raw_depth, f.ground_truth["depth"], f.ground_truth["instance"]
    assert int(raw.min()) >= 0 and int(raw.max()) <= RAW_INVALID
    assert int(inst.min()) >= 0 and int(inst.max()) <= max(Instance)
    assert bool((torch.isnan(depth) == (inst == Instance.NONE)).all())
    assert bool((raw[inst == Instance.NONE] == RAW_INVALID).all())
    eec = _ARM.forward_kinematics(q)[0, :3, 3]
    torch.testing.assert_close(f.ground_truth["eec_base"][0].double(), eec, atol=1e-5, rtol=0)
