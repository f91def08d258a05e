"""Distal-tip measurement and tracker: blob tips against scikit-image, closed forms, a synthetic arm."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import median_abs_deviation
from skimage.measure import label, regionprops

from dkpos.studies.distal import (
    DistalTrackerConfig,
    blob_tips,
    calibrate_tip_model,
    radial_correction,
    track_distal,
    track_distal_masks,
)


def _reference_tips(mask: np.ndarray, anchor: np.ndarray, radius: float, k: int, connectivity: int):
    """Per-region loop with scikit-image: the farthest pixel(s) from the anchor, the centroid of the pixels near it."""
    props = regionprops(label(mask, connectivity=2 if connectivity == 8 else 1))
    out = []
    for p in props:
        uv = p.coords[:, ::-1].astype(np.float64)  # (row, col) -> (u, v)
        d = np.hypot(uv[:, 0] - anchor[0], uv[:, 1] - anchor[1])
        far = uv[d == d.max()].mean(axis=0)
        near = ((uv - far) ** 2).sum(axis=1) <= radius**2
        out.append((-d.max(), p.label, uv[near].mean(axis=0), d.max(), p.area))
    out.sort(key=lambda x: (x[0], x[1]))  # farthest reach first, then label (raster) order
    return out[:k]


@pytest.mark.parametrize("connectivity", [8, 4])
def test_blob_tips_match_a_skimage_reference(connectivity):
    gen = torch.Generator().manual_seed(1)
    masks = torch.rand((2, 3, 1, 21, 26), generator=gen) > 0.6
    masks[1, 1] = False  # a frame without motion
    anchor = torch.tensor([[-4.3, 30.7], [12.2, -3.9]], dtype=torch.float64)
    k, radius = 5, 3.5
    tips, reach, area, ok = blob_tips(masks, anchor, radius, max_blobs=k, connectivity=connectivity)
    assert tips.shape == (2, 3, k, 2) and tips.dtype == torch.float64 and area.dtype == torch.int64
    for i in range(2):
        for j in range(3):
            ref = _reference_tips(masks[i, j, 0].numpy(), anchor[i].numpy(), radius, k, connectivity)
            n = len(ref)
            assert ok[i, j].tolist() == [True] * n + [False] * (k - n)
            if n:
                np.testing.assert_allclose(tips[i, j, :n].numpy(), np.stack([r[2] for r in ref]), atol=1e-9)
                np.testing.assert_allclose(reach[i, j, :n].numpy(), [r[3] for r in ref], atol=1e-9)
                np.testing.assert_array_equal(area[i, j, :n].numpy(), [r[4] for r in ref])
            assert (tips[i, j, n:] == 0).all() and (reach[i, j, n:] == -1).all()


def test_blob_tip_of_a_disc_is_the_lens_centroid():
    # a disc of radius R seen from far away along +u: its farthest pixel is c + R e; the pixels within R of
    # it form the lens of two radius-R discs R apart, whose centroid is, by symmetry, c + R/2 e
    h, w, rad = 61, 61, 12.0
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    disc = ((xx - 30) ** 2 + (yy - 30) ** 2) <= rad**2
    anchor = torch.tensor([[-1000.0, 30.0]], dtype=torch.float64)
    tips, reach, area, ok = blob_tips(disc[None, None, None], anchor, rad, max_blobs=1)
    assert ok.all() and int(area) == int(disc.sum())
    np.testing.assert_allclose(tips[0, 0, 0].numpy(), [30 + rad / 2, 30.0], atol=0.5)
    assert float(reach) == pytest.approx(1000.0 + 30 + rad)


def test_blob_tips_input_checks_and_empty_frames():
    masks = torch.zeros((1, 2, 1, 8, 9), dtype=torch.bool)
    tips, reach, area, ok = blob_tips(masks, torch.zeros(1, 2), 2.0, max_blobs=3)
    assert not ok.any() and (tips == 0).all() and (reach == -1).all() and (area == 0).all()
    with pytest.raises(TypeError, match="masks"):
        blob_tips(masks.float(), torch.zeros(1, 2), 2.0)
    with pytest.raises(ValueError, match="masks"):
        blob_tips(masks[0], torch.zeros(1, 2), 2.0)
    with pytest.raises(ValueError, match="anchor"):
        blob_tips(masks, torch.zeros(2, 2), 2.0)
    with pytest.raises(ValueError, match="anchor"):
        blob_tips(masks, torch.tensor([[float("nan"), 0.0]]), 2.0)
    with pytest.raises(ValueError, match="radius"):
        blob_tips(masks, torch.zeros(1, 2), 0.0)
    with pytest.raises(ValueError, match="max_blobs"):
        blob_tips(masks, torch.zeros(1, 2), 2.0, max_blobs=0)


def test_radial_correction_closed_form_and_gradcheck():
    p = torch.tensor([[[10.0, 0.0], [0.0, 0.0], [0.0, -4.0]]], dtype=torch.float64)
    out = radial_correction(p, torch.zeros(1, 2, dtype=torch.float64), 2.0, 3.0)
    # along +u: (12, 3); on the anchor: unchanged; along -v: e = (0,-1), n = (1, 0) -> (3, -6)
    np.testing.assert_allclose(out[0].numpy(), [[12.0, 3.0], [0.0, 0.0], [3.0, -6.0]], atol=1e-12)
    gen = torch.Generator().manual_seed(0)
    pts = (20 * torch.rand((2, 3, 2), generator=gen, dtype=torch.float64) + 5).requires_grad_()
    anc = torch.rand((2, 2), generator=gen, dtype=torch.float64).requires_grad_()
    al = torch.tensor(-2.0, dtype=torch.float64, requires_grad=True)
    ac = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(radial_correction, (pts, anc, al, ac))
    with pytest.raises(ValueError, match="points"):
        radial_correction(torch.zeros(3), torch.zeros(2), 1.0, 1.0)
    with pytest.raises(TypeError, match="points"):
        radial_correction(torch.zeros(3, 2, dtype=torch.int64), torch.zeros(2), 1.0, 1.0)


@settings(max_examples=40, deadline=None)
@given(
    u=st.floats(-300, 300),
    v=st.floats(-300, 300),
    along=st.floats(-20, 20),
    across=st.floats(-20, 20),
)
def test_radial_correction_moves_along_and_across_the_base_direction(u, v, along, across):
    p = torch.tensor([u, v], dtype=torch.float64)
    a = torch.tensor([1.5, -2.5], dtype=torch.float64)
    d = p - a
    if float(d.norm()) < 1e-3:
        return
    out = radial_correction(p, a, along, across)
    e = d / d.norm()
    n = torch.stack([-e[1], e[0]])
    assert torch.isfinite(out).all()
    assert float(((out - p) * e).sum()) == pytest.approx(along, abs=1e-9)
    assert float(((out - p) * n).sum()) == pytest.approx(across, abs=1e-9)


def test_calibrate_tip_model_recovers_a_radial_bias():
    gen = torch.Generator().manual_seed(0)
    b, t = 4, 50
    anchor = torch.tensor([[320.0, 500.0]]).expand(b, 2).double()
    ang = torch.rand((b, t), generator=gen, dtype=torch.float64) * 2.0 - 2.6  # up and to the sides
    rad = 150 + 100 * torch.rand((b, t), generator=gen, dtype=torch.float64)
    tip = anchor[:, None] + rad[..., None] * torch.stack([ang.cos(), ang.sin()], -1)
    e = torch.stack([ang.cos(), ang.sin()], -1)
    n = torch.stack([-e[..., 1], e[..., 0]], -1)
    noise = torch.randn((b, t, 2), generator=gen, dtype=torch.float64) * torch.tensor([4.0, 2.0], dtype=torch.float64)
    truth = tip + (-3.0 + noise[..., :1]) * e + (2.0 + noise[..., 1:]) * n
    truth[0, :5] += 200.0  # association errors: not inliers
    valid = torch.ones((b, t), dtype=torch.bool)
    valid[1, ::3] = False
    m = calibrate_tip_model(tip, valid, truth, anchor)
    use = valid.clone()
    use[0, :5] = False
    al, ac = noise[..., 0][use].numpy() - 3.0, noise[..., 1][use].numpy() + 2.0
    assert m.frames == int(use.sum())
    assert m.along == pytest.approx(np.median(al), abs=1e-9) and m.across == pytest.approx(np.median(ac), abs=1e-9)
    assert m.sd_along == pytest.approx(median_abs_deviation(al, scale="normal"), rel=1e-6)
    assert m.sd_across == pytest.approx(median_abs_deviation(ac, scale="normal"), rel=1e-6)
    with pytest.raises(ValueError, match="tips"):
        calibrate_tip_model(tip, torch.zeros_like(valid), truth, anchor)
    with pytest.raises(ValueError, match="truth"):
        calibrate_tip_model(tip, valid, truth[:, :3], anchor)


def test_config_yaml_and_validation():
    # the values calibrated on dkpos.sim.sample_scenes(16, seed=101) (configs/tracking_distal.yaml held them)
    d = DistalTrackerConfig()
    assert (d.tip_radius, d.along_offset, d.across_offset, d.measurement_noise_var) == (16.0, -2.1, 2.5, 16.0)
    fc = DistalTrackerConfig().filter_config()
    assert fc.motion_model == "position_velocity" and fc.gate is None and fc.num_particles == 100
    for bad in ({"gate": 0.0}, {"switch_after": 0}, {"tip_radius": -1.0}, {"along_offset": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            DistalTrackerConfig(**bad)


def _synthetic_arm(b=4, t=60, seed=0):
    """A gripper moving at constant velocity away from the base, seen as the distal tip with 3 px noise;
    a proximal link's blob behind it; in frames 30-33 the gripper is not seen and the link is the distal blob."""
    gen = torch.Generator().manual_seed(seed)
    base = torch.tensor([[320.0, 470.0]]).expand(b, 2).clone()
    k = torch.arange(t, dtype=torch.float32)[:, None]
    start = torch.tensor([300.0, 300.0]) + 20 * torch.rand((b, 1, 2), generator=gen)
    truth = start + k * torch.tensor([1.5, -0.8])
    tip = truth + 3.0 * torch.randn((b, t, 2), generator=gen)
    link = base[:, None] + 0.5 * (truth - base[:, None]) + 2.0 * torch.randn((b, t, 2), generator=gen)
    cand = torch.stack([tip, link], dim=2)
    ok = torch.ones((b, t, 2), dtype=torch.bool)
    gone = slice(30, 34)
    cand[:, gone, 0] = cand[:, gone, 1]
    ok[:, gone, 1] = False
    ok[:, :3] = False  # no motion yet
    return torch.where(ok[..., None], cand, torch.zeros(())), ok, truth, base


