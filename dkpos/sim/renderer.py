"""The batched ray-cast Kinect v1 renderer.

One ray per pixel, cast from the depth camera through the pixel centre:
``d = ((u - cx)/fx, (v - cy)/fy, 1)`` in the camera frame, so the ray parameter
of a hit is its depth ``z`` (what the Kinect measures). Surfaces are the
analytic primitives of :mod:`dkpos.sim.primitives`; shading is Lambertian
with ambient light (plus a Blinn-Phong highlight on the metal arm), albedos
modulated by the solid textures of :mod:`dkpos.sim.texture`.

Speed comes from splitting the scene in two:

- the *static layer* (floor, wall, table, target, arm mount) is rendered once
  per :class:`~dkpos.sim.scene.SceneBatch` and cached;
- per frame only the arm is cast, and only where it can be: each arm capsule's
  exact screen-space bounding box (tangent planes of its end spheres) selects
  the 16x16 pixel tiles it may cover, and each (tile, capsule) pair is
  intersected, reduced per pixel with ``scatter_reduce``, and composited over
  the static layer by depth.

No Python loop runs over the batch or the pixels; loops run over the few
primitives and, in :meth:`Renderer.render_sequence`, over chunks of frames.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field, replace

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_shape
from dkpos.geometry.camera import KinectV1, project, raw_to_depth
from dkpos.geometry.transforms import invert, transform_points
from dkpos.kinematics import DHChain, Robot, paper_robot
from dkpos.sim.arm import ArmStyle, arm_segments
from dkpos.sim.primitives import capsule_normal, capsule_t_camera
from dkpos.sim.scene import Instance, SceneBatch
from dkpos.sim.sensor import REFERENCE_WIDTH, SensorModel
from dkpos.sim.static_layer import SPECKLE_SEED, Layers, render_static
from dkpos.types import RGBDSequence

__all__ = ["RenderedFrame", "Renderer", "camera_rays", "downscaled_camera"]


def downscaled_camera(camera: KinectV1, factor: int) -> KinectV1:
    """The same camera at ``1/factor`` resolution (same field of view and pose; pixel centres
    mapped as ``(u + 0.5) / factor - 0.5``), for quick previews and tests."""
    if not isinstance(factor, int) or factor < 1:
        raise ValueError(f"factor: expected an int >= 1, got {factor!r}")
    if factor == 1:
        return camera
    return replace(
        camera,
        fx=camera.fx / factor,
        fy=camera.fy / factor,
        cx=(camera.cx + 0.5) / factor - 0.5,
        cy=(camera.cy + 0.5) / factor - 0.5,
        width=camera.width // factor,
        height=camera.height // factor,
    )


def camera_rays(camera: KinectV1, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """``(H,W,3)`` pixel ray directions ``((u-cx)/fx, (v-cy)/fy, 1)`` in the camera frame."""
    v, u = torch.meshgrid(
        torch.arange(camera.height, dtype=dtype, device=device),
        torch.arange(camera.width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, torch.ones_like(u)], -1)


@dataclass
class RenderedFrame:
    """One frame for each of B scenes.

    Attributes:
        rgb: ``(B,3,H,W)`` uint8.
        raw_depth: ``(B,1,H,W)`` int64 11-bit raw readings, 2047 = none.
        ground_truth: ``"q" (B,n)``, ``"eec_base" (B,3)``, ``"eec_px" (B,2)``, ``"tc_base" (B,3)``,
            ``"tc_px" (B,2)``, ``"target_class" (B,)``, ``"T_base_cam" (B,4,4)``, ``"depth"
            (B,1,H,W)`` true metres (NaN where no surface), ``"instance" (B,1,H,W)`` int64
            (:class:`~dkpos.sim.scene.Instance`).
        camera: the depth camera.
    """

    rgb: Tensor
    raw_depth: Tensor
    ground_truth: dict[str, Tensor]
    camera: KinectV1 = field(default_factory=KinectV1)

    def rgb_float(self, dtype: torch.dtype = torch.float32) -> Tensor:
        """``rgb`` as float in [0,1]."""
        return self.rgb.to(dtype) / 255.0

    def depth(self) -> Tensor:
        """Measured metric depth ``(B,1,H,W)`` (m) from the raw readings, NaN where none."""
        return raw_to_depth(self.raw_depth, self.camera)


@dataclass
class _ArmHits:
    """What the arm contributes at the M pixels it covers in a frame batch."""

    frame: Tensor  # (M,) view index
    pixel: Tensor  # (M,) flat pixel index in the view
    lin: Tensor  # (M,) frame * H*W + pixel
    color: Tensor  # (M,3) shaded RGB as 255 * rgb + 0.5
    raw_c: Tensor  # (M,) continuous raw disparity
    sigma_raw: Tensor  # (M,) its noise std
    ok: Tensor  # (M,) bool, a reading exists


class Renderer:
    """Batched ray-cast renderer of the simulated Kinect v1 scenes.

    Args:
        camera: the depth camera (intrinsics, image size, depth model); the RGB image is
            registered to it unless ``sensor.rgb_offset``.
        sensor: the sensor effects (:class:`~dkpos.sim.sensor.SensorModel`).
        arm: a :class:`~dkpos.kinematics.Robot` (default :func:`~dkpos.kinematics.paper_robot`), or a
            bare :class:`~dkpos.kinematics.DHChain` (drawn with the paper robot's radii).
        style: how the arm is drawn (:class:`~dkpos.sim.arm.ArmStyle`); radii it leaves open come
            from the robot.
        tile: tile size (pixels) of the arm pass.

    Attributes ``arm`` (the chain), ``robot`` (the :class:`~dkpos.kinematics.Robot`, ``None`` for a
    bare chain) and ``style`` (with the radii filled in) are what is drawn.

    The static layer of a :class:`SceneBatch` is cached (weakly, keyed by the batch object and
    the camera), so rendering the same batch frame after frame re-casts only the arm.
    """

    def __init__(
        self,
        camera: KinectV1 | None = None,
        sensor: SensorModel | None = None,
        arm: Robot | DHChain | None = None,
        style: ArmStyle | None = None,
        tile: int = 16,
    ) -> None:
        camera = camera if camera is not None else KinectV1()
        sensor = sensor if sensor is not None else SensorModel()
        style = style if style is not None else ArmStyle()
        if not isinstance(camera, KinectV1):
            raise TypeError(f"camera: expected a KinectV1, got {type(camera).__name__}")
        if not isinstance(sensor, SensorModel):
            raise TypeError(f"sensor: expected a SensorModel, got {type(sensor).__name__}")
        if not isinstance(tile, int) or tile < 1:
            raise ValueError(f"tile: expected an int >= 1, got {tile!r}")
        if arm is None:
            arm = paper_robot()
        self.camera = camera
        self.sensor = sensor
        self.robot = arm if isinstance(arm, Robot) else None
        self.arm = arm.chain if isinstance(arm, Robot) else arm
        self.style = style.for_arm(arm)
        self.tile = tile
        self._rays: dict = {}
        self._static: dict = {}

    # ------------------------------------------------------------------ cameras and rays

    def _camera_for(self, which: str) -> KinectV1:
        return self.camera

    def _rays_for(self, dtype, device) -> Tensor:
        key = (dtype, str(device))
        if key not in self._rays:
            self._rays[key] = camera_rays(self.camera, dtype, device)
        return self._rays[key]

    def _rgb_offset_transform(self, batch: SceneBatch) -> Tensor:
        """``T_base_rgbcam (B,4,4)``: the RGB camera displaced along the depth camera's x axis."""
        off = torch.eye(4, dtype=batch.dtype, device=batch.device)
        off[0, 3] = self.camera.rgb_offset
        return batch.T_base_cam @ off

    # ------------------------------------------------------------------ static layer

    def static_layers(self, batch: SceneBatch, T_base_cam: Tensor | None = None) -> Layers:
        """The cached static layer of ``batch`` (rendered on first use)."""
        if not isinstance(batch, SceneBatch):
            raise TypeError(f"batch: expected a SceneBatch, got {type(batch).__name__}")
        which = "depth" if T_base_cam is None else "rgb"
        key = (id(batch), which)
        hit = self._static.get(key)
        if hit is not None and hit[0]() is batch:
            return hit[1]
        layers = self._render_static(batch, batch.T_base_cam if T_base_cam is None else T_base_cam)
        self._static[key] = (weakref.ref(batch), layers)
        weakref.finalize(batch, self._static.pop, key, None)
        return layers

    def _render_static(self, batch: SceneBatch, T_base_cam: Tensor) -> Layers:
        return render_static(
            batch, T_base_cam, self.camera, self.sensor, self.style, self._rays_for(batch.dtype, batch.device)
        )

    # ------------------------------------------------------------------ arm pass

    def _sphere_extent(self, c: Tensor, r: Tensor, f: float, cc: float, size: int, axis: int) -> tuple[Tensor, Tensor]:
        """Exact pixel range along one image axis of spheres ``c (...,3)`` radius ``r`` (camera frame)."""
        X, Z = c[..., axis], c[..., 2]
        rho = torch.sqrt(X * X + Z * Z)
        inside = rho <= r
        phi = torch.atan2(X, Z)
        half = torch.asin((r / torch.where(inside, r, rho)).clamp(max=1.0))
        lim = math.pi / 2 - 1e-6
        lo = (phi - half).clamp(-lim, lim)
        hi = (phi + half).clamp(-lim, lim)
        lo_px = cc + f * torch.tan(lo)
        hi_px = cc + f * torch.tan(hi)
        behind = Z + r <= 0
        big = float(size + 10)
        lo_px = torch.where(inside, torch.full_like(lo_px, -big), lo_px.clamp(-big, big))
        hi_px = torch.where(inside, torch.full_like(hi_px, big), hi_px.clamp(-big, big))
        # a sphere entirely behind the camera covers nothing
        lo_px = torch.where(behind, torch.full_like(lo_px, big), lo_px)
        hi_px = torch.where(behind, torch.full_like(hi_px, -big), hi_px)
        return lo_px, hi_px

    def _cast_arm(
        self,
        z: Tensor,
        instance: Tensor | None,
        T_base_cam: Tensor,
        q: Tensor,
        light_base: Tensor,
        ambient: Tensor,
        diffuse: Tensor,
        seed: Tensor,
    ) -> _ArmHits | None:
        """Cast the arm of every view ``n`` at joints ``q (N,n)`` over the per-view copies ``z`` and
        ``instance`` ``(N,H*W)`` of the static layer (updated in place) and return what the arm
        contributes at the pixels it covers (``None`` when it covers none); ``seed (N,)`` seeds the
        surface dropouts."""
        cam = self.camera
        H, W, ts = cam.height, cam.width, self.tile
        N = q.shape[0]
        dt, dev = z.dtype, z.device
        a, b, r = arm_segments(self.arm, q.to(dt), self.style)  # (N,S,3)
        S = a.shape[1]
        T_cam_base = invert(T_base_cam)
        a_c = transform_points(T_cam_base[:, None], a)
        b_c = transform_points(T_cam_base[:, None], b)
        rr = r.expand(N, S)
        # screen-space bounding boxes of the capsules (union of their end spheres)
        ends = torch.stack([a_c, b_c], 2)  # (N,S,2,3)
        re = rr[..., None].expand(N, S, 2) * 1.001 + 1e-4
        u_lo, u_hi = self._sphere_extent(ends, re, cam.fx, cam.cx, W, 0)
        v_lo, v_hi = self._sphere_extent(ends, re, cam.fy, cam.cy, H, 1)
        u_lo, u_hi = u_lo.min(-1).values - 1, u_hi.max(-1).values + 1
        v_lo, v_hi = v_lo.min(-1).values - 1, v_hi.max(-1).values + 1
        TY, TX = -(-H // ts), -(-W // ts)
        tx0 = torch.arange(TX, dtype=dt, device=dev) * ts
        ty0 = torch.arange(TY, dtype=dt, device=dev) * ts
        cov_u = (u_hi[..., None] >= tx0 - 0.5) & (u_lo[..., None] <= tx0 + ts - 0.5)  # (N,S,TX)
        cov_v = (v_hi[..., None] >= ty0 - 0.5) & (v_lo[..., None] <= ty0 + ts - 0.5)  # (N,S,TY)
        cover = cov_v[..., :, None] & cov_u[..., None, :]  # (N,S,TY,TX)
        pn, ps, pty, ptx = cover.nonzero(as_tuple=True)
        if pn.numel() == 0:
            return None
        tile_id = (pn * TY + pty) * TX + ptx
        tiles, inv = torch.unique(tile_id, return_inverse=True)
        K = tiles.numel()
        tn = tiles // (TY * TX)
        tty = (tiles // TX) % TY
        ttx = tiles % TX
        iy, ix = torch.meshgrid(torch.arange(ts, device=dev), torch.arange(ts, device=dev), indexing="ij")
        pv = tty[:, None] * ts + iy.reshape(1, -1)  # (K,ts*ts)
        pu = ttx[:, None] * ts + ix.reshape(1, -1)
        valid = (pv < H) & (pu < W)
        pix = pv.clamp(max=H - 1) * W + pu.clamp(max=W - 1)  # (K,ts*ts)
        rays = self._rays_for(dt, dev).reshape(-1, 3)
        rx, ry = rays[:, 0].contiguous(), rays[:, 1].contiguous()
        rdd = rx * rx + ry * ry + 1.0
        # intersect each (tile, capsule) pair, structure of arrays
        pix_pair = pix[inv]  # (P,ts*ts)
        t_pair = capsule_t_camera(
            rx[pix_pair], ry[pix_pair], rdd[pix_pair], a_c[pn, ps][:, None], b_c[pn, ps][:, None], rr[pn, ps][:, None]
        )
        t_min = torch.full((K, ts * ts), float("inf"), dtype=dt, device=dev)
        idx = inv[:, None].expand_as(t_pair)
        t_min.scatter_reduce_(0, idx, t_pair, reduce="amin")
        win = torch.where(t_pair == t_min[inv], (ps + 1)[:, None].expand_as(t_pair), torch.zeros_like(idx))
        winner = torch.zeros((K, ts * ts), dtype=torch.int64, device=dev)
        winner.scatter_reduce_(0, idx, win, reduce="amax")
        # composite: nearer than the static surface
        z_flat = z.reshape(-1)
        lin = tn[:, None] * (H * W) + pix
        take = valid & torch.isfinite(t_min) & (t_min < z_flat[lin])
        kk, jj = take.nonzero(as_tuple=True)
        if kk.numel() == 0:
            return None
        n_idx = tn[kk]
        s_idx = winner[kk, jj] - 1
        t_hit = t_min[kk, jj]
        d_hit = rays[pix[kk, jj]]
        p = d_hit * t_hit[:, None]
        nrm = capsule_normal(p, a_c[n_idx, s_idx], b_c[n_idx, s_idx], rr[n_idx, s_idx])
        R_cb = T_cam_base[:, :3, :3]
        l_cam = (R_cb[n_idx] @ light_base[n_idx][..., None])[..., 0]
        lam = (nrm * l_cam).sum(-1).clamp(min=0)
        view = -d_hit / d_hit.norm(dim=-1, keepdim=True)
        h = l_cam + view
        h = h / h.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        spec = (nrm * h).sum(-1).clamp(min=0) ** self.style.shininess
        is_grip = s_idx == (S - 1)
        link_col = torch.tensor(self.style.link_color, dtype=dt, device=dev)
        grip_col = torch.tensor(self.style.gripper_color, dtype=dt, device=dev)
        albedo = torch.where(is_grip[:, None], grip_col, link_col)
        shade = ambient[n_idx] + diffuse[n_idx] * lam
        col = (albedo * shade[:, None] + self.style.specular * spec[:, None]).clamp(0.0, 1.0) * 255.0 + 0.5
        lin_hit = lin[kk, jj]
        z_flat[lin_hit] = t_hit
        if instance is not None:
            instance.reshape(-1)[lin_hit] = torch.where(is_grip, int(Instance.GRIPPER), int(Instance.ARM))
        speckle = self.sensor.speckle_field(transform_points(T_base_cam[n_idx], p), seed[n_idx])
        raw_c, sigma, ok = self.sensor.raw_parameters(t_hit, self.camera.depth, (nrm * view).sum(-1), speckle)
        hits = _ArmHits(frame=n_idx, pixel=pix[kk, jj], lin=lin_hit, color=col, raw_c=raw_c, sigma_raw=sigma, ok=ok)
        return hits

    # ------------------------------------------------------------------ frames

    def _check_q(self, batch: SceneBatch, q: Tensor, lead: tuple[int, ...]) -> Tensor:
        n = self.arm.n
        want = (*lead, n)
        check_shape("q", q, [*lead, n], expected="(" + ",".join(str(v) for v in want) + ")")
        check_floating("q", q)
        if not bool(torch.isfinite(q).all()):
            raise ValueError("q: expected finite joint angles, got NaN or inf")
        return q.to(dtype=batch.dtype, device=batch.device)

    def _frames(
        self, batch: SceneBatch, reps: int, q: Tensor, generator: torch.Generator | None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Render ``reps`` views of every scene (scene-major, ``q (B*reps,n)``).

        Only the per-frame outputs are materialised (depth, instances, and the noisy raw and RGB
        values); the static layer's colour and sensor parameters are read through broadcast views,
        the arm's pixels are written over them, and the frame-wide sensor effects (silhouettes,
        projector shadow) run on the composited frames.

        Returns rgb ``(N,3,H,W)`` uint8, raw ``(N,1,H,W)`` int64, depth ``(N,1,H,W)`` (NaN = none)
        and instance ``(N,1,H,W)`` int64, ``N = B * reps``.
        """
        cam, sensor = self.camera, self.sensor
        H, W = cam.height, cam.width
        P = H * W
        B = len(batch)
        N = B * reps
        st = self.static_layers(batch)
        idx = torch.arange(B, device=batch.device).repeat_interleave(reps)
        z = st.z.index_select(0, idx)
        instance = st.instance.index_select(0, idx)
        T = batch.T_base_cam.index_select(0, idx)
        light, amb, dif = (v.index_select(0, idx) for v in (batch.light_direction, batch.ambient, batch.diffuse))
        seed = batch.texture_seed.index_select(0, idx) + SPECKLE_SEED
        hits = self._cast_arm(z, instance, T, q, light, amb, dif, seed)
        # raw depth: static parameters broadcast over the frames, the arm's pixels written over them
        model = cam.depth
        noisy = sensor.depth_noise and sensor.depth_noise_coeff > 0
        if noisy:
            n = sensor.depth_noise_field((N, H, W), generator, z.dtype, z.device, cam).view(N, P)
            n_arm = n.reshape(-1)[hits.lin] if hits is not None else None
            x = n.view(B, reps, P).mul_(st.sigma_raw.view(B, 1, P)).add_(st.raw_c.view(B, 1, P))
        else:
            x = st.raw_c.view(B, 1, P).expand(B, reps, P).clone()
        ok = st.ok.view(B, 1, P).expand(B, reps, P).clone()
        if hits is not None:
            x.view(-1)[hits.lin] = hits.raw_c + hits.sigma_raw * n_arm if noisy else hits.raw_c
            ok.view(-1)[hits.lin] = hits.ok
        x, ok = sensor.frame_effects(x.view(N, H, W), ok.view(N, H, W), z.view(N, H, W), cam, generator)
        raw = sensor.to_raw(x, ok, model).view(N, 1, H, W)
        # RGB
        if sensor.rgb_offset:
            T_rgb = self._rgb_offset_transform(batch)
            st_rgb = self.static_layers(batch, T_rgb)
            hits_rgb = self._cast_arm(
                st_rgb.z.index_select(0, idx), None, T_rgb.index_select(0, idx), q, light, amb, dif, seed
            )
            color_s = st_rgb.color
        else:
            hits_rgb, color_s = hits, st.color
        arm_color = hits_rgb.color if hits_rgb is not None else None
        if sensor.rgb_gain != 1.0:  # the exposure scales the signal, before the sensor's noise
            color_s = (color_s - 0.5) * sensor.rgb_gain + 0.5
            arm_color = (arm_color - 0.5) * sensor.rgb_gain + 0.5 if arm_color is not None else None
        scale = sensor.rgb_scale(z.dtype, z.device)
        if sensor.rgb_noise and bool((scale > 0).any()):
            px = sensor.rgb_noise_correlation_px * W / REFERENCE_WIDTH
            n3 = sensor.standard_normal((N, 3, H, W), generator, z.dtype, z.device, px).view(N, 3, P)
            n3.mul_(scale[:, None])
            n3_arm = n3[hits_rgb.frame, :, hits_rgb.pixel] if hits_rgb is not None else None
            c = n3.view(B, reps, 3, P).add_(color_s.view(B, 1, 3, P))
        else:
            n3_arm = None
            c = color_s.view(B, 1, 3, P).expand(B, reps, 3, P).clone()
        if hits_rgb is not None:
            c.view(N, 3, P)[hits_rgb.frame, :, hits_rgb.pixel] = arm_color + n3_arm if n3_arm is not None else arm_color
        rgb = c.clamp_(0.0, 255.0).to(torch.uint8).view(N, 3, H, W)
        depth = torch.where(torch.isfinite(z), z, torch.full_like(z, float("nan"))).view(N, 1, H, W)
        return rgb, raw, depth, instance.view(N, 1, H, W)

    def _ground_truth(self, batch: SceneBatch, scene_idx: Tensor, q: Tensor) -> dict[str, Tensor]:
        T = batch.T_base_cam[scene_idx]
        eec = self.arm.forward_kinematics(q)[:, :3, 3]
        T_cb = invert(T)
        tc = batch.tc_base[scene_idx]
        return {
            "q": q,
            "eec_base": eec,
            "eec_px": project(transform_points(T_cb, eec), self.camera),
            "tc_base": tc,
            "tc_px": project(transform_points(T_cb, tc), self.camera),
            "target_class": batch.target_class[scene_idx],
            "T_base_cam": T,
        }

    def render(self, batch: SceneBatch, q: Tensor, generator: torch.Generator | None = None) -> RenderedFrame:
        """One frame of each scene with the arm at joints ``q (B,n)`` (rad).

        The static layer is cached on first use, so a closed loop calling ``render`` once per step
        pays only for the arm and the sensor.
        """
        if not isinstance(batch, SceneBatch):
            raise TypeError(f"batch: expected a SceneBatch, got {type(batch).__name__}")
        q = self._check_q(batch, q, (len(batch),))
        idx = torch.arange(len(batch), device=batch.device)
        rgb, raw, depth, inst = self._frames(batch, 1, q, generator)
        gt = self._ground_truth(batch, idx, q)
        gt["depth"] = depth
        gt["instance"] = inst
        return RenderedFrame(rgb=rgb, raw_depth=raw, ground_truth=gt, camera=self.camera)

    def render_sequence(
        self,
        batch: SceneBatch,
        q: Tensor | None = None,
        generator: torch.Generator | None = None,
        chunk: int = 8,
        fps: float = 30.0,
    ) -> RGBDSequence:
        """B sequences of T frames: the arm following ``q (B,T,n)`` (default: each scene's trajectory).

        Args:
            batch: the scenes.
            q: joint angles per frame (rad), or ``None`` for ``batch.trajectory``.
            generator: the random source of the sensor noise.
            chunk: frames rendered together (memory: about ``chunk * B * 20`` MB at 640x480).
            fps: frame rate stored in the sequence (the Kinect v1 streams at 30 Hz).

        Returns:
            :class:`~dkpos.types.RGBDSequence` with rgb uint8, raw depth and the ground truth of
            :class:`RenderedFrame` stacked over T (``"tc_base"``, ``"tc_px"``, ``"target_class"``,
            ``"T_base_cam"`` once per sequence).
        """
        if not isinstance(batch, SceneBatch):
            raise TypeError(f"batch: expected a SceneBatch, got {type(batch).__name__}")
        if q is None:
            if batch.trajectory is None:
                raise ValueError("q: the batch has no trajectories; pass joint angles (B,T,n)")
            q = batch.trajectory
        B = len(batch)
        check_shape("q", q, [B, "T", self.arm.n], expected=f"({B},T,{self.arm.n})")
        if q.shape[1] == 0:
            raise ValueError("q: expected at least one frame, got T = 0")
        q = self._check_q(batch, q, (B, q.shape[1]))
        if not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk: expected an int >= 1, got {chunk!r}")
        T = q.shape[1]
        H, W = self.camera.height, self.camera.width
        dev = batch.device
        rgb = torch.empty(B, T, 3, H, W, dtype=torch.uint8, device=dev)
        raw = torch.empty(B, T, 1, H, W, dtype=torch.int64, device=dev)
        depth = torch.empty(B, T, 1, H, W, dtype=batch.dtype, device=dev)
        inst = torch.empty(B, T, 1, H, W, dtype=torch.int64, device=dev)
        for t0 in range(0, T, chunk):
            t1 = min(T, t0 + chunk)
            qc = q[:, t0:t1].reshape(-1, q.shape[-1])  # (B*c,n), scene-major
            r, w, dp, ins = self._frames(batch, t1 - t0, qc, generator)
            c = t1 - t0
            rgb[:, t0:t1] = r.reshape(B, c, 3, H, W)
            raw[:, t0:t1] = w.reshape(B, c, 1, H, W)
            depth[:, t0:t1] = dp.reshape(B, c, 1, H, W)
            inst[:, t0:t1] = ins.reshape(B, c, 1, H, W)
        qf = q.reshape(-1, q.shape[-1])
        eec = self.arm.forward_kinematics(qf)[:, :3, 3].reshape(B, T, 3)
        T_cb = invert(batch.T_base_cam)
        gt = {
            "q": q,
            "eec_base": eec,
            "eec_px": project(transform_points(T_cb[:, None], eec), self.camera),
            "tc_base": batch.tc_base,
            "tc_px": project(transform_points(T_cb, batch.tc_base), self.camera),
            "target_class": batch.target_class,
            "T_base_cam": batch.T_base_cam,
            "depth": depth,
            "instance": inst,
        }
        meta = {"source": "dkpos.sim", "scenes": [s.name for s in batch.scenes]}
        return RGBDSequence(rgb=rgb, raw_depth=raw, camera=self.camera, fps=fps, ground_truth=gt, meta=meta)
