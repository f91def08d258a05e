"""Support-plane RANSAC on organized clouds: Open3D's segment_plane on a real Kinect cloud, closed-form planes
of ray-cast scenes, priors, batching, bad input.

The scenes are ray cast here (``_synth``'s primitives, a pinhole Kinect, its raw-step quantisation, noise and
holes), independent of ``dkpos.sim``; :func:`render` is shared with ``test_tabletop.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from dkpos.geometry import KinectV1, plane_basis, plane_height, segment_plane

from ._synth import hit_box, hit_cylinder, hit_plane, hit_sphere, quantise, rays, tilt

#: PCL's organized Kinect cloud (BSD-3-Clause, PointCloudLibrary/pcl test/milk_cartoon_all_small_clorox.pcd),
#: shipped with the tests (tests/data/real/README.md)
REAL_CLOUD = Path(__file__).resolve().parents[1] / "data/real/pcl-kinect/milk_cartoon_all_small_clorox.pcd"


def read_real_cloud() -> np.ndarray:
    """``(480,640,3)`` float64 points of the PCL cloud, NaN where the Kinect gave no reading (read by Open3D)."""
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(REAL_CLOUD), remove_nan_points=False, remove_infinite_points=False)
    return np.asarray(pc.points).reshape(480, 640, 3)


def open3d_plane(points: np.ndarray, iterations: int = 1000, seed: int = 0):
    """Open3D's ``segment_plane(0.01, 3, iterations)`` on the finite points: ``(a,b,c,d)`` and the inlier mask."""
    import open3d as o3d

    flat = points.reshape(-1, 3)
    ok = np.isfinite(flat).all(1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat[ok]))
    o3d.utility.random.seed(seed)
    model, inl = pc.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=iterations)
    mask = np.zeros(flat.shape[0], bool)
    mask[np.flatnonzero(ok)[np.asarray(inl)]] = True
    return np.asarray(model), mask.reshape(points.shape[:2])


# ------------------------------------------------------------------------------------------ ray-cast scenes


@dataclass
class Obj:
    """A primitive standing on (or ``lift`` above) the table at table coordinates ``(across, forward)`` (m)."""

    kind: str  # "box", "cylinder", "sphere"
    across: float
    forward: float
    size: tuple  # box: (a, b, h); cylinder: (r, h); sphere: (r,)
    yaw: float = 0.0
    lift: float = 0.0


@dataclass
class Scene:
    cloud: torch.Tensor  # (1,H,W,3)
    up: torch.Tensor  # (3,) the table's normal toward the camera
    height: float  # camera height above the table (the plane's d)
    ids: torch.Tensor  # (H,W) int: 0 table/background, i+1 object i
    table_axes: tuple  # e_across, e_forward (3,) each


