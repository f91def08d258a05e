"""The Kinect sensor model: noise law and correlation, quantisation, surface dropouts, projector shadow,
silhouettes, range, RGB noise. References are closed forms and brute-force geometry, on small frames."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy import ndimage, stats

from dkpos.geometry.camera import RAW_INVALID, DepthModel, KinectV1, depth_to_raw, raw_to_depth
from dkpos.sim.sensor import SensorModel, _gaussian_taps

MODEL = DepthModel()  # the paper's constants
#: full Kinect focal length and width (the pixel-sized settings are for 640 columns), few rows
CAM = KinectV1(height=40, cy=19.5)
#: every effect off except the one a test turns on
OFF = SensorModel.ideal()


def _raw_step(z: float) -> float:
    """Depth change (m) of one raw step at depth z under the paper's model (closed form)."""
    m = MODEL
    raw = (math.atan((z + m.O) / m.K) - m.L) / m.H
    return m.K * m.H / math.cos(m.H * raw + m.L) ** 2


def _lag_correlation(taps: np.ndarray, lag: int) -> float:
    """Correlation at ``lag`` of white noise blurred by ``taps`` (its autocorrelation, normalised)."""
    full = np.correlate(taps, taps, mode="full")
    mid = len(taps) - 1
    return float(full[mid + lag] / full[mid])


# ---------------------------------------------------------------------------------------------- noise


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("z", [1.0, 3.0])
def test_depth_noise_follows_the_configured_law(z, fast):
    """Before rounding, the depth error has std k z^2 (within 10%; the model is first order)."""
    s = SensorModel(fast_noise=fast)
    g = torch.Generator().manual_seed(0)
    depth = torch.full((8, 1, 100, 100), z, dtype=torch.float64)
    raw_c, sigma, ok = s.raw_parameters(depth, MODEL)
    assert bool(ok.all())
    n = s.depth_noise_field((8, 100, 100), g, torch.float64, "cpu", CAM)
    measured = raw_to_depth(raw_c + sigma * n[:, None], MODEL)  # float raw: the continuous inverse
    law = s.depth_noise_coeff * z * z
    assert abs(float(measured.std()) - law) / law < 0.10
    assert abs(float(measured.mean()) - z) < 0.1 * law


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("sigma_px", [0.0, 1.0, 1.5])
def test_noise_field_correlation_is_the_blur_kernels(sigma_px, fast):
    """Unit variance, and the lag-1 and lag-2 correlations along rows and down columns equal those of
    white noise blurred by the Gaussian taps (closed form from the taps); frames are independent."""
    s = SensorModel(fast_noise=fast)
    x = s.standard_normal((24, 60, 80), torch.Generator().manual_seed(1), torch.float64, "cpu", sigma_px).numpy()
    assert abs(x.std() - 1.0) < 0.03 and abs(x.mean()) < 0.05
    taps = _gaussian_taps(sigma_px, torch.float64, "cpu").numpy() if sigma_px > 0 else np.array([1.0])
    for lag in (1, 2):
        want = _lag_correlation(taps, lag) if len(taps) > lag else 0.0
        along = np.mean(x[:, :, :-lag] * x[:, :, lag:])
        down = np.mean(x[:, :-lag, :] * x[:, lag:, :])
        assert abs(along - want) < 0.03 and abs(down - want) < 0.03, (lag, along, down, want)
    corr = np.corrcoef(x.reshape(24, -1))
    assert np.abs(corr[~np.eye(24, dtype=bool)]).max() < 0.2


def test_sparse_draws_equal_the_field():
    s = SensorModel()
    idx = torch.tensor([0, 5, 4799, 4800, 3 * 4800 + 17])
    a = s.standard_normal_at((4, 60, 80), idx, torch.Generator().manual_seed(2), torch.float64, "cpu", 1.5)
    b = s.standard_normal((4, 60, 80), torch.Generator().manual_seed(2), torch.float64, "cpu", 1.5).reshape(-1)[idx]
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("z", [1.0, 2.5])
def test_quantised_depth_noise(z):
    """After rounding to raw steps, the error variance is sigma^2 + step^2 / 12 (uniform
    quantisation error on depths spread over many steps), within 10% in std."""
    s = replace(OFF, depth_noise=True, noise_correlation_px=0.0)
    g = torch.Generator().manual_seed(1)
    step = _raw_step(z)
    depth = z + torch.rand(8, 1, 100, 100, generator=g, dtype=torch.float64) * 20 * step
    raw = s.raw_depth(depth, replace(CAM, width=100, height=100), generator=g)
    err = raw_to_depth(raw, MODEL) - depth
    d = depth.flatten().numpy()[::97]
    steps = np.array([_raw_step(float(v)) for v in d])
    law = math.sqrt(float(np.mean((s.depth_noise_coeff * d**2) ** 2 + steps**2 / 12)))
    assert abs(float(err.std()) - law) / law < 0.10, (float(err.std()), law)


