"""Tracker accuracy evaluation: blob candidates against scikit-image, the error table, a simulated check."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage.measure import label, regionprops

from dkpos.studies.distal import DistalTrackerConfig, calibrate_tip_model, radial_correction
from dkpos.studies.tracking_accuracy import (
    DISTAL_TIP_ROW,
    SimulatedTracks,
    accuracy_table,
    blob_candidates,
    calibrate,
    distal_blob,
    distal_tip_candidates,
    simulate_tracks,
    tracker_configs,
    tracking_errors,
)
from dkpos.tracking import ParticleFilterConfig, run_filter


def test_blob_candidates_match_skimage_regionprops():
    gen = torch.Generator().manual_seed(0)
    masks = torch.rand((2, 3, 1, 20, 27), generator=gen) > 0.62
    masks[1, 2] = False  # a frame without motion
    k = 4
    uv, area, ok = blob_candidates(masks, max_blobs=k)
    assert uv.shape == (2, 3, k, 2) and area.shape == (2, 3, k) and ok.dtype == torch.bool
    for i in range(2):
        for j in range(3):
            props = regionprops(label(masks[i, j, 0].numpy(), connectivity=2))
            # largest first; equal areas in label (raster) order, as dkpos.vision.largest_component
            props = sorted(props, key=lambda p: (-p.area, p.label))[:k]
            n = len(props)
            assert ok[i, j].tolist() == [True] * n + [False] * (k - n)
            np.testing.assert_array_equal(area[i, j, :n].numpy(), [p.area for p in props])
            ref = np.array([p.centroid[::-1] for p in props]).reshape(n, 2)  # (row, col) -> (u, v)
            np.testing.assert_allclose(uv[i, j, :n].numpy(), ref, atol=1e-4)
            assert (uv[i, j, n:] == 0).all()
    with pytest.raises(TypeError, match="masks"):
        blob_candidates(masks.float())
    with pytest.raises(ValueError, match="max_blobs"):
        blob_candidates(masks, max_blobs=0)


def test_distal_blob_is_the_farthest_from_the_anchor():
    c = torch.tensor([[[[10.0, 0.0], [0.0, 30.0], [50.0, 50.0]], [[3.0, 4.0], [0.0, 0.0], [0.0, 0.0]]]])
    ok = torch.tensor([[[True, True, False], [True, False, False]]])
    uv, valid = distal_blob(c, ok, torch.zeros(1, 2))
    np.testing.assert_array_equal(uv[0].numpy(), [[0.0, 30.0], [3.0, 4.0]])  # the invalid (50,50) is skipped
    assert valid.tolist() == [[True, True]]
    uv, valid = distal_blob(c, torch.zeros_like(ok), torch.zeros(1, 2))
    assert not valid.any() and (uv == 0).all()


def _synthetic_tracks(n=6, t=60, seed=0):
    """An end-effector moving away from the base seen as blob 1, a nearer distractor blob 0 in 60 % of frames."""
    gen = torch.Generator().manual_seed(seed)
    k = torch.arange(t, dtype=torch.float32)
    start = 300 + 40 * torch.rand((n, 1, 2), generator=gen)
    truth = start + torch.stack([2.0 * k, -1.0 * k], -1)
    base = torch.tensor([[100.0, 450.0]]).expand(n, 2)
    ee = truth + 3.0 * torch.randn((n, t, 2), generator=gen)
    link = base[:, None] + 0.4 * (truth - base[:, None]) + 2.0 * torch.randn((n, t, 2), generator=gen)
    wrong = torch.rand((n, t), generator=gen) < 0.6  # frames where the link's blob is the largest
    first = torch.where(wrong[..., None], link, ee)
    second = torch.where(wrong[..., None], ee, link)
    cand = torch.stack([first, second], dim=2)
    ok = torch.ones((n, t, 2), dtype=torch.bool)
    ok[:, ::9] = False  # frames without motion
    cand = torch.where(ok[..., None], cand, torch.zeros(()))
    return SimulatedTracks(candidates=cand, candidate_valid=ok, truth=truth, base_px=base.clone(), scale=1)


def test_tracking_errors_against_numpy():
    tracks = _synthetic_tracks()
    est = tracks.truth + torch.tensor([3.0, 4.0])
    tracked = torch.ones(tracks.truth.shape[:2], dtype=torch.bool)
    tracked[:, :5] = False
    frames, raw_mean, raw_p95, mean, p95 = tracking_errors(est, tracked, tracks)
    both = (tracks.valid & tracked).numpy()
    raw = np.linalg.norm((tracks.observations - tracks.truth).numpy(), axis=-1)[both]
    assert frames == both.sum()
    assert raw_mean == pytest.approx(raw.mean(), rel=1e-6) and raw_p95 == pytest.approx(
        np.quantile(raw, 0.95), rel=1e-6
    )
    assert mean == pytest.approx(5.0, rel=1e-5) and p95 == pytest.approx(5.0, rel=1e-5)
    with pytest.raises(ValueError, match="estimate"):
        tracking_errors(est[:, :3], tracked, tracks)
    with pytest.raises(ValueError, match="tracks"):
        tracking_errors(est, torch.zeros_like(tracked), tracks)


def test_accuracy_table_on_a_synthetic_distractor():
    # the distal rule recovers the end-effector's blob; a filter on it beats the largest blob
    tracks = _synthetic_tracks()
    rows = {r.tracker: r for r in accuracy_table(tracks)}
    largest, distal = rows["no filter: largest blob centroid"], rows["no filter: distal blob centroid"]
    assert largest.tracker_mean == pytest.approx(largest.raw_mean)
    assert distal.tracker_mean < 0.3 * largest.raw_mean
    cv = next(r for name, r in rows.items() if name.startswith("const. velocity") and name.endswith("distal blob"))
    assert cv.tracker_mean < largest.raw_mean and cv.tracker_p95 < largest.raw_p95
    assert cv.tracker_mean < distal.tracker_mean  # here the observation's errors are white: the filter smooths them
    with pytest.raises(ValueError, match="observation"):
        accuracy_table(tracks, {"x": (ParticleFilterConfig(), "nearest")})


def test_simulated_tracker_beats_the_largest_blob_observation():
    # a rendered scene (seed 7, not used to choose the settings: those come from seed 101), 320x240
    tracks = simulate_tracks(1, seed=7, scale=2)
    assert tracks.candidates.shape[:2] == (1, 71) and tracks.truth.shape == (1, 71, 2)
    name, (cfg, kind) = next((n, c) for n, c in tracker_configs().items() if c[1] == "distal" and c[0].gate)
    obs, ok = distal_blob(tracks.candidates, tracks.candidate_valid, tracks.base_px)
    res = run_filter(obs, ok, cfg, generator=torch.Generator().manual_seed(0))
    frames, raw_mean, raw_p95, mean, p95 = tracking_errors(res.center, res.tracked, tracks)
    assert frames > 50
    # the paper's observation (the largest blob) is often the upper arm's: the tracker on the distal blob is better
    assert mean < 0.7 * raw_mean and p95 < raw_p95
    _, _, _, distal_mean, _ = tracking_errors(obs, ok, tracks)
    assert distal_mean < raw_mean


def test_simulated_distal_tip_tracker_beats_its_observation_and_the_largest_blob():
    # three rendered scenes (seed 7: not used to choose any setting, those come from seed 101), 320x240
    tracks = simulate_tracks(3, seed=7, scale=2)
    assert tracks.tips.shape == tracks.candidates.shape and tracks.tip_valid.shape == tracks.candidate_valid.shape
    assert torch.equal(tracks.tip_valid[:, :, 0], tracks.valid)  # a frame has a tip iff it has a blob
    rows = {r.tracker: r for r in accuracy_table(tracks)}
    largest, tip = rows["no filter: largest blob centroid"], rows[DISTAL_TIP_ROW]
    trk = next(r for name, r in rows.items() if name.startswith("distal-tip tracker"))
    assert trk.frames == tip.frames == largest.frames > 100
    # the tracker's own observation (the distal tip) is already far better than the largest blob ...
    assert tip.tracker_mean < 0.5 * largest.tracker_mean and tip.tracker_p95 < 0.5 * largest.tracker_p95
    # ... and the tracker is better than that observation, in mean and 95th percentile
    assert trk.tracker_mean < tip.tracker_mean and trk.tracker_p95 < tip.tracker_p95


def test_distal_tip_candidates_and_calibrate():
    tracks = _synthetic_tracks()
    with pytest.raises(ValueError, match="tracks"):
        distal_tip_candidates(tracks)
    with pytest.raises(ValueError, match="tracks"):
        calibrate(tracks)
    assert not any("tip" in r.tracker for r in accuracy_table(tracks))  # no tips: no tip rows
    # use the blobs as their own tips: the rows appear, the correction is radial_correction's
    tracks.tips, tracks.tip_valid = tracks.candidates.flip(2), tracks.candidate_valid.flip(2)
    cfg = DistalTrackerConfig(along_offset=-3.0, across_offset=1.0)
    cand, ok = distal_tip_candidates(tracks, cfg)
    ref = radial_correction(tracks.tips, tracks.base_px, -3.0, 1.0)
    np.testing.assert_allclose(cand[ok].numpy(), ref[ok].numpy(), atol=1e-5)
    assert (cand[~ok] == 0).all()
    m = calibrate(tracks)
    assert m == calibrate_tip_model(tracks.tips[:, :, 0], tracks.tip_valid[:, :, 0], tracks.truth, tracks.base_px)
    rows = accuracy_table(tracks, distal_tracker=cfg)
    names = [r.tracker for r in rows]
    assert names[-2] == DISTAL_TIP_ROW and names[-1].startswith("distal-tip tracker")
    paper_tip = rows[names.index("paper (q=10, r=1), distal tip")]  # the paper's filter on the same tips
    res = run_filter(cand[:, :, 0], ok[:, :, 0], ParticleFilterConfig(), generator=torch.Generator().manual_seed(0))
    assert paper_tip.tracker_mean == pytest.approx(tracking_errors(res.center, res.tracked, tracks)[3])
