"""Marching tetrahedra vs scikit-image marching cubes, mesh topology, cloud meshing accuracy, PLY."""

import math

import numpy as np
import open3d as o3d
import pytest
import torch
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from dkpos.geometry import (
    estimate_normals,
    marching_tetrahedra,
    mesh_cloud,
    read_ply,
    sdf_box,
    sdf_cylinder,
    sdf_sphere,
    write_ply,
)

from ._synth import random_target


def _grid(n, sp, dtype=torch.float64):
    return torch.stack(torch.meshgrid(*[torch.arange(n, dtype=dtype) * sp] * 3, indexing="ij"), -1)


def _edges(F):
    E = torch.cat([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return E


def test_marching_tetrahedra_contains_the_marching_cubes_vertices():
    sp = 0.01
    g = _grid(20, sp)
    f = sdf_sphere(g, torch.tensor([0.095, 0.1, 0.093], dtype=torch.float64), 0.07)
    V, F = marching_tetrahedra(f, 0.0, None, sp)
    vs, _, _, _ = marching_cubes(f.numpy(), 0.0, spacing=(sp, sp, sp))
    # both interpolate linearly on the grid's axis edges, so every marching-cubes vertex is one of ours
    d, _ = cKDTree(V.numpy()).query(vs)
    assert d.max() < 1e-6
    # ours adds the vertices on the tetrahedra's diagonal edges
    assert V.shape[0] > len(vs)


def test_closed_sphere_mesh_is_watertight_oriented_and_close():
    sp = 0.01
    c = torch.tensor([0.1, 0.1, 0.1], dtype=torch.float64)
    f = sdf_sphere(_grid(21, sp), c, 0.075)
    V, F = marching_tetrahedra(f, 0.0, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64), sp)
    V = V - torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    und = torch.sort(_edges(F), 1).values
    _, cnt = torch.unique(und, dim=0, return_counts=True)
    assert (cnt == 2).all()  # every edge shared by exactly two faces
    _, dcnt = torch.unique(_edges(F), dim=0, return_counts=True)
    assert (dcnt == 1).all()  # consistently oriented: each directed edge once
    assert V.shape[0] - len(cnt) + F.shape[0] == 2  # Euler characteristic of a sphere
    vol = float((V[F[:, 0]] * torch.linalg.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6)
    assert abs(vol / (4 / 3 * math.pi * 0.075**3) - 1) < 0.02  # positive: normals point outwards
    assert float(((V - c).norm(dim=-1) - 0.075).abs().max()) < 0.002


def test_batched_nan_and_empty_fields():
    sp = 0.02
    g = _grid(10, sp)
    f1 = sdf_cylinder(
        g, torch.full((3,), 0.09, dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), 0.05, 0.1
    )
    f2 = sdf_box(
        g,
        torch.full((3,), 0.09, dtype=torch.float64),
        torch.eye(3, dtype=torch.float64),
        torch.tensor([0.05, 0.04, 0.03], dtype=torch.float64),
    )
    f3 = torch.ones_like(f1)  # no surface
    out = marching_tetrahedra(torch.stack([f1, f2, f3]), 0.0, None, sp)
    assert len(out) == 3 and out[2][0].shape == (0, 3) and out[2][1].shape == (0, 3)
    single1 = marching_tetrahedra(f1, 0.0, None, sp)
    np.testing.assert_allclose(out[0][0].numpy(), single1[0].numpy())
    assert torch.equal(out[0][1], single1[1])
    half = f2.clone()
    half[:5] = float("nan")  # unknown: no triangle touches it
    V, F = marching_tetrahedra(half, 0.0, None, sp)
    assert F.shape[0] > 0 and float(V[:, 0].min()) >= 4 * sp - 1e-12
    with pytest.raises(ValueError, match="field"):
        marching_tetrahedra(torch.zeros(1, 4, 4))


def test_marching_tetrahedra_gradcheck_in_the_field():
    g = _grid(4, 0.5)
    f = (sdf_sphere(g, torch.tensor([0.7, 0.8, 0.75], dtype=torch.float64), 0.6)).requires_grad_(True)
    V0, F0 = marching_tetrahedra(f.detach(), 0.0, None, 0.5)
    torch.autograd.gradcheck(lambda x: marching_tetrahedra(x, 0.0, None, 0.5)[0], (f,))
    assert V0.shape[0] > 0


def test_normals_match_open3d_up_to_sign_and_face_the_camera():
    g = torch.Generator().manual_seed(0)
    pts, _, _, _ = random_target("sphere", g)
    pts = pts[::4][None]
    n = estimate_normals(pts, k=16)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[0].numpy()))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(17))
    ref = np.asarray(pc.normals)
    dots = np.abs((n[0].numpy() * ref).sum(-1))
    assert np.median(dots) > 0.999 and (dots > 0.99).mean() > 0.99
    assert ((n[0] * -pts[0]).sum(-1) >= 0).all()


@pytest.mark.parametrize("kind", ["sphere", "cylinder"])
def test_mesh_of_a_simulated_target_lies_on_the_true_surface(kind):
    g = torch.Generator().manual_seed(1)
    pts, _, _, sdf = random_target(kind, g)
    ((V, F),) = mesh_cloud(pts[None], voxel=0.004)
    assert F.shape[0] > 100
    d = sdf(V).abs()
    assert float(d.mean()) < 0.002, float(d.mean())  # mean distance to the true surface, m
    assert float(d.quantile(0.95)) < 0.006


@pytest.mark.parametrize("binary", [True, False])
def test_write_ply_is_read_back_by_open3d(tmp_path, binary):
    f = sdf_sphere(_grid(8, 0.02), torch.full((3,), 0.07, dtype=torch.float64), 0.05)
    V, F = marching_tetrahedra(f, 0.0, None, 0.02)
    path = tmp_path / "m.ply"
    write_ply(path, V, F, binary=binary)
    mesh = o3d.io.read_triangle_mesh(str(path))
    np.testing.assert_allclose(np.asarray(mesh.vertices), V.numpy(), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(mesh.triangles), F.numpy())
    V2, F2 = read_ply(path)
    np.testing.assert_allclose(V2.numpy(), V.numpy(), atol=1e-6)
    assert torch.equal(F2, F)
    cpath = tmp_path / "c.ply"
    cols = torch.rand(V.shape[0], 3)
    write_ply(cpath, V, normals=torch.nn.functional.normalize(V, dim=-1), colors=cols, binary=binary)
    pc = o3d.io.read_point_cloud(str(cpath))
    np.testing.assert_allclose(np.asarray(pc.points), V.numpy(), atol=1e-6)
    np.testing.assert_allclose(np.asarray(pc.colors), (cols * 255).round().numpy() / 255, atol=1e-6)
    assert pc.has_normals()
    with pytest.raises(ValueError, match="faces"):
        write_ply(path, V, F + V.shape[0])
