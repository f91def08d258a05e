"""Scenes: the paper's default experiment, camera placement, random scenes, batching."""

import math

import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dkpos.geometry.camera import KinectV1
from dkpos.kinematics import paper_arm
from dkpos.sim import PAPER_TC_PIXEL, Scene, SceneBatch, place_camera, sample_scenes
from dkpos.sim.scene import arm_table_clearance, dark_saturated_color
from dkpos.types import TARGET_CLASSES


def pinhole(T_base_cam, p, cam=None):
    """Pixel of base-frame point p by hand: K R^T (p - t)."""
    cam = cam or KinectV1()
    pc = (p - T_base_cam[:3, 3]) @ T_base_cam[:3, :3]
    return torch.stack([cam.fx * pc[0] / pc[2] + cam.cx, cam.fy * pc[1] / pc[2] + cam.cy])


def test_paper_scene_matches_the_paper(paper_scene):
    s = paper_scene
    assert s.target_class == "cylinder"
    assert [round(v * 1000, 1) for v in s.target_centroid] == [214.2, -3.9, 825.0]
    T = s.T_base_cam
    uv = pinhole(T, torch.tensor(s.target_centroid, dtype=torch.float64))
    torch.testing.assert_close(uv, torch.tensor(PAPER_TC_PIXEL, dtype=torch.float64), atol=1e-9, rtol=0)
    rng = float((T[:3, 3] - torch.tensor(s.target_centroid, dtype=torch.float64)).norm())
    assert 0.8 < rng < 1.5  # the Kinect about a metre from the target
    assert s.trajectory.shape == (73, 5)
    assert s.table_top == pytest.approx(0.76)


def test_paper_trajectory_approaches_and_stops_at_the_target(paper_scene):
    arm = paper_arm()
    q = paper_scene.trajectory
    eec = arm.forward_kinematics(q)[:, :3, 3]
    tc = torch.tensor(paper_scene.target_centroid, dtype=torch.float64)
    dist = (eec - tc).norm(dim=1)
    assert float(dist[-1]) < 1e-4
    assert bool((dist[1:] <= dist[:-1] + 1e-9).all())  # monotone approach
    torch.testing.assert_close(eec[0], torch.tensor(paper_scene.eec_start, dtype=torch.float64), atol=1e-4, rtol=0)
    assert bool(arm.within_limits(q).all())
    # the joint path is smooth (no IK branch jumps)
    assert float((q[1:] - q[:-1]).abs().max()) < 0.05
    clear = arm_table_clearance(
        arm,
        q[None],
        torch.tensor([paper_scene.table_extent], dtype=torch.float64),
        torch.tensor([paper_scene.table_top], dtype=torch.float64),
        torch.tensor([paper_scene.table_thickness], dtype=torch.float64),
    )
    assert float(clear) > 0


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-1.0, 1.0),
    st.floats(-1.5, -0.5),
    st.floats(1.0, 2.0),
    st.floats(100, 600),
    st.floats(50, 430),
)
def test_place_camera_puts_the_point_at_the_pixel(ex, ey, ez, u, v):
    eye = torch.tensor([ex, ey, ez], dtype=torch.float64)
    point = torch.tensor([0.2, 0.0, 0.8], dtype=torch.float64)
    # Closed form: a pixel ray (a, b, 1) of a camera without roll, tilted t below the horizon, points
    # (b cos t + sin t) / n below it; over t in (-90, 90) deg that reaches sqrt(1 + b^2) / n for rows
    # below the centre (b >= 0) and approaches 1 / n (t -> 90) for rows above it.
    cam = KinectV1()
    a, b = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy
    n = math.sqrt(1 + a * a + b * b)
    w = (point - eye) / (point - eye).norm()
    steepest = math.sqrt(1 + b * b) / n if b >= 0 else 1 / n
    assume(abs(-float(w[2]) - steepest) > 1e-6)
    if -float(w[2]) > steepest:
        with pytest.raises(ValueError, match="pixel"):
            place_camera(eye, point, torch.tensor([u, v], dtype=torch.float64))
        return
    T = place_camera(eye, point, torch.tensor([u, v], dtype=torch.float64))
    R = T[:3, :3]
    torch.testing.assert_close(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-12, rtol=0)
    assert float(torch.det(R)) == pytest.approx(1.0)
    assert abs(float(R[2, 0])) < 1e-12  # image x stays horizontal (no roll)
    assert float(R[2, 1]) < 0  # image y points down in the world
    torch.testing.assert_close(pinhole(T, point), torch.tensor([u, v], dtype=torch.float64), atol=1e-7, rtol=0)
    torch.testing.assert_close(T[:3, 3], eye)