def render(
    objects=(),
    *,
    alpha_deg: float = 35.0,
    height: float = 0.8,
    H: int = 480,
    W: int = 640,
    sigma: float = 1.4e-3,
    holes: float = 0.02,
    seed: int = 0,
    table: tuple | None = None,
    wall: float | None = None,
    dtype=torch.float32,
) -> Scene:
    """A Kinect pitched down by ``alpha_deg``, ``height`` above a table (infinite, or a ``table = (half_across,
    half_forward, forward_centre)`` slab over a floor 0.7 m lower), optionally a wall ``wall`` m ahead along the
    table; Kinect noise and raw quantisation; a fraction ``holes`` of the pixels dropped in small disks."""
    g = torch.Generator().manual_seed(seed)
    cam = KinectV1().with_depth_model("burrus")
    d = rays(cam, H, W)
    up = tilt(math.radians(alpha_deg)) @ torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    e_a = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    e_f = torch.linalg.cross(up, e_a)
    e_f = e_f if e_f[2] > 0 else -e_f
    foot = -height * up
    if table is None:
        t = hit_plane(d, up, -height)
    else:
        ha, hf, fc = table
        R = torch.stack([e_a, e_f, up], 1)
        t = hit_box(d, foot + fc * e_f - 0.02 * up, R, torch.tensor([ha, hf, 0.02], dtype=torch.float64))
        t = torch.minimum(t, hit_plane(d, up, -(height + 0.7)))
    if wall is not None:
        t = torch.minimum(t, hit_plane(d, e_f, float((foot * e_f).sum()) + wall))
    ids = torch.zeros(H, W, dtype=torch.int64)
    for i, o in enumerate(objects):
        base = foot + o.across * e_a + o.forward * e_f + o.lift * up
        if o.kind == "cylinder":
            r, h = o.size
            ti = hit_cylinder(d, base, up, r, h)
        elif o.kind == "box":
            a, b, h = o.size
            ax = math.cos(o.yaw) * e_a + math.sin(o.yaw) * e_f
            ay = torch.linalg.cross(up, ax)
            ti = hit_box(d, base + 0.5 * h * up, torch.stack([ax, ay, up], 1), torch.tensor([a / 2, b / 2, h / 2]))
        else:
            (r,) = o.size
            ti = hit_sphere(d, base + r * up, r)
        closer = ti < t
        ids[closer] = i + 1
        t = torch.where(closer, ti, t)
    z = quantise(t, cam, sigma, g)
    if holes > 0:  # dropouts in small disks, as on shiny or dark spots
        n = int(holes * H * W / 30)
        cy = torch.randint(0, H, (n,), generator=g)
        cx = torch.randint(0, W, (n,), generator=g)
        vv, uu = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
        drop = torch.zeros(H, W, dtype=torch.bool)
        for y, x in zip(cy.tolist(), cx.tolist()):
            y0, y1, x0, x1 = max(0, y - 3), min(H, y + 4), max(0, x - 3), min(W, x + 4)
            drop[y0:y1, x0:x1] |= (vv[y0:y1, x0:x1] - y) ** 2 + (uu[y0:y1, x0:x1] - x) ** 2 <= 9
        z = torch.where(drop, torch.full_like(z, math.nan), z)
    z = torch.where(torch.isfinite(z), z, torch.full_like(z, math.nan))
    cloud = (d * z[..., None]).to(dtype)[None]
    return Scene(cloud, up.to(dtype), height, ids, (e_a.to(dtype), e_f.to(dtype)))


def plane_errors(plane: torch.Tensor, n_ref, d_ref) -> tuple[float, float]:
    """(offset difference in m, angle between the normals in degrees) of ``plane (4,)`` to ``(n_ref, d_ref)``."""
    n = plane[:3].double()
    n_ref = torch.as_tensor(n_ref, dtype=torch.float64)
    s = 1.0 if float((n * n_ref).sum()) >= 0 else -1.0
    ang = math.degrees(math.acos(min(1.0, abs(float((n * n_ref).sum())) / float(n_ref.norm()))))
    return abs(float(plane[3]) - s * float(d_ref) / float(n_ref.norm())), ang


# ------------------------------------------------------------------------------------------ real cloud


def test_real_cloud_plane_matches_open3d_within_1cm_1deg():
    pts = read_real_cloud()
    model, ref_inl = open3d_plane(pts)
    cloud = torch.from_numpy(pts).float()[None]
    plane, inl, ok = segment_plane(cloud, generator=torch.Generator().manual_seed(0))
    assert ok.tolist() == [True]
    dd, ang = plane_errors(plane[0], model[:3], model[3])
    assert dd < 0.01 and ang < 1.0, (dd, ang)
    assert plane[0, 3] > 0  # the camera is on the normal's side
    # the carpet seen 0.5-2 m away: the two inlier sets are nearly the same pixels
    inl = inl[0].numpy()
    iou = (inl & ref_inl).sum() / (inl | ref_inl).sum()
    assert iou > 0.95, iou


# ------------------------------------------------------------------------------------------ closed forms


@pytest.mark.parametrize("alpha_deg,height", [(25.0, 0.6), (40.0, 0.8), (60.0, 1.0)])
def test_tilted_plane_with_noise_and_holes_matches_its_closed_form(alpha_deg, height):
    objs = [Obj("box", 0.1, 1.0, (0.1, 0.08, 0.15)), Obj("cylinder", -0.15, 0.9, (0.04, 0.2))]
    sc = render(objs, alpha_deg=alpha_deg, height=height, seed=int(alpha_deg))
    plane, inl, ok = segment_plane(sc.cloud, generator=torch.Generator().manual_seed(1))
    assert ok.all()
    dd, ang = plane_errors(plane[0], sc.up, sc.height)
    # tens of thousands of inliers with mm noise: the LS plane is far better than the quantisation step
    # (about 3 mm at 1 m, 9 mm at 1.7 m); what is left is the quantisation's bias over the band
    assert dd < 0.002 and ang < 0.2, (dd, ang)
    # unit normal toward the camera, d > 0: the table lies ``height`` below the camera
    assert abs(float(plane[0, :3].norm()) - 1) < 1e-6 and float((plane[0, :3] * sc.up).sum()) > 0.99
    # inliers: table pixels within 1 cm of the plane, none on the objects' sides
    h_true = (sc.cloud[0].double() @ sc.up.double()) + sc.height
    table = (sc.ids == 0) & torch.isfinite(h_true)
    assert float(inl[0][table].float().mean()) > 0.95
    assert float(inl[0][(sc.ids > 0) & (h_true > 0.03)].float().mean()) == 0.0


