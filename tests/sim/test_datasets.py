"""Datasets: the paper's 1000-sample shape protocol and rendered sequences."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from dkpos.sim import Renderer, SensorModel, SequenceDataset, ShapeSampleConfig, ShapeSampleDataset, shape_kinds

from .conftest import scaled_camera


@pytest.fixture(scope="module")
def shapes():
    return ShapeSampleDataset(seed=0)


def test_paper_protocol_counts(shapes):
    assert len(shapes) == 1000
    assert torch.bincount(shapes.labels).tolist() == [600, 200, 200]
    assert torch.bincount(shapes.kind_ids).tolist() == [20] * 50
    assert torch.bincount(shapes.view_ids).tolist() == [50] * 20
    item = shapes[123]
    assert item["image"].shape == (3, 192, 192) and item["image"].dtype == torch.uint8
    assert item["mask"].shape == (1, 192, 192) and item["mask"].dtype == torch.bool
    assert (item["label"], item["kind_id"], item["view_id"]) == (0, 6, 3)
    with pytest.raises(IndexError):
        shapes[1000]


def test_every_target_is_inside_its_window_and_darker_than_the_table(shapes):
    m = shapes.masks[:, 0]
    assert bool(m.flatten(1).any(1).all())
    border = m[:, 0].any(1) | m[:, -1].any(1) | m[:, :, 0].any(1) | m[:, :, -1].any(1)
    assert not bool(border.any())
    img = shapes.images.double() / 255
    gray = 0.299 * img[:, 0] + 0.587 * img[:, 1] + 0.114 * img[:, 2]
    inside = (gray * m).flatten(1).sum(1) / m.flatten(1).sum(1)
    outside = (gray * ~m).flatten(1).sum(1) / (~m).flatten(1).sum(1)
    assert bool((inside + 0.2 < outside).all())


def test_sphere_silhouette_is_the_projected_disc():
    """A sphere of radius r at distance D seen by focal f: a disc of area pi (f r / sqrt(D^2 - r^2))^2
    (the exact perspective image of a sphere centred on the optical axis)."""
    cfg = ShapeSampleConfig(kinds_per_class=(0, 0, 4), views=5, views_mode="orbit", window=96, focal_scale=0.5)
    ds = ShapeSampleDataset(seed=2, config=cfg)
    kinds = shape_kinds(2, cfg)
    g = torch.Generator().manual_seed(2 + 7)
    torch.rand(len(kinds), generator=g, dtype=torch.float64)  # the kind offsets drawn first
    dist = cfg.distance_m[0] + (cfg.distance_m[1] - cfg.distance_m[0]) * torch.rand(
        20, generator=g, dtype=torch.float64
    )
    f = 591.04 * cfg.focal_scale * 0.5 + 594.21 * cfg.focal_scale * 0.5
    for i in range(20):
        r = kinds[i // 5]["size"][0] / 2
        D = float(dist[i])
        ref = math.pi * (f * r / math.sqrt(D * D - r * r)) ** 2
        area = float(ds.masks[i].sum())
        assert abs(area - ref) / ref < 0.06, (i, area, ref)


def test_turntable_sphere_silhouettes_follow_the_per_object_distance():
    """Turntable protocol: one distance per object plus a +-1 cm jitter per view; each sphere's disc area is
    pi (f r / sqrt(D^2 - r^2))^2 at the view's distance D (drawn here in the protocol's order)."""
    cfg = ShapeSampleConfig(kinds_per_class=(0, 0, 3), views=4)
    ds = ShapeSampleDataset(seed=3, config=cfg)
    kinds = shape_kinds(3, cfg)
    g = torch.Generator().manual_seed(3 + 7)
    torch.rand(3, generator=g, dtype=torch.float64)  # the kind (yaw) offsets
    torch.rand(3, generator=g, dtype=torch.float64)  # the per-object elevations
    k_dist = cfg.distance_m[0] + (cfg.distance_m[1] - cfg.distance_m[0]) * torch.rand(
        3, generator=g, dtype=torch.float64
    )
    jitter = 2 * torch.rand(2, 12, generator=g, dtype=torch.float64) - 1
    dist = k_dist.repeat_interleave(4) + cfg.distance_jitter_m * jitter[1]
    f = (591.04 + 594.21) / 2 * cfg.focal_scale
    for i in range(12):
        r = kinds[i // 4]["size"][0] / 2
        D = float(dist[i])
        ref = math.pi * (f * r / math.sqrt(D * D - r * r)) ** 2
        assert abs(float(ds.masks[i].sum()) - ref) / ref < 0.03, (i, float(ds.masks[i].sum()), ref)


def test_turntable_cylinder_views_differ_only_by_the_jitter():
    """A cylinder turned on a turntable shows the same silhouette: areas agree within the 1-degree / 1-cm
    jitter, where the orbit protocol's views (other elevations and distances) differ by far more."""
    cfg = ShapeSampleConfig(kinds_per_class=(2, 0, 0), views=6)
    area = ShapeSampleDataset(seed=4, config=cfg).masks.flatten(1).sum(1).double().reshape(2, 6)
    spread = (area.max(1).values - area.min(1).values) / area.mean(1)
    assert bool((spread < 0.06).all()), spread
    orbit = replace(cfg, views_mode="orbit", elevation_deg=(10.0, 55.0))
    area_o = ShapeSampleDataset(seed=4, config=orbit).masks.flatten(1).sum(1).double().reshape(2, 6)
    assert bool((((area_o.max(1).values - area_o.min(1).values) / area_o.mean(1)) > 0.15).all())


