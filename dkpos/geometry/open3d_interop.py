"""Open3D interop: clouds (unorganized and organized) and meshes to and from ``open3d.geometry``, PLY/PCD files,
Open3D meshing.

Open3D is imported inside each function, so ``import dkpos.geometry`` never
loads it. Tensors cross as float64 numpy arrays (Open3D's own precision) and
come back in the dtype and device asked for.
"""

from __future__ import annotations

import os

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.paper import SOR_NEIGHBOURS, SOR_STD_MUL

__all__ = [
    "to_open3d_pointcloud",
    "from_open3d_pointcloud",
    "organized_to_open3d",
    "organized_from_open3d",
    "to_open3d_mesh",
    "from_open3d_mesh",
    "write_point_cloud",
    "write_triangle_mesh",
    "remove_statistical_outlier_open3d",
    "mesh_ball_pivoting",
    "mesh_poisson",
]


def _np(x: Tensor):
    return x.detach().cpu().to(torch.float64).numpy()


def to_open3d_pointcloud(
    points: Tensor, valid: Tensor | None = None, colors: Tensor | None = None, normals: Tensor | None = None
):
    """``open3d.geometry.PointCloud`` of one cloud ``(N,3)`` (m); only ``valid`` (N,) finite points are kept.

    ``colors`` ``(N,3)`` float in [0,1] or uint8; ``normals`` ``(N,3)``.
    """
    import open3d as o3d

    check_shape("points", points, [None, 3], expected="(N,3)")
    keep = torch.isfinite(points).all(-1)
    if valid is not None:
        check_shape("valid", valid, [points.shape[0]], expected=f"({points.shape[0]},)")
        keep = keep & valid
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_np(points[keep])))
    if colors is not None:
        c = colors[keep]
        c = c.to(torch.float64) / 255.0 if not c.is_floating_point() else c
        pc.colors = o3d.utility.Vector3dVector(_np(c))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(_np(normals[keep]))
    return pc


def from_open3d_pointcloud(pc, dtype: torch.dtype = torch.float32, device=None) -> dict[str, Tensor]:
    """``{"points" (N,3)}`` plus ``"colors"``/``"normals"`` when the cloud has them."""
    import numpy as np

    out = {"points": torch.from_numpy(np.asarray(pc.points)).to(dtype=dtype, device=device)}
    if pc.has_colors():
        out["colors"] = torch.from_numpy(np.asarray(pc.colors)).to(dtype=dtype, device=device)
    if pc.has_normals():
        out["normals"] = torch.from_numpy(np.asarray(pc.normals)).to(dtype=dtype, device=device)
    return out


def organized_to_open3d(points: Tensor, colors: Tensor | None = None):
    """``open3d.geometry.PointCloud`` of an organized cloud ``(H,W,3)`` (m): all ``H*W`` points in row-major
    order, NaN points kept, as Open3D's ``read_point_cloud(path, remove_nan_points=False)`` gives a PCD.

    ``colors`` ``(H,W,3)`` uint8 (as :func:`dkpos.io.pcd.read_pcd` gives them) or float in [0,1].
    """
    import open3d as o3d

    check_shape("points", points, [None, None, 3], expected="(H,W,3)")
    H, W, _ = points.shape
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_np(points.reshape(H * W, 3))))
    if colors is not None:
        check_shape("colors", colors, [H, W, 3], expected=f"({H},{W},3)")
        c = colors.reshape(H * W, 3)
        c = c.to(torch.float64) / 255.0 if not c.is_floating_point() else c
        pc.colors = o3d.utility.Vector3dVector(_np(c))
    return pc


def organized_from_open3d(
    pc, height: int, width: int, dtype: torch.dtype = torch.float32, device=None
) -> tuple[Tensor, Tensor | None, Tensor]:
    """An Open3D cloud of ``height * width`` points in row-major order (NaN points kept) as an organized cloud.

    Returns:
        ``(points (H,W,3) dtype, colors (H,W,3) uint8 or None, valid (H,W) bool)``: colours rounded from
        Open3D's [0,1] to 0..255 (exact for colours that came from 8 bits), ``valid`` the finite points.
    """
    import numpy as np

    n = len(pc.points)
    if n != height * width:
        raise ValueError(f"pc: expected {height} x {width} = {height * width} points, got {n}")
    pts = torch.from_numpy(np.asarray(pc.points)).reshape(height, width, 3).to(dtype=dtype, device=device)
    colors = None
    if pc.has_colors():
        c = np.rint(np.asarray(pc.colors) * 255.0).clip(0, 255).astype(np.uint8)
        colors = torch.from_numpy(c.reshape(height, width, 3)).to(device)
    return pts, colors, torch.isfinite(pts).all(-1)