def test_plane_height_and_basis():
    sc = render([Obj("box", 0.0, 1.0, (0.1, 0.1, 0.1))], holes=0.0, sigma=0.0)
    plane = torch.cat([sc.up, torch.tensor([sc.height], dtype=sc.up.dtype)])[None]
    h = plane_height(sc.cloud, plane)
    h_true = sc.cloud[0] @ sc.up + sc.height
    torch.testing.assert_close(h[0], h_true, equal_nan=True)
    e1, e2, n = plane_basis(plane)
    frame = torch.stack([e1[0], e2[0], n[0]])
    torch.testing.assert_close(frame @ frame.T, torch.eye(3), atol=1e-6, rtol=0)
    torch.testing.assert_close(torch.linalg.cross(e1, e2), n, atol=1e-6, rtol=0)
    assert abs(float(e1[0, 0])) > 0.99  # across the view: the camera's x axis on a plane tilted about x


def test_up_prior_picks_the_table_not_the_wall():
    # a table slab 0.8 m below the camera and a wall behind it that fills the top half of the view
    sc = render(table=(0.6, 0.4, 1.0), wall=1.7, alpha_deg=30.0, seed=3, holes=0.0)
    g = torch.Generator().manual_seed(0)
    plane, _, _ = segment_plane(sc.cloud, generator=g)
    assert abs(float((plane[0, :3] * sc.table_axes[1]).sum())) > 0.99  # without a prior: the wall dominates
    plane, _, ok = segment_plane(sc.cloud, up=sc.up, generator=g)
    dd, ang = plane_errors(plane[0], sc.up, sc.height)
    assert ok.all() and dd < 0.003 and ang < 0.3


def test_lowest_select_moves_from_the_table_to_the_floor():
    # the table fills 64% of the view, the floor 0.7 m below it 30%
    sc = render(table=(0.7, 0.5, 1.0), alpha_deg=45.0, seed=3, holes=0.0)
    g = torch.Generator().manual_seed(0)
    plane, _, ok = segment_plane(sc.cloud, up=sc.up, generator=g)
    dd, ang = plane_errors(plane[0], sc.up, sc.height)
    assert ok.all() and dd < 0.003 and ang < 0.3  # dominant: the table
    plane, _, ok = segment_plane(sc.cloud, up=sc.up, select="lowest", generator=g)
    dd, ang = plane_errors(plane[0], sc.up, sc.height + 0.7)
    assert ok.all() and dd < 0.003 and ang < 0.3  # lowest with support: the floor
    plane, _, ok = segment_plane(sc.cloud, up=sc.up, select="lowest", min_fraction=0.5, generator=g)
    dd, _ = plane_errors(plane[0], sc.up, sc.height)
    assert ok.all() and dd < 0.003  # the floor holds less than half of the points: the table stays


def test_highest_select_moves_from_the_floor_to_the_table():
    # a small table (about a fifth of the view) over a floor that fills the rest: the floor dominates
    sc = render(table=(0.25, 0.2, 1.1), alpha_deg=35.0, seed=5, holes=0.0)
    g = torch.Generator().manual_seed(0)
    plane, _, ok = segment_plane(sc.cloud, up=sc.up, generator=g)
    dd, ang = plane_errors(plane[0], sc.up, sc.height + 0.7)
    assert ok.all() and dd < 0.003 and ang < 0.3  # dominant: the floor
    plane, _, ok = segment_plane(sc.cloud, up=sc.up, select="highest", min_fraction=0.05, generator=g)
    dd, ang = plane_errors(plane[0], sc.up, sc.height)
    assert ok.all() and dd < 0.003 and ang < 0.3  # highest with support: the table top
    plane, _, ok = segment_plane(sc.cloud, up=sc.up, select="highest", min_fraction=0.9, generator=g)
    dd, _ = plane_errors(plane[0], sc.up, sc.height + 0.7)
    assert ok.all() and dd < 0.003  # the table holds far less than 90% of the points: the floor stays


