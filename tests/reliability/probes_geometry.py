"""Hostile-input probes of ``dkpos.geometry``: camera model, transforms, clouds, fits, surfaces.

The geometry rows of section 3 of the reliability probe (``shared/notes/reliability-probe.md``: a
depth image of another size than the camera's, ``raw_to_depth`` of a bool tensor, a negative SOR
multiplier, a sphere through identical points, class 7 and an empty cloud in ``primitive_centroid``,
a NaN transform and mixed dtypes in ``transform_points``/``invert``, meshing an empty cloud), and the
rest of each fault class over the public geometry API. The rule they check is the "NaN policy"
section of ``docs/DESIGN.md``: camera models, transforms and parameters refuse NaN or inf; depth
and clouds carry NaN as "invalid"; degenerate or empty per-sample input gives ``ok = False``.
"""

from __future__ import annotations

import torch

from tests.reliability._probe import register

AREA = "geometry"
NAN, INF = float("nan"), float("inf")
F64 = torch.float64


def _cloud(b: int = 1, n: int = 40, seed: int = 0):
    return torch.rand(b, n, 3, generator=torch.Generator().manual_seed(seed), dtype=F64)


def _sphere_points(n: int = 60, seed: int = 0):
    """A visible cap of a 5 cm sphere 1 m away."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, 3, generator=g, dtype=F64)
    d = d / d.norm(dim=-1, keepdim=True)
    d[:, 2] = -d[:, 2].abs()
    return (torch.tensor([0.0, 0.0, 1.0], dtype=F64) + 0.05 * d)[None]


# --------------------------------------------------------------------------------------------- camera


@register(AREA, "backproject(depth 12x16, KinectV1() 640x480)", names="depth")
def _():
    from dkpos.geometry import KinectV1, backproject

    return backproject(torch.ones(1, 1, 12, 16), KinectV1())


@register(AREA, "pixel_to_point: depth 12x16 with a 640x480 camera", names="depth")
def _():
    from dkpos.geometry import KinectV1, pixel_to_point

    return pixel_to_point(torch.ones(1, 1, 12, 16), torch.zeros(1, 2), KinectV1())


@register(AREA, "register_depth: depth 12x16 with a 640x480 depth camera", names="depth")
def _():
    from dkpos.geometry import register_depth

    return register_depth(torch.ones(1, 1, 12, 16))


@register(AREA, "register_depth: a NaN T_rgb_depth", names="T_rgb_depth")
def _():
    from dkpos.geometry import KinectV1, register_depth

    cam = KinectV1(fx=50.0, fy=50.0, cx=8.0, cy=6.0, width=16, height=12)
    return register_depth(torch.ones(1, 1, 12, 16, dtype=F64), cam, cam, torch.full((4, 4), NAN, dtype=F64))


@register(AREA, "backproject with a camera of the depth's size: the pixels project back", ok=lambda r: r)
def _():
    from dkpos.geometry import KinectV1, backproject, project

    cam = KinectV1(fx=50.0, fy=50.0, cx=8.0, cy=6.0, width=16, height=12)
    d = torch.ones(1, 1, 12, 16, dtype=F64)
    d[0, 0, 3, 4] = NAN
    uv = project(backproject(d, cam), cam)
    return bool(torch.isnan(uv[0, 3, 4]).all()) and abs(float(uv[0, 5, 7, 0]) - 7.0) < 1e-9


@register(AREA, "raw_to_depth(bool tensor)", names="raw")
def _():
    from dkpos.geometry import raw_to_depth

    return raw_to_depth(torch.ones(3, dtype=torch.bool))


@register(AREA, "raw_to_depth: NaN, inf and 2047 raw are NaN depth, the rest finite", ok=lambda r: r)
def _():
    from dkpos.geometry import raw_to_depth

    d = raw_to_depth(torch.tensor([NAN, INF, -INF, 2047.0, 700.0], dtype=F64))
    return bool(torch.isnan(d[:4]).all()) and bool(torch.isfinite(d[4]))


@register(AREA, "depth_to_raw: NaN and inf depth give 2047", ok=lambda r: r.tolist() == [2047, 2047, 2047])
def _():
    from dkpos.geometry import depth_to_raw

    return depth_to_raw(torch.tensor([NAN, INF, -INF], dtype=F64))


for _field, _value in (
    ("fx", INF),
    ("fy", NAN),
    ("fx", 0.0),
    ("cx", NAN),
    ("cy", INF),
    ("width", -1),
    ("rgb_offset", NAN),
):

    @register(AREA, f"KinectV1({_field}={_value})", names=_field)
    def _(field=_field, value=_value):
        from dkpos.geometry import KinectV1

        return KinectV1(**{field: value})


for _field, _value in (("H", NAN), ("K", INF), ("L", NAN), ("a", 0.0), ("max_depth", NAN), ("min_depth", -1.0)):

    @register(AREA, f"DepthModel({_field}={_value})", names=_field)
    def _(field=_field, value=_value):
        from dkpos.geometry import DepthModel

        return DepthModel(**{field: value})


@register(
    AREA,
    "DepthModel(max_depth=inf): no far limit, finite depth from valid raw",
    ok=lambda d: bool(torch.isfinite(d).all()),
)
def _():
    from dkpos.geometry import DepthModel, raw_to_depth

    return raw_to_depth(torch.tensor([600.0, 1000.0], dtype=F64), DepthModel(min_depth=0.0, max_depth=INF))


@register(AREA, "DepthModel(min_depth=6 > max_depth=5)", names=("min_depth", "max_depth"))
def _():
    from dkpos.geometry import DepthModel

    return DepthModel(min_depth=6.0)


@register(AREA, "pixel_to_point: empty batch B = 0", ok=lambda r: r[0].shape == (0, 3) and r[1].shape == (0,))
def _():
    from dkpos.geometry import KinectV1, pixel_to_point

    return pixel_to_point(torch.zeros(0, 1, 4, 5), torch.zeros(0, 2), KinectV1(width=5, height=4))


@register(AREA, "register_depth: empty batch B = 0", ok=lambda r: r.shape == (0, 1, 480, 640))
def _():
    from dkpos.geometry import register_depth

    return register_depth(torch.zeros(0, 1, 480, 640))


@register(AREA, "pixel_to_point: uv on the meta device", names="uv")
def _():
    from dkpos.geometry import KinectV1, pixel_to_point

    return pixel_to_point(torch.zeros(1, 1, 4, 5), torch.zeros(1, 2, device="meta"), KinectV1(width=5, height=4))


@register(
    AREA, "pixel_to_point: a NaN uv is an invalid sample, not an error", ok=lambda r: r[1].tolist() == [True, False]
)
def _():
    from dkpos.geometry import KinectV1, pixel_to_point

    uv = torch.tensor([[2.0, 1.0], [NAN, 1.0]], dtype=F64)
    return pixel_to_point(torch.ones(2, 1, 4, 5, dtype=F64), uv, KinectV1(width=5, height=4))


# ----------------------------------------------------------------------------------------- transforms


@register(AREA, "transform_points with a NaN T", names="T")
def _():
    from dkpos.geometry import transform_points

    return transform_points(torch.full((4, 4), NAN), torch.zeros(3))


@register(AREA, "invert a NaN T", names="T")
def _():
    from dkpos.geometry import invert

    return invert(torch.full((4, 4), NAN))


@register(AREA, "invert an inf T", names="T")
def _():
    from dkpos.geometry import invert

    T = torch.eye(4)
    T[0, 3] = INF
    return invert(T)


@register(AREA, "transform_points(T float64, points float32)", names="points")
def _():
    from dkpos.geometry import transform_points

    return transform_points(torch.eye(4, dtype=F64), torch.zeros(2, 3))


@register(AREA, "transform_points(T float32, points float64)", names="points")
def _():
    from dkpos.geometry import transform_points

    return transform_points(torch.eye(4), torch.zeros(2, 3, dtype=F64))


@register(AREA, "transform_points: points on the meta device", names="points")
def _():
    from dkpos.geometry import transform_points

    return transform_points(torch.eye(4), torch.zeros(2, 3, device="meta"))


@register(AREA, "transform_points: integer T", names="T")
def _():
    from dkpos.geometry import transform_points

    return transform_points(torch.eye(4, dtype=torch.long), torch.zeros(2, 3))


@register(AREA, "transform_points: a NaN point stays NaN, the others are mapped", ok=lambda r: r)
def _():
    from dkpos.geometry import transform_points, translation

    p = torch.tensor([[1.0, 2.0, 3.0], [NAN, 0.0, 0.0]], dtype=F64)
    out = transform_points(translation(torch.tensor([1.0, 0.0, 0.0], dtype=F64)), p)
    return bool(torch.isnan(out[1]).all()) and out[0].tolist() == [2.0, 2.0, 3.0]


@register(AREA, "compose(float32, float64)", names="transforms[1]")
def _():
    from dkpos.geometry import compose

    return compose(torch.eye(4), torch.eye(4, dtype=F64))


@register(AREA, "compose with a NaN transform", names="transforms[1]")
def _():
    from dkpos.geometry import compose

    return compose(torch.eye(4), torch.full((4, 4), NAN))


@register(AREA, "make_transform(rotation float64, translation float32)", names="translation")
def _():
    from dkpos.geometry import make_transform

    return make_transform(torch.eye(3, dtype=F64), torch.zeros(3))


@register(AREA, "make_transform with a NaN translation", names="translation")
def _():
    from dkpos.geometry import make_transform

    return make_transform(translation=torch.tensor([NAN, 0.0, 0.0]))


@register(AREA, "transform_cloud(points float32, T float64)", names="points")
def _():
    from dkpos.geometry import transform_cloud

    return transform_cloud(torch.zeros(1, 2, 3), torch.eye(4, dtype=F64)[None])


@register(AREA, "transform_cloud with a NaN T", names="T")
def _():
    from dkpos.geometry import transform_cloud

    return transform_cloud(torch.zeros(1, 2, 3), torch.full((1, 4, 4), NAN))


@register(AREA, "camera_pose_on_arm with a NaN T_ee_cam", names="T_ee_cam")
def _():
    from dkpos.geometry import camera_pose_on_arm

    return camera_pose_on_arm(torch.eye(4), torch.full((4, 4), NAN))


for _fn, _arg in (("rot_x", NAN), ("rot_y", INF), ("rot_z", -INF)):

    @register(AREA, f"{_fn}({_arg})", names="angle")
    def _(fn=_fn, arg=_arg):
        from dkpos.geometry import transforms

        return getattr(transforms, fn)(arg)


@register(AREA, "axis_angle_to_matrix([inf, 0, 0])", names="axis_angle")
def _():
    from dkpos.geometry import axis_angle_to_matrix

    return axis_angle_to_matrix(torch.tensor([INF, 0.0, 0.0]))


@register(AREA, "matrix_to_axis_angle(NaN)", names="R")
def _():
    from dkpos.geometry import matrix_to_axis_angle

    return matrix_to_axis_angle(torch.full((3, 3), NAN))


@register(AREA, "skew(NaN)", names="v")
def _():
    from dkpos.geometry import skew

    return skew(torch.tensor([NAN, 0.0, 0.0]))


@register(AREA, "rotation_part of a NaN T", names="T")
def _():
    from dkpos.geometry import rotation_part

    return rotation_part(torch.full((4, 4), NAN))


# ------------------------------------------------------------------------------------------------ clouds


@register(AREA, "statistical_outlier_removal(std_mul=-1)", names="std_mul")
def _():
    from dkpos.geometry import statistical_outlier_removal

    return statistical_outlier_removal(_cloud(), std_mul=-1.0)


@register(AREA, "statistical_outlier_removal organized (std_mul=-1)", names="std_mul")
def _():
    from dkpos.geometry import statistical_outlier_removal

    return statistical_outlier_removal(torch.rand(1, 8, 8, 3, dtype=F64), std_mul=-1.0)


@register(AREA, "statistical_outlier_removal_organized(std_mul=-1)", names="std_mul")
def _():
    from dkpos.geometry import statistical_outlier_removal_organized

    return statistical_outlier_removal_organized(torch.rand(1, 8, 8, 3, dtype=F64), std_mul=-1.0)


@register(AREA, "sor_threshold(std_mul=nan)", names="std_mul")
def _():
    from dkpos.geometry import sor_threshold

    return sor_threshold(torch.rand(1, 10, dtype=F64), std_mul=NAN)


@register(
    AREA,
    "statistical_outlier_removal(std_mul=0): allowed, keeps at most the mean's side",
    ok=lambda r: r.shape == (1, 40),
)
def _():
    from dkpos.geometry import statistical_outlier_removal

    return statistical_outlier_removal(_cloud(), std_mul=0.0)


@register(AREA, "average_distance_simplify(keep_ratio=nan)", names="keep_ratio")
def _():
    from dkpos.geometry import average_distance_simplify

    return average_distance_simplify(_cloud(), keep_ratio=NAN)


@register(AREA, "target_cloud(max_points=0)", names="max_points")
def _():
    from dkpos.geometry import target_cloud

    return target_cloud(torch.zeros(1, 4, 4, 3), torch.ones(1, 1, 4, 4, dtype=torch.bool), max_points=0)


@register(AREA, "target_cloud: mask on the meta device", names="mask")
def _():
    from dkpos.geometry import target_cloud

    return target_cloud(torch.zeros(1, 4, 4, 3), torch.ones(1, 1, 4, 4, dtype=torch.bool, device="meta"))


@register(
    AREA,
    "cloud_centroid: NaN weights take no part",
    ok=lambda r: r[1].tolist() == [True] and bool(torch.isfinite(r[0]).all()),
)
def _():
    from dkpos.geometry import cloud_centroid

    w = torch.ones(1, 40, dtype=F64)
    w[0, 3] = NAN
    return cloud_centroid(_cloud(), w)


@register(
    AREA,
    "knn with no reference point: inf distances, -1 indices",
    ok=lambda r: bool(torch.isinf(r[0]).all()) and bool((r[1] == -1).all()),
)
def _():
    from dkpos.geometry import knn

    return knn(torch.zeros(1, 3, 3), torch.zeros(1, 0, 3), 2)


@register(AREA, "knn: points float64 with a float32 query", names="points")
def _():
    from dkpos.geometry import knn

    return knn(torch.zeros(1, 3, 3), torch.zeros(1, 4, 3, dtype=F64), 2)


@register(AREA, "knn: a NaN radius_hint", names="radius_hint")
def _():
    from dkpos.geometry import knn

    return knn(torch.zeros(1, 3, 3), torch.zeros(1, 4, 3), 2, radius_hint=torch.full((1, 3), NAN))


# ------------------------------------------------------------------------------------------------- fits


@register(AREA, "fit_sphere on 40 identical points: not a fit", ok=lambda r: not bool(r["ok"].any()))
def _():
    from dkpos.geometry import fit_sphere

    return fit_sphere(torch.ones(1, 40, 3, dtype=F64))


@register(AREA, "fit_sphere on coplanar points: not a fit", ok=lambda r: not bool(r["ok"].any()))
def _():
    from dkpos.geometry import fit_sphere

    p = _cloud()
    p[..., 2] = 0.3
    return fit_sphere(p)


@register(AREA, "fit_sphere on collinear float32 points: not a fit", ok=lambda r: not bool(r["ok"].any()))
def _():
    from dkpos.geometry import fit_sphere

    t = torch.linspace(0, 1, 30)
    return fit_sphere(torch.stack([t, 2 * t, 3 * t], -1)[None])


@register(
    AREA,
    "fit_sphere on a cap of a sphere: a fit of the right radius",
    ok=lambda r: bool(r["ok"].all()) and abs(float(r["radius"][0]) - 0.05) < 1e-9,
)
def _():
    from dkpos.geometry import fit_sphere

    return fit_sphere(_sphere_points())


@register(AREA, "fit_sphere on points of 1e200 m: no overflow error", ok=lambda r: r["ok"].shape == (1,))
def _():
    from dkpos.geometry import fit_sphere

    return fit_sphere(_sphere_points() * 1e200)


@register(AREA, "fit_cylinder on identical points: not a fit", ok=lambda r: not bool(r["ok"].any()))
def _():
    from dkpos.geometry import fit_cylinder

    return fit_cylinder(torch.ones(1, 40, 3, dtype=F64))


@register(AREA, "fit_box on identical points: not a fit", ok=lambda r: not bool(r["ok"].any()))
def _():
    from dkpos.geometry import fit_box

    return fit_box(torch.ones(1, 40, 3, dtype=F64))


for _fit in ("fit_sphere", "fit_cylinder", "fit_box"):

    @register(AREA, f"{_fit} on 0 points: ok False", ok=lambda r: r["ok"].tolist() == [False, False])
    def _(fit=_fit):
        from dkpos import geometry

        return getattr(geometry, fit)(torch.zeros(2, 0, 3, dtype=F64))


@register(AREA, "fit_cylinder(up=(0,0,0))", names="up")
def _():
    from dkpos.geometry import fit_cylinder

    return fit_cylinder(_cloud(), up=torch.zeros(3, dtype=F64))


@register(AREA, "fit_box(viewpoint=NaN)", names="viewpoint")
def _():
    from dkpos.geometry import fit_box

    return fit_box(_cloud(), viewpoint=torch.full((3,), NAN, dtype=F64))


@register(AREA, "fit_box(n_angles=0)", names="n_angles")
def _():
    from dkpos.geometry import fit_box

    return fit_box(_cloud(), n_angles=0)


@register(AREA, "fit_sphere(iters=-1)", names="iters")
def _():
    from dkpos.geometry import fit_sphere

    return fit_sphere(_cloud(), iters=-1)


@register(AREA, "primitive_centroid(label=7)", names="label")
def _():
    from dkpos.geometry import primitive_centroid

    return primitive_centroid(_cloud(), None, torch.tensor([7]))


@register(AREA, "fit_primitive(label=-5)", names="label")
def _():
    from dkpos.geometry import fit_primitive

    return fit_primitive(_cloud(), None, torch.tensor([-5]))


@register(
    AREA,
    "primitive_centroid(label=-1): the surface centroid",
    ok=lambda r: bool(r["ok"].all()) and r["shape"].tolist() == [-1],
)
def _():
    from dkpos.geometry import primitive_centroid

    return primitive_centroid(_cloud(), None, torch.tensor([-1]))


@register(
    AREA,
    "primitive_centroid with 0 points: ok False, shape -1",
    ok=lambda r: r["ok"].tolist() == [False] and r["shape"].tolist() == [-1],
)
def _():
    from dkpos.geometry import primitive_centroid

    return primitive_centroid(torch.zeros(1, 0, 3, dtype=F64), None, torch.tensor([0]))


@register(
    AREA, "primitive_centroid: one empty sample does not sink the batch", ok=lambda r: r["ok"].tolist() == [True, False]
)
def _():
    from dkpos.geometry import primitive_centroid

    p = torch.cat([_sphere_points(), torch.zeros(1, 60, 3, dtype=F64)])
    v = torch.ones(2, 60, dtype=torch.bool)
    v[1] = False
    return primitive_centroid(p, v, torch.tensor([2, 2]))


@register(AREA, "primitive_centroid(label_margin=nan)", names="label_margin")
def _():
    from dkpos.geometry import primitive_centroid

    return primitive_centroid(_cloud(), None, torch.tensor([0]), select="residual", label_margin=NAN)


@register(AREA, "support_height: empty batch B = 0", ok=lambda r: r.shape == (0,))
def _():
    from dkpos.geometry import support_height

    return support_height(torch.zeros(0, 4, 4, 3), torch.zeros(0, 1, 4, 4, dtype=torch.bool), torch.tensor([0.0, 0, 1]))


@register(AREA, "support_height(bin_m=1e-12): no unbounded histogram", names="bin_m")
def _():
    from dkpos.geometry import support_height

    return support_height(torch.zeros(1, 4, 4, 3), torch.zeros(1, 1, 4, 4, dtype=torch.bool), torch.tensor([0.0, 0, 1]),
                          bin_m=1e-12)  # fmt: skip


@register(AREA, "support_height(bin_m=nan)", names="bin_m")
def _():
    from dkpos.geometry import support_height

    return support_height(torch.zeros(1, 4, 4, 3), torch.zeros(1, 1, 4, 4, dtype=torch.bool), torch.tensor([0.0, 0, 1]),
                          bin_m=NAN)  # fmt: skip


# --------------------------------------------------------------------------------------------- surfaces


@register(
    AREA,
    "mesh_cloud with 0 points: one empty mesh",
    ok=lambda r: len(r) == 1 and r[0][0].shape == (0, 3) and r[0][1].shape == (0, 3),
)
def _():
    from dkpos.geometry import mesh_cloud

    return mesh_cloud(torch.zeros(1, 0, 3, dtype=F64))


@register(AREA, "mesh_cloud: empty batch B = 0", ok=lambda r: r == [])
def _():
    from dkpos.geometry import mesh_cloud

    return mesh_cloud(torch.zeros(0, 5, 3, dtype=F64))


@register(AREA, "mesh_cloud with only NaN points: an empty mesh", ok=lambda r: r[0][1].shape == (0, 3))
def _():
    from dkpos.geometry import mesh_cloud

    return mesh_cloud(torch.full((1, 20, 3), NAN, dtype=F64))


@register(AREA, "marching_tetrahedra: empty batch B = 0", ok=lambda r: r == [])
def _():
    from dkpos.geometry import marching_tetrahedra

    return marching_tetrahedra(torch.zeros(0, 3, 3, 3))


@register(AREA, "marching_tetrahedra(spacing=nan)", names="spacing")
def _():
    from dkpos.geometry import marching_tetrahedra

    return marching_tetrahedra(torch.zeros(3, 3, 3), spacing=NAN)


@register(AREA, "marching_tetrahedra(level=inf)", names="level")
def _():
    from dkpos.geometry import marching_tetrahedra

    return marching_tetrahedra(torch.zeros(3, 3, 3), level=INF)


@register(AREA, "cloud_sdf_grid(voxel=1e-9) over a 1 m cloud: refused before allocating", names="voxel")
def _():
    from dkpos.geometry import cloud_sdf_grid

    p = _cloud()
    return cloud_sdf_grid(p, torch.ones_like(p), voxel=1e-9)


@register(AREA, "cloud_sdf_grid(voxel=inf)", names="voxel")
def _():
    from dkpos.geometry import cloud_sdf_grid

    p = _cloud()
    return cloud_sdf_grid(p, torch.ones_like(p), voxel=INF)


@register(AREA, "estimate_normals(k=0)", names="k")
def _():
    from dkpos.geometry import estimate_normals

    return estimate_normals(_cloud(), k=0)


@register(AREA, "read_ply of a file that is not a PLY", names="path")
def _():
    import tempfile

    from dkpos.geometry import read_ply

    with tempfile.NamedTemporaryFile(suffix=".ply") as fh:
        fh.write(b"not a ply at all\n")
        fh.flush()
        return read_ply(fh.name)
