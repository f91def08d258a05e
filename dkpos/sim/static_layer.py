"""The static layer of the ray-cast renderer: floor, walls, table (top and legs), arm mount and target.

Cast once per :class:`~dkpos.sim.scene.SceneBatch` (the :class:`~dkpos.sim.renderer.Renderer` caches
it): one ray per pixel against the analytic primitives, each object only within the pixels of its
projected bounding box; then shaded (Lambertian with ambient light, albedos modulated by the solid
textures of :mod:`dkpos.sim.texture`) and turned into the sensor's per-pixel parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from dkpos.geometry.camera import KinectV1
from dkpos.geometry.transforms import invert, transform_points
from dkpos.sim.arm import ArmStyle
from dkpos.sim.primitives import intersect_box, intersect_cylinder, intersect_plane, intersect_sphere
from dkpos.sim.scene import Instance, SceneBatch
from dkpos.sim.sensor import SensorModel
from dkpos.sim.texture import checker, value_noise

__all__ = ["SPECKLE_SEED", "Layers", "render_static"]

#: Added to a scene's texture seed for its surface-dropout field (distinct from the texture's own seeds).
SPECKLE_SEED = 97


@dataclass
class Layers:
    """Per-pixel buffers of B rendered views (static layer or a frame)."""

    z: Tensor  # (B,H*W) depth, inf = nothing
    color: Tensor  # (B,3,H*W) shaded RGB, as 255 * rgb + 0.5 (the sensor's input form)
    instance: Tensor  # (B,H*W) int64
    raw_c: Tensor  # (B,H*W) continuous raw disparity of z
    sigma_raw: Tensor  # (B,H*W) its noise standard deviation (raw steps)
    ok: Tensor  # (B,H*W) bool, a reading exists (surface, range, not lost to a surface dropout)


def render_static(
    batch: SceneBatch, T_base_cam: Tensor, camera: KinectV1, sensor: SensorModel, style: ArmStyle, rays: Tensor
) -> Layers:
    """The static layer of ``batch`` seen from ``T_base_cam`` ``(B,4,4)``.

    Args:
        camera: the camera (intrinsics, image size, depth model).
        sensor: the sensor model (raw disparity, noise, surface dropouts).
        style: the arm mount's size and colour.
        rays: ``(H,W,3)`` pixel ray directions (:func:`~dkpos.sim.renderer.camera_rays`) in the
            batch's dtype and device.
    """
    z, normal, instance = _cast(batch, T_base_cam, camera, style, rays)
    d = rays.reshape(1, -1, 3)
    p_cam = d * torch.where(torch.isfinite(z), z, torch.zeros_like(z))[..., None]
    p_base = transform_points(T_base_cam[:, None], p_cam)
    color = _shade(batch, T_base_cam, style, p_base, normal, instance)
    dn = d / d.norm(dim=-1, keepdim=True)
    cos = (normal * dn).sum(-1).abs()
    # the surface dropouts are a property of the surface: a field at its base-frame points
    speckle = sensor.speckle_field(p_base, batch.texture_seed[:, None] + SPECKLE_SEED)
    raw_c, sigma, ok = sensor.raw_parameters(z, camera.depth, cos, speckle)
    return Layers(
        z=z,
        color=color.transpose(1, 2).contiguous(),
        instance=instance,
        raw_c=raw_c,
        sigma_raw=sigma,
        ok=ok,
    )


def _cast(
    batch: SceneBatch, T_base_cam: Tensor, camera: KinectV1, style: ArmStyle, rays: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Nearest static surface of every pixel: depth ``(B,P)`` (inf = none), camera-frame normal
    ``(B,P,3)`` and :class:`~dkpos.sim.scene.Instance` ``(B,P)`` int64, ``P = H*W``."""
    dt, dev = batch.dtype, batch.device
    B = len(batch)
    d = rays.reshape(1, -1, 3)  # (1,P,3)
    o = torch.zeros_like(d)
    T_cam_base = invert(T_base_cam)  # (B,4,4)
    R_cb = T_cam_base[:, :3, :3]
    t_cb = T_cam_base[:, :3, 3]

    P = d.shape[1]
    z = torch.full((B, P), float("inf"), dtype=dt, device=dev)
    normal = torch.zeros(B, P, 3, dtype=dt, device=dev)
    instance = torch.zeros(B, P, dtype=torch.int64, device=dev)
    all_pix = torch.arange(P, device=dev)
    cam = camera
    signs = torch.tensor(
        [[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)], dtype=dt, device=dev
    )

    def crop(T_base_obj: Tensor, half: Tensor) -> Tensor:
        """Pixel indices of the union (over the batch) of the object's projected bounding box."""
        corners = transform_points(T_base_obj[:, None], signs * half[:, None, :])  # (B,8,3)
        c = transform_points(T_cam_base[:, None], corners)
        if bool((c[..., 2] < 0.05).any()):
            return all_pix
        u = cam.fx * c[..., 0] / c[..., 2] + cam.cx
        v = cam.fy * c[..., 1] / c[..., 2] + cam.cy
        u0 = int(max(0, math.floor(float(u.min())) - 1))
        u1 = int(min(cam.width - 1, math.ceil(float(u.max())) + 1))
        v0 = int(max(0, math.floor(float(v.min())) - 1))
        v1 = int(min(cam.height - 1, math.ceil(float(v.max())) + 1))
        if u0 > u1 or v0 > v1:
            return all_pix[:0]
        vv, uu = torch.meshgrid(
            torch.arange(v0, v1 + 1, device=dev), torch.arange(u0, u1 + 1, device=dev), indexing="ij"
        )
        return (vv * cam.width + uu).reshape(-1)

    def merge(pix: Tensor, t: Tensor, n: Tensor, inst: int) -> None:
        t = t.expand(B, pix.numel())
        closer = t < z[:, pix]
        z[:, pix] = torch.where(closer, t, z[:, pix])
        normal[:, pix] = torch.where(closer[..., None], n.expand(B, pix.numel(), 3), normal[:, pix])
        instance[:, pix] = torch.where(closer, torch.full_like(instance[:, pix], int(inst)), instance[:, pix])

    def plane(n_base: Tensor, off: Tensor, inst: int) -> None:
        n_cam = (R_cb @ n_base[..., None])[..., 0]  # (B,3)
        off_cam = off + (n_cam * t_cb).sum(-1)
        merge(all_pix, *intersect_plane(o, d, n_cam[:, None], off_cam[:, None]), inst)

    def oriented(T_base_obj: Tensor) -> Tensor:
        return (invert(T_base_obj) @ T_base_cam)[:, None]  # T_obj_cam (B,1,4,4)

    ez = torch.tensor([0.0, 0.0, 1.0], dtype=dt, device=dev).expand(B, 3)
    ey = torch.tensor([0.0, 1.0, 0.0], dtype=dt, device=dev).expand(B, 3)
    zeros = torch.zeros(B, dtype=dt, device=dev)
    plane(ez, zeros, Instance.FLOOR)
    plane(ey, batch.wall_y, Instance.WALL)
    plane(torch.tensor([1.0, 0.0, 0.0], dtype=dt, device=dev).expand(B, 3), batch.wall_x, Instance.WALL)
    # table: top slab and four legs
    x0, x1, y0, y1 = batch.table_extent.unbind(-1)
    top, th = batch.table_top, batch.table_thickness
    eye4 = torch.eye(4, dtype=dt, device=dev).expand(B, 4, 4)

    def box_at(center: Tensor, half: Tensor, inst: int) -> None:
        T = eye4.clone()
        T[:, :3, 3] = center
        pix = crop(T, half)
        if pix.numel():
            merge(pix, *intersect_box(o[:, pix], d[:, pix], oriented(T), half[:, None]), inst)

    box_at(
        torch.stack([(x0 + x1) / 2, (y0 + y1) / 2, top - th / 2], -1),
        torch.stack([(x1 - x0) / 2, (y1 - y0) / 2, th / 2], -1),
        Instance.TABLE,
    )
    leg = 0.025
    leg_h = (top - th) / 2
    for lx, ly in ((x0 + 0.05, y0 + 0.05), (x0 + 0.05, y1 - 0.05), (x1 - 0.05, y0 + 0.05), (x1 - 0.05, y1 - 0.05)):
        box_at(torch.stack([lx, ly, leg_h], -1), torch.stack([zeros + leg, zeros + leg, leg_h], -1), Instance.TABLE)
    # arm mount
    T_mount = eye4.clone()
    T_mount[:, 2, 3] = style.base_height / 2
    rb, hb = style.base_radius, style.base_height / 2
    pix = crop(T_mount, torch.tensor([rb, rb, hb], dtype=dt, device=dev).expand(B, 3))
    if pix.numel():
        op, dp = o[:, pix], d[:, pix]
        t_m, n_m = intersect_cylinder(op, dp, oriented(T_mount), zeros[:, None] + rb, zeros[:, None] + hb)
        merge(pix, t_m, n_m, Instance.ARM_BASE)
    # target: one of three shapes per scene
    size = batch.target_size
    pix = crop(batch.T_base_target, size / 2)
    if pix.numel():
        T_ot = oriented(batch.T_base_target)
        op, dp = o[:, pix], d[:, pix]
        t_c, n_c = intersect_cylinder(op, dp, T_ot, size[:, None, 0] / 2, size[:, None, 2] / 2)
        t_b, n_b = intersect_box(op, dp, T_ot, size[:, None] / 2)
        c_cam = transform_points(T_cam_base, batch.tc_base)
        t_s, n_s = intersect_sphere(op, dp, c_cam[:, None], size[:, None, 0] / 2)
        k = batch.target_class[:, None]
        t_t = torch.where(k == 0, t_c, torch.where(k == 1, t_b, t_s))
        n_t = torch.where((k == 0)[..., None], n_c, torch.where((k == 1)[..., None], n_b, n_s))
        merge(pix, t_t, n_t, Instance.TARGET)
    return z, normal, instance