def test_batch_equals_each_frame_alone_and_seed_repeats():
    scenes = [render([Obj("box", 0.0, 1.0, (0.1, 0.1, 0.1))], alpha_deg=a, seed=i) for i, a in enumerate((30, 45))]
    cloud = torch.cat([s.cloud for s in scenes])
    both = segment_plane(cloud, generator=torch.Generator().manual_seed(7))
    for i in range(2):
        alone = segment_plane(cloud[i : i + 1], generator=torch.Generator().manual_seed(7))
        # the same draws and the same arithmetic, summed in another order by the batched products: float32
        # moments of ~2e4 points of about 1 m agree to about sqrt(2e4) * 6e-8 m, so a pixel right at the
        # threshold may flip
        torch.testing.assert_close(both.plane[i : i + 1], alone.plane, atol=3e-5, rtol=0)
        assert int((both.inliers[i : i + 1] != alone.inliers).sum()) <= 30
    again = segment_plane(cloud, generator=torch.Generator().manual_seed(7))
    assert torch.equal(again.plane, both.plane)


def test_float64_and_valid_mask():
    sc = render([Obj("cylinder", 0.0, 1.0, (0.05, 0.15))], dtype=torch.float64, seed=5)
    valid = torch.ones(sc.cloud.shape[:3], dtype=torch.bool)
    valid[:, :, 320:] = False  # only the left half may be used
    plane, inl, ok = segment_plane(sc.cloud, valid, generator=torch.Generator().manual_seed(0))
    assert plane.dtype == torch.float64 and ok.all()
    assert not inl[:, :, 320:].any()
    dd, ang = plane_errors(plane[0], sc.up, sc.height)
    assert dd < 0.002 and ang < 0.2


# ------------------------------------------------------------------------------------------ bad input


def test_all_nan_and_tiny_frames_give_no_plane_not_an_error():
    sc = render(seed=2)
    cloud = torch.cat([sc.cloud, torch.full_like(sc.cloud, math.nan)])
    cloud[1, 100, 100] = torch.tensor([0.0, 0.1, 1.0])  # one lonely point
    plane, inl, ok = segment_plane(cloud, generator=torch.Generator().manual_seed(0))
    assert ok.tolist() == [True, False]
    assert torch.isnan(plane[1]).all() and not inl[1].any()
    dd, ang = plane_errors(plane[0], sc.up, sc.height)
    assert dd < 0.002 and ang < 0.2


def test_up_prior_with_no_matching_plane_gives_no_plane():
    sc = render(seed=4)
    side = torch.tensor([1.0, 0.0, 0.0])  # nothing in view has a normal near the camera's x axis
    _, _, ok = segment_plane(sc.cloud, up=side, max_angle=math.radians(10), generator=torch.Generator())
    assert ok.tolist() == [False]


@pytest.mark.parametrize(
    "kwargs,err",
    [
        (dict(cloud=torch.zeros(4, 5, 3)), ValueError),
        (dict(cloud=torch.zeros(1, 4, 5, 2)), ValueError),
        (dict(cloud=torch.zeros(1, 4, 5, 3, dtype=torch.int64)), TypeError),
        (dict(valid=torch.ones(1, 4, 5)), TypeError),
        (dict(valid=torch.ones(1, 4, 6, dtype=torch.bool)), ValueError),
        (dict(distance_threshold=0.0), ValueError),
        (dict(num_iterations=0), ValueError),
        (dict(stride=0), ValueError),
        (dict(select="biggest"), ValueError),
        (dict(up=torch.zeros(3)), ValueError),
        (dict(up=torch.ones(2, 3)), ValueError),
        (dict(generator=0), TypeError),
    ],
)
def test_bad_arguments_raise_naming_them(kwargs, err):
    args = dict(cloud=torch.zeros(1, 4, 5, 3))
    args.update(kwargs)
    cloud = args.pop("cloud")
    name = next(iter(kwargs))
    with pytest.raises(err, match=name):
        segment_plane(cloud, **args)
