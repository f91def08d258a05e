"""Class-aware centroids: primitives fitted to Kinect-like front surfaces (independent ray caster)."""

import math

import numpy as np
import pytest
import torch

from dkpos.geometry import (
    class_aware_centroid,
    cloud_centroid,
    fit_box,
    fit_cylinder,
    fit_primitive,
    fit_sphere,
    primitive_centroid,
    select_primitive,
    support_height,
)
from dkpos.types import TARGET_CLASSES

from ._synth import random_target


def _batch(kind: str, n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    samples = [random_target(kind, g) for _ in range(n)]
    N = max(s[0].shape[0] for s in samples)
    P = torch.zeros(n, N, 3, dtype=torch.float64)
    V = torch.zeros(n, N, dtype=torch.bool)
    for i, (p, _, _, _) in enumerate(samples):
        P[i, : len(p)] = p
        V[i, : len(p)] = True
    C = torch.stack([s[1] for s in samples])
    U = torch.stack([s[2] for s in samples])
    return P, V, C, U


@pytest.mark.parametrize("kind", TARGET_CLASSES)
def test_class_aware_centroid_within_10mm_at_1m(kind):
    P, V, C, U = _batch(kind, 4, seed=TARGET_CLASSES.index(kind))
    label = torch.full((P.shape[0],), TARGET_CLASSES.index(kind))
    c, ok = class_aware_centroid(P, V, label, U)
    err = (c - C).norm(dim=-1)
    assert ok.all()
    assert float(err.max()) < 0.010, err
    surf, _ = cloud_centroid(P, V)
    assert float((surf - C).norm(dim=-1).min()) > 0.015  # the visible surface alone is far off


def test_visible_sphere_centroid_lies_in_front_by_about_two_thirds_r():
    # pixel-uniform samples of the front of a sphere: the mean depth of sqrt(r^2 - rho^2) over a disk is
    # 2r/3 (area-uniform samples of the hemisphere would give r/2)
    g = torch.Generator().manual_seed(5)
    from dkpos.geometry import KinectV1

    from ._synth import hit_sphere, quantise, rays

    cam = KinectV1().with_depth_model("burrus")
    centre = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    r = 0.06
    t = quantise(hit_sphere(rays(cam, 480, 640), centre, r), cam, 1.4e-3, g)
    pts = (rays(cam, 480, 640) * t[..., None])[torch.isfinite(t)]
    c, _ = cloud_centroid(pts[None])
    offset = float(centre[2] - c[0, 2])
    assert abs(offset - 2 * r / 3) < 0.15 * r, offset
    fit = fit_sphere(pts[None])
    assert float((fit["center"][0] - centre).norm()) < 0.003 and abs(float(fit["radius"][0]) - r) < 0.003


def test_fit_sphere_exact_on_noiseless_points_and_gradient_free_inputs():
    g = torch.Generator().manual_seed(0)
    d = torch.randn(2, 200, 3, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=-1, keepdim=True)
    d[..., 2] = -d[..., 2].abs()  # a cap
    c = torch.tensor([[0.1, -0.2, 1.0], [0.0, 0.3, 2.0]], dtype=torch.float64)
    r = torch.tensor([0.05, 0.2], dtype=torch.float64)
    p = c[:, None] + r[:, None, None] * d
    out = fit_sphere(p)
    np.testing.assert_allclose(out["center"].numpy(), c.numpy(), atol=1e-9)
    np.testing.assert_allclose(out["radius"].numpy(), r.numpy(), atol=1e-9)
    assert (out["rms"] < 1e-9).all() and out["ok"].all()


def test_fit_cylinder_and_box_recover_size_and_orientation_noiseless():
    # upright cylinder, axis z, centre (0.2, -0.1, 0.5), r 0.04, h 0.12: a visible half of the side + top
    th = torch.linspace(-math.pi / 2, math.pi / 2, 60, dtype=torch.float64)
    z = torch.linspace(-0.06, 0.06, 30, dtype=torch.float64)
    T, Z = torch.meshgrid(th, z, indexing="ij")
    side = torch.stack([0.2 + 0.04 * torch.cos(T), -0.1 + 0.04 * torch.sin(T), 0.5 + Z], -1).reshape(-1, 3)
    out = fit_cylinder(side[None], up=torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    np.testing.assert_allclose(out["center"][0].numpy(), [0.2, -0.1, 0.5], atol=1e-6)
    np.testing.assert_allclose(float(out["radius"][0]), 0.04, atol=1e-6)
    # box 0.1 x 0.06 x 0.08 yawed by 30 deg, two faces visible from -x,-y
    yaw = math.radians(30)
    R = torch.tensor(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]], dtype=torch.float64
    )
    a, b, h = 0.05, 0.03, 0.04
    s = torch.linspace(-1, 1, 40, dtype=torch.float64)
    S, Zb = torch.meshgrid(s, s, indexing="ij")
    f1 = torch.stack([-a * torch.ones_like(S), b * S, h * Zb], -1).reshape(-1, 3)  # face x = -a
    f2 = torch.stack([a * S, -b * torch.ones_like(S), h * Zb], -1).reshape(-1, 3)  # face y = -b
    pts = (torch.cat([f1, f2]) @ R.T) + torch.tensor([0.3, 0.1, 0.6], dtype=torch.float64)
    view = torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64)
    box = fit_box(pts[None], up=torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), viewpoint=view, n_angles=180)
    np.testing.assert_allclose(box["center"][0].numpy(), [0.3, 0.1, 0.6], atol=2e-3)
    np.testing.assert_allclose(sorted(box["size"][0, :2].tolist()), [0.06, 0.1], atol=2e-3)
    # one face only: completed to a square behind it, away from the viewer
    one = fit_box(
        f1[None] + torch.tensor([0.3, 0.1, 0.6], dtype=torch.float64),
        up=torch.tensor([0.0, 0.0, 1.0]),
        viewpoint=torch.tensor([-1.0, 0.1, 0.6], dtype=torch.float64),
    )
    assert float(one["center"][0, 0]) > 0.3 - a  # pushed to +x, away from the viewpoint at x = -1


