"""Ray/primitive intersections against an independent reference: the first root of the
primitive's signed distance function along the ray (NumPy + scipy.optimize.brentq), and the
SDF's numerical gradient for the normal; the box and plane also against Open3D's ray caster."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from dkpos.sim.primitives import (
    capsule_t_camera,
    intersect_box,
    intersect_capsule,
    intersect_cylinder,
    intersect_plane,
    intersect_sphere,
)


# Signed distance functions, vectorised over points (...,3).
def sdf_sphere(p, c, r):
    return np.linalg.norm(p - c, axis=-1) - r


def _sdf_from_d(d):
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(-1), 0.0)


def sdf_box(p, T_obj, h):  # T_obj: world -> box frame
    q = p @ T_obj[:3, :3].T + T_obj[:3, 3]
    return _sdf_from_d(np.abs(q) - h)


def sdf_cylinder(p, T_obj, r, hh):
    q = p @ T_obj[:3, :3].T + T_obj[:3, 3]
    return _sdf_from_d(np.stack([np.hypot(q[..., 0], q[..., 1]) - r, np.abs(q[..., 2]) - hh], -1))


def sdf_capsule(p, a, b, r):
    ba = b - a
    h = np.clip(((p - a) @ ba) / max(np.dot(ba, ba), 1e-300), 0, 1)
    return np.linalg.norm(p - a - h[..., None] * ba, axis=-1) - r


def first_root(f, o, d, t_max=20.0, n=4000):
    """First t > 0 with f(o + t d) = 0 (bracketed on a fine grid, refined by brentq), or inf."""
    ts = np.linspace(1e-6, t_max, n)
    vals = f(o + ts[:, None] * d)
    sign = np.nonzero(np.diff(np.sign(vals)) != 0)[0]
    if len(sign) == 0:
        return math.inf
    i = sign[0]
    return brentq(lambda t: float(f((o + t * d)[None])[0]), ts[i], ts[i + 1], xtol=1e-14)


def num_normal(f, p, eps=1e-6):
    e = np.eye(3) * eps
    g = (f(p + e) - f(p - e)) / (2 * eps)
    return g / np.linalg.norm(g)


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rays_toward(rng, center, n, spread):
    """Rays from random origins around ``center`` (2-4 m away) aimed near it; about half hit."""
    o = center + rng.normal(size=(n, 3)) * 3.0
    o = center + (o - center) / np.linalg.norm(o - center, axis=1, keepdims=True) * rng.uniform(2, 4, (n, 1))
    aim = center + rng.normal(size=(n, 3)) * spread
    d = aim - o
    d *= rng.uniform(0.3, 2.0, (n, 1))  # non-unit directions: t is in units of |d|
    return o, d


def check_against_sdf(t, n, o, d, f, atol=1e-7):
    t, n = t.numpy(), n.numpy()
    hits = 0
    for i in range(len(o)):
        ref = first_root(f, o[i], d[i], t_max=10.0 / np.linalg.norm(d[i]))
        if math.isinf(ref):
            # grazing rays can graze the grid; only insist on a miss when clearly missed
            assert math.isinf(t[i]) or abs(f((o[i] + t[i] * d[i])[None])[0]) < 1e-6
            continue
        hits += 1
        assert t[i] == pytest.approx(ref, abs=atol), i
        np.testing.assert_allclose(n[i], num_normal(f, o[i] + ref * d[i]), atol=1e-4)
    assert hits > len(o) // 5  # the test saw enough hits to mean something


def test_sphere_matches_sdf(rng):
    c, r = np.array([0.3, -0.2, 1.1]), 0.25
    o, d = rays_toward(rng, c, 120, 0.3)
    t, n = intersect_sphere(torch.from_numpy(o), torch.from_numpy(d), torch.from_numpy(c), torch.tensor(r).double())
    check_against_sdf(t, n, o, d, lambda p: sdf_sphere(p, c, r))


def test_box_matches_sdf(rng):
    R, p = random_rotation(rng), np.array([0.1, 0.4, -0.3])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    h = np.array([0.3, 0.15, 0.2])
    center = -R.T @ p
    o, d = rays_toward(rng, center, 120, 0.3)
    t, n = intersect_box(torch.from_numpy(o), torch.from_numpy(d), torch.from_numpy(T), torch.from_numpy(h))
    check_against_sdf(t, n, o, d, lambda q: sdf_box(q, T, h), atol=1e-7)


def test_cylinder_matches_sdf(rng):
    R, p = random_rotation(rng), np.array([-0.2, 0.1, 0.5])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    r, hh = 0.12, 0.25
    center = -R.T @ p
    o, d = rays_toward(rng, center, 120, 0.25)
    t, n = intersect_cylinder(
        torch.from_numpy(o),
        torch.from_numpy(d),
        torch.from_numpy(T),
        torch.tensor(r).double(),
        torch.tensor(hh).double(),
    )
    check_against_sdf(t, n, o, d, lambda q: sdf_cylinder(q, T, r, hh))


@pytest.mark.parametrize("length", [0.0, 0.4])
def test_capsule_matches_sdf(rng, length):
    a = np.array([0.2, 0.1, 1.5])
    b = a + length * np.array([0.6, -0.48, 0.64])
    r = 0.07
    o, d = rays_toward(rng, (a + b) / 2, 120, 0.05 + 0.2 * length)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    t, n = intersect_capsule(torch.from_numpy(o), torch.from_numpy(d), ta, tb, torch.tensor(r).double())
    check_against_sdf(t, n, o, d, lambda p: sdf_capsule(p, a, b, r))


def test_camera_capsule_equals_general(rng):
    """The structure-of-arrays camera-ray capsule equals the general one (origin 0, d = (x, y, 1))."""
    xy = torch.from_numpy(rng.uniform(-0.1, 0.25, (4000, 2)))
    d = torch.cat([xy, torch.ones(4000, 1, dtype=torch.float64)], 1)
    for length in (0.0, 0.3):
        a = torch.tensor([0.05, -0.02, 1.2], dtype=torch.float64)
        b = a + length * torch.tensor([0.7, 0.1, 0.7], dtype=torch.float64)
        r = torch.tensor(0.05, dtype=torch.float64)
        t_ref, _ = intersect_capsule(torch.zeros(3, dtype=torch.float64), d, a, b, r)
        t = capsule_t_camera(d[:, 0], d[:, 1], (d * d).sum(1), a, b, r)
        assert torch.isfinite(t_ref).sum() > 100
        torch.testing.assert_close(t, t_ref, rtol=0, atol=1e-12, equal_nan=False)


def test_plane_closed_form_and_facing(rng):
    n = np.array([0.0, 0.0, 1.0])
    o = rng.uniform(-1, 1, (200, 3))
    o[:, 2] = rng.uniform(0.5, 2.0, 200) * rng.choice([-1, 1], 200)
    d = rng.normal(size=(200, 3))
    t, nn = intersect_plane(torch.from_numpy(o), torch.from_numpy(d), torch.from_numpy(n), torch.tensor(0.0).double())
    ref = -o[:, 2] / d[:, 2]
    ref[ref <= 0] = np.inf
    np.testing.assert_allclose(t.numpy(), ref, rtol=1e-12)
    hit = np.isfinite(ref)
    # the normal faces the ray
    assert (np.einsum("ij,ij->i", nn.numpy()[hit], d[hit]) < 0).all()


def test_box_matches_open3d(rng):
    o3d = pytest.importorskip("open3d")
    h = np.array([0.4, 0.3, 0.015])
    mesh = o3d.geometry.TriangleMesh.create_box(*(2 * h))
    mesh.translate(-h + np.array([0.5, 0.0, 0.745]))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    o = np.tile(np.array([[-0.3, -0.7, 1.6]]), (500, 1))
    d = np.array([0.5, 0.0, 0.745]) + rng.uniform(-0.5, 0.5, (500, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ans = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32)))
    ref = ans["t_hit"].numpy().astype(np.float64)
    T = np.eye(4)
    T[:3, 3] = -np.array([0.5, 0.0, 0.745])
    t, _ = intersect_box(torch.from_numpy(o), torch.from_numpy(d), torch.from_numpy(T), torch.from_numpy(h))
    t = t.numpy()
    assert np.isfinite(ref).sum() > 100
    both = np.isfinite(ref) & np.isfinite(t)
    assert (np.isfinite(ref) == np.isfinite(t)).mean() > 0.99  # float32 Embree disagrees only at edges
    np.testing.assert_allclose(t[both], ref[both], atol=2e-5)


def test_misses_give_inf_and_zero_normal():
    o = torch.zeros(1, 3, dtype=torch.float64)
    d = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)  # away from everything
    c = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
    eye = torch.eye(4, dtype=torch.float64)
    eye[2, 3] = -2.0
    for t, n in (
        intersect_sphere(o, d, c, torch.tensor(0.5).double()),
        intersect_box(o, d, eye, torch.full((3,), 0.3).double()),
        intersect_cylinder(o, d, eye, torch.tensor(0.3).double(), torch.tensor(0.3).double()),
        intersect_capsule(o, d, c, c + 0.1, torch.tensor(0.3).double()),
    ):
        assert math.isinf(float(t)) and float(n.abs().sum()) == 0.0


def test_bad_input():
    with pytest.raises(ValueError, match="origins"):
        intersect_sphere(torch.zeros(4, 2), torch.zeros(4, 3), torch.zeros(3), torch.tensor(1.0))
    with pytest.raises(TypeError, match="floating"):
        intersect_sphere(torch.zeros(4, 3, dtype=torch.int64), torch.zeros(4, 3), torch.zeros(3), torch.tensor(1.0))
    with pytest.raises(ValueError, match="T_obj_frame"):
        intersect_box(torch.zeros(4, 3), torch.ones(4, 3), torch.eye(3), torch.ones(3))


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(0.05, 0.5),
    st.floats(0.6, 3.0),
)
def test_zero_length_capsule_is_a_sphere(x, y, r, z):
    g = torch.Generator().manual_seed(1)
    d = torch.randn(256, 3, generator=g, dtype=torch.float64)
    d[:, 2] = d[:, 2].abs() + 0.2
    o = torch.zeros(3, dtype=torch.float64)
    c = torch.tensor([x, y, z], dtype=torch.float64)
    rr = torch.tensor(r, dtype=torch.float64)
    t1, n1 = intersect_capsule(o, d, c, c, rr)
    t2, n2 = intersect_sphere(o, d, c, rr)
    torch.testing.assert_close(t1, t2)
    torch.testing.assert_close(n1, n2)
    hit = torch.isfinite(t1)
    p = d[hit] * t1[hit, None]
    torch.testing.assert_close((p - c).norm(dim=1), rr.expand(int(hit.sum())), atol=1e-9, rtol=0)


def test_gradcheck_hit_depth():
    """The hit depth is differentiable in the primitive's parameters (float64 gradcheck)."""
    o = torch.zeros(5, 3, dtype=torch.float64)
    d = torch.tensor(
        [[0.01, 0.02, 1.0], [-0.03, 0.01, 1.0], [0.02, -0.04, 1.0], [0.0, 0.0, 1.0], [0.04, 0.03, 1.0]],
        dtype=torch.float64,
    )
    c = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64, requires_grad=True)
    r = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c, r: intersect_sphere(o, d, c, r)[0], (c, r))
    b = torch.tensor([0.05, 0.0, 2.0], dtype=torch.float64, requires_grad=True)
    a2 = torch.tensor([-0.3, 0.01, 2.1], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b, r: intersect_capsule(o, d, a, b, r)[0], (a2, b, r))
    h = torch.tensor([0.3, 0.25, 0.2], dtype=torch.float64, requires_grad=True)
    T = torch.eye(4, dtype=torch.float64)
    T[2, 3] = -2.0
    assert torch.autograd.gradcheck(lambda h: intersect_box(o, d, T, h)[0], (h,))
    rc = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    hh = torch.tensor(0.4, dtype=torch.float64, requires_grad=True)
    Tc = torch.eye(4, dtype=torch.float64)
    Tc[:3, :3] = torch.tensor([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]], dtype=torch.float64)  # axis across the ray
    Tc[1, 3] = 2.0  # local y = 2 - z: the axis crosses the rays at z = 2
    assert torch.autograd.gradcheck(lambda rc, hh: intersect_cylinder(o, d, Tc, rc, hh)[0], (rc, hh))