def to_open3d_mesh(vertices: Tensor, faces: Tensor):
    """``open3d.geometry.TriangleMesh`` from ``vertices`` ``(V,3)`` and ``faces`` ``(F,3)``."""
    import numpy as np
    import open3d as o3d

    check_shape("vertices", vertices, [None, 3], expected="(V,3)")
    check_shape("faces", faces, [None, 3], expected="(F,3)")
    return o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(_np(vertices)),
        o3d.utility.Vector3iVector(faces.detach().cpu().numpy().astype(np.int32)),
    )


def from_open3d_mesh(mesh, dtype: torch.dtype = torch.float32, device=None) -> tuple[Tensor, Tensor]:
    """``(vertices (V,3), faces (F,3) int64)`` of an Open3D triangle mesh."""
    import numpy as np

    v = torch.from_numpy(np.asarray(mesh.vertices)).to(dtype=dtype, device=device)
    f = torch.from_numpy(np.asarray(mesh.triangles).astype(np.int64)).to(device=device)
    return v, f


def write_point_cloud(path: str | os.PathLike, points: Tensor, valid: Tensor | None = None, **kw) -> None:
    """Write one cloud ``(N,3)`` with Open3D (the extension picks the format: .pcd, .ply, .xyz, ...)."""
    import open3d as o3d

    if not o3d.io.write_point_cloud(str(path), to_open3d_pointcloud(points, valid, **kw)):
        raise OSError(f"path: Open3D could not write {str(path)!r}")


def write_triangle_mesh(path: str | os.PathLike, vertices: Tensor, faces: Tensor) -> None:
    """Write a mesh with Open3D (.ply, .obj, .stl, ...)."""
    import open3d as o3d

    if not o3d.io.write_triangle_mesh(str(path), to_open3d_mesh(vertices, faces)):
        raise OSError(f"path: Open3D could not write {str(path)!r}")


def remove_statistical_outlier_open3d(
    points: Tensor, valid: Tensor | None = None, k: int = SOR_NEIGHBOURS, std_mul: float = SOR_STD_MUL
):
    """Open3D's statistical outlier removal with the paper's (PCL) ``k``: keep mask ``(N,)`` bool.

    Calls ``remove_statistical_outlier(nb_neighbors=k + 1, std_ratio=std_mul)``
    (Open3D counts the point itself). The reference the tests and the
    benchmark compare :func:`dkpos.geometry.statistical_outlier_removal` with.
    """
    check_shape("points", points, [None, 3], expected="(N,3)")
    keep_in = torch.isfinite(points).all(-1) if valid is None else valid & torch.isfinite(points).all(-1)
    idx_in = keep_in.nonzero().squeeze(1)
    pc = to_open3d_pointcloud(points[idx_in])
    _, ind = pc.remove_statistical_outlier(nb_neighbors=k + 1, std_ratio=std_mul)
    keep = torch.zeros(points.shape[0], dtype=torch.bool, device=points.device)
    keep[idx_in[torch.as_tensor(ind, dtype=torch.int64, device=points.device)]] = True
    return keep


def mesh_ball_pivoting(points: Tensor, normals: Tensor, radii: tuple[float, ...] = (0.005, 0.01, 0.02)):
    """Open3D ball-pivoting mesh of an oriented cloud ``(N,3)`` (normals needed): ``(vertices, faces)``."""
    import open3d as o3d

    pc = to_open3d_pointcloud(points, normals=normals)
    mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pc, o3d.utility.DoubleVector(list(radii)))
    return from_open3d_mesh(mesh, points.dtype, points.device)


def mesh_poisson(points: Tensor, normals: Tensor, depth: int = 8, density_quantile: float = 0.05):
    """Open3D screened-Poisson mesh of an oriented cloud, trimmed where the point density is lowest.

    Vertices whose Poisson density is in the lowest ``density_quantile`` are
    removed (Poisson closes the surface far from the data).
    """
    import numpy as np
    import open3d as o3d

    pc = to_open3d_pointcloud(points, normals=normals)
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth)
    dens = np.asarray(dens)
    if density_quantile > 0 and dens.size:
        mesh.remove_vertices_by_mask(dens < np.quantile(dens, density_quantile))
    return from_open3d_mesh(mesh, points.dtype, points.device)