def test_unknown_label_falls_back_to_the_surface_centroid():
    P, V, C, U = _batch("sphere", 2, seed=9)
    c, ok = fit_primitive(P, V, torch.tensor([2, -1]), U)
    assert ok.tolist() == [True, False] and torch.isnan(c[1]).all()
    ca, oka = class_aware_centroid(P, V, torch.tensor([2, -1]), U)
    np.testing.assert_allclose(ca[1].numpy(), cloud_centroid(P, V)[0][1].numpy())
    assert oka.all()
    with pytest.raises(TypeError, match="label"):
        fit_primitive(P, V, torch.tensor([0.0, 1.0]), U)
    # a class index that names no class is an error, not "not recognised"
    for bad in (7, 3, -2):
        with pytest.raises(ValueError, match="label"):
            class_aware_centroid(P, V, torch.tensor([2, bad]), U)
        with pytest.raises(ValueError, match="label"):
            fit_primitive(P, V, torch.tensor([bad, 0]), U)
    with pytest.raises(ValueError, match="up"):
        fit_cylinder(P, V, up=torch.zeros(3, 2))


# ---------------------------------------------------------------------------------------------------------
# choosing the primitive by its residual, and the support plane


def _wrong(label: torch.Tensor) -> torch.Tensor:
    return (label + 1) % 3


@pytest.mark.parametrize("kind", TARGET_CLASSES)
def test_true_primitive_has_the_smallest_residual(kind):
    P, V, C, U = _batch(kind, 4, seed=10 + TARGET_CLASSES.index(kind))
    cyl, box, sph = fit_cylinder(P, V, U), fit_box(P, V, U), fit_sphere(P, V)
    rms = torch.stack([cyl["rms"], box["rms"], sph["rms"]], 1)
    k = TARGET_CLASSES.index(kind)
    assert (rms[:, k] < 0.003).all(), rms  # Kinect noise at 1 m is ~1.4 mm
    others = torch.cat([rms[:, :k], rms[:, k + 1 :]], 1)
    # a box seen face-on is a plane, which a huge cylinder fits as well (select_primitive rejects that one
    # as implausible); otherwise the true primitive is clearly best
    assert (rms[:, k] <= 1.05 * others.amin(1)).all(), rms
    assert int((others.amin(1) > 1.3 * rms[:, k]).sum()) >= 3, rms


@pytest.mark.parametrize("kind", TARGET_CLASSES)
def test_residual_selection_corrects_a_wrong_label(kind):
    P, V, C, U = _batch(kind, 4, seed=20 + TARGET_CLASSES.index(kind))
    k = TARGET_CLASSES.index(kind)
    wrong = _wrong(torch.full((P.shape[0],), k))
    out = primitive_centroid(P, V, wrong, U, select="residual", max_offset_m=0.08)
    assert (out["shape"] == k).all(), out["shape"]
    assert float((out["centroid"] - C).norm(dim=-1).max()) < 0.010
    # with the label trusted, the wrong primitive is fitted (or rejected as implausible)
    trusted = primitive_centroid(P, V, wrong, U, select="label", max_offset_m=0.08)
    assert not (trusted["shape"] == k).any()


def test_select_primitive_rejects_huge_spheres_and_far_centres():
    # a flat patch: a huge sphere fits it well, but is not plausible; nothing else fits a plane's centre either
    g = torch.Generator().manual_seed(3)
    xy = torch.rand(1, 400, 2, generator=g, dtype=torch.float64) * 0.08
    P = torch.cat([xy, torch.full((1, 400, 1), 1.0, dtype=torch.float64)], -1)
    P[..., 2] += 1e-4 * torch.randn(1, 400, generator=g, dtype=torch.float64)
    up = torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64)
    fits = (fit_cylinder(P, None, up), fit_box(P, None, up), fit_sphere(P, None))
    assert float(fits[2]["radius"][0]) > 0.15
    surf, _ = cloud_centroid(P)
    shape = select_primitive(fits, surf, torch.tensor([2]), max_sphere_radius_m=0.15)
    assert int(shape[0]) != 2


