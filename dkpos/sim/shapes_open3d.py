"""Triangle meshes of a scene's static surfaces for Open3D (the benchmark's peer renderer,
and a way to look at a scene in Open3D's viewer). Open3D is imported only here, when called."""

from __future__ import annotations

import math

import numpy as np

from dkpos.sim.arm import ArmStyle
from dkpos.sim.scene import Scene

__all__ = ["scene_meshes"]


def scene_meshes(scene: Scene, style: ArmStyle | None = None, plane_size: float = 12.0) -> list:
    """Legacy ``open3d.geometry.TriangleMesh`` es of the floor, walls (as large thin boxes), table
    top and legs, arm mount and target of ``scene`` in the base frame (m)."""
    import open3d as o3d

    style = style or ArmStyle()

    def box(center, size):
        m = o3d.geometry.TriangleMesh.create_box(*size)
        return m.translate(np.asarray(center, dtype=float) - np.asarray(size, dtype=float) / 2)

    big, thin = plane_size, 1e-3
    meshes = [
        box((0.0, 0.0, -thin / 2), (big, big, thin)),
        box((0.0, scene.wall_y + thin / 2, 0.0), (big, thin, big)),
        box((scene.wall_x - thin / 2, 0.0, 0.0), (thin, big, big)),
    ]
    x0, x1, y0, y1 = scene.table_extent
    top, th = scene.table_top, scene.table_thickness
    meshes.append(box(((x0 + x1) / 2, (y0 + y1) / 2, top - th / 2), (x1 - x0, y1 - y0, th)))
    leg_h = top - th
    for lx, ly in ((x0 + 0.05, y0 + 0.05), (x0 + 0.05, y1 - 0.05), (x1 - 0.05, y0 + 0.05), (x1 - 0.05, y1 - 0.05)):
        meshes.append(box((lx, ly, leg_h / 2), (0.05, 0.05, leg_h)))
    mount = o3d.geometry.TriangleMesh.create_cylinder(style.base_radius, style.base_height, 48)
    meshes.append(mount.translate((0.0, 0.0, style.base_height / 2)))
    sx, sy, sz = scene.target_size
    if scene.target_class == "cylinder":
        target = o3d.geometry.TriangleMesh.create_cylinder(sx / 2, sz, 64)
    elif scene.target_class == "box":
        target = o3d.geometry.TriangleMesh.create_box(sx, sy, sz).translate((-sx / 2, -sy / 2, -sz / 2))
    else:
        target = o3d.geometry.TriangleMesh.create_sphere(sx / 2, 32)
    c, s = math.cos(scene.target_yaw), math.sin(scene.target_yaw)
    target.rotate(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), center=(0.0, 0.0, 0.0))
    meshes.append(target.translate(scene.target_centroid))
    return meshes