def test_place_camera_impossible():
    with pytest.raises(ValueError, match="pixel"):
        # straight below the camera, but asked to appear at the top of the image
        place_camera(torch.tensor([0.0, 0.0, 2.0]), torch.tensor([0.0, 0.0, 0.0]), torch.tensor([320.0, -5000.0]))


def test_sample_scenes_reproducible_and_valid():
    a = sample_scenes(6, seed=3, num_frames=8)
    b = sample_scenes(6, seed=3, num_frames=8)
    c = sample_scenes(6, seed=4, num_frames=8)
    arm = paper_arm()
    for s, t in zip(a, b):
        assert s.target_class == t.target_class and s.target_centroid == t.target_centroid
        assert torch.equal(s.trajectory, t.trajectory) and torch.equal(s.T_base_cam, t.T_base_cam)
    assert [s.target_centroid for s in a] != [s.target_centroid for s in c]
    batch = SceneBatch.from_scenes(a, dtype=torch.float64)
    uv = batch.tc_pixels()
    assert bool(((uv[:, 0] > 0) & (uv[:, 0] < 640) & (uv[:, 1] > 0) & (uv[:, 1] < 480)).all())
    for s in a:
        assert s.target_class in TARGET_CLASSES
        eec = arm.forward_kinematics(s.trajectory[-1:])[0, :3, 3]
        assert float((eec - torch.tensor(s.target_centroid, dtype=torch.float64)).norm()) < 2e-3
        gray = 0.299 * s.target_color[0] + 0.587 * s.target_color[1] + 0.114 * s.target_color[2]
        assert gray <= 0.28 + 1e-9
    q = batch.trajectory.double()
    clear = arm_table_clearance(
        arm, q, batch.table_extent.double(), batch.table_top.double(), batch.table_thickness.double()
    )
    assert bool((clear > 0).all())


def test_dark_saturated_color():
    for h in (0.0, 0.2, 0.33, 0.6):
        rgb = dark_saturated_color(h, 1.0, 1.0, max_gray=0.25)
        assert 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2] == pytest.approx(0.25)
    assert dark_saturated_color(0.0, 1.0, 0.2) == pytest.approx((0.2, 0.0, 0.0))


def test_scene_batch_stacks(paper_scene):
    other = Scene(target_class="box", target_size=(0.05, 0.07, 0.1), target_yaw=0.5, T_base_cam=paper_scene.T_base_cam)
    batch = SceneBatch.from_scenes([paper_scene, other])
    assert len(batch) == 2 and batch.trajectory is None  # the box scene has none
    assert batch.target_class.tolist() == [0, 1]
    R = batch.T_base_target[1, :3, :3].double()
    torch.testing.assert_close(
        R[:2, :2],
        torch.tensor([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]], dtype=torch.float64),
        atol=1e-6,
        rtol=0,
    )
    assert SceneBatch.from_scenes([paper_scene]).trajectory.shape == (1, 73, 5)


def test_bad_scenes(paper_scene):
    with pytest.raises(ValueError, match="target_class"):
        Scene(target_class="cone")
    with pytest.raises(ValueError, match="cylinder"):
        Scene(target_class="cylinder", target_size=(0.05, 0.06, 0.1))
    with pytest.raises(ValueError, match="sphere"):
        Scene(target_class="sphere", target_size=(0.05, 0.05, 0.1))
    with pytest.raises(ValueError, match="target_color"):
        Scene(target_color=(1.5, 0.0, 0.0))
    with pytest.raises(ValueError, match="table_extent"):
        Scene(table_extent=(1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="scenes"):
        SceneBatch.from_scenes([])
    with pytest.raises(ValueError, match="T_base_cam"):
        SceneBatch.from_scenes([Scene()])
    short = Scene(T_base_cam=paper_scene.T_base_cam, trajectory=paper_scene.trajectory[:5])
    with pytest.raises(ValueError, match="trajectories"):
        SceneBatch.from_scenes([paper_scene, short])
    with pytest.raises(TypeError, match="scenes"):
        SceneBatch.from_scenes([paper_scene, "scene"])
    with pytest.raises(ValueError, match="n"):
        sample_scenes(0)
    with pytest.raises(ValueError, match="classes"):
        sample_scenes(1, classes=("cone",))