def test_ideal_quantisation_equals_depth_to_raw_and_inverts_within_one_step():
    depth = torch.linspace(0.45, 4.9, 4000, dtype=torch.float64).reshape(1, 1, 40, 100)
    raw = OFF.raw_depth(depth, replace(CAM, width=100))
    torch.testing.assert_close(raw, depth_to_raw(depth, MODEL), rtol=0, atol=0)
    back = raw_to_depth(raw, MODEL)
    steps = torch.tensor([_raw_step(float(z)) for z in depth.flatten()], dtype=torch.float64).reshape(depth.shape)
    assert bool(((back - depth).abs() <= steps).all())


def test_range_dropout():
    """Readings from 0.5 m to 8 m (real captures); the 11-bit code itself reaches nearer."""
    depth = torch.tensor([0.3, 0.45, 0.55, 1.0, 7.5, 8.5], dtype=torch.float64).reshape(1, 1, 1, 6)
    cam = replace(CAM, width=6, height=1, cx=2.5, cy=0.0)
    raw = replace(OFF, range_dropout=True).raw_depth(depth, cam)
    assert (raw[0, 0, 0] == RAW_INVALID).tolist() == [True, True, False, False, False, True]
    assert raw[0, 0, 0, 0] == RAW_INVALID and OFF.raw_depth(depth, cam)[0, 0, 0, 0] != RAW_INVALID
    # the pipeline's depth model stops at 5 m: the far reading exists in the raw stream
    assert math.isnan(float(raw_to_depth(raw, MODEL)[0, 0, 0, 4]))
    assert abs(float(raw_to_depth(raw, replace(MODEL, max_depth=10.0))[0, 0, 0, 4]) - 7.5) < _raw_step(7.5)


# ---------------------------------------------------------------------------------------------- surfaces


def test_grazing_probability_closed_form():
    s = SensorModel(speckle_rate=0.05, grazing_start_deg=60.0, grazing_exponent=3.5)  # not the defaults
    theta = torch.tensor([0.0, 30.0, 60.0, 65.0, 75.0, 85.0, 90.0], dtype=torch.float64)
    p = s.surface_dropout_probability(torch.cos(torch.deg2rad(theta)), theta).numpy()
    ramp = np.clip((theta.numpy() - 60.0) / 30.0, 0, 1) ** 3.5
    np.testing.assert_allclose(p, 0.05 + 0.95 * ramp, atol=1e-12)
    assert p[2] == pytest.approx(0.05) and p[-1] == pytest.approx(1.0)
    assert np.all(np.diff(p) >= 0)
    assert torch.equal(replace(s, grazing_dropout=False).surface_dropout_probability(None, theta), theta * 0 + 0.05)


def test_speckle_field_is_uniform_smooth_and_fixed_to_the_surface():
    s = SensorModel()
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(200000, 3, generator=g, dtype=torch.float64) * 10
    u = s.speckle_field(pts, 5)
    # uniform marginal: Kolmogorov-Smirnov distance to U(0,1)
    assert stats.kstest(u.numpy(), "uniform").statistic < 0.02
    assert torch.equal(u, s.speckle_field(pts, 5)) and not torch.equal(u, s.speckle_field(pts, 6))
    near = s.speckle_field(pts + 1e-4, 5)  # 0.1 mm away: almost the same value
    assert float((near - u).abs().max()) < 0.05


@pytest.mark.parametrize("rate", [0.03, 0.08])
def test_surface_dropouts_on_a_wall_are_blobs_at_the_rate(rate):
    """A wall seen head-on loses ``speckle_rate`` of its readings, in blobs of several pixels."""
    s = replace(OFF, speckle_dropout=True, speckle_rate=rate)
    cam = KinectV1()
    depth = torch.full((1, 1, 480, 640), 1.5, dtype=torch.float64)
    lost = (s.raw_depth(depth, cam, torch.ones_like(depth), seed=4) == RAW_INVALID)[0, 0].numpy()
    assert abs(lost.mean() - rate) < 0.35 * rate
    labels, count = ndimage.label(lost)
    sizes = np.bincount(labels.ravel())[1:]
    assert count > 20 and np.median(sizes) >= 4  # blobs, not salt and pepper
    # fixed to the surface: another noise generator, the same holes
    again = s.raw_depth(depth, cam, torch.ones_like(depth), torch.Generator().manual_seed(9), seed=4)
    assert np.array_equal(lost, (again == RAW_INVALID)[0, 0].numpy())


