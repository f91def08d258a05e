"""Outlier removal (vs Open3D and a NumPy/SciPy PCL reference), simplification, TPC, centroids, frames."""

import numpy as np
import open3d as o3d
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from dkpos.geometry import (
    average_distance_simplify,
    backproject,
    camera_pose_on_arm,
    cloud_centroid,
    cloud_extents,
    make_transform,
    neighbour_mean_distance,
    rot_z,
    statistical_outlier_removal,
    statistical_outlier_removal_organized,
    target_cloud,
    transform_cloud,
    transform_points,
)

from ._synth import kinect_frame


def _open3d_keep(P: np.ndarray, k: int, n: float) -> np.ndarray:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P.astype(np.float64)))
    _, ind = pc.remove_statistical_outlier(nb_neighbors=k + 1, std_ratio=n)
    keep = np.zeros(len(P), bool)
    keep[ind] = True
    return keep


def _pcl_reference(P: np.ndarray, k: int, n: float) -> np.ndarray:
    """PCL StatisticalOutlierRemoval written out with SciPy's KD-tree."""
    d, _ = cKDTree(P).query(P, k + 1)
    s = d[:, 1:].mean(1)
    return s <= s.mean() + n * s.std(ddof=1)


@pytest.fixture(scope="module")
def frame():
    depth, cam = kinect_frame(60, 80, outlier_frac=0.02, seed=3, dtype=torch.float64)
    return backproject(depth, cam)


def test_exact_sor_matches_open3d_and_pcl_on_planted_outliers(frame):
    pts = frame.reshape(1, -1, 3)
    keep = statistical_outlier_removal(pts, k=25, std_mul=4.0)
    P = pts[0].numpy()
    ref = _open3d_keep(P, 25, 4.0)
    assert (keep[0].numpy() == ref).mean() == 1.0
    assert (keep[0].numpy() == _pcl_reference(P, 25, 4.0)).all()
    assert 0.95 < ref.mean() < 0.999  # planted outliers are found


def test_exact_sor_float32_agreement(frame):
    pts = frame.reshape(1, -1, 3).float()
    keep = statistical_outlier_removal(pts)
    ref = _open3d_keep(pts[0].double().numpy(), 25, 4.0)
    assert (keep[0].numpy() == ref).mean() >= 0.999


def test_open3d_semantics_on_duplicates_match_exactly():
    g = torch.Generator().manual_seed(0)
    p = torch.rand(1, 400, 3, generator=g, dtype=torch.float64)
    p[0, 300:] = p[0, 0]  # 100 copies: their 5 nearest are all at distance 0 (score 0)
    p[0, 290:295] = 3 + torch.rand(5, 3, generator=g, dtype=torch.float64)
    ref = _open3d_keep(p[0].numpy(), 5, 1.0)
    ours = statistical_outlier_removal(p, k=5, std_mul=1.0, semantics="open3d")[0].numpy()
    assert (ours == ref).all()
    pcl = statistical_outlier_removal(p, k=5, std_mul=1.0)[0].numpy()
    assert (pcl == _pcl_reference(p[0].numpy(), 5, 1.0)).all()
    assert pcl[300:].all() and not ref[300:].any()  # the documented difference: Open3D drops zero scores


def test_sor_batched_with_invalid_points_equals_per_sample(frame):
    pts = frame.reshape(1, -1, 3)
    g = torch.Generator().manual_seed(2)
    batch = torch.cat([pts, pts[:, torch.randperm(pts.shape[1], generator=g)] * 1.5], 0)
    valid = torch.rand(batch.shape[:2], generator=g) > 0.2
    keep = statistical_outlier_removal(batch, valid)
    for b in range(2):
        P = batch[b, valid[b]].numpy()
        assert (keep[b, valid[b]].numpy() == _pcl_reference(P, 25, 4.0)).all()
        assert not keep[b, ~valid[b]].any()


