"""Exact kNN (grid + Morton blocks) against SciPy's KD-tree."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from dkpos.geometry import knn, knn_self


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