def test_grazing_dropouts_on_a_tilted_plane():
    """The share lost at a known incidence follows the probability law (the field is uniform)."""
    s = replace(OFF, speckle_dropout=True, grazing_dropout=True)
    cam = KinectV1()
    for theta in (65.0, 75.0):
        depth = torch.full((1, 1, 480, 640), 1.5, dtype=torch.float64)
        cos = torch.full_like(depth, math.cos(math.radians(theta)))
        lost = float((s.raw_depth(depth, cam, cos, seed=1) == RAW_INVALID).double().mean())
        want = float(s.surface_dropout_probability(cos[0, 0, :1, :1], depth[0, 0, :1, :1]))
        assert abs(lost - want) < 0.3 * want, (theta, lost, want)


# ---------------------------------------------------------------------------------------------- shadow


def _plate_scene(cam: KinectV1, z_near: float, z_far: float, u0: int, u1: int, v0: int, v1: int) -> torch.Tensor:
    """Depth ``(1,1,H,W)``: a wall at ``z_far`` and a fronto-parallel plate at ``z_near`` over the pixel
    block ``[v0,v1) x [u0,u1)``."""
    depth = torch.full((1, 1, cam.height, cam.width), z_far, dtype=torch.float64)
    depth[..., v0:v1, u0:u1] = z_near
    return depth