def test_organized_sor_equals_window_knn_reference_and_agrees_with_exact(frame):
    keep, s = statistical_outlier_removal_organized(frame, return_scores=True)
    # independent reference in NumPy: every pixel's distances to the radius-3 disk, sorted, first 25
    F = frame[0].numpy()
    H, W, _ = F.shape
    offs = [(dy, dx) for dy in range(-3, 4) for dx in range(-3, 4) if 0 < dy * dy + dx * dx <= 9]
    pad = np.full((H + 6, W + 6, 3), np.nan)
    pad[3:-3, 3:-3] = F
    D = np.stack([np.linalg.norm(F - pad[3 + dy : 3 + dy + H, 3 + dx : 3 + dx + W], axis=-1) for dy, dx in offs], -1)
    D = np.sort(np.where(np.isnan(D), np.inf, D), axis=-1)[..., :25]
    ref = np.where(np.isfinite(D), D, 0).sum(-1) / np.isfinite(D).sum(-1)
    np.testing.assert_allclose(s[0].numpy(), ref, rtol=1e-12)
    thr = np.nanmean(ref) + 4 * np.nanstd(ref, ddof=1)
    assert (keep[0].numpy() == (ref <= thr)).all()
    exact = statistical_outlier_removal(frame)[0]  # organized input: the same exact result, faster
    agreement = (exact == keep[0]).float().mean().item()
    assert agreement >= 0.98, agreement


def _window_scores_reference(F: np.ndarray, k: int, window: int, cond: bool = False):
    """NumPy: mean of the k smallest distances to the valid points of each pixel's disk (NaN: invalid).

    With ``cond``, also each pixel's ``sum(all its disk distances) / sum(the k smallest)`` (>= 1).
    """
    H, W, _ = F.shape
    R = window // 2
    offs = [(dy, dx) for dy in range(-R, R + 1) for dx in range(-R, R + 1) if 0 < dy * dy + dx * dx <= R * R]
    pad = np.full((H + 2 * R, W + 2 * R, 3), np.nan)
    pad[R : R + H, R : R + W] = F
    D = np.stack([np.linalg.norm(F - pad[R + dy : R + dy + H, R + dx : R + dx + W], axis=-1) for dy, dx in offs], -1)
    D = np.sort(np.where(np.isnan(D), np.inf, D), axis=-1)
    every = np.where(np.isfinite(D), D, 0).sum(-1)
    D = D[..., :k]
    n = np.isfinite(D).sum(-1)
    kept = np.where(np.isfinite(D), D, 0).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = np.where(n > 0, kept / n, np.inf)
        ref = np.where(np.isfinite(F).all(-1), ref, np.nan)
        return (ref, np.where(kept > 0, every / kept, 1.0)) if cond else ref


@pytest.mark.parametrize(
    ("k", "window", "dtype"),
    [(24, 7, torch.float64), (28, 7, torch.float64), (10, 5, torch.float64), (25, 7, torch.float32)],
)
def test_organized_sor_scores_batched_with_holes(frame, k, window, dtype):
    g = torch.Generator().manual_seed(k)
    batch = torch.cat([frame, frame.flip(1)], 0).to(dtype)
    batch[torch.rand(batch.shape[:3], generator=g) < 0.15] = float("nan")
    _, s = statistical_outlier_removal_organized(batch, k, window=window, return_scores=True)
    # Each distance rounds to ~2 eps; with O - k <= 4 the window mode sums all O disk distances and subtracts the
    # largest, so its error is a few eps of that total: relative to the score, eps * cond, cond = total / (sum of
    # the k smallest), per pixel (up to ~11 here). 4 sqrt(O) eps * cond bounds O terms rounded at random with room.
    eps = torch.finfo(dtype).eps
    R = window // 2
    O = sum(0 < dy * dy + dx * dx <= R * R for dy in range(-R, R + 1) for dx in range(-R, R + 1))
    for b in range(2):
        ref, cond = _window_scores_reference(batch[b].double().numpy(), k, window, cond=True)
        ours = s[b].double().numpy()
        np.testing.assert_array_equal(np.isnan(ours), np.isnan(ref))
        np.testing.assert_array_equal(np.isinf(ours), np.isinf(ref))
        fin = np.isfinite(ref)
        rel = np.abs(ours[fin] - ref[fin]) / (4 * np.sqrt(O) * eps * cond[fin] * ref[fin])
        assert rel.max() <= 1, rel.max()


