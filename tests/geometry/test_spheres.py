"""Spheres of a known radius (dkpos.geometry.spheres): one Gauss-Newton fit for bool and float weights."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.geometry.camera import KinectV1, lift_pixels, project
from dkpos.geometry.spheres import fit_sphere_known_radius, fit_sphere_robust

# --------------------------------------------------------------------------- the previous fits, as references


def _hard_reference(points, valid, radius, init, iterations=8):
    """The previous hard fit, verbatim (``git show HEAD~:dkpos/pipeline/perception.py``)."""
    w = valid.to(points.dtype)
    c = init.clone()
    eye = torch.eye(3, dtype=points.dtype, device=points.device)
    for _ in range(iterations):
        d = points - c[:, None]
        n = d.norm(dim=-1).clamp_min(1e-9)
        res = (n - radius) * w
        J = -d / n[..., None] * w[..., None]
        JtJ = J.transpose(1, 2) @ J + 1e-9 * eye
        Jtr = (J * res[..., None]).sum(1)
        c = c - torch.linalg.solve(JtJ, Jtr[..., None])[..., 0]
    ok = valid.sum(1) >= 4
    return c, ok


def _weighted_reference(points, weights, radius, init, iterations=6, damping=1e-9):
    """The previous soft fit ``weighted_sphere_fit``, verbatim (``git show HEAD~:dkpos/pipeline/end_to_end.py``)."""
    c = init
    eye = torch.eye(3, dtype=points.dtype, device=points.device)
    for _ in range(iterations):
        d = points - c[:, None]
        n = (d * d).sum(-1).clamp_min(1e-18).sqrt()
        res = n - radius
        J = -d / n[..., None]
        JtJ = (J * weights[..., None]).transpose(1, 2) @ J + damping * eye
        Jtr = (J * (weights * res)[..., None]).sum(1)
        c = c - torch.linalg.solve(JtJ, Jtr[..., None])[..., 0]
    return c


def _cap(g, centre, r, n, noise, min_cos=0.3):
    """``n`` noisy points of the camera-facing side of spheres ``centre (N,3)`` (the camera at the origin)."""
    dirs = torch.randn(centre.shape[0], n, 3, generator=g, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    to_cam = -centre / centre.norm(dim=-1, keepdim=True)
    dirs = torch.where(((dirs * to_cam[:, None]).sum(-1) > min_cos)[..., None], dirs, -dirs)  # the visible half
    return centre[:, None] + r * dirs + noise * torch.randn(centre.shape[0], n, 3, generator=g, dtype=torch.float64)


def _behind(mean, r):
    """The cap mean pushed back ``2r/3`` along its ray (the stages' start)."""
    return mean + mean / mean.norm(dim=-1, keepdim=True) * (2 * r / 3)


CENTRES = torch.tensor([[0.05, -0.02, 1.0], [-0.1, 0.05, 1.4], [0.2, 0.1, 0.8]], dtype=torch.float64)


# --------------------------------------------------------------------------- the hard (bool) fit


@pytest.mark.parametrize("iterations", [1, 3, 8])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_bool_weights_are_the_previous_hard_fit_bit_for_bit(iterations, dtype):
    g = torch.Generator().manual_seed(3)
    pts = _cap(g, CENTRES, 0.03, 300, 0.001)
    valid = torch.rand(3, 300, generator=g) > 0.3
    if dtype == torch.float64:  # (in float32 the 1e-9 damping is below resolution: a row under 4 points is singular)
        valid[2, 3:] = False  # a row of 3 points: not ok
    pts = torch.where(valid[..., None], pts, torch.zeros_like(pts))  # mask_points pads with zeros
    init = _behind((pts * valid[..., None]).sum(1) / valid.sum(1, keepdim=True), 0.03)
    pts, init = pts.to(dtype), init.to(dtype)
    c, ok = fit_sphere_known_radius(pts, valid, 0.03, init, iterations)
    c_ref, ok_ref = _hard_reference(pts, valid, 0.03, init, iterations)
    assert c.dtype == dtype
    assert torch.equal(c, c_ref)
    assert torch.equal(ok, ok_ref)
    assert ok.tolist() == [True, True, dtype == torch.float32]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 0.95), st.integers(1, 10))
