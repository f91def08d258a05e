"""Tabletop segmentation: the PCL Kinect cloud against Open3D (plane + DBSCAN), ray-cast scenes with known
objects, plausibility, the target rule, batching, the grid clustering against SciPy, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.config import ConfigError
from dkpos.geometry import TabletopConfig, TabletopStatus, organized_clusters, segment_plane, segment_tabletop

from .test_plane import Obj, open3d_plane, read_real_cloud, render

FOUND, NO_PLANE, NO_CANDIDATE, NO_PLAUSIBLE = (int(s) for s in TabletopStatus)


def _seg(cloud, cfg=None, **kw):
    return segment_tabletop(cloud, config=cfg, generator=torch.Generator().manual_seed(0), **kw)


def _object_points(sc, i: int, min_height: float = 0.01) -> torch.Tensor:
    """The measured points of object ``i`` (the ray caster's id map) above ``min_height`` by the true plane."""
    p = sc.cloud[0].double()
    h = p @ sc.up.double() + sc.height
    return p[(sc.ids == i + 1) & torch.isfinite(h) & (h > min_height)]


def _match(res, b: int, centre: torch.Tensor) -> int:
    """The candidate slot of frame ``b`` whose centroid is nearest ``centre``."""
    d = (res.centroid[b].double() - centre).norm(dim=-1)
    return int(torch.where(res.valid[b], d, math.inf).argmin())


# ------------------------------------------------------------------------------------------ the real cloud


@pytest.fixture(scope="module")
def real():
    """Ours and Open3D's (plane removal, then DBSCAN eps 2 cm, 10 points) on the PCL cloud."""
    pts = read_real_cloud()
    model, inl = open3d_plane(pts)
    import open3d as o3d

    flat = pts.reshape(-1, 3)
    keep = np.isfinite(flat).all(1) & ~inl.reshape(-1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat[keep]))
    labels = np.asarray(pc.cluster_dbscan(eps=0.02, min_points=10))
    pix = np.flatnonzero(keep)
    refs = []
    for k in range(labels.max() + 1):
        m = labels == k
        if m.sum() >= 5000:  # the three standing objects; the rest are carpet speckle and chair casters
            refs.append((flat[keep][m].mean(0), (pix[m] % 640).mean(), m.sum()))
    ours = _seg(torch.from_numpy(pts).float()[None])
    return pts, refs, ours