def test_organized_sor_handles_nan_and_isolated_pixels():
    cloud = torch.rand(1, 12, 12, 3, dtype=torch.float64) * 0.01 + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    cloud[0, :, 6:] = float("nan")
    cloud[0, 0, 11] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)  # isolated: no valid neighbour
    keep, s = statistical_outlier_removal_organized(cloud, return_scores=True)
    assert not keep[0, :, 6:].any() and torch.isinf(s[0, 0, 11])
    assert keep[0, :, :6].float().mean() > 0.9
    with pytest.raises(ValueError, match="k"):
        statistical_outlier_removal_organized(cloud, k=29)
    with pytest.raises(ValueError, match="window"):
        statistical_outlier_removal_organized(cloud, window=6)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 60), st.integers(1, 8), st.floats(0.5, 3.0), st.integers(0, 2**31 - 1))
def test_sor_property_never_raises_and_keeps_only_valid(n, k, mul, seed):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(2, n, 3, generator=g, dtype=torch.float64)
    p[torch.rand(2, n, generator=g) < 0.3] = float("nan")
    keep = statistical_outlier_removal(p, k=k, std_mul=mul)
    assert keep.shape == (2, n) and not (keep & torch.isnan(p).any(-1)).any()


def test_exact_sor_on_the_organized_frame_with_a_mask_equals_the_flat_cloud(frame):
    g = torch.Generator().manual_seed(4)
    batch = torch.cat([frame, frame.flip(2) * 1.2], 0)
    valid = torch.rand(batch.shape[:3], generator=g) > 0.03
    valid[0, 10:20, 30:50] = False  # a hole, as where the Kinect sees no depth
    keep, s = statistical_outlier_removal(batch, valid, return_scores=True)
    assert keep.shape == s.shape == batch.shape[:3]
    for b in range(2):
        P = batch[b][valid[b]].numpy()
        d, _ = cKDTree(P).query(P, 26)
        np.testing.assert_allclose(s[b][valid[b]].numpy(), d[:, 1:].mean(1), rtol=1e-10)
        assert (keep[b][valid[b]].numpy() == _pcl_reference(P, 25, 4.0)).all()
        assert not keep[b][~valid[b]].any() and torch.isnan(s[b][~valid[b]]).all()
    nad = neighbour_mean_distance(batch, valid, k=5)
    P = batch[1][valid[1]].numpy()
    np.testing.assert_allclose(nad[1][valid[1]].numpy(), cKDTree(P).query(P, 6)[0][:, 1:].mean(1), rtol=1e-10)


def test_sor_rejects_bad_arguments():
    p = torch.rand(1, 10, 3)
    with pytest.raises(ValueError, match="k"):
        statistical_outlier_removal(p, k=0)
    with pytest.raises(ValueError, match="std_mul"):
        statistical_outlier_removal(p, std_mul=float("nan"))
    with pytest.raises(ValueError, match="semantics"):
        statistical_outlier_removal(p, semantics="matlab")
    with pytest.raises(TypeError, match="valid"):
        statistical_outlier_removal(p, torch.ones(1, 10))
    c = torch.rand(1, 4, 5, 3)
    with pytest.raises(ValueError, match="valid"):
        statistical_outlier_removal(c, torch.ones(1, 4, 4, dtype=torch.bool))
    with pytest.raises(TypeError, match="valid"):
        statistical_outlier_removal(c, torch.ones(1, 4, 5))
    with pytest.raises(ValueError, match="points"):
        statistical_outlier_removal(torch.rand(1, 4, 5, 2))
    with pytest.raises(TypeError, match="points"):
        statistical_outlier_removal(torch.zeros(1, 4, 5, 3, dtype=torch.int64))


def _cube_groups(P, L):
    """Point indices per cube of side L over the bounding box (NumPy, for the reference checks)."""
    lo = P.min(0)
    cells = np.floor((P - lo) / L).astype(int)
    keys = [tuple(c) for c in cells]
    groups = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    return groups


