"""dkpos.sim.realism: each measure on synthetic frames whose answer is known in closed form, the edge
cases, the real captures of tests/data/real against the reviewer's note sim-realism.md, and ``dkpos sim-realism``."""

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.cli import main
from dkpos.sim import realism as R
from dkpos.sim.commands_realism import measure_real_captures, read_real_captures
from dkpos.sim.realism_report import TARGETS, Target, format_table, realism_table

REAL = Path(__file__).resolve().parents[1] / "data" / "real"
K = (525.0, 525.0, 319.5, 239.5)
H, W = 480, 640


def _plane(normal, d: float, intr=K, shape=(H, W)) -> np.ndarray:
    """Depth (m) of the plane ``n . X = d`` seen through pinhole ``intr``, and nothing else."""
    fx, fy, cx, cy = intr
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return d / (n[0] * (u - cx) / fx + n[1] * (v - cy) / fy + n[2])


def _true_incidence(normal, intr=K, shape=(H, W)) -> np.ndarray:
    fx, fy, cx, cy = intr
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)
    n = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    c = np.abs(ray @ n) / np.linalg.norm(ray, axis=-1)
    return np.degrees(np.arccos(np.clip(c, 0, 1)))


def _box_on_wall(z_near: float, z_far: float, cols=(200, 400), rows=(100, 300)) -> np.ndarray:
    z = np.full((H, W), z_far)
    z[rows[0] : rows[1], cols[0] : cols[1]] = z_near
    return z


# ----------------------------------------------------------------------------- 1. whole frame


def test_invalid_fraction_counts_nan_inf_and_non_positive():
    z = np.ones((10, 10))
    z[0, :5] = np.nan
    z[1, :3] = np.inf
    z[2, :2] = 0.0
    z[3, :1] = -1.0
    assert R.invalid_fraction(z) == pytest.approx(11 / 100)
    assert R.invalid_fraction(np.full((4, 4), np.nan)) == 1.0
    assert math.isnan(R.invalid_fraction(np.zeros((0, 5))))


def test_interior_invalid_leaves_out_runs_reaching_the_border():
    z = np.ones((40, 60))
    z[:, :6] = np.nan  # a registration band on the left
    z[20:23, 30:33] = np.nan  # one interior blob
    f = R.frame_figures(z, None, K)
    assert f["invalid_frac"] == pytest.approx((40 * 6 + 9) / 2400)
    assert f["invalid_interior_frac"] == pytest.approx(9 / 2400)


# ----------------------------------------------------------------------------- 2. incidence


def test_holes_on_a_tilted_plane_are_found_at_their_incidence():
    # a floor-like plane seen at 35-85 degrees from top to bottom; holes drawn per pixel at a rate
    # that depends on the true incidence: the measure must give back each bin's rate
    normal = (0.0, -math.sin(math.radians(60)), -math.cos(math.radians(60)))
    z = _plane(normal, -1.5)
    inc = _true_incidence(normal)
    rate = np.select([inc < 60, inc < 70, inc < 80], [0.03, 0.05, 0.12], 0.3)
    rng = np.random.default_rng(1)
    holes = rng.random((H, W)) < rate
    zh = np.where(holes, np.nan, z)
    f = R.invalid_by_incidence(zh, K)
    for key, want in (("0_60", 0.03), ("60_70", 0.05), ("70_80", 0.12)):
        assert f[f"pixels_inc_{key}"] > 8000
        # the binomial error of ~10^4 pixels, plus the pixels near a bin boundary whose smoothed
        # normal lands them in the neighbouring bin
        assert f[f"invalid_inc_{key}"] == pytest.approx(want, abs=0.005), key
    # the estimated incidence is the true one wherever it is measured
    ang = R.incidence_angles(R.fill_rows(zh)[0], K)
    ok = np.isfinite(ang)
    assert np.median(np.abs(ang[ok] - inc[ok])) < 0.2