def test_track_distal_holds_through_a_lost_gripper_and_beats_its_observation():
    cand, ok, truth, base = _synthetic_arm()
    res = track_distal(cand, ok, base, DistalTrackerConfig(), generator=torch.Generator().manual_seed(0))
    assert res.center.shape == truth.shape and torch.isfinite(res.center).all()
    assert not res.tracked[:, :3].any() and res.tracked[:, 3:].all()
    raw = (cand[:, :, 0] - truth).norm(dim=-1)
    err = (res.center - truth).norm(dim=-1)
    frames = ok[:, :, 0] & res.tracked
    assert err[frames].mean() < 0.8 * raw[frames].mean()
    assert torch.quantile(err[frames], 0.95) < torch.quantile(raw[frames], 0.95)
    # while only the link is seen the tracker coasts on its prediction: it neither follows nor switches to it
    assert err[:, 30:34].max() < 15.0 < raw[:, 30:34].min()
    assert not res.observed[:, 30:34].any() and not res.switched.any()
    assert res.observed[:, 3:30].all() and res.observed[:, 34:].all()
    again = track_distal(cand, ok, base, DistalTrackerConfig(), generator=torch.Generator().manual_seed(0))
    assert torch.equal(again.center, res.center)


@pytest.mark.parametrize("rule", ["beyond", "held", "coasted"])
def test_track_distal_redraws_the_track_on_the_distal_tip(rule):
    # the track starts on the link's blob (the only one in frames 3-9); from frame 10 the gripper's blob is the
    # distal one. "beyond": it reaches farther than the track by more than distal_margin; "held": the link's blob,
    # still seen, sits at the track's prediction; "coasted": neither (no margin, the link unseen), so the filter
    # coasts switch_after frames, then re-draws
    cand, ok, truth, base = _synthetic_arm(b=2)
    cand[:, 3:10, 0] = cand[:, 3:10, 1]
    ok[:, 3:10, 1] = False
    cfg = DistalTrackerConfig() if rule == "beyond" else DistalTrackerConfig(distal_margin=1e6)
    if rule == "coasted":  # (a short coast: over a long one the cloud spreads until the gate takes the tip in)
        ok[:, 10:, 1] = False
        cfg = DistalTrackerConfig(distal_margin=1e6, switch_after=3)
    res = track_distal(cand, ok, base, cfg, generator=torch.Generator().manual_seed(1))
    at = 10 + (cfg.switch_after - 1 if rule == "coasted" else 0)
    assert res.switched[:, at].all() and not res.switched[:, :at].any() and not res.switched[:, at + 1 : 30].any()
    assert not res.observed[:, 10:at].any()  # coasting: predict only
    assert ((res.center[:, at] - truth[:, at]).norm(dim=-1) < 15).all()
    np.testing.assert_array_equal(res.observations[:, at].numpy(), cand[:, at, 0].numpy())


