"""Open3D interop: round trips, files, Open3D SOR wrapper, Open3D meshing; dkpos.geometry never imports open3d."""

import subprocess
import sys

import numpy as np
import open3d as o3d
import torch

from dkpos.geometry import estimate_normals, marching_tetrahedra, sdf_sphere, statistical_outlier_removal
from dkpos.geometry.open3d_interop import (
    from_open3d_mesh,
    from_open3d_pointcloud,
    mesh_ball_pivoting,
    mesh_poisson,
    remove_statistical_outlier_open3d,
    to_open3d_mesh,
    to_open3d_pointcloud,
    write_point_cloud,
    write_triangle_mesh,
)


def test_import_does_not_load_open3d():
    code = "import sys, dkpos.geometry; assert 'open3d' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_pointcloud_round_trip_with_colors_normals_and_invalid():
    g = torch.Generator().manual_seed(0)
    p = torch.rand(50, 3, generator=g)
    p[3] = float("nan")
    valid = torch.ones(50, dtype=torch.bool)
    valid[7] = False
    col = torch.randint(0, 256, (50, 3), generator=g, dtype=torch.uint8)
    nrm = torch.nn.functional.normalize(torch.randn(50, 3, generator=g), dim=-1)
    pc = to_open3d_pointcloud(p, valid, colors=col, normals=nrm)
    back = from_open3d_pointcloud(pc, torch.float64)
    keep = valid & torch.isfinite(p).all(-1)
    np.testing.assert_allclose(back["points"].numpy(), p[keep].double().numpy(), atol=1e-7)
    np.testing.assert_allclose(back["colors"].numpy() * 255, col[keep].double().numpy(), atol=1e-6)
    np.testing.assert_allclose(back["normals"].numpy(), nrm[keep].double().numpy(), atol=1e-7)


def test_mesh_round_trip_and_files(tmp_path):
    f = sdf_sphere(
        torch.stack(torch.meshgrid(*[torch.arange(8.0) * 0.02] * 3, indexing="ij"), -1), torch.full((3,), 0.07), 0.05
    )
    V, F = marching_tetrahedra(f, 0.0, None, 0.02)
    mesh = to_open3d_mesh(V, F)
    assert mesh.is_edge_manifold() and mesh.is_vertex_manifold() and mesh.is_orientable()
    V2, F2 = from_open3d_mesh(mesh)
    np.testing.assert_allclose(V2.numpy(), V.numpy(), atol=1e-6)
    assert torch.equal(F2, F)
    write_triangle_mesh(tmp_path / "m.obj", V, F)
    assert len(o3d.io.read_triangle_mesh(str(tmp_path / "m.obj")).triangles) == F.shape[0]
    write_point_cloud(tmp_path / "c.pcd", V)
    np.testing.assert_allclose(
        np.asarray(o3d.io.read_point_cloud(str(tmp_path / "c.pcd")).points), V.numpy(), atol=1e-6
    )


def test_open3d_sor_wrapper_equals_ours():
    g = torch.Generator().manual_seed(1)
    p = torch.rand(1500, 3, generator=g, dtype=torch.float64) * torch.tensor([1.0, 1.0, 0.01], dtype=torch.float64)
    p[::50] += torch.rand(30, 3, generator=g, dtype=torch.float64) * 0.5
    valid = torch.rand(1500, generator=g) > 0.05
    ref = remove_statistical_outlier_open3d(p, valid, k=25, std_mul=2.0)
    ours = statistical_outlier_removal(p[None], valid[None], k=25, std_mul=2.0)[0]
    assert torch.equal(ref, ours)


def test_open3d_meshers_reconstruct_a_sphere():
    g = torch.Generator().manual_seed(2)
    d = torch.nn.functional.normalize(torch.randn(3000, 3, generator=g, dtype=torch.float64), dim=-1)
    c = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    p = c + 0.1 * d
    n = estimate_normals(p[None], k=12, viewpoint=c)[0] * -1  # outward (the viewpoint is inside)
    for V, F in (mesh_ball_pivoting(p, n, (0.01, 0.02, 0.04)), mesh_poisson(p, n, depth=6)):
        assert F.shape[0] > 100
        r = (V - c).norm(dim=-1)
        assert float((r - 0.1).abs().mean()) < 0.005
