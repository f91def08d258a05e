import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dkpos.geometry import transforms as tf


def random_transforms(n, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    R = torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix()).to(dtype)
    t = torch.randn(n, 3, generator=g, dtype=dtype)
    return tf.make_transform(R, t)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_invert_round_trip(dtype):
    T = random_transforms(64, dtype)
    eye = torch.eye(4, dtype=dtype).expand(64, 4, 4)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(tf.invert(T) @ T, eye, atol=tol, rtol=0)
    torch.testing.assert_close(T @ tf.invert(T), eye, atol=tol, rtol=0)
    torch.testing.assert_close(tf.invert(T), torch.linalg.inv(T), atol=tol, rtol=0)
    assert tf.invert(T).dtype == dtype


def test_compose_matches_explicit_products():
    A, B, C = random_transforms(8, seed=1), random_transforms(8, seed=2), random_transforms(8, seed=3)
    np.testing.assert_allclose(tf.compose(A, B, C).numpy(), A.numpy() @ B.numpy() @ C.numpy(), atol=1e-12)
    # broadcasting a single transform over a batch
    np.testing.assert_allclose(tf.compose(A[:1], B).numpy(), A[:1].numpy() @ B.numpy(), atol=1e-12)


def test_transform_points_matches_homogeneous_product():
    T = random_transforms(5)
    p = torch.randn(5, 7, 3, dtype=torch.float64)
    ours = tf.transform_points(T[:, None], p)
    ph = torch.cat([p, torch.ones(5, 7, 1, dtype=torch.float64)], -1)
    ref = np.einsum("bij,bnj->bni", T.numpy(), ph.numpy())[..., :3]
    np.testing.assert_allclose(ours.numpy(), ref, atol=1e-12)


def test_frame_convention_chain():
    # T_base_cam = T_base_ee @ T_ee_cam: a point in cam maps to base through ee.
    T_base_ee, T_ee_cam = random_transforms(1, seed=4)[0], random_transforms(1, seed=5)[0]
    p_cam = torch.tensor([0.1, -0.2, 0.9], dtype=torch.float64)
    direct = tf.transform_points(tf.compose(T_base_ee, T_ee_cam), p_cam)
    stepwise = tf.transform_points(T_base_ee, tf.transform_points(T_ee_cam, p_cam))
    torch.testing.assert_close(direct, stepwise)


@pytest.mark.parametrize("fn,axis", [(tf.rot_x, "x"), (tf.rot_y, "y"), (tf.rot_z, "z")])
def test_axis_rotations_match_scipy(fn, axis):
    angles = torch.linspace(-3.0, 3.0, 13, dtype=torch.float64)
    ref = Rotation.from_euler(axis, angles.numpy()[:, None]).as_matrix()
    np.testing.assert_allclose(fn(angles).numpy(), ref, atol=1e-14)
    assert fn(0.3).shape == (3, 3)


def test_axis_angle_matches_scipy_generic():
    rv = Rotation.random(200, random_state=7).as_rotvec()
    R = tf.axis_angle_to_matrix(torch.from_numpy(rv))
    np.testing.assert_allclose(R.numpy(), Rotation.from_rotvec(rv).as_matrix(), atol=1e-13)
    back = tf.matrix_to_axis_angle(R)
    np.testing.assert_allclose(back.numpy(), rv, atol=1e-10)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-5, 1e-3, math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9])
def test_axis_angle_near_zero_and_pi(angle):
    axes = Rotation.random(50, random_state=11).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rv = axes * angle
    R = torch.from_numpy(Rotation.from_rotvec(rv).as_matrix())
    back = tf.matrix_to_axis_angle(R).numpy()
    assert np.isfinite(back).all()
    # compare rotations (the vector at pi is defined up to sign)
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), R.numpy(), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), angle, atol=1e-9)
    if angle < 3.0:
        np.testing.assert_allclose(back, rv, atol=1e-9)


def test_axis_angle_exactly_pi():
    for axis in np.eye(3):
        R = torch.from_numpy(Rotation.from_rotvec(axis * math.pi).as_matrix())
        back = tf.matrix_to_axis_angle(R).numpy()
        np.testing.assert_allclose(np.abs(back), axis * math.pi, atol=1e-12)