def test_track_distal_degenerate_inputs():
    cand, ok, truth, base = _synthetic_arm(b=2, t=12)
    res = track_distal(cand, torch.zeros_like(ok), base)
    assert not res.tracked.any() and not res.observed.any() and torch.isfinite(res.center).all()
    assert torch.isnan(res.observations).all()
    bad = cand.clone()
    bad[0, 5, 0] = float("nan")  # a NaN candidate counts as missing
    res = track_distal(bad, ok, base, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(res.center).all() and not res.observed[0, 5]
    with pytest.raises(ValueError, match="candidates"):
        track_distal(cand[0], ok[0], base)
    with pytest.raises(ValueError, match="valid"):
        track_distal(cand, ok[:, :, :1], base)
    with pytest.raises(TypeError, match="valid"):
        track_distal(cand, ok.float(), base)
    with pytest.raises(ValueError, match="anchor"):
        track_distal(cand, ok, base[:1])
    with pytest.raises(TypeError, match="cfg"):
        track_distal(cand, ok, base, cfg=object())
    out64 = track_distal(cand.double(), ok, base.double(), generator=torch.Generator().manual_seed(0))
    assert out64.center.dtype == torch.float64


def test_plot_tracking_takes_a_distal_track():
    from dkpos.viz.tracking import plot_tracking

    cand, ok, truth, base = _synthetic_arm(b=1, t=15)
    res = track_distal(
        cand, ok, base, DistalTrackerConfig(num_particles=10), generator=torch.Generator().manual_seed(0)
    )
    assert res.particles.shape == (1, 15, 10, 4)
    fig = plot_tracking(res, truth, show_observations=True)
    ax_a, ax_b = fig.axes
    assert "frame 3" in ax_a.get_title()  # the first tracked frame
    np.testing.assert_allclose(ax_a.collections[0].get_offsets(), res.particles[0, 3, :, :2].numpy())
    lines = {ln.get_label(): ln.get_xydata() for ln in ax_b.lines}
    np.testing.assert_allclose(lines["particle centre"], res.center[0, 3:].numpy())


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    h=st.integers(1, 12),
    w=st.integers(1, 12),
    k=st.integers(1, 6),
    density=st.floats(0.0, 1.0),
    radius=st.floats(0.5, 8.0),
)
def test_blob_tips_properties(seed, h, w, k, density, radius):
    from scipy import ndimage

    gen = torch.Generator().manual_seed(seed)
    masks = torch.rand((1, 2, 1, h, w), generator=gen) < density
    anchor = torch.randn((1, 2), generator=gen, dtype=torch.float64) * 20
    tips, reach, area, ok = blob_tips(masks, anchor, radius, max_blobs=k)
    for j in range(2):
        _, n = ndimage.label(masks[0, j, 0].numpy(), structure=np.ones((3, 3)))
        assert int(ok[0, j].sum()) == min(n, k) and ok[0, j].tolist() == sorted(ok[0, j].tolist(), reverse=True)
    r = reach[ok]
    assert (reach[..., 1:] <= reach[..., :-1]).all()  # farthest reach first
    # a centroid of pixels no farther than the reach lies no farther than the reach (convexity)
    assert ((tips - anchor[:, None, None]).norm(dim=-1)[ok] <= r + 1e-9).all()
    assert (area[ok] >= 1).all() and int(area.sum()) <= int(masks.sum())
    assert torch.isfinite(tips).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), t=st.integers(1, 12), k=st.integers(1, 4), p=st.floats(0.0, 1.0))
