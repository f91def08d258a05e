"""The RGB-D features of a target cluster, on closed-form clouds (a ball, an upright cylinder, a box)."""

import math

import numpy as np
import pytest
import torch

from dkpos.recognition.features3d import (
    RGBD_FEATURE_NAMES,
    flying_points,
    normal_step,
    organized_normals,
    rgbd_features,
)

N, FOCAL, C0 = 96, 500.0, 47.5
IDX = {n: i for i, n in enumerate(RGBD_FEATURE_NAMES)}


def rays():
    r = torch.arange(N, dtype=torch.float64)
    v, u = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([(u - C0) / FOCAL, (v - C0) / FOCAL, torch.ones_like(u)], -1)


def camera_looking_down(deg):
    """``(R, up)``: camera-frame directions of a level frame turned down by ``deg``, and the world up in it."""
    a = math.radians(deg)
    up = torch.tensor([0.0, -math.cos(a), -math.sin(a)], dtype=torch.float64)
    fwd = torch.tensor([0.0, -math.sin(a), math.cos(a)], dtype=torch.float64)  # horizontal, away from the camera
    right = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    return torch.stack([right, fwd, up], -1), up  # columns: world x (right), y (away), z (up) in camera coords


def cast(kind, size, dist=0.8, down=30.0, yaw=0.0):
    """Cloud ``(1,N,N,3)``, mask ``(1,1,N,N)``, up ``(3,)``, support ``(1,)`` of an object on a table, the camera
    ``dist`` from its centre looking down by ``down`` degrees (ray casting in the object's frame)."""
    R, up = camera_looking_down(down)  # world axes in camera coordinates
    d = rays() @ R  # ray directions in world coordinates (z up), t stays the depth
    h = size[2] if kind != "sphere" else 2 * size[0]
    centre_cam = torch.tensor([0.0, 0.0, dist], dtype=torch.float64)
    o = -(R.T @ centre_cam) + torch.tensor([0.0, 0.0, h / 2], dtype=torch.float64)  # camera in the world frame
    if kind == "sphere":
        c = torch.tensor([0.0, 0.0, size[0]], dtype=torch.float64)
        oc = o - c
        b = d @ oc
        disc = b * b - (d * d).sum(-1) * (oc @ oc - size[0] ** 2)
        t = torch.where(disc >= 0, (-b - disc.clamp_min(0).sqrt()) / (d * d).sum(-1), math.inf)
    else:
        cy, sy = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        Ry = torch.tensor([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        ol, dl = Ry.T @ o, d @ Ry  # into the object's (yawed) frame
        if kind == "box":
            half = torch.tensor([size[0] / 2, size[1] / 2, size[2] / 2], dtype=torch.float64)
            lo, hi = (-half - (ol - torch.tensor([0, 0, h / 2]))) / dl, (half - (ol - torch.tensor([0, 0, h / 2]))) / dl
            t_in, t_out = torch.minimum(lo, hi).amax(-1), torch.maximum(lo, hi).amin(-1)
            t = torch.where(t_in <= t_out, t_in, math.inf)
        else:  # upright cylinder of radius size[0] / 2, height h: side and top cap
            r = size[0] / 2
            a = dl[..., 0] ** 2 + dl[..., 1] ** 2
            b = dl[..., 0] * ol[0] + dl[..., 1] * ol[1]
            disc = b * b - a * (ol[0] ** 2 + ol[1] ** 2 - r * r)
            ts = (-b - disc.clamp_min(0).sqrt()) / a
            z = ol[2] + ts * dl[..., 2]
            ts = torch.where((disc >= 0) & (z >= 0) & (z <= h), ts, math.inf)
            tc = (h - ol[2]) / dl[..., 2]
            xy = ol[:2] + tc[..., None] * dl[..., :2]
            tc = torch.where((tc > 0) & ((xy**2).sum(-1) <= r * r), tc, math.inf)
            t = torch.minimum(ts, tc)
    hit = torch.isfinite(t)
    cloud = rays() * torch.where(hit, t, math.nan)[..., None]
    support = float(up @ centre_cam) - h / 2
    return cloud[None], hit[None, None], up, torch.tensor([support], dtype=torch.float64)


def test_normals_of_a_plane_are_exact_and_face_the_camera():
    n_true = torch.tensor([0.3, -0.4, -1.0], dtype=torch.float64)
    n_true = n_true / n_true.norm()
    t = 1.0 / (rays() @ -n_true)  # the plane -n . p = 1, in front of the camera
    cloud = rays() * t[..., None]
    valid = torch.ones(1, N, N, dtype=torch.bool)
    valid[0, 40:44, 50:53] = False
    n, ok = organized_normals(cloud[None], valid, step=2)
    torch.testing.assert_close(n[ok], n_true.expand(int(ok.sum()), 3))
    assert not bool(ok[0, :2].any() or ok[0, :, -2:].any())  # the neighbours at 2 px leave the grid
    assert not bool(ok[0, 40:44, 50:53].any()) and not bool(ok[0, 38, 51]) and bool(ok[0, 30, 30])


def test_normals_of_a_ball_point_away_from_its_centre():
    cloud, mask, _, _ = cast("sphere", (0.05,), dist=0.6, down=0.0)
    n, ok = organized_normals(cloud[:, :, :], mask[:, 0], step=torch.tensor([1]))
    c = torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64)
    ref = cloud[ok] - c
    ref = ref / ref.norm(dim=-1, keepdim=True)
    facing = (ref * -cloud[ok] / cloud[ok].norm(dim=-1, keepdim=True)).sum(-1) > 0.5  # not near the limb
    angle = torch.acos((n[ok] * ref).sum(-1).clamp(-1, 1))[facing]
    assert int(facing.sum()) > 1000 and float(angle.max()) < math.radians(0.5)


def test_normals_gradcheck():
    g = torch.Generator().manual_seed(0)
    cloud = rays()[None, :7, :7] * (1 + 0.05 * torch.rand(1, 7, 7, 1, generator=g, dtype=torch.float64))
    cloud = cloud.clone().requires_grad_(True)
    valid = torch.ones(1, 7, 7, dtype=torch.bool)
    assert torch.autograd.gradcheck(lambda c: organized_normals(c, valid, 1)[0], (cloud,))


def test_a_ball_resting_on_the_table():
    cloud, mask, up, support = cast("sphere", (0.05,), down=25.0)
    f, valid = rgbd_features(cloud, mask, up, support)
    f = dict(zip(RGBD_FEATURE_NAMES, f[0].tolist()))
    assert valid.item()
    assert f["sphere_rms"] < 1e-4  # exact points on a sphere
    assert f["sphere_rest"] == pytest.approx(1.0, abs=1e-4)  # its centre one radius above the table
    assert f["sphere_radius"] == pytest.approx(1.0, abs=0.1)
    assert f["cylinder_rms"] > 0.02 and f["box_rms"] > 0.02
    assert f["curvature_horizontal"] == pytest.approx(1.0, abs=0.15)
    assert f["curvature_vertical"] == pytest.approx(1.0, abs=0.15)
    assert f["slanted_fraction"] > 0.25 and f["circularity"] > 0.85 and f["elongation"] < 0.05


def test_an_upright_cylinder_seen_from_above():
    cloud, mask, up, support = cast("cylinder", (0.06, 0.06, 0.15), down=30.0)
    f, valid = rgbd_features(cloud, mask, up, support)
    f = dict(zip(RGBD_FEATURE_NAMES, f[0].tolist()))
    assert valid.item()
    assert f["height"] == pytest.approx(0.15, abs=1e-7)  # the top cap holds more than 1% of the points
    # the fitted radius against half the footprint's trimmed (2nd to 98th percentile) width: a little over 1
    assert f["cylinder_rms"] < 1e-4 and f["cylinder_radius"] == pytest.approx(1.0, abs=0.1)
    assert f["curvature_horizontal"] == pytest.approx(1.0, abs=0.1)
    assert f["curvature_vertical"] == pytest.approx(0.0, abs=0.05)
    # slanted normals only where the smoothing and the differences straddle the rim (a ball: a quarter or more)
    assert f["fourfold"] < 0.15 and f["top_fraction"] > 0.03 and f["slanted_fraction"] < 0.15


def test_a_turned_box_seen_from_above():
    cloud, mask, up, support = cast("box", (0.08, 0.05, 0.12), down=25.0, yaw=30.0)
    f, valid = rgbd_features(cloud, mask, up, support)
    f = dict(zip(RGBD_FEATURE_NAMES, f[0].tolist()))
    assert valid.item()
    assert f["height"] == pytest.approx(0.12, abs=1e-7)
    # exact faces: what is left is the footprint's yaw, found on a 1-degree grid
    assert f["box_rms"] < 5e-3 and f["cylinder_rms"] > 5 * f["box_rms"]
    assert f["fourfold"] > 0.5  # two faces at right angles (less the normals smoothed across their edge)
    # flat faces; the bands the smoothing and the normals' differences smear across the edges leave the
    # horizontal median at about half a cylinder's 1
    assert abs(f["curvature_horizontal"]) < 0.65 and abs(f["curvature_vertical"]) < 0.1
    assert f["top_fraction"] > 0.03 and f["slanted_fraction"] < 0.15


def occluder_band(cloud, mask, width=2, every=1):
    """The cloud with the first ``width`` cluster pixels of every ``every``-th row reading a nearer occluder's
    depth (70% of the object's, as where the Kinect's correlation window lets the occluder win), and the
    first pixel after them a mixed one (halfway); and those pixels ``(1,N,N)``."""
    m = mask[0, 0]
    rank = m.to(torch.int64).cumsum(1)  # 1 at each row's first cluster pixel
    rows = (torch.arange(N) % every == 0)[:, None]
    band = m & rows & (rank <= width)
    mixed = m & rows & (rank == width + 1)
    scale = torch.where(band, 0.7, torch.where(mixed, 0.85, 1.0))
    return cloud * scale[None, ..., None], (band | mixed)[None]


@pytest.mark.parametrize(
    "kind,size", [("sphere", (0.05,)), ("cylinder", (0.06, 0.06, 0.15)), ("box", (0.08, 0.05, 0.12))]
)
def test_flying_points_are_the_pixels_that_read_an_occluders_depth(kind, size):
    cloud, mask, _, _ = cast(kind, size, down=25.0, yaw=30.0)
    assert not bool(flying_points(cloud, mask[:, 0]).any())  # exact surfaces: none, up to the limbs
    # the sensor's band: 1-2 pixels of the occluder's depth (its 1 px widening, jittered) and a mixed pixel
    for width, every in ((1, 1), (2, 1), (2, 3)):
        dirty, band = occluder_band(cloud, mask, width=width, every=every)
        assert torch.equal(flying_points(dirty, mask[:, 0]), band)
    # what it cannot be: a band as wide as half the 7x7 window holds the median (it reads as a surface)
    dirty, band = occluder_band(cloud, mask, width=3)
    assert int((flying_points(dirty, mask[:, 0]) & band).sum()) < 0.5 * int(band.sum())


def test_the_features_of_a_cluster_with_flying_points_are_those_of_the_object():
    # the closed forms of the clean objects hold with a band of an occluder's depth along one side
    cloud, mask, up, support = cast("sphere", (0.05,), down=25.0)
    dirty, band = occluder_band(cloud, mask)
    f = dict(zip(RGBD_FEATURE_NAMES, rgbd_features(dirty, mask, up, support)[0][0].tolist()))
    assert int(band.sum()) > 100
    assert f["sphere_rms"] < 1e-4 and f["sphere_rest"] == pytest.approx(1.0, abs=1e-4)
    assert f["cylinder_rms"] > 0.02 and f["box_rms"] > 0.02
    assert f["height"] == pytest.approx(0.10, abs=2e-3)  # the ball's top, 2r above the table
    cloud, mask, up, support = cast("cylinder", (0.06, 0.06, 0.15), down=30.0)
    dirty, _ = occluder_band(cloud, mask)
    f = dict(zip(RGBD_FEATURE_NAMES, rgbd_features(dirty, mask, up, support)[0][0].tolist()))
    assert f["height"] == pytest.approx(0.15, abs=1e-7)
    # the fitted radius is exact; the footprint's width it is read against lost the band's 3 pixels
    assert f["cylinder_rms"] < 1e-4 and f["cylinder_radius"] == pytest.approx(1.0, abs=0.2)
    cloud, mask, up, support = cast("box", (0.08, 0.05, 0.12), down=25.0, yaw=30.0)
    dirty, _ = occluder_band(cloud, mask)
    f = dict(zip(RGBD_FEATURE_NAMES, rgbd_features(dirty, mask, up, support)[0][0].tolist()))
    assert f["height"] == pytest.approx(0.12, abs=1e-7)
    assert f["box_rms"] < 5e-3 and f["cylinder_rms"] > 5 * f["box_rms"]


def test_extents_are_the_trimmed_extents_of_the_points():
    # against NumPy: heights above the plane and the footprint's extents along its principal axes
    cloud, mask, up, support = cast("box", (0.10, 0.04, 0.07), down=40.0, yaw=20.0)
    f, _ = rgbd_features(cloud, mask, up, support, max_points=10_000)
    p = cloud[0][mask[0, 0]].numpy()
    u = up.numpy() / np.linalg.norm(up.numpy())
    h = p @ u - support.item()
    e1 = np.cross(u, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    xy = np.stack([p @ e1, p @ e2], -1)
    w, vec = np.linalg.eigh(np.cov(xy.T, bias=True))
    proj = [xy @ vec[:, k] for k in range(2)]
    ext = sorted(np.percentile(x, 98, method="nearest") - np.percentile(x, 2, method="nearest") for x in proj)
    assert f[0, IDX["height"]].item() == pytest.approx(np.percentile(h, 99, method="nearest"), abs=1e-9)
    assert f[0, IDX["width"]].item() == pytest.approx(ext[1], abs=1e-9)
    assert f[0, IDX["depth"]].item() == pytest.approx(ext[0], abs=1e-9)


def test_features_follow_a_rigid_turn_of_the_cloud_and_its_plane():
    # turning the camera about its centre turns the cloud and the plane together: nothing changes (up to the
    # fits' iterations)
    cloud, mask, up, support = cast("box", (0.09, 0.05, 0.14), down=30.0, yaw=25.0)
    a = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
    a = a / a.norm()
    K = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=torch.float64)
    R = torch.eye(3, dtype=torch.float64) + math.sin(0.4) * K + (1 - math.cos(0.4)) * K @ K
    f0, _ = rgbd_features(cloud, mask, up, support)
    f1, _ = rgbd_features(cloud @ R.T, mask, R @ up, support)
    torch.testing.assert_close(f1, f0, rtol=1e-5, atol=1e-7)


def test_batch_unknown_plane_empty_and_small_clusters():
    parts = [cast("sphere", (0.04,)), cast("cylinder", (0.05, 0.05, 0.1)), cast("box", (0.05, 0.07, 0.09), yaw=10.0)]
    cloud = torch.cat([p[0] for p in parts] + [parts[0][0], parts[0][0]])
    mask = torch.cat([p[1] for p in parts] + [torch.zeros_like(parts[0][1]), torch.zeros_like(parts[0][1])])
    mask[4, 0, 40:44, 40:44] = parts[0][1][0, 0, 40:44, 40:44]  # 16 points: too few to say anything
    up = torch.stack([p[2] for p in parts] + [parts[0][2], parts[0][2]])
    support = torch.cat([p[3] for p in parts] + [parts[0][3], parts[0][3]])
    f, valid = rgbd_features(cloud, mask, up, support)
    assert valid.tolist() == [True, True, True, False, False] and f[3:].abs().sum() == 0
    for i in range(3):  # a batch gives each cluster the features it gets alone
        fi, _ = rgbd_features(cloud[i : i + 1], mask[i : i + 1], up[i], support[i : i + 1])
        torch.testing.assert_close(f[i], fi[0], rtol=1e-5, atol=1e-9)  # up to the fits' iterations
    # without a plane, the lowest point of the cluster stands in for it
    lowest = torch.tensor([float(np.percentile((cloud[1][mask[1, 0]] @ up[1]).numpy(), 1, method="nearest"))])
    f_none, _ = rgbd_features(cloud[1:2], mask[1:2], up[1], None)
    f_low, _ = rgbd_features(cloud[1:2], mask[1:2], up[1], lowest.double())
    torch.testing.assert_close(f_none, f_low, rtol=1e-5, atol=1e-9)
    # pixels of the mask without a reading are skipped
    holed = cloud[1:2].clone()
    holed[0, 50, :] = math.nan
    f_hole, v_hole = rgbd_features(holed, mask[1:2], up[1], support[1:2])
    assert v_hole.item() and torch.isfinite(f_hole).all()


def test_bad_input_is_refused():
    cloud, mask, up, support = cast("sphere", (0.04,))
    with pytest.raises(ValueError, match="cloud"):
        rgbd_features(cloud[0], mask, up, support)
    with pytest.raises(TypeError, match="mask"):
        rgbd_features(cloud, mask.float(), up, support)
    with pytest.raises(ValueError, match="up"):
        rgbd_features(cloud, mask, torch.zeros(3, dtype=torch.float64), support)
    with pytest.raises(ValueError, match="support"):
        rgbd_features(cloud, mask, up, torch.zeros(2, dtype=torch.float64))
    with pytest.raises(ValueError, match="step"):
        organized_normals(cloud, mask[:, 0], step=0)


def test_normal_step_grows_with_the_width():
    assert normal_step(torch.tensor([3.0, 14.0, 26.0, 400.0])).tolist() == [1, 1, 3, 8]


def _flying_reference(z, valid, radius=3, tol=0.04, passes=3):
    """NumPy, pixel by pixel: ``passes`` times, keep the kept pixels within ``tol`` of their window's median."""
    keep = valid & np.isfinite(z)
    B, H, W = z.shape
    for _ in range(passes):
        nxt = keep.copy()
        for b, v, u in zip(*np.nonzero(keep)):
            win = z[b, max(v - radius, 0) : v + radius + 1, max(u - radius, 0) : u + radius + 1]
            ok = keep[b, max(v - radius, 0) : v + radius + 1, max(u - radius, 0) : u + radius + 1]
            vals = np.sort(win[ok])
            m = vals[(len(vals) - 1) // 2]  # torch's median: the lower middle value of an even count
            nxt[b, v, u] = abs(z[b, v, u] - m) <= tol * m
        keep = nxt
    return valid & np.isfinite(z) & ~keep


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flying_points_equal_a_pixel_by_pixel_median_reference(seed):
    """The certified shortcut (a pixel whose whole window lies within a 4%-derived band passes without its median)
    leaves the result of the plain rule unchanged: depth edges, steps of every size around the 4% bound, holes."""
    rng = np.random.default_rng(seed)
    B, H, W = 2, 24, 30
    z = 1.0 + 0.01 * rng.normal(size=(B, H, W))
    z[:, :, 12:] *= 1.0 + rng.choice([0.02, 0.038, 0.04, 0.042, 0.3])  # a step near, at and past the bound
    odd = rng.random((B, H, W)) < 0.08  # isolated readings 0-15% off their surface, on both sides of the bound
    z[odd] *= 1.0 + rng.uniform(-0.15, 0.15, int(odd.sum()))
    z[rng.random((B, H, W)) < 0.1] = np.nan
    valid = rng.random((B, H, W)) < 0.9
    cloud = torch.tensor(np.stack([np.zeros_like(z), np.zeros_like(z), z], -1))
    got = flying_points(cloud, torch.tensor(valid))
    np.testing.assert_array_equal(got.numpy(), _flying_reference(z, valid))


def test_a_float32_frame_with_dtype_float64_gives_the_features_of_its_float64_conversion():
    """``dtype`` converts the clusters after cutting them out of the frame: the same features as converting the
    whole frame first, bit for bit (the pipeline's RGB-D recognizer reads float32 frames in float64)."""
    cloud, mask, up, support = cast("box", (0.06, 0.04, 0.1), down=30.0)
    cloud32 = cloud.float()
    ref = rgbd_features(cloud32.double(), mask, up, support)
    got = rgbd_features(cloud32, mask, up, support, dtype=torch.float64)
    assert got[0].dtype == torch.float64
    assert torch.equal(got[0], ref[0]) and torch.equal(got[1], ref[1])
    with pytest.raises(TypeError, match="dtype"):
        rgbd_features(cloud32, mask, up, support, dtype=torch.int64)