def test_real_cloud_finds_the_carton_and_both_bottles_within_1cm_of_open3d(real):
    pts, refs, res = real
    # the reference clusters, named by their image columns (seen in the colour image: the "all" bottle on
    # the left, the milk carton in the middle, the Clorox bottle on the right)
    refs = sorted(refs, key=lambda r: r[1])
    assert len(refs) == 3 and [r[1] // 100 for r in refs] == [1, 2, 4], [r[1] for r in refs]
    assert res.status.tolist() == [FOUND]
    slots = []
    for centre, _, n in refs:
        k = _match(res, 0, torch.from_numpy(centre))
        err = float((res.centroid[0, k].double() - torch.from_numpy(centre)).norm())
        assert err < 0.01, (k, err)
        assert bool(res.plausible[0, k]) and not bool(res.cut_off[0, k])
        assert abs(int(res.pixels[0, k]) - n) < 0.02 * n
        slots.append(k)
    assert sorted(slots) == [0, 1, 2]  # the three largest candidates
    assert int(res.target[0]) in slots  # the target is one of them, never the carpet
    # heights of the objects above the carpet: a milk carton (half gallon, ~25 cm), the bottles 21 and 26 cm
    heights = sorted(float(res.height[0, k]) for k in slots)
    assert 0.18 < heights[0] and heights[-1] < 0.30


def test_real_cloud_cut_off_bottle_has_no_depth(real):
    # the fourth object, a white bottle cut off by the bottom border of the colour image, is nearer than
    # the Kinect's minimum range: its pixels carry no depth, so no depth-based method can find it
    pts, _, res = real
    import open3d as o3d

    from .test_plane import REAL_CLOUD

    rgb = np.asarray(
        o3d.io.read_point_cloud(str(REAL_CLOUD), remove_nan_points=False, remove_infinite_points=False).colors
    ).reshape(480, 640, 3)
    cap = (slice(430, 480), slice(60, 170))
    assert rgb[cap].mean() > 0.6  # the white cap is there in colour
    assert not np.isfinite(pts[cap]).all(-1).any()  # and has no depth
    assert not (res.labels[0][cap[0], cap[1]] >= 0).any()


def test_real_cloud_candidates_stand_on_the_carpet(real):
    pts, _, res = real
    v = res.valid[0]
    # every candidate's lowest point is just above min_height: they all stand on the carpet, except the
    # Clorox bottle's handle, which a depth jump cuts off the bottle (Open3D's DBSCAN cuts it too)
    floating = v & ~res.on_plane[0]
    assert int(floating.sum()) <= 1
    if floating.any():
        k = int(floating.nonzero()[0])
        assert not bool(res.plausible[0, k]) and float(res.bottom[0, k]) > 0.1


# ------------------------------------------------------------------------------------------ ray-cast scenes

OBJECTS = [
    Obj("box", 0.12, 1.0, (0.08, 0.06, 0.12), yaw=0.4),
    Obj("cylinder", -0.15, 0.9, (0.04, 0.18)),
]


@pytest.mark.parametrize("alpha_deg,height,seed", [(35.0, 0.7, 0), (50.0, 0.9, 1)])
def test_known_objects_are_found_with_their_centroids_and_sizes(alpha_deg, height, seed):
    sc = render(OBJECTS, alpha_deg=alpha_deg, height=height, seed=seed)
    res = _seg(sc.cloud)
    assert res.status.tolist() == [FOUND] and res.plane_ok.all()
    assert int(res.plausible[0].sum()) == 2
    for i, o in enumerate(OBJECTS):
        ref = _object_points(sc, i)
        k = _match(res, 0, ref.mean(0))
        # the same pixels up to the ones whose measured height crosses 1 cm: a few mm at most
        assert float((res.centroid[0, k].double() - ref.mean(0)).norm()) < 0.005
        assert abs(int(res.pixels[0, k]) - ref.shape[0]) < 0.05 * ref.shape[0]
        true_h = o.size[-1]
        assert abs(float(res.height[0, k]) - true_h) < 0.01  # the top, to about the depth step
        if o.kind == "cylinder":  # any horizontal direction crosses a circle's full diameter
            assert abs(float(res.width[0, k]) - 2 * o.size[0]) < 0.01
        assert float(res.bottom[0, k]) < 0.02 and bool(res.on_plane[0, k])
    # the target: the larger front area (width x height) of the two
    area = res.width[0] * res.height[0]
    assert int(res.target[0]) == int(torch.where(res.plausible[0], area, -1.0).argmax())


def test_empty_table_has_no_plausible_target():
    res = _seg(render(seed=4).cloud)
    assert res.plane_ok.all() and res.target.tolist() == [-1]
    assert res.status.tolist()[0] in (NO_CANDIDATE, NO_PLAUSIBLE)
    assert not res.plausible.any()


def test_huge_and_floating_objects_are_implausible():
    objs = [
        Obj("box", 0.0, 1.2, (0.5, 0.3, 0.4)),  # too wide
        Obj("sphere", -0.2, 0.9, (0.05,), lift=0.12),  # floats 12 cm above the table
        Obj("cylinder", 0.2, 0.85, (0.035, 0.12)),  # the only plausible one
    ]
    sc = render(objs, alpha_deg=40.0, height=0.8, seed=2, holes=0.0)
    res = _seg(sc.cloud)
    slots = [_match(res, 0, _object_points(sc, i).mean(0)) for i in range(3)]
    huge, ball, can = slots
    assert not res.size_ok[0, huge] and not res.plausible[0, huge]
    assert not res.on_plane[0, ball] and float(res.bottom[0, ball]) > 0.1 and not res.plausible[0, ball]
    assert res.plausible[0, can] and int(res.target[0]) == can
    # with only the implausible ones left: no target
    res2 = _seg(render(objs[:2], alpha_deg=40.0, height=0.8, seed=2, holes=0.0).cloud)
    assert res2.status.tolist() == [NO_PLAUSIBLE] and res2.target.tolist() == [-1]


def test_expected_position_and_workspace_choose_among_plausible_candidates():
    sc = render(OBJECTS, alpha_deg=40.0, height=0.8, seed=5)
    centres = [_object_points(sc, i).mean(0).float() for i in range(2)]
    for i in range(2):
        res = _seg(sc.cloud, expected=centres[i] + 0.02)
        assert int(res.target[0]) == _match(res, 0, centres[i].double())
    cfg = TabletopConfig(expected_radius_m=0.01)
    res = _seg(sc.cloud, cfg, expected=centres[0] + 0.05)  # 8.7 cm from the nearest: none
    assert res.target.tolist() == [-1] and res.status.tolist() == [NO_PLAUSIBLE]
    # a workspace box around the cylinder alone
    box = torch.stack([centres[1] - 0.1, centres[1] + 0.1])
    res = _seg(sc.cloud, workspace=box)
    cyl = _match(res, 0, centres[1].double())
    assert res.in_workspace[0].tolist().count(True) == 1 and res.in_workspace[0, cyl]
    assert int(res.target[0]) == cyl


def test_cut_off_objects_are_flagged_and_a_whole_one_preferred():
    # a large box at the left image border (cut off) and a small whole cylinder
    objs = [Obj("box", -0.62, 1.1, (0.2, 0.2, 0.25)), Obj("cylinder", 0.1, 0.9, (0.03, 0.1))]
    sc = render(objs, alpha_deg=35.0, height=0.7, seed=6)
    assert (sc.ids[:, 0] == 1).any()  # the box reaches column 0
    res = _seg(sc.cloud)
    box, cyl = (_match(res, 0, _object_points(sc, i).mean(0)) for i in range(2))
    assert res.cut_off[0, box] and not res.cut_off[0, cyl]
    assert int(res.target[0]) == cyl
    # cut off is a flag, not a rejection: alone, the cut-off box is the target
    res = _seg(render(objs[:1], alpha_deg=35.0, height=0.7, seed=6).cloud)
    assert res.status.tolist() == [FOUND] and bool(res.cut_off[0, int(res.target[0])])


def test_footprint_keeps_a_wall_behind_the_table_out():
    # a table slab with a wall 5 cm behind its far edge; a box near that edge
    objs = [Obj("box", 0.0, 1.25, (0.1, 0.1, 0.15))]
    sc = render(objs, table=(0.5, 0.3, 1.05), wall=1.40, alpha_deg=35.0, height=0.7, seed=7, holes=0.0)
    up = sc.up
    res = _seg(sc.cloud, up=up)
    k = _match(res, 0, _object_points(sc, 0).mean(0))
    assert res.plausible[0, k] and int(res.target[0]) == k
    assert float(res.width[0][res.valid[0]].max()) < 0.2  # no wall-sized candidate
    res = _seg(sc.cloud, TabletopConfig(footprint=False), up=up)
    assert float(res.width[0][res.valid[0]].max()) > 0.5  # without the footprint the wall is a candidate


def test_batch_equals_each_frame_alone_and_float64():
    scenes = [
        render(OBJECTS, alpha_deg=40.0, seed=8),
        render(seed=9),
        render(OBJECTS[:1], alpha_deg=30.0, height=0.6, seed=10),
    ]
    cloud = torch.cat([s.cloud for s in scenes])
    cloud[1] = math.nan  # an all-NaN frame in the middle of the batch sinks nothing
    both = _seg(cloud)
    assert both.status.tolist() == [FOUND, NO_PLANE, FOUND]
    for i in (0, 2):
        alone = _seg(cloud[i : i + 1])
        assert torch.equal(both.labels[i], alone.labels[0])
        assert torch.equal(both.target[i], alone.target[0])
        torch.testing.assert_close(both.centroid[i], alone.centroid[0], equal_nan=True, atol=1e-5, rtol=0)
    res64 = _seg(cloud.double())
    assert res64.centroid.dtype == torch.float64 and res64.status.tolist() == [FOUND, NO_PLANE, FOUND]
    assert torch.equal(res64.target, both.target)
    assert (res64.labels != both.labels).float().mean() < 1e-3


def test_masks_target_mask_and_plane_inliers():
    sc = render(OBJECTS, seed=11)
    res = _seg(sc.cloud)
    masks = res.masks()
    assert masks.shape == (1, 16, *sc.cloud.shape[1:3])
    assert torch.equal(masks.sum((2, 3)), res.pixels)
    assert torch.equal(res.target_mask()[0], masks[0, int(res.target[0])])
    plane_alone = segment_plane(sc.cloud, generator=torch.Generator().manual_seed(0))
    assert torch.equal(res.plane_inliers, plane_alone.inliers)
    torch.testing.assert_close(res.plane, plane_alone.plane, atol=0, rtol=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_agrees_with_cpu():
    scenes = [render(OBJECTS, alpha_deg=40.0, seed=13), render(seed=14)]
    cloud = torch.cat([s.cloud for s in scenes])
    cpu = _seg(cloud)
    gpu = _seg(cloud.cuda())
    assert torch.equal(gpu.status.cpu(), cpu.status) and torch.equal(gpu.target.cpu(), cpu.target)
    torch.testing.assert_close(gpu.plane.cpu(), cpu.plane, atol=1e-4, rtol=0)
    torch.testing.assert_close(gpu.centroid.cpu(), cpu.centroid, atol=1e-3, rtol=0, equal_nan=True)
    assert (gpu.labels.cpu() != cpu.labels).float().mean() < 1e-3


# ------------------------------------------------------------------------------------------ grid clustering


def _reference_labels(z: np.ndarray, mask: np.ndarray, jump_abs: float, jump_rel: float) -> np.ndarray:
    """SciPy's connected components of the explicit 4-neighbour graph with the depth-jump rule."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    H, W = z.shape
    ok = mask & np.isfinite(z)
    idx = np.arange(H * W).reshape(H, W)
    rows, cols = [], []
    for (a, b), (za, zb), (ma, mb) in (
        ((idx[:, 1:], idx[:, :-1]), (z[:, 1:], z[:, :-1]), (ok[:, 1:], ok[:, :-1])),
        ((idx[1:], idx[:-1]), (z[1:], z[:-1]), (ok[1:], ok[:-1])),
    ):
        with np.errstate(invalid="ignore"):
            e = ma & mb & (np.abs(za - zb) < np.maximum(jump_abs, jump_rel * np.minimum(za, zb)))
        rows.append(a[e])
        cols.append(b[e])
    r, c = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(r.size), (r, c)), shape=(H * W, H * W))
    _, lab = connected_components(g, directed=False)
    return np.where(ok.reshape(-1), lab, -1).reshape(H, W)


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    if not np.array_equal(a >= 0, b >= 0):
        return False
    pa, pb = a[a >= 0], b[b >= 0]
    pairs = np.unique(np.stack([pa, pb]), axis=1)
    return pairs.shape[1] == np.unique(pa).size == np.unique(pb).size


@pytest.mark.parametrize("seed", range(4))
def test_organized_clusters_match_scipy_on_the_explicit_graph(seed):
    rng = np.random.default_rng(seed)
    B, H, W = 2, 40, 56
    # depth: smooth patches with steps between them, so both the mask and the jumps cut components
    z = 1.0 + 0.5 * rng.integers(0, 3, (B, H // 8, W // 8)).repeat(8, 1).repeat(8, 2)
    z = z + 0.004 * rng.standard_normal((B, H, W))
    z[rng.random((B, H, W)) < 0.05] = np.nan
    mask = rng.random((B, H, W)) < 0.7
    labels, counts = organized_clusters(torch.from_numpy(z), torch.from_numpy(mask), 0.01, 0.02)
    for b in range(B):
        ref = _reference_labels(z[b], mask[b], 0.01, 0.02)
        assert _same_partition(labels[b].numpy(), ref)
        assert int(counts[b]) == len(np.unique(ref[ref >= 0]))
    # numbering: per frame, in raster order of the components' first pixels
    flat = labels[0].reshape(-1).numpy()
    first_pixel = np.unique(flat[flat >= 0], return_index=True)[1]  # of labels 0, 1, 2, ...
    assert np.all(np.diff(first_pixel) > 0)


@settings(max_examples=60, deadline=None)
@given(
    B=st.integers(1, 2),
    H=st.integers(1, 9),
    W=st.integers(1, 9),
    seed=st.integers(0, 2**31 - 1),
    p_mask=st.floats(0.0, 1.0),
)
def test_organized_clusters_property_against_scipy(B, H, W, seed, p_mask):
    # edge cases come for free: single pixels, one-row or one-column images, empty and full masks, NaN depth
    rng = np.random.default_rng(seed)
    z = rng.choice([1.0, 1.005, 1.05, np.nan], size=(B, H, W), p=[0.4, 0.3, 0.2, 0.1])
    mask = rng.random((B, H, W)) < p_mask
    labels, counts = organized_clusters(torch.from_numpy(z), torch.from_numpy(mask), 0.01, 0.0)
    for b in range(B):
        ref = _reference_labels(z[b], mask[b], 0.01, 0.0)
        assert _same_partition(labels[b].numpy(), ref)
        assert int(counts[b]) == len(np.unique(ref[ref >= 0]))


def test_organized_clusters_min_pixels_and_cloud_input():
    z = torch.ones(1, 6, 8)
    mask = torch.zeros(1, 6, 8, dtype=torch.bool)
    mask[0, 1:3, 1:3] = True  # 4 pixels
    mask[0, 4, 6] = True  # 1 pixel
    cloud = torch.stack([torch.zeros_like(z), torch.zeros_like(z), z], -1)
    labels, counts = organized_clusters(cloud, mask, min_pixels=2)
    assert counts.tolist() == [1] and int((labels == 0).sum()) == 4 and int(labels[0, 4, 6]) == -1


# ------------------------------------------------------------------------------------------ bad input


def test_bad_input_raises_naming_the_argument():
    cloud = render(seed=12, H=48, W=64).cloud
    with pytest.raises(ValueError, match="cloud"):
        segment_tabletop(cloud[0])
    with pytest.raises(TypeError, match="config"):
        segment_tabletop(cloud, config={"min_pixels": 3})
    with pytest.raises(ValueError, match="workspace"):
        segment_tabletop(cloud, workspace=torch.zeros(3, 3))
    with pytest.raises(ValueError, match="workspace"):
        segment_tabletop(cloud, workspace=torch.tensor([[1.0, 1, 1], [0, 0, 0]]))
    with pytest.raises(ValueError, match="expected"):
        segment_tabletop(cloud, expected=torch.tensor([0.0, math.nan, 1.0]))
    with pytest.raises(TypeError, match="valid"):
        segment_tabletop(cloud, torch.ones(cloud.shape[:3]))
    with pytest.raises(ValueError, match="mask"):
        organized_clusters(cloud, torch.ones(1, 3, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="cloud"):
        segment_tabletop(torch.zeros(1, 0, 5, 3))


def test_empty_batch():
    res = segment_tabletop(torch.zeros(0, 48, 64, 3))
    assert res.status.shape == (0,) and res.centroid.shape == (0, 16, 3)
    assert res.labels.shape == (0, 48, 64) and res.target_mask().shape == (0, 48, 64)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(min_height_m=0.0),
        dict(min_height_m=0.5, max_height_m=0.4),
        dict(width_range_m=(0.3, 0.2)),
        dict(height_range_m=(0.02,)),
        dict(jump_rel=1.5),
        dict(max_candidates=0),
        dict(plane_select="middle"),
        dict(distance_threshold_m=float("nan")),
        dict(expected_radius_m=-1.0),
    ],
)
def test_config_fields_are_range_checked(kwargs):
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        TabletopConfig(**kwargs)


def test_an_all_nan_frame_is_a_status():
    res = _seg(torch.full((1, 48, 64, 3), math.nan))
    assert res.status.tolist() == [NO_PLANE] and res.target.tolist() == [-1] and not res.valid.any()
    assert (res.labels == -1).all()