def _table_scene(occlude_m: float = 0.0, table: bool = True):
    """An upright cylinder on a table plane, camera pitched down 30 deg; its lowest ``occlude_m`` hidden."""
    from dkpos.geometry import KinectV1

    from ._synth import hit_cylinder, hit_plane, quantise, rays, tilt

    g = torch.Generator().manual_seed(7)
    cam = KinectV1().with_depth_model("burrus")
    d = rays(cam, cam.height, cam.width)
    up = tilt(math.radians(30)) @ torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    centre = torch.tensor([0.02, 0.0, 1.0], dtype=torch.float64)
    r, h = 0.04, 0.12
    base = centre - 0.5 * h * up
    t_obj = hit_cylinder(d, base, up, r, h)
    table_h = float(base @ up)  # the plane {x : x . up = table_h}
    t_bg = hit_plane(d, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), 2.5)  # a wall
    if table:
        t_bg = torch.minimum(t_bg, hit_plane(d, up, table_h))
    t = torch.minimum(t_obj, t_bg)
    z = quantise(t, cam, 1.4e-3, g)
    cloud = d * z[..., None]
    mask = torch.isfinite(t_obj) & (t_obj <= t_bg)
    pts_h = (cloud * up).sum(-1)
    mask_fit = mask & (pts_h >= table_h + occlude_m)
    return cloud[None], mask[None, None], mask_fit, up, table_h, centre


def test_support_height_finds_the_table_plane():
    cloud, mask, _, up, table_h, _ = _table_scene()
    s = support_height(cloud, mask, up)
    assert abs(float(s[0]) - table_h) < 0.002, (float(s[0]), table_h)
    cloud2, mask2, _, up2, _, _ = _table_scene(table=False)
    assert torch.isnan(support_height(cloud2, mask2, up2)).all()  # a wall behind, no support


def test_support_plane_restores_an_occluded_bottom():
    cloud, mask, mask_fit, up, table_h, centre = _table_scene(occlude_m=0.04)
    P = cloud[0][mask_fit][None]
    sup = support_height(cloud, mask, up)
    label = torch.tensor([0])
    without = primitive_centroid(P, None, label, up[None])["centroid"]
    with_sup = primitive_centroid(P, None, label, up[None], support=sup)["centroid"]
    assert float((without - centre).norm()) > 0.015  # the hidden 4 cm lift the centre by 2 cm
    assert float((with_sup - centre).norm()) < 0.005


def test_fitting_options_are_checked():
    P, V, C, U = _batch("sphere", 1, seed=0)
    with pytest.raises(ValueError, match="select"):
        primitive_centroid(P, V, torch.tensor([2]), U, select="best")
    cloud, mask, _, up, _, _ = _table_scene()
    with pytest.raises(TypeError, match="mask"):
        support_height(cloud, mask.float(), up)
    with pytest.raises(ValueError, match="cloud"):
        support_height(cloud[0], mask, up)


@pytest.mark.parametrize("r", [0, 1, 3])
def test_support_exclusion_dilation_matches_scipy(r):
    from scipy import ndimage

    from dkpos.geometry.support import _grow

    m = torch.rand(3, 40, 50, generator=torch.Generator().manual_seed(r)) > 0.97
    ref = np.stack([ndimage.binary_dilation(x, np.ones((2 * r + 1,) * 2)) if r else x for x in m.numpy()])
    np.testing.assert_array_equal(_grow(m, r).numpy(), ref)


def test_degenerate_clouds_are_not_fits():
    # identical, collinear and coplanar points determine no sphere; identical ones no circle and no box
    same = torch.ones(1, 40, 3, dtype=torch.float64)
    t = torch.linspace(0, 1, 40, dtype=torch.float64)
    line = torch.stack([t, 2 * t, -t], -1)[None]
    g = torch.Generator().manual_seed(0)
    plane = torch.rand(1, 40, 3, generator=g, dtype=torch.float64)
    plane[..., 2] = 0.5
    for P in (same, line, plane):
        out = fit_sphere(P)
        assert not out["ok"].any(), P[0, :2]
    assert not fit_cylinder(same)["ok"].any() and not fit_box(same)["ok"].any()
    assert not fit_cylinder(line * torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64))["ok"].any()
    # a real cap of a sphere stays a fit
    P, V, C, U = _batch("sphere", 1, seed=2)
    assert fit_sphere(P, V)["ok"].all()
    for f in (fit_sphere, fit_cylinder, fit_box):
        out = f(torch.zeros(2, 0, 3, dtype=torch.float64))
        assert not out["ok"].any() and out["center"].shape == (2, 3)
    out = primitive_centroid(torch.zeros(1, 0, 3, dtype=torch.float64), None, torch.tensor([0]))
    assert not out["ok"].any() and (out["shape"] == -1).all()