def test_simplify_keeps_ratio_prefers_spread_points_and_dense_cubes_lose_more():
    g = torch.Generator().manual_seed(0)
    dense = torch.rand(1, 800, 3, generator=g, dtype=torch.float64) * 0.1  # one 10 cm cube: dense
    sparse = torch.rand(1, 200, 3, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([0.2, 0.0, 0.0])
    p = torch.cat([dense, sparse], 1)
    keep = average_distance_simplify(p, None, cell_size=0.1, keep_ratio=0.3)
    assert int(keep.sum()) == 300
    assert int((~keep[0, :800]).sum()) > int((~keep[0, 800:]).sum())  # more removed in the dense cube
    eq = average_distance_simplify(p, None, cell_size=0.1, keep_ratio=0.3, allocation="equalize")
    assert int(eq.sum()) == 300
    assert eq[0, :800].float().mean() < eq[0, 800:].float().mean()  # and a larger fraction with equalize
    # in each cube the dropped points are those with the smallest mean distance to the others
    P = p[0].numpy()
    groups = _cube_groups(P, 0.1)
    for idx in groups.values():
        if len(idx) < 2:
            continue
        Q = P[idx]
        m = np.linalg.norm(Q[:, None] - Q[None], axis=-1).sum(1) / (len(idx) - 1)
        k = keep[0, idx].numpy()
        if k.any() and (~k).any():
            assert m[k].min() >= m[~k].max() - 1e-12


def test_simplify_preserves_the_centroid_of_a_uniform_cloud():
    g = torch.Generator().manual_seed(1)
    p = torch.rand(2, 20000, 3, generator=g, dtype=torch.float64)
    keep = average_distance_simplify(p, None, cell_size=0.1, keep_ratio=0.25)
    assert keep.sum(1).tolist() == [5000, 5000]
    c0, _ = cloud_centroid(p)
    c1, _ = cloud_centroid(p, keep)
    # a random quarter would move it by ~0.004 per axis; a biased choice (e.g. rounding extras always
    # given to low cells) moves it by ~0.03
    assert (c0 - c1).norm(dim=-1).max() < 0.012


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 80), st.floats(0.0, 1.0), st.floats(0.01, 2.0), st.integers(0, 2**31 - 1))
def test_simplify_property_exact_counts(n, ratio, L, seed):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(2, n, 3, generator=g, dtype=torch.float64)
    valid = torch.rand(2, n, generator=g) > 0.3
    for alloc in ("proportional", "equalize"):
        keep = average_distance_simplify(p, valid, L, ratio, alloc)
        assert keep.sum(1).tolist() == torch.round(ratio * valid.sum(1).double()).long().tolist()
        assert not (keep & ~valid).any()


def test_target_cloud_packs_masked_finite_points_in_raster_order():
    g = torch.Generator().manual_seed(0)
    cloud = torch.rand(2, 5, 6, 3, generator=g, dtype=torch.float64)
    cloud[0, 1, 1] = float("nan")
    mask = torch.rand(2, 1, 5, 6, generator=g) > 0.5
    pts, valid = target_cloud(cloud, mask)
    for b in range(2):
        sel = (mask[b, 0] & torch.isfinite(cloud[b]).all(-1)).reshape(-1)
        ref = cloud[b].reshape(-1, 3)[sel]
        assert torch.equal(pts[b, valid[b]], ref)
    assert (pts[~valid] == 0).all()
    pts, valid = target_cloud(cloud, torch.zeros(2, 1, 5, 6, dtype=torch.bool))
    assert pts.shape == (2, 1, 3) and not valid.any()
    with pytest.raises(TypeError, match="mask"):
        target_cloud(cloud, mask.float())


def test_cloud_centroid_hard_soft_and_gradcheck():
    g = torch.Generator().manual_seed(0)
    p = torch.rand(2, 7, 3, generator=g, dtype=torch.float64)
    v = torch.tensor([[1, 1, 0, 1, 0, 0, 1], [0] * 7], dtype=torch.bool)
    c, ok = cloud_centroid(p, v)
    np.testing.assert_allclose(c[0].numpy(), p[0, v[0]].mean(0).numpy())
    assert ok.tolist() == [True, False] and torch.isnan(c[1]).all()
    w = torch.rand(2, 7, generator=g, dtype=torch.float64).requires_grad_(True)
    pp = p.clone().requires_grad_(True)
    torch.autograd.gradcheck(lambda a, b: cloud_centroid(a, b)[0], (pp, w))