def _brute_force_shadow(cam: KinectV1, depth: torch.Tensor, b: float, z_near: float, u0, u1, v0, v1) -> np.ndarray:
    """Wall pixels whose segment to the projector at (b, 0, 0) crosses the plate (exact geometry; the
    plate's edges half-way between its border pixel centres and the next ones)."""
    H, W = cam.height, cam.width
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    z = depth[0, 0].numpy()
    X, Y = (u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z
    t = z_near / z  # where the segment from the projector reaches the plate's plane
    xs, ys = b + (X - b) * t, Y * t
    x_lo, x_hi = (u0 - 0.5 - cam.cx) / cam.fx * z_near, (u1 - 0.5 - cam.cx) / cam.fx * z_near
    y_lo, y_hi = (v0 - 0.5 - cam.cy) / cam.fy * z_near, (v1 - 0.5 - cam.cy) / cam.fy * z_near
    return (z > z_near) & (xs > x_lo) & (xs < x_hi) & (ys > y_lo) & (ys < y_hi)


@pytest.mark.parametrize(("z_near", "z_far"), [(0.8, 1.6), (1.2, 3.0), (2.0, 2.6)])
def test_shadow_matches_projector_geometry(z_near, z_far):
    s = replace(OFF, projector_shadow=True, shadow_margin_px=0.0)
    cam = CAM
    args = (z_near, z_far, 300, 380, 10, 30)
    depth = _plate_scene(cam, *args)
    ours = s.shadow_mask(depth[:, 0], cam)[0].numpy()
    ref = _brute_force_shadow(cam, depth, s.projector_baseline_m, z_near, 300, 380, 10, 30)
    width = cam.fx * s.projector_baseline_m * (1 / z_near - 1 / z_far)
    rows = ref.sum(1)[10:30]
    assert np.all(np.abs(rows - width) <= 1.0)  # the closed-form band width f b (1/z_n - 1/z_f)
    assert ours[:, 380:].sum() == 0 and ours[:10].sum() == 0  # nothing right of or above the plate
    assert np.abs(ours.astype(int) - ref.astype(int)).sum(1).max() <= 1  # at most the end pixel per row
    raw = s.raw_depth(depth, cam)
    assert np.array_equal((raw == RAW_INVALID)[0, 0].numpy(), ours)


def test_shadow_margin_and_baseline_side():
    cam = CAM
    depth = _plate_scene(cam, 1.0, 2.0, 300, 380, 10, 30)
    base = replace(OFF, projector_shadow=True, shadow_margin_px=0.0)
    plain = base.shadow_mask(depth[:, 0], cam)[0]
    wider = replace(base, shadow_margin_px=2.0).shadow_mask(depth[:, 0], cam)[0]
    assert torch.equal(wider.sum(1), torch.where(plain.sum(1) > 0, plain.sum(1) + 2, 0))
    mirrored = replace(base, projector_baseline_m=-0.075).shadow_mask(depth[:, 0], cam)[0]
    assert mirrored[:, :300].sum() == 0 and int(mirrored.sum()) == int(plain.sum())


# ---------------------------------------------------------------------------------------------- silhouettes


def test_widening_without_jitter_is_a_dilation():
    """Jitter off: the foreground grows by exactly ``edge_widening_px`` (Chebyshev) into the background,
    reading the foreground's depth; the next ring is mixed (between the two depths) or lost."""
    s = replace(OFF, edge_effects=True, edge_widening_px=2.0, edge_jitter_px=0.0)
    cam = CAM
    depth = _plate_scene(cam, 1.0, 2.0, 300, 380, 10, 30)
    got = raw_to_depth(s.raw_depth(depth, cam, generator=torch.Generator().manual_seed(0)), MODEL)[0, 0].numpy()
    fg = depth[0, 0].numpy() < 1.5
    grown = ndimage.binary_dilation(fg, np.ones((5, 5), bool))
    ring = ndimage.binary_dilation(fg, np.ones((7, 7), bool)) & ~grown
    assert np.all(np.abs(got[grown] - 1.0) < 0.01)
    r = got[ring]
    lost, mixed = np.isnan(r), (r > 1.1) & (r < 1.9)
    assert np.all(lost | mixed | (np.abs(r - 2.0) < 0.05))
    n = ring.sum()
    for share, p in ((lost.mean(), s.edge_dropout_prob), (mixed.mean(), s.mixed_pixel_prob)):
        assert abs(share - p) < 4 * math.sqrt(p * (1 - p) / n) + 0.02
    assert np.all(np.abs(got[~grown & ~ring] - 2.0) < 0.05)


def test_mean_widening_with_jitter_follows_the_normal_law():
    """With jitter, a background pixel at distance d reads foreground when d <= w + j xi (xi ~ N(0,1)):
    the spread past the plate's right side is sum_k P(w + j xi >= k), from the normal CDF."""
    s = replace(OFF, edge_effects=True, edge_widening_px=1.5, edge_jitter_px=0.5)
    cam = KinectV1()  # the jitter is smooth along the edge: many rows for many independent values
    depth = _plate_scene(cam, 1.0, 2.0, 300, 380, 5, 475)
    got = raw_to_depth(s.raw_depth(depth, cam, generator=torch.Generator().manual_seed(0)), MODEL)[0, 0].numpy()
    spread = (np.abs(got[10:470, 380:386] - 1.0) < 0.01).sum(1)  # rows away from the corners
    want = sum(stats.norm.sf((k - 1.5) / 0.5) for k in range(1, 4))
    assert abs(spread.mean() - want) < 0.15, (spread.mean(), want)
    assert spread.std() > 0  # ragged


# ---------------------------------------------------------------------------------------------- all together


def test_default_sensor_on_a_box_scene():
    """All effects on (the border band off: the frame is 40 rows): holes in the shadow band left of the
    plate, readings around, frames seeded."""
    s = SensorModel(registered_border_px=(0, 0, 0, 0))
    cam = CAM
    depth = _plate_scene(cam, 1.0, 2.0, 300, 380, 10, 30)
    a = s.raw_depth(depth, cam, torch.ones_like(depth), torch.Generator().manual_seed(0))
    b = s.raw_depth(depth, cam, torch.ones_like(depth), torch.Generator().manual_seed(0))
    c = s.raw_depth(depth, cam, torch.ones_like(depth), torch.Generator().manual_seed(1))
    assert torch.equal(a, b) and not torch.equal(a, c)
    band = (a == RAW_INVALID)[0, 0, 12:28, 280:298].double().mean()
    assert float(band) > 0.9
    assert 0.0 < float((a == RAW_INVALID).double().mean()) < 0.25


def test_border_bands():
    """Registered streams lose the colour camera's border, raw ones the IR image's last columns."""
    depth = torch.full((1, 1, 40, 640), 1.5, dtype=torch.float64)
    s = replace(OFF, registered_border_px=(14, 33, 4, 3), raw_border_px=(0, 8, 0, 0))
    lost = (s.raw_depth(depth, CAM) == RAW_INVALID)[0, 0]
    assert lost[:, :14].all() and lost[:, -33:].all() and lost[:4].all() and lost[-3:].all()
    assert not lost[4:-3, 14:-33].any()
    raw = (replace(s, rgb_offset=True).raw_depth(depth, CAM) == RAW_INVALID)[0, 0]
    assert raw[:, -8:].all() and not raw[:, :-8].any()
    half = (s.raw_depth(depth[..., ::2], replace(CAM, width=320, fx=CAM.fx / 2)) == RAW_INVALID)[0, 0]
    assert half[20, :7].all() and not half[20, 7] and half[20, -16:].all()  # pixel sizes scale with the width


# ---------------------------------------------------------------------------------------------- RGB


def test_rgb_noise_per_channel_std_correlation_and_seed():
    s = SensorModel(rgb_noise_std=(1 / 255, 2 / 255, 3 / 255), rgb_noise_correlation_px=1.0)
    img = torch.full((4, 3, 120, 160), 0.5, dtype=torch.float64)
    a = s.rgb(img, torch.Generator().manual_seed(0))
    assert a.dtype == torch.uint8 and torch.equal(a, s.rgb(img, torch.Generator().manual_seed(0)))
    assert not torch.equal(a, s.rgb(img, torch.Generator().manual_seed(1)))
    x = a.double() - 128.0
    for c, want in enumerate((1.0, 2.0, 3.0)):
        std = float(x[:, c].std())
        assert abs(std - math.sqrt(want**2 + 1 / 12)) / want < 0.1  # rounding adds 1/12 in variance
    taps = _gaussian_taps(1.0, torch.float64, "cpu").numpy()
    xc = x[:, 2].numpy()
    lag1 = np.mean(xc[..., :-1] * xc[..., 1:]) / np.mean(xc * xc)
    assert abs(lag1 - _lag_correlation(taps, 1) * 9 / (9 + 1 / 12)) < 0.04
    assert torch.equal(SensorModel(rgb_noise=False).rgb(img), torch.full_like(a, 128))
    dark = SensorModel(rgb_noise=False, rgb_gain=0.5).rgb(img)
    assert torch.equal(dark, torch.full_like(a, 64))


# ---------------------------------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    "kwargs",
    [
        {"depth_noise_coeff": -1.0},
        {"edge_jump": float("nan")},
        {"edge_dropout_prob": 1.5},
        {"mixed_pixel_prob": 0.6, "edge_dropout_prob": 0.6},
        {"grazing_start_deg": 90.0},
        {"min_range_m": 5.0, "max_range_m": 4.0},
        {"rgb_noise_std": (-0.1, 0.0, 0.0)},
        {"rgb_noise_std": (0.1, 0.0)},
        {"rgb_gain": 0.0},
    ],
)
def test_bad_settings(kwargs):
    with pytest.raises(ValueError, match="SensorModel"):
        SensorModel(**kwargs)