def test_gradcheck_float64():
    g = torch.Generator().manual_seed(0)
    rv = (torch.randn(4, 3, generator=g, dtype=torch.float64)).requires_grad_()
    t = torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    p = torch.randn(4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    ang = torch.randn(4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tf.axis_angle_to_matrix, (rv,))
    assert torch.autograd.gradcheck(lambda r: tf.matrix_to_axis_angle(tf.axis_angle_to_matrix(r)), (rv,))
    assert torch.autograd.gradcheck(lambda r, t: tf.invert(tf.make_transform(tf.axis_angle_to_matrix(r), t)), (rv, t))
    assert torch.autograd.gradcheck(
        lambda r, t, p: tf.transform_points(tf.make_transform(tf.axis_angle_to_matrix(r), t), p), (rv, t, p)
    )

    def zx(a):
        return tf.compose(tf.make_transform(tf.rot_z(a)), tf.make_transform(tf.rot_x(a)))

    assert torch.autograd.gradcheck(zx, (ang,))
    small = (1e-6 * torch.randn(3, 3, generator=g, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(tf.axis_angle_to_matrix, (small,))


def test_grad_finite_at_zero_rotation():
    rv = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    tf.matrix_to_axis_angle(tf.axis_angle_to_matrix(rv)).sum().backward()
    assert torch.isfinite(rv.grad).all()


def test_wrong_shapes_raise_clearly():
    with pytest.raises(ValueError, match=r"T: expected \(\.\.\.,4,4\)"):
        tf.invert(torch.eye(3))
    with pytest.raises(ValueError, match="points"):
        tf.transform_points(torch.eye(4), torch.zeros(5, 2))
    with pytest.raises(ValueError, match="rotation"):
        tf.make_transform(torch.eye(4), torch.zeros(3))
    with pytest.raises(TypeError, match="R"):
        tf.matrix_to_axis_angle(torch.eye(3, dtype=torch.int64))
    with pytest.raises(TypeError, match="torch.Tensor"):
        tf.invert(np.eye(4))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3))
def test_rotation_vector_round_trip_property(v):
    rv = torch.tensor(v, dtype=torch.float64)
    R = tf.axis_angle_to_matrix(rv)
    np.testing.assert_allclose((R.T @ R).numpy(), np.eye(3), atol=1e-12)
    assert abs(torch.linalg.det(R).item() - 1) < 1e-12
    back = tf.matrix_to_axis_angle(R)
    np.testing.assert_allclose(tf.axis_angle_to_matrix(back).numpy(), R.numpy(), atol=1e-9)


# ---- quaternions (x, y, z, w) ----------------------------------------------------------------------------------


def _rotations_with_half_turns(n=200, seed=3):
    """Random rotations plus the identity and the half turns (w = 0), where the method's branches switch."""
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, -1, 1]], dtype=np.float64)
    half = Rotation.from_rotvec(math.pi * axes / np.linalg.norm(axes, axis=1, keepdims=True))
    return Rotation.concatenate([Rotation.random(n, random_state=seed), Rotation.identity(1), half])


def test_quaternions_match_scipy():
    R = _rotations_with_half_turns()
    ref = R.as_quat()  # scipy's order is (x, y, z, w) too
    ref = np.where(ref[:, 3:] < 0, -ref, ref)
    q = tf.matrix_to_quaternion(torch.from_numpy(R.as_matrix()))
    assert q.shape == (len(R), 4) and q.dtype == torch.float64
    assert bool((q[:, 3] >= 0).all())
    # the sign of a w = 0 quaternion is free: compare the rotations and the quaternions up to sign
    np.testing.assert_allclose(np.abs((q.numpy() * ref).sum(-1)), 1.0, atol=1e-12)
    generic = np.abs(ref[:, 3]) > 1e-6
    np.testing.assert_allclose(q.numpy()[generic], ref[generic], atol=1e-12)
    np.testing.assert_allclose(tf.quaternion_to_matrix(q).numpy(), R.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(tf.quaternion_to_matrix(torch.from_numpy(ref * 3.0)).numpy(), R.as_matrix(), atol=1e-12)


def test_quaternions_batch_dtype_and_round_trip():
    R = torch.from_numpy(Rotation.random(24, random_state=5).as_matrix()).reshape(2, 3, 4, 3, 3)
    q = tf.matrix_to_quaternion(R)
    assert q.shape == (2, 3, 4, 4)
    torch.testing.assert_close(tf.quaternion_to_matrix(q), R, atol=1e-12, rtol=0)
    torch.testing.assert_close(tf.matrix_to_quaternion(tf.quaternion_to_matrix(q)), q, atol=1e-12, rtol=0)
    q32 = tf.matrix_to_quaternion(R.float())
    assert q32.dtype == torch.float32
    torch.testing.assert_close(q32, q.float(), atol=1e-6, rtol=0)
    assert tf.quaternion_to_matrix(torch.tensor([0.0, 0.0, 0.0, 1.0])).equal(torch.eye(3))


def test_quaternion_gradcheck_float64():
    g = torch.Generator().manual_seed(1)
    q = torch.randn(6, 4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tf.quaternion_to_matrix, (q,))
    # generic rotations (away from the method's branch switches and from w = 0), one per largest component
    R = torch.from_numpy(Rotation.from_quat([[0.9, 0.3, 0.2, 0.4], [0.2, 0.9, 0.3, 0.1], [0.1, 0.3, 0.9, 0.2],
                                             [0.2, 0.1, 0.3, 0.9]]).as_matrix())  # fmt: skip
    assert torch.autograd.gradcheck(tf.matrix_to_quaternion, (R.requires_grad_(),))


def test_quaternions_refuse_bad_input():
    with pytest.raises(ValueError, match="non-zero"):
        tf.quaternion_to_matrix(torch.zeros(2, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"q: expected \(\.\.\.,4\)"):
        tf.quaternion_to_matrix(torch.zeros(3))
    with pytest.raises(ValueError, match="R"):
        tf.matrix_to_quaternion(torch.full((3, 3), float("nan")))
    with pytest.raises(TypeError, match="R"):
        tf.matrix_to_quaternion(torch.eye(3, dtype=torch.int64))
