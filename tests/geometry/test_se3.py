"""SE(3) pieces of dkpos.geometry.transforms: ``se3_exp``, ``pose_error``, ``check_rigid``."""

import math

import numpy as np
import pytest
import scipy.linalg
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.geometry.transforms import check_rigid, pose_error, rot_z, se3_exp, skew


def _twist_matrix(xi: np.ndarray) -> np.ndarray:
    v, w = xi[:3], xi[3:]
    M = np.zeros((4, 4))
    M[:3, :3] = skew(torch.from_numpy(w)).numpy()
    M[:3, 3] = v
    return M


# --------------------------------------------------------------------------- se3_exp


@pytest.mark.parametrize("scale", [0.0, 1e-5, 0.3, 2.5])
def test_se3_exp_matches_scipy_expm(rng, scale):
    xi = rng.normal(size=(4, 6)) * scale
    ours = se3_exp(torch.from_numpy(xi)).numpy()
    ref = np.stack([scipy.linalg.expm(_twist_matrix(x)) for x in xi])
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_se3_exp_matches_scipy_expm_at_the_series_switch(rng):
    """Angles just below and above the small-angle branch (|w|^2 = 1e-6) agree with expm on both sides."""
    w = rng.normal(size=(6, 3))
    w = (
        w
        / np.linalg.norm(w, axis=-1, keepdims=True)
        * np.array([0.9e-3, 0.99e-3, 0.999e-3, 1.001e-3, 1.01e-3, 1.1e-3])[:, None]
    )
    xi = np.concatenate([rng.normal(size=(6, 3)), w], -1)
    ours = se3_exp(torch.from_numpy(xi)).numpy()
    ref = np.stack([scipy.linalg.expm(_twist_matrix(x)) for x in xi])
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_se3_exp_keeps_batch_shape_and_dtype():
    xi = torch.zeros(2, 3, 6, dtype=torch.float32)
    T = se3_exp(xi)
    assert T.shape == (2, 3, 4, 4) and T.dtype == torch.float32
    torch.testing.assert_close(T, torch.eye(4).expand(2, 3, 4, 4))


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
    check_rigid("T", T[None])  # and the pipeline's own check accepts it


def test_se3_exp_rejects_bad_input():
    with pytest.raises(ValueError, match="xi"):
        se3_exp(torch.zeros(5, dtype=torch.float64))
    with pytest.raises(TypeError, match="xi"):
        se3_exp(torch.zeros(6, dtype=torch.int64))


# --------------------------------------------------------------------------- pose_error


def test_pose_error_closed_form():
    T = torch.eye(4, dtype=torch.float64).expand(3, 4, 4)
    angle = torch.tensor([0.0, 0.1, 1.0], dtype=torch.float64)
    xi = torch.zeros(3, 6, dtype=torch.float64)
    xi[:, 5] = angle
    D = se3_exp(xi)
    D[:, :3, 3] = torch.tensor([0.03, 0.0, 0.04], dtype=torch.float64)
    dt, dr = pose_error(T, D)
    np.testing.assert_allclose(dt.numpy(), [0.05] * 3, atol=1e-12)
    np.testing.assert_allclose(dr.numpy(), angle.numpy(), atol=1e-7)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.01, 3.1), st.lists(st.floats(-1, 1), min_size=3, max_size=3))
def test_pose_error_is_symmetric_and_left_invariant(angle, axis):
    a = torch.tensor(axis, dtype=torch.float64)
    if float(a.norm()) < 1e-3:
        a = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    xi = torch.cat([torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64), a / a.norm() * angle])
    A = se3_exp(torch.tensor([0.2, 0.0, -0.1, 0.3, -0.2, 0.1], dtype=torch.float64))
    B = A @ se3_exp(xi)
    dt, dr = pose_error(A, B)
    dt2, dr2 = pose_error(B, A)
    assert abs(float(dt) - float(dt2)) < 1e-12 and abs(float(dr) - float(dr2)) < 1e-9
    assert abs(float(dr) - angle) < 1e-6  # the relative rotation's angle
    # a common rotation about the origin applied on the left keeps the rotation distance
    L = torch.eye(4, dtype=torch.float64)
    L[:3, :3] = rot_z(torch.tensor(0.7, dtype=torch.float64))
    dt3, dr3 = pose_error(L @ A, L @ B)
    assert abs(float(dr3) - float(dr)) < 1e-9 and abs(float(dt3) - float(dt)) < 1e-12


def test_pose_error_rejects_bad_shapes():
    with pytest.raises(ValueError, match="T_a"):
        pose_error(torch.eye(3), torch.eye(4))
    with pytest.raises(ValueError, match="T_b"):
        pose_error(torch.eye(4), torch.eye(3))


# --------------------------------------------------------------------------- check_rigid


def test_check_rigid_accepts_rigid_poses_and_float32_round_off():
    T = se3_exp(torch.randn(4, 6, dtype=torch.float64))
    check_rigid("T_base_cam", T)
    check_rigid("T_base_cam", T.float())  # ~1e-7 of round-off
    c, s = round(math.cos(0.5), 6), round(math.sin(0.5), 6)  # a rotation written to 6 digits
    check_rigid("T", torch.tensor([[[c, -s, 0, 0.1], [s, c, 0, -0.2], [0, 0, 1, 1.5], [0, 0, 0, 1]]]))
    check_rigid("T", torch.zeros(0, 4, 4))  # no pose: nothing to refuse


@pytest.mark.parametrize(
    "change,what",
    [
        (lambda T: T.__setitem__((1, 0, 3), math.nan), "NaN or inf"),
        (lambda T: T.__setitem__((1, 2, 2), math.inf), "NaN or inf"),
        (lambda T: T[1, :3, :3].mul_(2.0), "not a rigid transform"),  # scaled
        (lambda T: T[1, :3, 0].neg_(), "not a rigid transform"),  # a reflection (det -1)
        (lambda T: T.__setitem__((1, 3, 2), 0.5), "not a rigid transform"),  # projective last row
        (lambda T: T[1, 0, :3].add_(torch.tensor([0.0, 1e-3, 0.0], dtype=T.dtype)), "not a rigid transform"),  # sheared
    ],
)
def test_check_rigid_names_the_first_bad_pose(change, what):
    T = se3_exp(torch.randn(3, 6, dtype=torch.float64) * 0.3).clone()
    change(T)
    with pytest.raises(ValueError, match=rf"^T_base_cam: sequence 1's camera pose is {what}"):
        check_rigid("T_base_cam", T)


def test_check_rigid_rejects_bad_shapes():
    with pytest.raises(ValueError, match="T_base_cam"):
        check_rigid("T_base_cam", torch.eye(4))
    with pytest.raises(ValueError, match="T_base_cam"):
        check_rigid("T_base_cam", torch.zeros(2, 3, 4))