def test_shadow_holes_and_border_bands_are_not_flat_surface_holes():
    z = _box_on_wall(1.0, 2.0)
    z[100:300, 180:200] = np.nan  # a shadow band beside the box: holes at a jump
    z[:, :30] = np.nan  # a band along the border
    f = R.invalid_by_incidence(z, K)
    assert f["invalid_inc_0_60"] == 0.0 and f["pixels_inc_0_60"] > 100_000
    # the note's way counts the band along the border as missing surface
    assert f["invalid_incb_0_60"] > 0.03


def test_fill_rows_interpolates_within_a_surface_and_flags_jumps():
    z = _plane((0.3, 0.0, -1.0), -1.2, shape=(5, 40))
    truth = z.copy()
    z[:, 10:15] = np.nan
    filled, at_jump = R.fill_rows(z)
    np.testing.assert_allclose(filled, truth, rtol=1e-12)  # 1/z is linear along a row of a plane
    assert not at_jump.any()
    b = np.full((3, 20), 2.0)
    b[:, 12:] = 1.0
    b[:, 8:12] = np.nan
    filled, at_jump = R.fill_rows(b)
    assert at_jump[:, 8:12].all() and np.all(filled[:, 8:12] == 2.0)  # the far side
    with pytest.raises(ValueError, match="border"):
        R.fill_rows(b, border="nearest")


# ----------------------------------------------------------------------------- 3. projector shadow


def test_a_shadow_band_of_exactly_the_predicted_width():
    fxb = K[0] * R.BASELINE_M  # 39.375 px m
    w = 16
    z_near = 1.0
    z_far = 1.0 / (1.0 / z_near - w / fxb)  # so that f b (1/z_near - 1/z_far) = 16 px exactly
    z = _box_on_wall(z_near, z_far)
    z[100:300, 200 - w : 200] = np.nan  # the band on the image-left of the box
    f = R.projector_shadow(z, K)
    assert f["shadow_left_jumps"] == 200 and f["shadow_right_jumps"] == 200
    assert f["shadow_left_hole_share"] == 1.0
    assert f["shadow_left_hole_px"] == w
    assert f["shadow_left_predicted_px"] == pytest.approx(w)
    assert f["shadow_left_width_ratio"] == pytest.approx(1.0)
    assert f["shadow_right_hole_share"] == 0.0 and f["shadow_right_hole_px"] == 0.0


def test_what_is_not_a_shadow_jump():
    z = _box_on_wall(1.0, 2.0)  # w = 19.7 px on both sides
    z[400:410, 500:520] = np.nan  # a blob on the wall: same depth on both sides
    z[100:150, 140:200] = np.nan  # a 60 px run beside the box: more than 3 w
    z[150:200, :200] = np.nan  # a run from the border to the box
    f = R.projector_shadow(z, K)
    assert f["shadow_left_jumps"] == 100  # rows 200-300 only
    assert f["shadow_left_hole_share"] == 0.0
    # a slanted floor with a long hole across it: the two ends differ, but by the floor's own slope
    floor = _plane((0.0, -math.sin(math.radians(75)), -math.cos(math.radians(75))), -1.0)
    floor[300:320, 250:290] = np.nan
    g = R.projector_shadow(floor, K)
    assert g["shadow_left_jumps"] == 0 and g["shadow_right_jumps"] == 0
    assert math.isnan(g["shadow_left_hole_share"]) and math.isnan(g["shadow_left_width_ratio"])


def test_a_jump_with_too_small_a_shadow_does_not_count():
    z = _box_on_wall(3.0, 3.3)  # w = 39.375 (1/3 - 1/3.3) = 1.2 px < 4
    f = R.projector_shadow(z, K)
    assert f["shadow_left_jumps"] == 0 and f["shadow_right_jumps"] == 0


# ----------------------------------------------------------------------------- 4. noise


def _ar1_rows(rng, shape, phi):
    e = rng.normal(size=shape)
    x = np.empty(shape)
    x[:, 0] = e[:, 0]
    for k in range(1, shape[1]):
        x[:, k] = phi * x[:, k - 1] + math.sqrt(1 - phi * phi) * e[:, k]
    return x


