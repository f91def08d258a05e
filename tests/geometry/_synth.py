"""Synthetic Kinect v1 depth for the geometry tests: analytic ray casting, raw quantisation, noise.

Independent of ``dkpos.sim`` on purpose: these scenes are a second, minimal
implementation (camera at the origin looking along +z, y down), so the
geometry tests do not inherit a simulator bug.
"""

from __future__ import annotations

import math

import torch

from dkpos.geometry.camera import KinectV1, depth_to_raw, raw_to_depth


def rays(camera: KinectV1, H: int, W: int, dtype=torch.float64) -> torch.Tensor:
    """``(H,W,3)`` ray directions with z = 1 (so the ray parameter is the depth)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    sx = camera.width / W
    sy = camera.height / H
    x = ((u + 0.5) * sx - 0.5 - camera.cx) / camera.fx
    y = ((v + 0.5) * sy - 0.5 - camera.cy) / camera.fy
    return torch.stack([x, y, torch.ones_like(x)], -1)


def scaled_camera(camera: KinectV1, H: int, W: int) -> KinectV1:
    """The camera whose pixel grid is the (H,W) subsampling used by :func:`rays`."""
    from dataclasses import replace

    sx, sy = camera.width / W, camera.height / H
    return replace(
        camera,
        fx=camera.fx / sx,
        fy=camera.fy / sy,
        cx=(camera.cx + 0.5) / sx - 0.5,
        cy=(camera.cy + 0.5) / sy - 0.5,
        width=W,
        height=H,
    )


def hit_plane(d, n, c):
    """t of rays from the origin with the plane n.x = c (inf if parallel or behind)."""
    den = (d * n).sum(-1)
    t = c / torch.where(den.abs() > 1e-12, den, torch.full_like(den, 1e-12))
    return torch.where(t > 0, t, torch.full_like(t, math.inf))


def hit_sphere(d, center, r):
    a = (d * d).sum(-1)
    b = (d * center).sum(-1)
    c = (center * center).sum() - r * r
    disc = b * b - a * c
    t = (b - disc.clamp_min(0).sqrt()) / a
    return torch.where((disc >= 0) & (t > 0), t, torch.full_like(t, math.inf))


def hit_cylinder(d, base, axis, r, height):
    """Capped cylinder, axis unit vector from the base centre; returns t (inf on miss)."""
    # side
    dp = d - (d * axis).sum(-1, keepdim=True) * axis
    op = -base - (-base * axis).sum() * axis
    a = (dp * dp).sum(-1)
    b = (dp * op).sum(-1)
    c = (op * op).sum() - r * r
    disc = b * b - a * c
    t_side = (-b - disc.clamp_min(0).sqrt()) / a.clamp_min(1e-30)
    h = (d * axis).sum(-1) * t_side - (base * axis).sum()
    side_ok = (disc >= 0) & (t_side > 0) & (h >= 0) & (h <= height)
    t = torch.where(side_ok, t_side, torch.full_like(t_side, math.inf))
    for cap in (base, base + height * axis):
        tc = hit_plane(d, axis, (cap * axis).sum())
        p = d * tc[..., None] - cap
        rr = (p * p).sum(-1) - ((p * axis).sum(-1)) ** 2
        t = torch.where((rr <= r * r) & (tc < t), tc, t)
    return t


def hit_box(d, center, R, half):
    """Oriented box (rotation R columns = box axes), slab method; returns t."""
    o = (-center) @ R  # origin in box frame
    dl = d @ R
    inv = 1.0 / torch.where(dl.abs() > 1e-12, dl, torch.full_like(dl, 1e-12))
    t1 = (-half - o) * inv
    t2 = (half - o) * inv
    tn = torch.minimum(t1, t2).amax(-1)
    tf = torch.maximum(t1, t2).amin(-1)
    ok = (tn <= tf) & (tn > 0)
    return torch.where(ok, tn, torch.full_like(tn, math.inf))


def quantise(depth: torch.Tensor, camera: KinectV1, sigma_coeff: float, gen: torch.Generator) -> torch.Tensor:
    """Kinect-like measurement: Gaussian noise (std sigma_coeff * z^2) then raw-step quantisation."""
    noisy = depth + sigma_coeff * depth.square() * torch.randn(depth.shape, generator=gen, dtype=depth.dtype)
    return raw_to_depth(depth_to_raw(noisy, camera), camera).to(depth.dtype)


def kinect_frame(
    H: int = 480, W: int = 640, outlier_frac: float = 0.005, seed: int = 0, dtype=torch.float32, sigma: float = 1.4e-3
) -> tuple[torch.Tensor, KinectV1]:
    """A cluttered room: wall, floor, table, sphere, cylinder, box; returns depth (1,1,H,W) m and the camera."""
    gen = torch.Generator().manual_seed(seed)
    cam = KinectV1().with_depth_model("burrus")
    scam = scaled_camera(cam, H, W)
    d = rays(cam, H, W)
    t = hit_plane(d, torch.tensor([0.1, 0.0, 1.0], dtype=d.dtype) / math.sqrt(1.01), 3.2)  # back wall
    t = torch.minimum(t, hit_plane(d, torch.tensor([0.0, 1.0, 0.0], dtype=d.dtype), 0.9))  # floor
    Rt = torch.eye(3, dtype=d.dtype)
    t = torch.minimum(t, hit_box(d, torch.tensor([0.0, 0.5, 1.4], dtype=d.dtype), Rt, torch.tensor([0.6, 0.02, 0.4])))
    t = torch.minimum(t, hit_sphere(d, torch.tensor([0.15, 0.38, 1.2], dtype=d.dtype), 0.1))
    up = torch.tensor([0.0, -1.0, 0.0], dtype=d.dtype)
    t = torch.minimum(t, hit_cylinder(d, torch.tensor([-0.25, 0.48, 1.3], dtype=d.dtype), up, 0.05, 0.2))
    c, s = math.cos(0.5), math.sin(0.5)
    Rb = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=d.dtype)
    t = torch.minimum(t, hit_box(d, torch.tensor([0.4, 0.4, 1.6], dtype=d.dtype), Rb, torch.tensor([0.08, 0.08, 0.08])))
    depth = quantise(t, cam, sigma, gen)
    # planted outliers: random pixels get a random depth (flying pixels / multipath)
    n_out = int(outlier_frac * H * W)
    idx = torch.randperm(H * W, generator=gen)[:n_out]
    flat = depth.reshape(-1)
    flat[idx] = 0.5 + 3.0 * torch.rand(n_out, generator=gen, dtype=depth.dtype)
    return depth.reshape(1, 1, H, W).to(dtype), scam


def tilt(alpha: float, dtype=torch.float64) -> torch.Tensor:
    """Rotation about the camera x axis: a camera pitched down by ``alpha`` sees 'up' as R @ (0,-1,0)."""
    c, s = math.cos(alpha), math.sin(alpha)
    return torch.tensor([[1.0, 0, 0], [0, c, -s], [0, s, c]], dtype=dtype)


def random_target(
    kind: str, gen: torch.Generator, camera: KinectV1 | None = None, distance: float = 1.0, sigma: float = 1.4e-3
):
    """A random upright primitive on a table, seen by a camera pitched down 15-45 deg at ``distance``.

    Returns ``(points (N,3) camera frame, true_centroid (3,), up (3,), sdf)``
    with Kinect noise and quantisation; ``points`` are the valid pixels of
    the target alone and ``sdf(x)`` is the true signed distance.
    """
    cam = camera or KinectV1().with_depth_model("burrus")

    def u(a, b):
        return a + (b - a) * float(torch.rand((), generator=gen, dtype=torch.float64))

    alpha = math.radians(u(15, 45))
    up = tilt(alpha) @ torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    d = rays(cam, cam.height, cam.width)
    centre = torch.tensor([u(-0.15, 0.15), u(-0.1, 0.1), distance], dtype=torch.float64)
    if kind == "sphere":
        r = u(0.03, 0.07)
        t = hit_sphere(d, centre, r)

        def sdf(x):
            return (x - centre).norm(dim=-1) - r
    elif kind == "cylinder":
        r, h = u(0.03, 0.05), u(0.08, 0.2)
        t = hit_cylinder(d, centre - 0.5 * h * up, up, r, h)

        def sdf(x):
            rel = x - centre
            hh = (rel * up).sum(-1)
            rad = (rel - hh[..., None] * up).norm(dim=-1)
            dr, dh = rad - r, hh.abs() - h / 2
            return torch.stack([dr.clamp_min(0), dh.clamp_min(0)], -1).norm(dim=-1) + torch.maximum(dr, dh).clamp_max(0)
    elif kind == "box":
        a, b, h = u(0.05, 0.12), u(0.05, 0.12), u(0.05, 0.15)
        yaw = u(0, math.pi)
        e1 = torch.linalg.cross(up, torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
        e1 = e1 / e1.norm()
        e2 = torch.linalg.cross(up, e1)
        ax = math.cos(yaw) * e1 + math.sin(yaw) * e2
        ay = torch.linalg.cross(up, ax)
        R = torch.stack([ax, ay, up], 1)
        half = torch.tensor([a / 2, b / 2, h / 2], dtype=torch.float64)
        t = hit_box(d, centre, R, half)

        def sdf(x):
            q = ((x - centre) @ R).abs() - half
            return q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)
    else:
        raise ValueError(kind)
    z = quantise(t, cam, sigma, gen)
    pts = d * z[..., None]
    ok = torch.isfinite(z)
    return pts[ok], centre, up, sdf