def test_bool_weights_equal_the_reference_and_their_float_form(seed, drop, iterations):
    """Any mask: the reference bit for bit, and the same result as the mask's 0/1 float weights."""
    g = torch.Generator().manual_seed(seed)
    pts = _cap(g, CENTRES[:2], 0.03, 40, 0.002)
    valid = torch.rand(2, 40, generator=g) >= drop
    init = CENTRES[:2] + 0.01 * torch.randn(2, 3, generator=g, dtype=torch.float64)
    c, ok = fit_sphere_known_radius(pts, valid, 0.03, init, iterations)
    c_ref, ok_ref = _hard_reference(pts, valid, 0.03, init, iterations)
    assert torch.equal(c, c_ref) and torch.equal(ok, ok_ref)
    c_f, ok_f = fit_sphere_known_radius(pts, valid.to(torch.float64), 0.03, init, iterations)
    assert torch.equal(c_f, c) and torch.equal(ok_f, ok)


def test_sphere_fit_recovers_centre_from_an_occluded_cap():
    g = torch.Generator().manual_seed(0)
    cam = KinectV1()
    centre = CENTRES[:2]
    r = 0.03
    # points on the camera-facing cap, one side cut away (an occluding link)
    dirs = torch.randn(2, 800, 3, generator=g, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    pts = centre[:, None] + r * dirs
    to_cam = -centre / centre.norm(dim=-1, keepdim=True)
    visible = (dirs * to_cam[:, None]).sum(-1) > 0.2
    visible &= dirs[..., 0] > -0.3
    noise = 0.001 * torch.randn(pts.shape, generator=g, dtype=torch.float64)
    pts = pts + noise
    init = (pts * visible[..., None]).sum(1) / visible.sum(1, keepdim=True)
    fit, ok = fit_sphere_known_radius(pts, visible, r, init)
    assert ok.all()
    assert float((fit - centre).norm(dim=-1).max()) < 1.5e-3
    # the naive cap mean is far off
    assert float((init - centre).norm(dim=-1).min()) > 0.01
    uv = project(fit, cam)
    back = lift_pixels(uv, fit[:, 2], cam)
    torch.testing.assert_close(back, fit)


def test_sphere_fit_flags_too_few_points_and_keeps_an_empty_row_at_its_start():
    pts = torch.zeros(2, 5, 3, dtype=torch.float64) + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    valid = torch.tensor([[True, True, False, False, False], [False] * 5])
    init = torch.tensor([[0, 0, 1.03], [0.1, 0.0, 1.2]], dtype=torch.float64)
    centre, ok = fit_sphere_known_radius(pts, valid, 0.03, init)
    assert ok.tolist() == [False, False]
    assert torch.isfinite(centre).all()
    assert torch.equal(centre[1], init[1])  # no points: the damping keeps the start
    _, ok_w = fit_sphere_known_radius(pts, torch.tensor([[1.0, 1.0, 1.0, 1e-3, 0.0], [0.0] * 5]), 0.03, init)
    assert ok_w.tolist() == [True, False]  # 4 points of non-zero weight


def test_sphere_fit_does_not_change_its_inputs():
    g = torch.Generator().manual_seed(1)
    pts = _cap(g, CENTRES, 0.03, 50, 0.001)
    init = CENTRES + 0.01
    before = init.clone()
    fit_sphere_known_radius(pts, torch.ones(3, 50, dtype=torch.bool), 0.03, init)
    assert torch.equal(init, before)


# --------------------------------------------------------------------------- the soft (float) fit


@pytest.mark.parametrize("iterations", [1, 6, 12])
def test_float_weights_are_the_previous_weighted_fit(iterations):
    g = torch.Generator().manual_seed(2)
    pts = _cap(g, CENTRES, 0.03, 200, 0.001)
    w = torch.rand(3, 200, generator=g, dtype=torch.float64)
    w[:, ::7] = 0.0  # some points without weight
    init = _behind((pts * w[..., None]).sum(1) / w.sum(1, keepdim=True), 0.03)
    c, ok = fit_sphere_known_radius(pts, w, 0.03, init, iterations)
    c_ref = _weighted_reference(pts, w, 0.03, init, iterations)
    np.testing.assert_allclose(c.numpy(), c_ref.numpy(), rtol=1e-12, atol=0)
    assert ok.all()


def test_weighted_fit_recovers_the_centre_and_ignores_zero_weights():
    g = torch.Generator().manual_seed(0)
    centre = CENTRES[:2]
    pts = _cap(g, centre, 0.03, 400, 0.0005)
    junk = torch.rand(2, 100, 3, generator=g, dtype=torch.float64) + 0.5  # far outliers, weight 0
    allp = torch.cat([pts, junk], 1)
    w = torch.cat([torch.ones(2, 400), torch.zeros(2, 100)], 1).double()
    init = pts.mean(1) + torch.tensor([0, 0, 0.02], dtype=torch.float64)
    c, ok = fit_sphere_known_radius(allp, w, 0.03, init, iterations=8)
    np.testing.assert_allclose(c.numpy(), centre.numpy(), atol=1e-3)
    assert ok.all()
    c_only, _ = fit_sphere_known_radius(pts, torch.ones(2, 400, dtype=torch.float64), 0.03, init, iterations=8)
    np.testing.assert_allclose(c.numpy(), c_only.numpy(), rtol=1e-12)


def test_weighted_fit_gradcheck_in_points_weights_and_start():
    g = torch.Generator().manual_seed(1)
    centre = torch.tensor([[0.0, 0.0, 1.0], [0.05, -0.03, 1.2]], dtype=torch.float64)
    pts = _cap(g, centre, 0.03, 12, 0.001).requires_grad_()
    w = torch.rand(2, 12, generator=g, dtype=torch.float64).add(0.5).requires_grad_()
    init = (centre + 0.004).requires_grad_()

    def f(p, ww, c0):
        return fit_sphere_known_radius(p, ww, 0.03, c0, iterations=3)[0]

    assert torch.autograd.gradcheck(f, (pts, w, init))


def test_fit_rejects_bad_shapes():
    with pytest.raises(ValueError, match="weights"):
        fit_sphere_known_radius(torch.zeros(2, 5, 3), torch.zeros(2, 4), 0.03, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="points"):
        fit_sphere_known_radius(torch.zeros(2, 5, 2), torch.zeros(2, 5), 0.03, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="init"):
        fit_sphere_known_radius(torch.zeros(2, 5, 3), torch.zeros(2, 5), 0.03, torch.zeros(3, 3))


# --------------------------------------------------------------------------- the robust fit


def _blob(g, noise=0.001):
    """Row 0: a gripper cap; row 1: a flat 10 cm patch (not a sphere); row 2: a sphere of twice the radius."""
    cap = _cap(g, CENTRES[:1], 0.03, 300, noise, min_cos=0.5)
    z = CENTRES[1, 2]
    flat = torch.stack(
        [
            CENTRES[1, 0] + 0.10 * (torch.rand(300, generator=g, dtype=torch.float64) - 0.5),
            CENTRES[1, 1] + 0.10 * (torch.rand(300, generator=g, dtype=torch.float64) - 0.5),
            z + noise * torch.randn(300, generator=g, dtype=torch.float64),
        ],
        -1,
    )[None]
    big = _cap(g, CENTRES[2:], 0.06, 300, noise, min_cos=0.5)
    pts = torch.cat([cap, flat, big])
    init = _behind(pts.mean(1), 0.03)
    return pts, init


@pytest.mark.parametrize("floating", [False, True])
def test_robust_fit_accepts_the_gripper_and_rejects_what_is_not_a_sphere_of_its_radius(floating):
    g = torch.Generator().manual_seed(4)
    pts, init = _blob(g)
    w = torch.ones(3, 300, dtype=torch.bool)
    if floating:
        w = w.to(torch.float64)
    c, ok = fit_sphere_robust(pts, w, 0.03, init, inlier_m=0.008, max_rms_m=0.004, min_inliers=0.8)
    assert ok.tolist() == [True, False, False]
    assert float((c[0] - CENTRES[0]).norm()) < 1.5e-3


def test_robust_fit_refits_on_the_inliers():
    """A cap with a tenth of its points on an occluder 5 cm in front: the refit drops them, the centre is the cap's."""
    g = torch.Generator().manual_seed(5)
    cap = _cap(g, CENTRES[:1], 0.03, 400, 0.0005, min_cos=0.5)
    occluder = CENTRES[:1, None] * torch.tensor([1.0, 1.0, 0.95], dtype=torch.float64) + 0.01 * torch.randn(
        1, 40, 3, generator=g, dtype=torch.float64
    )
    pts = torch.cat([cap, occluder], 1)
    init = _behind(cap.mean(1), 0.03)
    valid = torch.ones(1, 440, dtype=torch.bool)
    plain, _ = fit_sphere_known_radius(pts, valid, 0.03, init)
    c, ok = fit_sphere_robust(pts, valid, 0.03, init, inlier_m=0.008, max_rms_m=0.004, min_inliers=0.75)
    assert bool(ok[0])
    assert float((c[0] - CENTRES[0]).norm()) < 1e-3 < 3e-3 < float((plain[0] - CENTRES[0]).norm())
    # too few inliers asked for: refused
    _, ok_strict = fit_sphere_robust(pts, valid, 0.03, init, inlier_m=0.008, max_rms_m=0.004, min_inliers=0.95)
    assert not bool(ok_strict[0])


def test_robust_fit_takes_per_row_tolerances():
    g = torch.Generator().manual_seed(6)
    pts = _cap(g, CENTRES[:2], 0.03, 300, 0.002, min_cos=0.5)
    init = _behind(pts.mean(1), 0.03)
    w = torch.ones(2, 300, dtype=torch.bool)
    _, ok = fit_sphere_robust(pts, w, 0.03, init, torch.tensor([0.008, 0.008]), torch.tensor([0.004, 5e-4]), 0.8)
    assert ok.tolist() == [True, False]  # 2 mm of noise is worse than an RMS of 0.5 mm


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 0.8))
def test_robust_fit_of_a_mask_equals_that_of_its_float_weights(seed, drop):
    g = torch.Generator().manual_seed(seed)
    pts, init = _blob(g, noise=0.002)
    valid = torch.rand(3, 300, generator=g) >= drop
    c, ok = fit_sphere_robust(pts, valid, 0.03, init, 0.008, 0.004, 0.8)
    c_f, ok_f = fit_sphere_robust(pts, valid.to(torch.float64), 0.03, init, 0.008, 0.004, 0.8)
    assert torch.equal(c, c_f) and torch.equal(ok, ok_f)


def test_robust_fit_is_differentiable_in_the_float_weights():
    g = torch.Generator().manual_seed(7)
    pts = _cap(g, CENTRES[:1], 0.03, 60, 0.001, min_cos=0.5)
    init = _behind(pts.mean(1), 0.03)
    w = torch.rand(1, 60, generator=g, dtype=torch.float64).add(0.5).requires_grad_()
    c, ok = fit_sphere_robust(pts, w, 0.03, init, 0.008, 0.004, 0.8)
    assert bool(ok[0])
    c.sum().backward()
    assert w.grad is not None and bool(torch.isfinite(w.grad).all()) and float(w.grad.abs().sum()) > 0