def _expected_residual_rho(p: int, phi: float) -> float:
    """E[pairs] / E[squares] of the plane-fit residual of AR(1) row noise on a p x p patch, in the form
    the measure normalises it: tr(S M Sigma M) / (p (p-1)) over tr(M Sigma) / p^2."""
    _, X = R._patch_design(p)
    M = np.eye(p * p) - X @ np.linalg.pinv(X)
    idx = np.arange(p * p).reshape(p, p)
    S = np.zeros((p * p, p * p))
    S[idx[:, :-1].ravel(), idx[:, 1:].ravel()] = 1.0
    lag = np.abs(np.arange(p)[:, None] - np.arange(p)[None, :])
    Sigma = np.kron(np.eye(p), phi**lag)  # rows independent, AR(1) along each row
    return (np.trace(S @ M @ Sigma @ M) / (p * (p - 1))) / (np.trace(M @ Sigma) / (p * p))


@pytest.mark.parametrize("phi", [0.0, 0.5, 0.8])
def test_noise_correlation_of_ar1_noise_on_a_plane(phi):
    rng = np.random.default_rng(2)
    z = _plane((0.1, -0.2, -1.0), -1.1) + 0.002 * _ar1_rows(rng, (H, W), phi)  # z about 1.1 m, 2 mm
    for p in (9, 21):
        f = R.depth_noise(z, p)
        assert f[f"noise{p}_patches"] > 300
        assert f[f"noise{p}_rho"] == pytest.approx(_expected_residual_rho(p, phi), abs=0.03)
        key = f"noise{p}_std_mm_1_1.25"
        # the residual keeps the noise's std up to what the plane absorbs: the fraction of the
        # variance left is tr(M Sigma) / p^2
        _, X = R._patch_design(p)
        M = np.eye(p * p) - X @ np.linalg.pinv(X)
        lag = np.abs(np.arange(p)[:, None] - np.arange(p)[None, :])
        left = np.trace(M @ np.kron(np.eye(p), phi**lag)) / (p * p - 3)
        assert f[key] == pytest.approx(2.0 * math.sqrt(left), rel=0.04)


def test_patches_with_a_jump_or_a_hole_are_left_out():
    z = _box_on_wall(1.0, 1.1)  # a 10% jump
    rng = np.random.default_rng(3)
    z = z + 0.001 * rng.normal(size=z.shape)
    z[::9, ::9] = np.nan  # a hole in every patch of the grid but the ones it misses
    assert R.depth_noise(z, 9)["noise9_patches"] == 0
    assert math.isnan(R.depth_noise(z, 9)["noise9_rho"])


# ----------------------------------------------------------------------------- 5. silhouettes


def _edge_frame(cols: np.ndarray) -> np.ndarray:
    """A foreground at 1 m right of column ``cols[v]`` of each row, over a wall at 2 m."""
    u = np.arange(W)[None, :]
    return np.where(u >= cols[:, None], 1.0, 2.0)