def test_track_distal_properties(seed, t, k, p):
    gen = torch.Generator().manual_seed(seed)
    cand = 640 * torch.rand((3, t, k, 2), generator=gen)
    ok = torch.rand((3, t, k), generator=gen) < p
    ok = torch.sort(ok.int(), dim=-1, descending=True).values.bool()  # valid candidates first, as blob_tips gives
    cand[0, 0, 0] = float("inf")  # a non-finite candidate counts as missing
    res = track_distal(cand, ok, torch.zeros(3, 2), DistalTrackerConfig(num_particles=8), generator=gen)
    assert torch.isfinite(res.center).all()
    seen = ok[:, :, 0] & torch.isfinite(cand[:, :, 0]).all(-1)
    assert not (res.observed & ~seen).any() and not (res.switched & ~res.observed).any()
    assert (res.tracked == (seen.cumsum(dim=1) > 0)).all()  # tracked from the first seen tip on
    assert torch.isnan(res.observations[~res.observed]).all()
    assert torch.equal(res.observations[res.observed], cand[:, :, 0][res.observed])


def test_track_distal_masks_is_the_composition():
    # a disc moving right, away from a base on the left, in 2x downscaled masks
    b, t, h, w = 2, 8, 40, 60
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    cu = 15 + 2 * torch.arange(t, dtype=torch.float64)
    masks = ((xx - cu[:, None, None]) ** 2 + (yy - 20) ** 2 <= 25)[None, :, None].expand(b, t, 1, h, w).clone()
    masks[1, 2] = False
    anchor = torch.tensor([[-20.0, 40.0], [-30.0, 38.0]], dtype=torch.float64)  # 640x480 pixels
    cfg = DistalTrackerConfig(num_particles=16)
    res = track_distal_masks(masks, anchor, cfg, scale=2, generator=torch.Generator().manual_seed(0))
    tips, _, _, ok = blob_tips(masks, (anchor + 0.5) / 2 - 0.5, cfg.tip_radius / 2, cfg.max_blobs)
    cand = radial_correction((tips + 0.5) * 2 - 0.5, anchor, cfg.along_offset, cfg.across_offset)
    cand = torch.where(ok[..., None], cand, torch.zeros_like(cand))
    ref = track_distal(cand, ok, anchor, cfg, generator=torch.Generator().manual_seed(0))
    assert torch.equal(res.center, ref.center) and torch.equal(res.observed, ref.observed)
    assert not res.observed[1, 2] and res.center.dtype == torch.float64
    with pytest.raises(ValueError, match="scale"):
        track_distal_masks(masks, anchor, cfg, scale=0)
    with pytest.raises(TypeError, match="cfg"):
        track_distal_masks(masks, anchor, cfg=1)
