"""Kinect v1 camera model: raw depth, projection, pixel lookup, registration."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.config import load_config
from dkpos.geometry import (
    DepthModel,
    KinectV1,
    backproject,
    depth_step,
    depth_to_raw,
    pixel_to_point,
    project,
    raw_to_depth,
    register_depth,
)


def test_raw_to_depth_is_the_papers_formula_in_centimetres():
    raw = torch.arange(0, 1100, dtype=torch.float64)
    d = raw_to_depth(raw, DepthModel(min_depth=0.0, max_depth=100.0))
    # the paper: d [cm] = K tan(H d_raw + L) - O, H = 3.5e-4 rad, K = 12.36 cm, O = 3.7 cm, L = 1.18 rad
    ref_cm = 12.36 * np.tan(3.5e-4 * raw.numpy() + 1.18) - 3.7
    ok = ref_cm > 0
    np.testing.assert_allclose(d.numpy()[ok] * 100, ref_cm[ok], rtol=1e-12)
    assert abs(float(raw_to_depth(torch.tensor(1000.0))) - 2.99) < 0.01  # REFERENCE.md: 299 cm


def test_presets_match_their_closed_forms():
    raw = torch.tensor([500.0, 800.0, 1000.0], dtype=torch.float64)
    burrus = raw_to_depth(raw, DepthModel.preset("burrus"))
    np.testing.assert_allclose(burrus.numpy(), 1 / (-0.0030711016 * raw.numpy() + 3.3309495161), rtol=1e-12)
    mag = raw_to_depth(raw, DepthModel.preset("magnenat"))
    np.testing.assert_allclose(mag.numpy(), 0.1236 * np.tan(raw.numpy() / 2842.5 + 1.1863) - 0.037, rtol=1e-12)
    assert abs(float(mag[2]) - 3.74) < 0.01 and abs(float(burrus[2]) - 3.85) < 0.01
    with pytest.raises(ValueError, match="preset"):
        DepthModel.preset("nope")


@pytest.mark.parametrize("preset", ["paper", "magnenat", "burrus"])
def test_depth_to_raw_inverts_within_one_raw_step(preset):
    m = DepthModel.preset(preset)
    d = torch.linspace(m.min_depth, m.max_depth, 2001, dtype=torch.float64)
    raw = depth_to_raw(d, m)
    back = raw_to_depth(raw.double(), m)
    ok = (raw != 2047) & torch.isfinite(back)  # rounding can step just past min/max depth at the ends
    assert ok.float().mean() > 0.5
    step = depth_step(d, m)
    # nearest raw code: within half a step (plus the step's own change over that half step)
    assert bool(((back[ok] - d[ok]).abs() <= step[ok] * 0.51).all())
    # and raw -> depth -> raw is the identity on valid codes
    r = torch.arange(0, 2047)
    dd = raw_to_depth(r, m)
    v = torch.isfinite(dd)
    assert torch.equal(depth_to_raw(dd[v].double(), m), r[v])


def test_depth_step_is_the_derivative():
    for m in (DepthModel(), DepthModel.preset("burrus")):
        raw = torch.tensor([600.0, 900.0], dtype=torch.float64)
        d0, d1 = raw_to_depth(raw, m), raw_to_depth(raw + 1e-4, m)
        np.testing.assert_allclose(depth_step(d0, m).numpy(), ((d1 - d0) / 1e-4).abs().numpy(), rtol=1e-3)
    # about 0.00307 z^2 for Burrus (REFERENCE.md)
    assert abs(float(depth_step(torch.tensor(1.0), DepthModel.preset("burrus"))) - 0.00307) < 1e-4


def test_invalid_raw_values_are_nan():
    m = DepthModel()
    raw = torch.tensor([2047, -1, 1117, 1200, 0])
    d = raw_to_depth(raw, m)
    assert torch.isnan(d[:4]).all()  # no reading, negative, at/past the pole (about 1117)
    assert round(m.pole) == 1117
    assert torch.isnan(d[4])  # raw 0 is 0.24 m: below min_depth 0.4 m
    wide = raw_to_depth(raw, DepthModel(min_depth=0.0))
    assert wide[4] > 0
    assert depth_to_raw(torch.tensor([float("nan"), -1.0, 100.0]), m).tolist() == [2047, 2047, 2047]
    with pytest.raises(TypeError):
        depth_to_raw(torch.tensor([1, 2]), m)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(-5000, 5000), min_size=1, max_size=20))
def test_raw_to_depth_never_raises_and_is_nan_or_in_range(values):
    m = DepthModel()
    d = raw_to_depth(torch.tensor(values), m)
    fin = torch.isfinite(d)
    assert bool(((d[fin] >= m.min_depth) & (d[fin] <= m.max_depth)).all())


def test_backproject_then_project_returns_the_pixels():
    cam = KinectV1(fx=59.421, fy=59.104, cx=33.931, cy=24.274, width=64, height=48)  # the default, 1/10 scale
    g = torch.Generator().manual_seed(0)
    depth = 0.5 + 3 * torch.rand(2, 1, 48, 64, generator=g, dtype=torch.float64)
    depth[0, 0, 3, 4] = float("nan")
    cloud = backproject(depth, cam)
    uv = project(cloud, cam)
    v, u = torch.meshgrid(torch.arange(48.0), torch.arange(64.0), indexing="ij")
    ok = torch.isfinite(depth[:, 0])
    np.testing.assert_allclose(uv[..., 0][ok].numpy(), u.expand(2, -1, -1)[ok].numpy(), atol=1e-9)
    np.testing.assert_allclose(uv[..., 1][ok].numpy(), v.expand(2, -1, -1)[ok].numpy(), atol=1e-9)
    assert torch.isnan(cloud[0, 3, 4]).all() and torch.isnan(uv[0, 3, 4]).all()
    assert torch.isnan(project(torch.tensor([[0.0, 0.0, -1.0]]), cam)).all()


def test_plane_at_known_distance_backprojects_onto_it():
    cam = KinectV1()
    # plane n.x = c with n tilted; depth of each pixel ray (z=1 direction) is c / (n.d)
    n = torch.tensor([0.2, -0.3, 1.0], dtype=torch.float64)
    n = n / n.norm()
    c = 1.7
    v, u = torch.meshgrid(
        torch.arange(480.0, dtype=torch.float64), torch.arange(640.0, dtype=torch.float64), indexing="ij"
    )
    d = torch.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, torch.ones_like(u)], -1)
    depth = (c / (d @ n))[None, None]
    pts = backproject(depth, cam)
    np.testing.assert_allclose((pts @ n).numpy(), c, atol=1e-12)


def test_pixel_to_point_takes_the_median_of_valid_depth_in_the_window():
    g = torch.Generator().manual_seed(1)
    cam = KinectV1(cx=10.0, cy=8.0, width=20, height=16)
    depth = 1 + torch.rand(3, 1, 16, 20, generator=g, dtype=torch.float64)
    depth[0, 0, 4:9, 3:8] = float("nan")  # whole window invalid
    depth[1, 0, 9, 9] = 50.0  # a spike inside the window
    depth[1, 0, 8, 10] = float("nan")
    uv = torch.tensor([[5.0, 6.0], [10.2, 9.4], [19.4, 0.3]], dtype=torch.float64)
    pts, ok = pixel_to_point(depth, uv, cam, window=5)
    assert ok.tolist() == [False, True, True]
    # independent reference: numpy nanmedian over the clipped window (lower median: torch semantics)
    for b, (uu, vv) in [(1, (10, 9)), (2, (19, 0))]:
        win = depth[b, 0, max(vv - 2, 0) : vv + 3, max(uu - 2, 0) : uu + 3].numpy().ravel()
        win = np.sort(win[np.isfinite(win)])
        z = win[(len(win) - 1) // 2]
        np.testing.assert_allclose(pts[b, 2].item(), z)
        np.testing.assert_allclose(pts[b, 0].item(), (uv[b, 0].item() - cam.cx) / cam.fx * z)
    assert torch.isnan(pts[0]).all()
    # outside the image and NaN uv are invalid; (B,K,2) works
    pts2, ok2 = pixel_to_point(depth, torch.tensor([[[-3.0, 2.0], [float("nan"), 1.0]]] * 3, dtype=torch.float64), cam)
    assert pts2.shape == (3, 2, 3) and not ok2.any()


def test_pixel_to_point_gradcheck_uv():
    cam = KinectV1(cx=6.0, cy=5.0, width=12, height=10)
    depth = (1 + torch.rand(1, 1, 10, 12, dtype=torch.float64)).requires_grad_(True)
    uv = torch.tensor([[5.3, 4.6]], dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda a, d: pixel_to_point(d, a, cam, 3)[0], (uv, depth))


def test_pixel_to_point_rejects_bad_input():
    cam = KinectV1(cx=10.0, cy=8.0, width=20, height=16)
    with pytest.raises(ValueError, match="depth"):
        pixel_to_point(torch.zeros(1, 16, 20), torch.zeros(1, 2), cam)
    with pytest.raises(ValueError, match="uv"):
        pixel_to_point(torch.zeros(1, 1, 16, 20), torch.zeros(2, 2), cam)
    with pytest.raises(ValueError, match="window"):
        pixel_to_point(torch.zeros(1, 1, 16, 20), torch.zeros(1, 2), cam, window=4)
    # depth of another size than the camera's images: the intrinsics would give wrong points
    with pytest.raises(ValueError, match="depth"):
        pixel_to_point(torch.zeros(1, 1, 16, 20), torch.zeros(1, 2))
    with pytest.raises(ValueError, match="depth"):
        backproject(torch.ones(1, 1, 12, 16), KinectV1())
    with pytest.raises(ValueError, match="uv"):
        pixel_to_point(torch.zeros(1, 1, 16, 20), torch.zeros(1, 2, device="meta"), cam)
    pts, ok = pixel_to_point(torch.zeros(0, 1, 16, 20), torch.zeros(0, 3, 2), cam)
    assert pts.shape == (0, 3, 3) and ok.shape == (0, 3)


def test_camera_models_refuse_non_finite_or_impossible_values():
    for kw in ({"fx": float("inf")}, {"fy": 0.0}, {"cx": float("nan")}, {"width": -1}, {"rgb_offset": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            KinectV1(**kw)
    with pytest.raises(TypeError, match="height"):
        KinectV1(height=4.5)
    for kw in ({"H": float("nan")}, {"K": -1.0}, {"a": 0.0}, {"min_depth": 6.0}, {"kind": "cubic"}):
        with pytest.raises(ValueError, match=next(iter(kw)).replace("min_depth", "max_depth")):
            DepthModel(**kw)
    with pytest.raises(TypeError, match="raw"):
        raw_to_depth(torch.ones(3, dtype=torch.bool))


def test_register_depth_of_a_frontal_plane():
    depth = torch.full((1, 1, 480, 640), 1.5, dtype=torch.float64)
    reg = register_depth(depth)
    fin = torch.isfinite(reg)
    assert fin.float().mean() > 0.7
    np.testing.assert_allclose(reg[fin].numpy(), 1.5)  # a pure x-translation keeps z
    # with the identity transform and the same camera the registration is the identity
    same = register_depth(depth, KinectV1(), KinectV1(), torch.eye(4, dtype=torch.float64))
    np.testing.assert_allclose(same.numpy(), depth.numpy())


def test_camera_yaml_mirrors_the_defaults():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "configs" / "pipeline.yaml"  # its camera section
    assert load_config(KinectV1, path, section="camera") == KinectV1()
    assert load_config(KinectV1, path, ["depth.kind=inverse"], section="camera").depth.kind == "inverse"


# --------------------------------------------------------------------------- lift_pixels and mask_points

from dkpos.geometry.camera import lift_pixels, mask_points  # noqa: E402

SMALL = KinectV1(fx=37.1, fy=36.9, cx=20.3, cy=14.8, width=41, height=30)


def test_lift_pixels_inverts_project_and_is_differentiable():
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(50, 3, generator=g, dtype=torch.float64) * torch.tensor([1.0, 1.0, 2.0], dtype=torch.float64)
    pts = pts - torch.tensor([0.5, 0.5, -0.5], dtype=torch.float64)  # z in [0.5, 2.5]
    for cam in (KinectV1(), SMALL):
        back = lift_pixels(project(pts, cam), pts[:, 2], cam)
        torch.testing.assert_close(back, pts, rtol=1e-12, atol=1e-12)
    uv = project(pts, SMALL)[:5].clone().requires_grad_()
    z = pts[:5, 2].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: lift_pixels(a, b, SMALL), (uv, z))


def test_lift_pixels_of_a_pixel_grid_is_the_dense_backprojection():
    depth = 0.5 + torch.rand(1, 1, SMALL.height, SMALL.width, dtype=torch.float64)
    v, u = torch.meshgrid(torch.arange(SMALL.height), torch.arange(SMALL.width), indexing="ij")
    uv = torch.stack([u.reshape(-1), v.reshape(-1)], -1).to(torch.float64)
    ours = lift_pixels(uv, depth.reshape(-1), SMALL)
    torch.testing.assert_close(ours, backproject(depth, SMALL).reshape(-1, 3), rtol=1e-15, atol=0)


@pytest.mark.parametrize("window", [None, (3, 25, 5, 33)])  # None: the whole image; else rows y0:y1, cols x0:x1
def test_mask_points_are_the_dense_backprojection_of_the_masked_pixels(window):
    g = torch.Generator().manual_seed(1)
    N, H, W = 3, SMALL.height, SMALL.width
    depth = 0.5 + 2 * torch.rand(N, 1, H, W, generator=g, dtype=torch.float64)
    depth[0, 0, 7, 9] = float("nan")  # a pixel without a reading stays a NaN point
    dense = backproject(depth, SMALL)  # (N,H,W,3)
    y0, y1, x0, x1 = window or (0, H, 0, W)
    mask = torch.rand(N, 1, y1 - y0, x1 - x0, generator=g) < torch.tensor([0.3, 0.05, 0.0])[:, None, None, None]
    if window is None:
        mask[0, 0, 7, 9] = True
    pts, valid, index = mask_points(mask, depth[..., y0:y1, x0:x1], SMALL, offset=(x0, y0))
    counts = mask.flatten(1).sum(1)
    P = max(int(counts.max()), 1)
    assert pts.shape == (N, P, 3) and pts.dtype == torch.float64
    assert valid.shape == index.shape == (N, P) and index.dtype == torch.int64
    assert valid.sum(1).tolist() == counts.tolist()
    win = dense[:, y0:y1, x0:x1]
    for n in range(N):
        k = int(counts[n])
        assert bool(valid[n, :k].all()) and not bool(valid[n, k:].any())  # packed at the front
        ref = win[n][mask[n, 0]]  # raster order
        torch.testing.assert_close(pts[n, :k], ref, rtol=1e-15, atol=0, equal_nan=True)
        assert torch.equal(index[n, :k], mask[n, 0].reshape(-1).nonzero()[:, 0])  # the flat index in the window
        assert bool((pts[n, k:] == 0).all()) and bool((index[n, k:] == 0).all())  # zeros elsewhere
    # the index gathers any other per-pixel value at the same points
    other = torch.rand(N, 1, y1 - y0, x1 - x0, generator=g)
    gathered = other.reshape(N, -1).gather(1, index)
    assert torch.equal(gathered[valid], other[mask])


def test_mask_points_of_empty_masks():
    mask = torch.zeros(2, 1, 4, 5, dtype=torch.bool)
    pts, valid, index = mask_points(mask, torch.ones(2, 1, 4, 5), SMALL)
    assert pts.shape == (2, 1, 3) and not bool(valid.any()) and bool((pts == 0).all()) and bool((index == 0).all())
    pts, valid, _ = mask_points(torch.zeros(0, 1, 4, 5, dtype=torch.bool), torch.ones(0, 1, 4, 5), SMALL)
    assert pts.shape == (0, 1, 3) and valid.shape == (0, 1)