def test_shape_checks():
    s = SensorModel()
    with pytest.raises(ValueError, match="depth"):
        s.raw_depth(torch.ones(4, 4), CAM)
    with pytest.raises(ValueError, match="x"):
        s.frame_effects(torch.ones(1, 4, 5), torch.ones(1, 4, 4, dtype=torch.bool), torch.ones(1, 4, 4), CAM)
    with pytest.raises(TypeError, match="camera"):
        s.raw_depth(torch.ones(1, 1, 4, 4), MODEL)


def test_empty_and_farless_frames():
    """No surface at all, or a frame with no depth jump: nothing to shadow or widen, no error."""
    s = SensorModel()
    cam = replace(CAM, width=16, height=8, cx=7.5, cy=3.5)
    nothing = torch.full((2, 1, 8, 16), float("nan"), dtype=torch.float64)
    assert bool((s.raw_depth(nothing, cam) == RAW_INVALID).all())
    flat = torch.full((2, 1, 8, 16), 1.2, dtype=torch.float64)
    assert not bool(s.shadow_mask(flat[:, 0], cam).any())
    out = s.raw_depth(flat, cam, generator=torch.Generator().manual_seed(0))
    assert out.shape == flat.shape


def test_silhouettes_beside_holes_read_only_the_scenes_depths():
    """A widened or mixed pixel next to a surface hole reads a depth between the two surfaces, never a
    value of its own (a hole's raw value is not a depth)."""
    s = replace(OFF, speckle_dropout=True, speckle_rate=0.4, edge_effects=True, speckle_scale_m=0.01)
    depth = _plate_scene(KinectV1(), 1.5, 2.5, 200, 440, 100, 380)
    got = raw_to_depth(s.raw_depth(depth, KinectV1(), seed=3), replace(MODEL, max_depth=100.0))
    ok = torch.isfinite(got)
    assert float(ok.double().mean()) > 0.4
    assert float(got[ok].min()) > 1.49 and float(got[ok].max()) < 2.52
