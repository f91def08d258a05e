"""Exact kNN (grid + Morton block tree; organized clouds: certified image windows) against SciPy's KD-tree."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from dkpos.geometry import backproject, knn, knn_self
from dkpos.geometry.neighbors import organized_knn_sum

from ._synth import kinect_frame


def _mixed(B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    dense = torch.rand(B, 600, 3, generator=g) * 0.05
    sparse = torch.rand(B, 400, 3, generator=g) * 1.0
    far = torch.randn(B, 12, 3, generator=g) * 4  # isolated points: the block index serves them
    return torch.cat([dense, sparse, far], 1).double()


def test_knn_self_matches_kdtree_on_mixed_density():
    pts = _mixed()
    g = torch.Generator().manual_seed(1)
    valid = torch.rand(pts.shape[:2], generator=g) > 0.1
    dist, idx = knn_self(pts, 25, valid)
    for b in range(2):
        ids = np.nonzero(valid[b].numpy())[0]
        P = pts[b, valid[b]].numpy()
        dd, ii = cKDTree(P).query(P, 26)
        # the k selected are recomputed from coordinate differences (3 squares and a sqrt, ~3 ulps in either); they
        # are selected on a cell-centred matmul form, whose rounding (~eps h^2, h the cell) can only swap two
        # candidates whose squared distances differ by less than that, far below 1e-12 of them here
        np.testing.assert_allclose(dist[b, valid[b]].numpy(), dd[:, 1:], rtol=1e-12, atol=1e-14)
        # indices point at points at those distances (ties aside)
        got = pts[b, idx[b, valid[b]].clamp_min(0)].numpy()
        np.testing.assert_allclose(np.linalg.norm(got - P[:, None], axis=-1), dd[:, 1:], rtol=1e-12, atol=1e-14)
        assert set(idx[b, valid[b]].flatten().tolist()) <= set(ids.tolist())
        assert torch.isinf(dist[b, ~valid[b]]).all() and (idx[b, ~valid[b]] == -1).all()


def test_knn_float32_is_accurate():
    pts = _mixed(1, seed=3).float() + torch.tensor([0.3, -0.2, 1.5])
    dist, _ = knn_self(pts, 10)
    P = pts[0].double().numpy()
    dd, _ = cKDTree(P).query(P, 11)
    np.testing.assert_allclose(dist[0].numpy(), dd[:, 1:], rtol=2e-5, atol=1e-6)


def test_knn_queries_and_max_radius():
    pts = _mixed(2, seed=4)
    g = torch.Generator().manual_seed(5)
    q = torch.rand(2, 150, 3, generator=g, dtype=torch.float64) * 1.2 - 0.1
    dist, idx = knn(q, pts, 3)
    for b in range(2):
        dd, ii = cKDTree(pts[b].numpy()).query(q[b].numpy(), 3)
        np.testing.assert_allclose(dist[b].numpy(), dd, rtol=1e-12)
    dist, idx = knn(q, pts, 3, max_radius=0.05)
    for b in range(2):
        dd, _ = cKDTree(pts[b].numpy()).query(q[b].numpy(), 3, distance_upper_bound=0.05)
        assert np.array_equal(np.isinf(dd), torch.isinf(dist[b]).numpy())
        fin = np.isfinite(dd)
        np.testing.assert_allclose(dist[b].numpy()[fin], dd[fin], rtol=1e-12)
        assert (idx[b][torch.isinf(dist[b])] == -1).all()


def test_knn_self_index_and_radius_hint():
    pts = _mixed(1, seed=6)
    sub = torch.arange(0, pts.shape[1], 7)
    q = pts[:, sub]
    full, _ = knn_self(pts, 5)
    d, _ = knn(q, pts, 5, self_index=sub[None], radius_hint=full[:, sub, -1] * 1.5)
    np.testing.assert_allclose(d.numpy(), full[:, sub].numpy())


def test_fewer_points_than_k_and_empty_samples():
    pts = torch.rand(3, 6, 3, dtype=torch.float64)
    valid = torch.ones(3, 6, dtype=torch.bool)
    valid[1] = False
    valid[2, 1:] = False
    dist, idx = knn_self(pts, 8, valid)
    assert torch.isfinite(dist[0, :, :5]).all() and torch.isinf(dist[0, :, 5:]).all()
    assert torch.isinf(dist[1]).all() and torch.isinf(dist[2]).all()
    dd, _ = cKDTree(pts[0].numpy()).query(pts[0].numpy(), 6)
    np.testing.assert_allclose(dist[0, :, :5].numpy(), dd[:, 1:])


def test_duplicates_give_zero_distances():
    p = torch.rand(1, 50, 3, dtype=torch.float64)
    p = torch.cat([p, p[:, :10]], 1)
    dist, _ = knn_self(p, 1)
    assert (dist[0, :10, 0] == 0).all() and (dist[0, 50:, 0] == 0).all()


def test_knn_rejects_bad_input():
    p = torch.rand(1, 10, 3)
    with pytest.raises(ValueError, match="k"):
        knn_self(p, 0)
    with pytest.raises(ValueError, match="points"):
        knn_self(torch.rand(10, 3), 2)
    with pytest.raises(TypeError, match="points"):
        knn_self(torch.zeros(1, 10, 3, dtype=torch.int64), 2)
    with pytest.raises(ValueError, match="max_radius"):
        knn(p, p, 2, max_radius=-1.0)
    with pytest.raises(TypeError, match="valid"):
        knn_self(p, 2, torch.ones(1, 10))


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 40), st.integers(1, 6), st.integers(0, 2**31 - 1), st.booleans())
def test_knn_property_matches_bruteforce(n, k, seed, clustered):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(1, n, 3, generator=g, dtype=torch.float64)
    if clustered:
        p = torch.round(p * 4) / 4  # many duplicates and ties
    p[0, torch.rand(n, generator=g) < 0.2] = float("nan")
    dist, _ = knn_self(p, k)
    P = p[0].numpy()
    ok = np.isfinite(P).all(1)
    D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    np.fill_diagonal(D, np.inf)
    D[:, ~ok] = np.inf
    ref = np.sort(D, axis=1)[:, :k]
    if k > ref.shape[1]:
        ref = np.pad(ref, ((0, 0), (0, k - ref.shape[1])), constant_values=np.inf)
    ref[~ok] = np.inf
    np.testing.assert_allclose(dist[0].numpy(), ref, rtol=1e-12, atol=1e-15)


# ---- organized clouds: certified image-window search -------------------------------------------------


def _kdtree_sums(cloud: torch.Tensor, k: int):
    """Per sample: valid mask, sum of the k (or fewer) nearest other distances and the k-th, by SciPy."""
    out = []
    for b in range(cloud.shape[0]):
        v = torch.isfinite(cloud[b]).all(-1).numpy()
        P = cloud[b].double().numpy()[v]
        kk = min(k, len(P) - 1)
        if kk < 1:
            out.append((v, np.zeros(len(P)), np.full(len(P), np.inf), max(kk, 0)))
            continue
        dd, _ = cKDTree(P).query(P, kk + 1)
        dd = dd.reshape(len(P), -1)[:, 1:]
        out.append((v, dd.sum(1), dd[:, -1] if kk == k else np.full(len(P), np.inf), kk))
    return out


def _check_organized(cloud, k, rtol, **kw):
    total, count, kth = organized_knn_sum(cloud, k, **kw)
    assert total.shape == count.shape == kth.shape == cloud.shape[:3]
    for b, (v, S, dk, kk) in enumerate(_kdtree_sums(cloud, k)):
        assert (count[b].numpy()[v] == kk).all() and (count[b].numpy()[~v] == 0).all()
        assert torch.isnan(total[b][torch.from_numpy(~v)]).all()
        np.testing.assert_allclose(total[b].double().numpy()[v], S, rtol=rtol, atol=1e-12)
        np.testing.assert_allclose(kth[b].double().numpy()[v], dk, rtol=rtol, atol=1e-12)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_organized_knn_sum_matches_kdtree_on_a_kinect_frame(dtype):
    # quantised Kinect depth, tilted planes, depth edges and 2% flying pixels: every tier of the
    # search (certified window, grown windows, block tree) is used
    depth, cam = kinect_frame(60, 80, outlier_frac=0.02, seed=5, dtype=torch.float64)
    cloud = backproject(depth, cam).to(dtype)
    _check_organized(cloud, 25, 1e-10 if dtype == torch.float64 else 2e-5)
    _check_organized(cloud, 4, 1e-10 if dtype == torch.float64 else 2e-5, window=3)


def test_organized_knn_sum_batched_invalid_and_degenerate_samples():
    depth, cam = kinect_frame(20, 30, outlier_frac=0.05, seed=1, dtype=torch.float64)
    c = backproject(depth, cam)[0]
    g = torch.Generator().manual_seed(0)
    batch = torch.stack([c, c.flip(1), c.clone(), c.clone(), torch.rand(20, 30, 3, generator=g, dtype=torch.float64)])
    batch[0][torch.rand(20, 30, generator=g) < 0.3] = float("nan")  # holes
    batch[2, ..., 2] *= -1  # z < 0: no bound from the rays, everything by the fallback
    batch[3] = float("nan")
    batch[3, 5, 7] = torch.tensor([0.1, 0.2, 1.0], dtype=torch.float64)  # a lone point: no neighbour
    batch[3, 15, 25] = torch.tensor([0.1, 0.2, 1.5], dtype=torch.float64)  # two points: one neighbour each
    _check_organized(batch, 25, 1e-10)


def test_organized_sor_equals_open3d_on_a_kinect_frame():
    import open3d as o3d

    from dkpos.geometry import statistical_outlier_removal

    depth, cam = kinect_frame(60, 80, outlier_frac=0.02, seed=3, dtype=torch.float64)
    cloud = backproject(depth, cam)
    keep = statistical_outlier_removal(cloud)
    assert keep.shape == (1, 60, 80)
    v = torch.isfinite(cloud[0]).all(-1)
    P = cloud[0][v].numpy()
    _, ind = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P)).remove_statistical_outlier(26, 4.0)
    ref = np.zeros(len(P), bool)
    ref[np.asarray(ind)] = True
    assert (keep[0][v].numpy() == ref).all() and not keep[0][~v].any()
    assert 0.95 < ref.mean() < 0.999  # the planted outliers are found


@settings(max_examples=30, deadline=None)
@given(
    st.integers(1, 12),
    st.integers(1, 12),
    st.integers(1, 10),
    st.sampled_from([3, 5, 7]),
    st.integers(0, 2**31 - 1),
    st.sampled_from(["surface", "random", "duplicates"]),
)
def test_organized_knn_sum_property_matches_bruteforce(H, W, k, window, seed, kind):
    if window * window - 1 < k:
        window = 5 if k <= 24 else 7
    g = torch.Generator().manual_seed(seed)
    if kind == "surface":
        v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
        z = 1.0 + 0.01 * torch.round(10 * torch.rand(H, W, generator=g, dtype=torch.float64))  # terraces
        cloud = torch.stack([(u - W / 2) * z / 100, (v - H / 2) * z / 100, z], -1)[None]
    elif kind == "random":
        cloud = torch.rand(1, H, W, 3, generator=g, dtype=torch.float64) + torch.tensor([0, 0, 0.5]).double()
    else:
        cloud = torch.round(4 * torch.rand(1, H, W, 3, generator=g, dtype=torch.float64)) / 4 + 0.5  # ties
    cloud[0][torch.rand(H, W, generator=g) < 0.2] = float("nan")
    total, count, kth = organized_knn_sum(cloud, k, window, depth=1 + seed % 6)
    P = cloud[0].reshape(-1, 3).numpy()
    ok = np.isfinite(P).all(1)
    D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    np.fill_diagonal(D, np.inf)
    D[:, ~ok] = np.inf
    Ds = np.sort(D, axis=1)[:, :k]
    n = np.isfinite(Ds).sum(1)
    ref = np.where(np.isfinite(Ds), Ds, 0).sum(1)
    got = total[0].reshape(-1).numpy()
    np.testing.assert_allclose(got[ok], ref[ok], rtol=1e-10, atol=1e-12)
    assert (count[0].reshape(-1).numpy()[ok] == n[ok]).all()
    kref = Ds[:, -1] if Ds.shape[1] == k else np.full(len(P), np.inf)
    np.testing.assert_allclose(kth[0].reshape(-1).numpy()[ok], kref[ok], rtol=1e-10, atol=1e-12)


def test_organized_knn_sum_rejects_bad_input():
    c = torch.rand(1, 8, 8, 3)
    with pytest.raises(ValueError, match="cloud"):
        organized_knn_sum(torch.rand(8, 8, 3), 3)
    with pytest.raises(TypeError, match="cloud"):
        organized_knn_sum(torch.zeros(1, 8, 8, 3, dtype=torch.int64), 3)
    with pytest.raises(ValueError, match="k"):
        organized_knn_sum(c, 0)
    with pytest.raises(ValueError, match="window"):
        organized_knn_sum(c, 3, window=4)
    with pytest.raises(ValueError, match="window"):
        organized_knn_sum(c, 9, window=3)
    with pytest.raises(ValueError, match="depth"):
        organized_knn_sum(c, 3, depth=0)