def test_transform_cloud_and_eye_in_hand_pose():
    g = torch.Generator().manual_seed(0)
    T_base_ee = make_transform(
        rot_z(torch.tensor([0.3, -1.0], dtype=torch.float64)), torch.rand(2, 3, generator=g, dtype=torch.float64)
    )
    T_ee_cam = make_transform(
        rot_z(torch.tensor(0.7, dtype=torch.float64)), torch.tensor([0.0, 0.05, 0.1], dtype=torch.float64)
    )
    T = camera_pose_on_arm(T_base_ee, T_ee_cam)
    np.testing.assert_allclose(T.numpy(), (T_base_ee @ T_ee_cam).numpy())
    pts = torch.rand(2, 4, 5, 3, generator=g, dtype=torch.float64)
    pts[0, 0, 0] = float("nan")
    out = transform_cloud(pts, T)
    ref = np.einsum("bij,bhwj->bhwi", T[:, :3, :3].numpy(), pts.numpy()) + T[:, None, None, :3, 3].numpy()
    np.testing.assert_allclose(out.numpy(), ref)
    assert torch.isnan(out[0, 0, 0]).all()
    flat = transform_cloud(pts.reshape(2, -1, 3), T)
    np.testing.assert_allclose(flat.numpy(), transform_points(T[:, None], pts.reshape(2, -1, 3)).numpy())


def _np_extents(p, axes, trim):
    """Nearest-rank trimmed spread of the projections of ``p (N,3)`` on each row of ``axes (3,3)`` (numpy)."""
    out = []
    for a in axes:
        x = np.sort(p @ a)
        i_lo, i_hi = round(trim * (len(x) - 1)), round((1 - trim) * (len(x) - 1))
        out.append(x[i_hi] - x[i_lo])
    return np.array(out)


@pytest.mark.parametrize("with_up", [False, True])
def test_cloud_extents_of_rotated_boxes_match_numpy_and_the_sides(with_up):
    rng = np.random.default_rng(3)
    sides = np.array([[0.30, 0.12, 0.05], [0.08, 0.20, 0.14], [1.5, 0.9, 0.02]])
    N = 4000
    valid = np.ones((len(sides), N), bool)
    valid[0, ::7] = False  # invalid (NaN) points take no part
    pts, ups = np.empty((len(sides), N, 3)), np.empty((len(sides), 3))
    for b, s in enumerate(sides):
        # a solid box, turned by a random rotation and moved 1.5 m in front of the camera; its z side along up
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        pts[b] = ((rng.random((N, 3)) - 0.5) * s) @ q.T + np.array([0.1, -0.2, 1.5])
        ups[b] = q[:, 2]
    points = torch.tensor(np.where(valid[..., None], pts, np.nan))
    ext, ok = cloud_extents(points, torch.tensor(valid), torch.tensor(ups) if with_up else None)
    assert ok.all() and ext.dtype == torch.float64
    for b, s in enumerate(sides):
        p, up = pts[b][valid[b]], ups[b]
        if with_up:
            flat = (p - p.mean(0)) @ (np.eye(3) - np.outer(up, up))
            long = np.linalg.eigh(np.cov(flat, rowvar=False, bias=True))[1][:, 2]
            axes, expected = np.stack([long, np.cross(up, long), up]), [max(s[:2]), min(s[:2]), s[2]]
        else:
            axes, expected = np.linalg.eigh(np.cov(p, rowvar=False, bias=True))[1][:, ::-1].T, np.sort(s)[::-1]
        np.testing.assert_allclose(ext[b].numpy(), _np_extents(p, axes, 0.02), rtol=0, atol=1e-9)
        # a 2% trim at each end of a uniform spread takes 4% of each side
        np.testing.assert_allclose(ext[b].numpy(), 0.96 * np.asarray(expected), rtol=0.03)


def test_cloud_extents_edge_cases_and_bad_input():
    pts = torch.zeros(3, 5, 3)
    valid = torch.zeros(3, 5, dtype=torch.bool)
    valid[1, :2] = True  # two points: no extents
    valid[2] = True  # five coincident points: zero extents
    ext, ok = cloud_extents(pts, valid)
    assert ok.tolist() == [False, False, True]
    assert torch.isnan(ext[:2]).all() and torch.equal(ext[2], torch.zeros(3))
    with pytest.raises(ValueError, match="trim"):
        cloud_extents(pts, valid, trim=0.5)
    with pytest.raises(TypeError, match="bool"):
        cloud_extents(pts, valid.float())
    with pytest.raises(ValueError, match="points"):
        cloud_extents(pts[..., :2], valid)