def test_reproducible_and_seeded():
    cfg = ShapeSampleConfig(kinds_per_class=(2, 1, 1), views=3)
    a = ShapeSampleDataset(seed=5, config=cfg)
    imgs = a.images.clone()
    b = ShapeSampleDataset(seed=6, config=cfg)
    c = ShapeSampleDataset(seed=5, config=cfg)  # rendered again (the cache holds one set)
    assert torch.equal(imgs, c.images) and torch.equal(a.masks, c.masks)
    assert not torch.equal(imgs, b.images)
    assert len(a) == 12 and a.labels.tolist() == [0] * 6 + [1] * 3 + [2] * 3
    clean = ShapeSampleDataset(seed=5, config=cfg, sensor=SensorModel.ideal())
    noise = (imgs.double() - clean.images.double()).std()
    assert 0.5 < float(noise) < 1.6  # one gray level of RGB noise, rounded


def test_bad_config():
    with pytest.raises(ValueError, match="kinds_per_class"):
        ShapeSampleDataset(config=ShapeSampleConfig(kinds_per_class=(1, 1)))
    with pytest.raises(ValueError, match="views"):
        ShapeSampleDataset(config=ShapeSampleConfig(views=0))
    with pytest.raises(ValueError, match="views_mode"):
        ShapeSampleConfig(views_mode="spiral")


def test_sequence_dataset():
    r = Renderer(camera=scaled_camera(8))
    ds = SequenceDataset(2, seed=1, num_frames=3, renderer=r)
    assert len(ds) == 2
    item = ds[1]
    assert item["rgb"].shape == (3, 3, 60, 80) and item["raw_depth"].shape == (3, 1, 60, 80)
    assert item["q"].shape == (3, 5) and item["eec_px"].shape == (3, 2) and item["tc_base"].shape == (3,)
    assert item["instance"].shape == (3, 1, 60, 80)
    again = ds[1]
    assert torch.equal(item["rgb"], again["rgb"]) and torch.equal(item["raw_depth"], again["raw_depth"])
    lean = SequenceDataset(1, seed=1, num_frames=3, renderer=r, ground_truth=False)[0]
    assert "depth" not in lean and "eec_base" in lean
    with pytest.raises(IndexError):
        ds[2]
    np.testing.assert_array_equal(item["target_class"].shape, ())