def test_raggedness_of_a_staircase_and_of_a_jittered_edge():
    v = np.arange(H)
    assert R.silhouette_edges(_edge_frame(np.full(H, 300)), K)["sil_raggedness_px"] == 0.0
    # a straight edge of slope 1/3 px per row drawn in pixels: second differences 0, +1, -1: sqrt(2/3)
    stair = R.silhouette_edges(_edge_frame(200 + v // 3), K)
    assert stair["sil_raggedness_px"] == pytest.approx(math.sqrt(2 / 3), abs=0.01)
    # i.i.d. jitter of -1, 0, +1 px: the second difference has variance 6 * 2/3
    rng = np.random.default_rng(4)
    jit = R.silhouette_edges(_edge_frame(300 + rng.integers(-1, 2, H)), K)
    assert jit["sil_raggedness_px"] == pytest.approx(2.0, rel=0.06)
    assert jit["sil_edge_samples"] > 0.9 * H


def test_mixed_depth_pixels_per_jump():
    z = _box_on_wall(1.0, 2.0)
    z[100:300:4, 199] = 1.5  # a pixel half-way in depth at the left edge of every 4th row
    f = R.silhouette_edges(z, K)
    # 50 mixed pixels; jumps: 200 rows x 2 edges, plus one more in each row the mixed pixel splits
    assert f["sil_mixed_frac"] == pytest.approx(50 / (400 + 50))
    clean = R.silhouette_edges(_box_on_wall(1.0, 2.0), K)
    assert clean["sil_mixed_frac"] == 0.0


@pytest.mark.parametrize("k", [0, 2, 3])
def test_foreground_widening_against_a_narrower_colour_foreground(k):
    z = _box_on_wall(1.0, 2.0)
    rgb = np.full((H, W, 3), 90, np.uint8)
    rgb[100:300, 200 + k : 400 - k] = 170  # the object, k px narrower on each side in colour
    f = R.silhouette_edges(z, K, rgb, registered=True)
    assert f["sil_widening_px"] == pytest.approx(k)
    assert f["sil_widening_bg_left_px"] == pytest.approx(k) and f["sil_widening_bg_right_px"] == pytest.approx(k)
    assert math.isnan(R.silhouette_edges(z, K, rgb, registered=False)["sil_widening_px"])


# ----------------------------------------------------------------------------- 6. range


def test_depth_range():
    z = np.linspace(0.5, 8.0, H * W).reshape(H, W)
    z[0, :10] = np.nan
    f = R.depth_range(z)
    assert f["range_min_m"] == pytest.approx(z[0, 10]) and f["range_max_m"] == 8.0
    assert f["range_q0001_m"] == pytest.approx(0.5 + 7.5 * 1e-4, abs=1e-3)
    assert f["range_q9999_m"] == pytest.approx(8.0 - 7.5 * 1e-4, abs=1e-3)


# ----------------------------------------------------------------------------- 7. colour


def test_immerkaer_noise_level_per_channel():
    rng = np.random.default_rng(5)
    v, u = np.mgrid[0:H, 0:W]
    base = 60.0 + 0.1 * u + 0.05 * v + 25.0 * (u > 320)  # a ramp with one edge the flattest blocks avoid
    sig = (0.8, 1.5, 2.5)
    img = np.stack([base + rng.normal(0, s, (H, W)) for s in sig], -1)
    img = np.clip(np.floor(img + 0.5), 0, 255).astype(np.uint8)
    f = R.colour_stats(img)
    for ch, s in zip("rgb", sig):
        # the 8-bit rounding adds its variance 1/12; picking the flattest blocks costs ~3%
        assert f[f"col_noise_{ch}"] == pytest.approx(math.sqrt(s * s + 1 / 12), rel=0.06)
        assert f[f"col_noise_rho_{ch}"] < 0.0  # white noise
    mean = img.reshape(-1, 3).astype(np.float64).mean(0)
    assert f["col_mean"] == pytest.approx(mean.mean())
    assert f["col_rg"] == pytest.approx(mean[0] / mean[1]) and f["col_bg"] == pytest.approx(mean[2] / mean[1])


def test_smoothed_colour_noise_is_correlated_and_clipping_is_counted():
    rng = np.random.default_rng(6)
    n = rng.normal(size=(H + 2, W + 2))
    n = 0.25 * n[:, :-2] + 0.5 * n[:, 1:-1] + 0.25 * n[:, 2:]  # a [1 2 1] / 4 blur along rows
    n = 0.25 * n[:-2] + 0.5 * n[1:-1] + 0.25 * n[2:]  # and columns, as demosaicing smooths
    img = np.clip(np.floor(100 + 3 * n / n.std() + 0.5), 0, 255).astype(np.uint8)
    img = np.stack([img] * 3, -1)
    img[:10, :W] = 255
    img[10:12, :W] = 0
    f = R.colour_stats(img)
    assert f["col_noise_rho_g"] > 0.3
    assert f["col_clipped_frac"] == pytest.approx(12 / H)


# ----------------------------------------------------------------------------- 8. registration


@pytest.mark.parametrize("k", [-3, 0, 4])
def test_registration_shift_of_a_shifted_colour_image(k):
    z = _box_on_wall(1.0, 2.0)
    z[100:300, 180:200] = np.nan  # a shadow: the depth edge stays at the box
    rgb = np.full((H, W, 3), 80, np.uint8)
    rgb[100:300, 200 + k : 400 + k] = 180
    rgb[350:400, 450 + k : 470 + k] = 30  # colour texture with no depth edge weighs nothing
    assert R.registration_shift(z, rgb) == pytest.approx(k, abs=0.01)
    assert math.isnan(R.registration_shift(z, rgb, registered=False))


# ----------------------------------------------------------------------------- edge cases


@pytest.mark.parametrize(
    "depth",
    [
        np.full((H, W), np.nan),
        np.full((H, W), 1.5),
        np.ones((1, 1)),
        np.ones((2, 3)),
        np.full((5, 5), np.nan),
        np.zeros((0, 0)),
        np.zeros((0, 7)),
    ],
    ids=["all-nan", "constant", "1x1", "2x3", "5x5-nan", "0x0", "0x7"],
)
def test_degenerate_frames_give_nan_not_exceptions(depth):
    rgb = np.full((*depth.shape, 3), 128, np.uint8)
    f = R.frame_figures(depth, rgb, K, registered=True)
    assert all(isinstance(v, float) for v in f.values())
    for key in ("shadow_left_hole_share", "noise9_rho", "sil_raggedness_px", "reg_shift_px", "invalid_inc_0_60"):
        assert math.isnan(f[key]) or (key == "invalid_inc_0_60" and depth.size and np.isfinite(depth).all())
    if depth.size:
        assert f["invalid_frac"] == float(np.isnan(depth).mean())


def test_pooled_figures_of_no_frames_and_bad_shapes():
    f = R.pooled_figures([])
    assert f["frames"] == 0.0 and math.isnan(f["invalid_frac"]) and math.isnan(f["noise9_rho"])
    with pytest.raises(ValueError, match="depth"):
        R.frame_figures(np.ones((2, 3, 4)))
    with pytest.raises(ValueError, match="rgb"):
        R.colour_stats(np.ones((4, 4)))


def test_pooling_two_frames_counts_their_samples_together():
    a = _box_on_wall(1.0, 2.0)
    b = a.copy()
    b[100:300, 180:200] = np.nan
    fa = R.projector_shadow(a, K)
    fb = R.projector_shadow(b, K)
    both = R.pooled_figures([R.Frame(a, None, K), R.Frame(b, None, K)])
    assert both["shadow_left_jumps"] == fa["shadow_left_jumps"] + fb["shadow_left_jumps"]
    assert both["shadow_left_hole_share"] == pytest.approx(0.5)


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(0, 30),
    w=st.integers(0, 30),
    holes=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_any_small_frame_gives_figures_in_range(h, w, holes, seed):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.5, 4.0, (h, w))
    z[rng.random((h, w)) < holes] = np.nan
    rgb = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    f = R.frame_figures(z, rgb, K)
    for key, v in f.items():
        assert isinstance(v, float), key
        if key.endswith(("_frac", "_share")) or key.startswith("invalid_inc"):
            assert math.isnan(v) or 0.0 <= v <= 1.0, key


# ----------------------------------------------------------------------------- the real captures


@pytest.fixture(scope="module")
def real():
    return measure_real_captures(REAL)


def test_all_three_captures_are_read(real):
    frames = read_real_captures(REAL)
    assert set(real) == {"tum", "nyu", "pcl"} and set(frames) == set(real)
    assert frames["tum"].registered and frames["pcl"].registered and not frames["nyu"].registered
    assert all(f.depth.shape == (480, 640) and f.rgb.shape == (480, 640, 3) for f in frames.values())


def test_real_captures_whole_frame_invalid_share(real):
    for name, f in real.items():
        assert 0.05 <= f["invalid_frac"] <= 0.25, name
    # the reviewer's note (sim-realism.md), section 3: 19.2%, 7.2%, 21.4%
    for name, note in (("tum", 0.192), ("nyu", 0.072), ("pcl", 0.214)):
        assert real[name]["invalid_frac"] == pytest.approx(note, abs=0.001)


def test_the_nyu_frame_shows_a_one_sided_projector_shadow(real):
    f = real["nyu"]  # unregistered: the IR camera's own geometry
    assert f["shadow_left_hole_share"] >= 0.8
    assert 0.9 <= f["shadow_left_width_ratio"] <= 1.4
    assert f["shadow_left_hole_px"] == pytest.approx(12.7, abs=1.0)  # the note: 91%, 12.7 px, 1.17x
    # the other side: the note's 26% / 2.3 px
    assert f["shadow_right_hole_share"] <= 0.3 and f["shadow_right_hole_px"] <= 2.5
    # the PCL cloud: holes on both sides, wider on the left (the note: 82% / 7.9 px and 83% / 3.8 px)
    p = real["pcl"]
    assert p["shadow_left_hole_share"] == pytest.approx(0.82, abs=0.03)
    assert p["shadow_left_hole_px"] == pytest.approx(7.9, abs=0.5)
    assert p["shadow_right_hole_px"] == pytest.approx(3.8, abs=0.5)


# the reviewer's note (sim-realism.md), section 1: the median 9x9 residual std (mm) per distance bin
_NOTE_NOISE = {
    "tum": {"1.25_1.5": 3.00, "1.5_2": 3.81, "2_2.5": 6.18, "2.5_3": 7.92, "3_4": 10.3},
    "nyu": {"1.25_1.5": 2.63, "1.5_2": 2.87, "2_2.5": 6.66, "2.5_3": 8.68, "3_4": 12.6, "4_5": 25.4},
    "pcl": {"0.6_0.8": 0.96, "0.8_1": 1.50, "1_1.25": 2.65, "1.25_1.5": 3.62, "1.5_2": 5.69},
}


def test_real_noise_structure(real):
    for name, f in real.items():
        assert 0.2 <= f["noise9_rho"] <= 0.7, name
        assert f["noise21_rho"] > f["noise9_rho"]  # the error is blobs several pixels wide
        for key, note in _NOTE_NOISE[name].items():
            # 1.5-2 m of the PCL cloud and 4-5 m of NYU hold few patches: 12%
            assert f[f"noise9_std_mm_{key}"] == pytest.approx(note, rel=0.12), (name, key)


def test_real_silhouettes_and_colour(real):
    note_grey = {"tum": (1.08, 0.94), "nyu": (1.00, 1.00), "pcl": (1.10, 0.91)}
    for name, f in real.items():
        assert 0.8 <= f["sil_raggedness_px"] <= 1.0, name  # the note: 0.83-0.96
        assert 0.015 <= f["sil_mixed_frac"] <= 0.045, name  # the note: 2-4%
        assert f["col_rg"] == pytest.approx(note_grey[name][0], abs=0.01)
        assert f["col_bg"] == pytest.approx(note_grey[name][1], abs=0.01)
        for ch in "rgb":
            assert 0.2 <= f[f"col_noise_{ch}"] <= 1.2, (name, ch)
        assert f["col_noise_rho_g"] > 0.3  # demosaiced: spatially correlated
        assert 60 <= f["col_mean"] <= 120
    assert real["pcl"]["range_min_m"] == pytest.approx(0.50, abs=0.01)
    assert real["tum"]["range_max_m"] == pytest.approx(9.33, abs=0.01)
    assert real["nyu"]["range_max_m"] == pytest.approx(6.69, abs=0.01)
    assert real["pcl"]["sil_widening_px"] > 0.0 and math.isnan(real["nyu"]["sil_widening_px"])


def test_the_notes_flat_surface_figures_count_the_border_bands(real):
    # the note's 8-12% (TUM) and 6-33% (PCL) at 0-60 degrees come back only when the runs reaching the
    # border (the registration band) count as missing surface; away from them it is ~1%
    assert 0.08 <= real["tum"]["invalid_incb_0_60"] <= 0.12
    assert 0.06 <= real["pcl"]["invalid_incb_0_60"] <= 0.33
    for f in real.values():
        assert f["invalid_inc_0_60"] < 0.02


# ----------------------------------------------------------------------------- the table and the command


def test_realism_table_verdicts():
    real = {"tum": {"invalid_frac": 0.19, "noise9_std_mm_1_1.25": 2.0}, "nyu": {"noise9_std_mm_1_1.25": 3.0}}
    sim = {"invalid_frac": 0.005, "noise9_std_mm_1_1.25": 2.9, "reg_shift_px": 0.1, "shadow_left_hole_share": 0.9}
    rows = {r["key"]: r for r in realism_table(real, sim)}
    assert rows["invalid_frac"]["verdict"] == "not within"
    assert rows["reg_shift_px"]["verdict"] == "within target"
    assert rows["shadow_left_hole_share"]["verdict"] == "within target" and rows["shadow_left_hole_share"]["hi"] is None
    # relative to the real mean (2.5 mm): 2.0-3.0 mm
    r = rows["noise9_std_mm_1_1.25"]
    assert (r["lo"], r["hi"], r["verdict"]) == (pytest.approx(2.0), pytest.approx(3.0), "within target")
    assert rows["noise9_rho"]["verdict"] == "-"  # no figure
    assert rows["invalid_interior_frac"]["verdict"] == "-"  # no target
    text = format_table(list(rows.values()), list(real))
    lines = text.splitlines()
    assert lines[0] == "| artefact | TUM | NYU raw | dkpos sim | target | verdict |"
    assert len(lines) == len(TARGETS) + 2 and all(line.count("|") == 7 for line in lines)
    custom = realism_table({}, {"x": 5.0}, [Target("x", "x", 1.0, 2.0)])
    assert custom[0]["verdict"] == "not within"


def test_targets_are_known_figures():
    keys = set(R.frame_figures(np.ones((30, 30)), np.zeros((30, 30, 3), np.uint8), K))
    assert {t.key for t in TARGETS} <= keys


def test_the_command_quick(tmp_path, capsys):
    out = tmp_path / "figures.json"
    t = time.perf_counter()
    assert main(["sim-realism", "--quick", "--json", str(out)]) == 0
    assert time.perf_counter() - t < 60
    text = capsys.readouterr().out
    assert "| artefact | TUM | NYU raw | PCL | dkpos sim | target | verdict |" in text
    data = json.loads(out.read_text())
    assert set(data["real"]) == {"tum", "nyu", "pcl"} and data["simulator"]["frames"] >= 4
    assert data["real"]["nyu"]["invalid_frac"] == pytest.approx(0.0723, abs=1e-3)
    assert {r["key"] for r in data["rows"]} == {t.key for t in TARGETS}
    assert data["settings"]["quick"] is True


def test_the_command_rejects_a_missing_folder(tmp_path, capsys):
    assert main(["sim-realism", "--quick", "--real", str(tmp_path / "nowhere")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert main(["sim-realism", "--quick", "--real", str(tmp_path)]) == 2
    assert "none of the" in capsys.readouterr().err


def test_the_simulator_matches_the_kinect_where_the_captures_agree():
    """The default sensor on a few full-resolution views of the comparable scene: every figure on which
    the real captures agree comes out as theirs (the shadow band, its other side, the noise structure,
    ragged edges, the range, registered colour and depth). Bounds are the captures' spread widened by
    the sampling error of 4 views."""
    from dkpos.sim.realism_report import measure_simulator

    sim = measure_simulator(views=3, wall_views=1, far=True, seed=1)
    assert 0.07 <= sim["invalid_frac"] <= 0.20
    assert 0.01 <= sim["invalid_interior_frac"] <= 0.05  # real 2.2-3.6%
    assert sim["invalid_inc_0_60"] <= 0.03  # real 0.2-1.3%
    assert sim["shadow_left_hole_share"] >= 0.85 and 0.95 <= sim["shadow_left_width_ratio"] <= 1.25
    assert sim["shadow_right_hole_share"] <= 0.30 and sim["shadow_right_hole_px"] <= 2.0
    assert 0.4 <= sim["noise9_rho"] <= 0.65 and 0.55 <= sim["noise21_rho"] <= 0.8
    assert 0.75 <= sim["sil_raggedness_px"] <= 1.05
    assert -0.5 <= sim["sil_widening_bg_left_px"] <= 0.5 and 0.4 <= sim["sil_widening_bg_right_px"] <= 1.4
    assert sim["range_min_m"] >= 0.49 and sim["range_q9999_m"] >= 6.5  # nothing nearer than 0.5 m is read
    assert abs(sim["reg_shift_px"]) <= 0.5
    assert sim["col_noise_rho_g"] >= 0.25 and all(0.2 <= sim[f"col_noise_{c}"] <= 1.2 for c in "rgb")