def _shade(
    batch: SceneBatch, T_base_cam: Tensor, style: ArmStyle, p_base: Tensor, normal: Tensor, instance: Tensor
) -> Tensor:
    """Shaded colour ``(B,P,3)`` of the static surfaces at their base-frame points ``p_base (B,P,3)``, as
    ``255 * rgb + 0.5``: albedo (object colour times its texture at the point) times ambient plus diffuse light."""
    dt, dev = p_base.dtype, p_base.device
    B = len(batch)
    R_cb = invert(T_base_cam)[:, :3, :3]
    albedo = torch.zeros(B, p_base.shape[1], 3, dtype=dt, device=dev)
    T_target_base = invert(batch.T_base_target)
    wood = torch.tensor([1.0, 12.0, 1.0], dtype=dt, device=dev)  # grain stretched along x

    def paint(inst: int, color: Tensor, texture) -> None:
        # texture only where this object is seen: (b, pixel) index lists, no batch loop
        bi, pi = (instance == inst).nonzero(as_tuple=True)
        if bi.numel() == 0:
            return
        pts = p_base[bi, pi]
        seed = batch.texture_seed[bi]
        albedo[bi, pi] = color[bi] * texture(pts, seed, bi)[:, None]

    paint(
        Instance.FLOOR,
        batch.floor_color,
        lambda p, s, b: 1.0 + 0.05 * (checker(p, 0.30) - 0.5) + 0.06 * (value_noise(p, 0.08, s) - 0.5),
    )
    paint(Instance.WALL, batch.wall_color, lambda p, s, b: 1.0 + 0.08 * (value_noise(p, 0.20, s + 1) - 0.5))
    paint(Instance.TABLE, batch.table_color, lambda p, s, b: 1.0 + 0.10 * (value_noise(p * wood, 0.25, s + 2) - 0.5))
    paint(
        Instance.TARGET,
        batch.target_color,
        lambda p, s, b: 1.0 + 0.06 * (value_noise(transform_points(T_target_base[b], p), 0.02, s + 3) - 0.5),
    )
    base_col = torch.tensor(style.base_color, dtype=dt, device=dev).expand(B, 3)
    paint(Instance.ARM_BASE, base_col, lambda p, s, b: torch.ones_like(p[:, 0]))

    light_cam = (R_cb @ batch.light_direction[..., None])[..., 0]  # (B,3)
    lam = (normal * light_cam[:, None]).sum(-1).clamp(min=0)
    shade = batch.ambient[:, None] + batch.diffuse[:, None] * lam
    color = (albedo * shade[..., None]).clamp(0.0, 1.0) * 255.0 + 0.5
    return color
