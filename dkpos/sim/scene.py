"""Scenes of the simulator: a Kinect watching the 5-DOF arm reach for a target on a table.

Layout (base frame = world, metres, z up, x forward; DESIGN.md): the arm is
mounted on the floor plane ``z = 0`` at the origin; a table stands in front of
it (top at ``table_top``, near edge at ``x = table_extent[0]``), a wall closes
the scene behind the table; the target (cylinder, box or sphere) stands on
the table top. The paper's experiment is :func:`default_scene`: target
centroid (214.2, -3.9, 825.0) mm, i.e. a cylinder 13 cm tall on a 76 cm table,
seen by the camera at pixel (507, 306) (paper, "Target recognition
experiment" and "Positioning experiment"), and the end-effector moving onto
it over 73 frames.

Instance ids (:class:`Instance`) label every pixel of the ground-truth masks.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field, replace
from enum import IntEnum

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.geometry.camera import KinectV1, project
from dkpos.geometry.transforms import invert, transform_points
from dkpos.kinematics import DHChain, Robot, paper_robot
from dkpos.paper import TARGET_CENTROID_MM, TC_PIXEL, VIDEO_FRAMES
from dkpos.sim.arm import arm_segments, chain_of
from dkpos.sim.trajectory import approach_trajectory
from dkpos.types import TARGET_CLASSES

__all__ = [
    "Instance",
    "Scene",
    "SceneBatch",
    "place_camera",
    "default_scene",
    "sample_scenes",
    "DEFAULT_CAMERA_EYE",
    "PAPER_TC_PIXEL",
]

#: The paper's target centroid in pixels (u, v) ("Target recognition experiment": (507, 306)).
PAPER_TC_PIXEL: tuple[float, float] = TC_PIXEL
#: Where the default camera stands (base frame, m): behind and to the right of the arm (-x, -y), above
#: the table, 1.2 m from the target, looking down over the arm's shoulder: arm, target and table in view.
DEFAULT_CAMERA_EYE: tuple[float, float, float] = (-0.35, -0.75, 1.65)


class Instance(IntEnum):
    """Object ids in the ground-truth instance masks."""

    NONE = 0  # no surface (out of the scene)
    FLOOR = 1
    WALL = 2
    TABLE = 3
    TARGET = 4
    ARM_BASE = 5  # the static mount of the arm
    ARM = 6  # the links (upper arm, forearm, wrist)
    GRIPPER = 7  # the end-effector; its centre is the EEC


def place_camera(
    eye: Tensor,
    point: Tensor,
    pixel: Tensor,
    camera: KinectV1 | None = None,
) -> Tensor:
    """Camera pose ``T_base_cam (...,4,4)`` at ``eye`` that sees ``point`` at ``pixel``, with no roll.

    The camera's x axis (image right) stays horizontal; yaw and tilt are solved in
    closed form so that the pinhole projection of ``point`` is exactly ``pixel``.

    Args:
        eye: ``(...,3)`` camera centre in the base frame (m).
        point: ``(...,3)`` a base-frame point (m), e.g. the target centroid.
        pixel: ``(...,2)`` where it must appear, (u, v).
        camera: intrinsics.

    Raises:
        ValueError: when no tilt in (-90, 90) degrees can put the point at that pixel.
    """
    camera = camera if camera is not None else KinectV1()
    check_shape("eye", eye, ["...", 3])
    check_shape("point", point, ["...", 3])
    check_shape("pixel", pixel, ["...", 2])
    a = (pixel[..., 0] - camera.cx) / camera.fx
    b = (pixel[..., 1] - camera.cy) / camera.fy
    n = torch.sqrt(1 + a * a + b * b)
    w = point - eye
    w = w / w.norm(dim=-1, keepdim=True)
    # Camera axes in the base frame for yaw psi, tilt theta (down positive):
    #   z_c = (c_t c_p, c_t s_p, -s_t), x_c = (s_p, -c_p, 0), y_c = z_c x x_c = (-s_t c_p, -s_t s_p, -c_t).
    # Vertical: w_z n = -(b c_t + s_t) -> theta = asin(-n w_z / sqrt(1+b^2)) - atan2(b, 1).
    arg = -n * w[..., 2] / torch.sqrt(1 + b * b)
    if bool((arg.abs() > 1).any()):
        raise ValueError("pixel: no camera tilt puts the point at that pixel from this eye")
    theta = torch.asin(arg) - torch.atan2(b, torch.ones_like(b))
    # the other root, pi - asin(arg) - atan(b), is past 90 degrees whenever this one is
    if bool((theta.abs() >= math.pi / 2).any()):
        raise ValueError(
            "pixel: the point is too steep below the eye to appear that high in the image (tilt >= 90 deg)"
        )
    k = torch.cos(theta) - b * torch.sin(theta)
    psi = torch.atan2(w[..., 1], w[..., 0]) - torch.atan2(-a, k)
    ct, st, cp, sp = torch.cos(theta), torch.sin(theta), torch.cos(psi), torch.sin(psi)
    z_c = torch.stack([ct * cp, ct * sp, -st], -1)
    x_c = torch.stack([sp, -cp, torch.zeros_like(sp)], -1)
    y_c = torch.linalg.cross(z_c, x_c)
    R = torch.stack([x_c, y_c, z_c], -1)
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = eye
    T[..., 3, 3] = 1.0
    return T


def dark_saturated_color(h: float, s: float, v: float, max_gray: float = 0.28) -> tuple[float, float, float]:
    """RGB of an HSV colour, scaled down so its gray level (0.299 R + 0.587 G + 0.114 B) is at most
    ``max_gray``: targets stay clearly darker than table, wall and arm whatever their hue."""
    rgb = colorsys.hsv_to_rgb(h % 1.0, s, v)
    gray = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
    k = min(1.0, max_gray / gray) if gray > 0 else 1.0
    return tuple(float(c * k) for c in rgb)  # type: ignore[return-value]


@dataclass
class Scene:
    """One simulated experiment (all lengths in metres, base frame, angles in radians).

    Attributes:
        target_class: ``"cylinder"``, ``"box"`` or ``"sphere"`` (:data:`dkpos.types.TARGET_CLASSES`).
        target_size: full extents ``(sx, sy, sz)`` of the target in its own frame (z up):
            cylinder ``(2r, 2r, h)``, box ``(sx, sy, sz)``, sphere ``(2r, 2r, 2r)``.
        target_color: linear RGB albedo in [0,1]; saturated and darker than table and wall.
        target_centroid: the target's geometric centre (the TC); it stands on the table, so
            ``table_top = target_centroid[2] - target_size[2] / 2``.
        target_yaw: rotation of the target about z (rad).
        T_base_cam: ``(4,4)`` camera pose (camera frame: x right, y down, z forward).
        trajectory: ``(T,n)`` joint angles per frame (rad), or ``None``.
        eec_start: where the end-effector starts (m), for reference.
        table_extent: ``(x0, x1, y0, y1)`` of the table top.
        table_thickness: of the top slab (m).
        wall_y, wall_x: the walls are the planes ``y = wall_y`` (beside the table) and ``x = wall_x``
            (behind the arm).
        table_color, wall_color, floor_color: albedos.
        light_direction: direction *towards* the (directional) light, base frame.
        ambient, diffuse: light intensities (shade = albedo * (ambient + diffuse * max(0, n.l))).
        texture_seed: seed of the table/wall/floor noise textures.
        name: free text.
    """

    target_class: str = "cylinder"
    target_size: tuple[float, float, float] = (0.05, 0.05, 0.13)
    target_color: tuple[float, float, float] = (0.55, 0.07, 0.05)
    target_centroid: tuple[float, float, float] = tuple(v / 1000.0 for v in TARGET_CENTROID_MM)
    target_yaw: float = 0.0
    T_base_cam: Tensor | None = None
    trajectory: Tensor | None = None
    eec_start: tuple[float, float, float] | None = None
    table_extent: tuple[float, float, float, float] = (0.15, 0.95, -0.85, 0.55)
    table_thickness: float = 0.03
    wall_y: float = 0.95
    wall_x: float = -1.00
    table_color: tuple[float, float, float] = (0.80, 0.68, 0.52)
    wall_color: tuple[float, float, float] = (0.86, 0.86, 0.84)
    floor_color: tuple[float, float, float] = (0.62, 0.62, 0.66)
    light_direction: tuple[float, float, float] = (0.25, -0.55, 0.80)
    ambient: float = 0.45
    diffuse: float = 0.55
    texture_seed: int = 0
    name: str = ""

    def __post_init__(self) -> None:
        if self.target_class not in TARGET_CLASSES:
            raise ValueError(f"target_class: expected one of {TARGET_CLASSES}, got {self.target_class!r}")
        if len(self.target_size) != 3 or min(self.target_size) <= 0:
            raise ValueError(f"target_size: expected three positive extents, got {self.target_size!r}")
        sx, sy, sz = self.target_size
        if self.target_class == "cylinder" and abs(sx - sy) > 1e-12:
            raise ValueError(f"target_size: a cylinder needs equal x and y extents (2r, 2r, h), got {self.target_size}")
        if self.target_class == "sphere" and (abs(sx - sy) > 1e-12 or abs(sx - sz) > 1e-12):
            raise ValueError(f"target_size: a sphere needs three equal extents, got {self.target_size}")
        if any(not (0.0 <= c <= 1.0) for c in self.target_color):
            raise ValueError(f"target_color: expected RGB in [0,1], got {self.target_color!r}")
        x0, x1, y0, y1 = self.table_extent
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"table_extent: expected x0 < x1 and y0 < y1, got {self.table_extent!r}")
        if self.T_base_cam is not None:
            check_shape("T_base_cam", self.T_base_cam, [4, 4])
        if self.trajectory is not None:
            check_shape("trajectory", self.trajectory, ["T", "n"], expected="(T,n)")
            if self.trajectory.shape[0] < 1:
                raise ValueError("trajectory: expected at least one frame")

    @property
    def table_top(self) -> float:
        """Height of the table top (m): the target stands on it."""
        return self.target_centroid[2] - self.target_size[2] / 2

    @property
    def label(self) -> int:
        """The target's class index into :data:`TARGET_CLASSES`."""
        return TARGET_CLASSES.index(self.target_class)

    @property
    def num_frames(self) -> int:
        return 0 if self.trajectory is None else int(self.trajectory.shape[0])


def _tensor(values, dtype, device) -> Tensor:
    return torch.as_tensor(values, dtype=dtype, device=device)


@dataclass
class SceneBatch:
    """Scenes stacked into tensors over a batch dimension B (built by :meth:`from_scenes`).

    Attributes (dtype float unless stated; base frame, metres):
        target_class ``(B,)`` int64; target_size ``(B,3)``; target_color ``(B,3)``;
        T_base_target ``(B,4,4)``; T_base_cam ``(B,4,4)``; table_extent ``(B,4)``;
        table_top ``(B,)``; table_thickness ``(B,)``; wall_y, wall_x ``(B,)``; table_color,
        wall_color, floor_color ``(B,3)``; light_direction ``(B,3)`` unit; ambient,
        diffuse ``(B,)``; texture_seed ``(B,)`` int64; trajectory ``(B,T,n)`` or ``None``.
    """

    target_class: Tensor
    target_size: Tensor
    target_color: Tensor
    T_base_target: Tensor
    T_base_cam: Tensor
    table_extent: Tensor
    table_top: Tensor
    table_thickness: Tensor
    wall_y: Tensor
    wall_x: Tensor
    table_color: Tensor
    wall_color: Tensor
    floor_color: Tensor
    light_direction: Tensor
    ambient: Tensor
    diffuse: Tensor
    texture_seed: Tensor
    trajectory: Tensor | None = None
    scenes: list[Scene] = field(default_factory=list, repr=False)

    def __len__(self) -> int:
        return int(self.target_class.shape[0])

    @property
    def dtype(self) -> torch.dtype:
        return self.T_base_cam.dtype

    @property
    def device(self) -> torch.device:
        return self.T_base_cam.device

    @property
    def tc_base(self) -> Tensor:
        """``(B,3)`` target centroids (m)."""
        return self.T_base_target[:, :3, 3]

    @staticmethod
    def from_scenes(
        scenes: list[Scene], dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
    ) -> SceneBatch:
        """Stack scenes (each needs ``T_base_cam``; trajectories, if all present, need equal T)."""
        if isinstance(scenes, Scene):
            scenes = [scenes]
        if not isinstance(scenes, (list, tuple)) or not scenes:
            raise ValueError("scenes: expected a non-empty list of Scene")
        for i, s in enumerate(scenes):
            if not isinstance(s, Scene):
                raise TypeError(f"scenes[{i}]: expected a Scene, got {type(s).__name__}")
            if s.T_base_cam is None:
                raise ValueError(f"scenes[{i}].T_base_cam: the camera pose is not set")
        kw = {"dtype": dtype, "device": device}
        yaw = _tensor([s.target_yaw for s in scenes], dtype, device)
        c, si = torch.cos(yaw), torch.sin(yaw)
        T_bt = torch.zeros(len(scenes), 4, 4, **kw)
        T_bt[:, 0, 0], T_bt[:, 0, 1], T_bt[:, 1, 0], T_bt[:, 1, 1] = c, -si, si, c
        T_bt[:, 2, 2] = 1.0
        T_bt[:, 3, 3] = 1.0
        T_bt[:, :3, 3] = _tensor([s.target_centroid for s in scenes], dtype, device)
        light = _tensor([s.light_direction for s in scenes], dtype, device)
        light = light / light.norm(dim=-1, keepdim=True)
        trajs = [s.trajectory for s in scenes]
        if all(t is not None for t in trajs):
            lengths = {tuple(t.shape) for t in trajs}
            if len(lengths) != 1:
                raise ValueError(f"scenes: trajectories must share one shape (T,n) to batch, got {sorted(lengths)}")
            traj = torch.stack([t.to(**kw) for t in trajs])
        else:
            traj = None
        return SceneBatch(
            target_class=torch.tensor([s.label for s in scenes], dtype=torch.int64, device=device),
            target_size=_tensor([s.target_size for s in scenes], dtype, device),
            target_color=_tensor([s.target_color for s in scenes], dtype, device),
            T_base_target=T_bt,
            T_base_cam=torch.stack([s.T_base_cam.to(**kw) for s in scenes]),
            table_extent=_tensor([s.table_extent for s in scenes], dtype, device),
            table_top=_tensor([s.table_top for s in scenes], dtype, device),
            table_thickness=_tensor([s.table_thickness for s in scenes], dtype, device),
            wall_y=_tensor([s.wall_y for s in scenes], dtype, device),
            wall_x=_tensor([s.wall_x for s in scenes], dtype, device),
            table_color=_tensor([s.table_color for s in scenes], dtype, device),
            wall_color=_tensor([s.wall_color for s in scenes], dtype, device),
            floor_color=_tensor([s.floor_color for s in scenes], dtype, device),
            light_direction=light,
            ambient=_tensor([s.ambient for s in scenes], dtype, device),
            diffuse=_tensor([s.diffuse for s in scenes], dtype, device),
            texture_seed=torch.tensor([s.texture_seed for s in scenes], dtype=torch.int64, device=device),
            trajectory=traj,
            scenes=list(scenes),
        )

    def tc_pixels(self, camera: KinectV1 | None = None) -> Tensor:
        """``(B,2)`` pinhole projection (u, v) of the target centroids."""
        camera = camera if camera is not None else KinectV1()
        p_cam = transform_points(invert(self.T_base_cam), self.tc_base)
        return project(p_cam, camera)


# ----------------------------------------------------------------------------- scene construction


#: Seed configuration for the start pose (rad): waist toward the start, upper arm tilted back past
#: vertical, so the elbow stays behind the table edge and the forearm rises steeply over it.
_ELBOW_BACK_SEED = (0.0, 2.1, -1.05, -1.05, 0.0)


def _trajectories(chain: DHChain, start: Tensor, goal: Tensor, num_frames: int) -> tuple[Tensor, Tensor]:
    seed = torch.tensor(_ELBOW_BACK_SEED, dtype=torch.float64).repeat(start.shape[0], 1)
    seed[:, 0] = torch.atan2(start[:, 1], start[:, 0])
    return approach_trajectory(chain, start, goal, seed, num_frames=num_frames, pitch=0.0, iterations_per_frame=4)


def arm_table_clearance(
    arm: Robot | DHChain, q: Tensor, table_extent: Tensor, table_top: Tensor, thickness: Tensor
) -> Tensor:
    """``(B,)`` smallest distance (m) between the drawn arm surface and the table top slab over a
    trajectory ``q (B,T,n)`` (rad); negative means the arm cuts the table.

    ``arm`` is drawn as the renderer draws it (:func:`~dkpos.sim.arm.arm_segments`: the robot's radii, a
    bare chain with the paper robot's); ``table_extent`` ``(B,4)`` ``(x0, x1, y0, y1)``, ``table_top`` and
    ``thickness`` ``(B,)``, metres.
    """
    a, b, r = arm_segments(arm, q)  # (B,T,S,3), (B,T,S,3), (S,)
    s = torch.linspace(0, 1, 16, dtype=q.dtype)
    pts = a[..., None, :] + s[:, None] * (b - a)[..., None, :]  # (B,T,S,16,3)
    x0, x1, y0, y1 = (table_extent[:, i].to(q.dtype)[:, None, None, None] for i in range(4))
    zc = (table_top - thickness / 2).to(q.dtype)[:, None, None, None]
    c = torch.stack([(x0 + x1) / 2, (y0 + y1) / 2, zc.expand_as(x0)], -1)
    h = torch.stack([(x1 - x0) / 2, (y1 - y0) / 2, (thickness.to(q.dtype) / 2)[:, None, None, None].expand_as(x0)], -1)
    d = (pts - c).abs() - h  # c, h: (B,1,1,1,3) against points (B,T,S,16,3)
    dist = d.clamp(min=0).norm(dim=-1) + d.max(-1).values.clamp(max=0)  # box SDF
    dist = dist - r.to(q.dtype)[:, None]
    return dist.flatten(1).min(-1).values


def default_scene(
    camera: KinectV1 | None = None,
    eye: tuple[float, float, float] = DEFAULT_CAMERA_EYE,
    num_frames: int = VIDEO_FRAMES,
    eec_start: tuple[float, float, float] = (0.25, 0.24, 0.89),
    tc_pixel: tuple[float, float] = PAPER_TC_PIXEL,
    chain: Robot | DHChain | None = None,
) -> Scene:
    """The paper's experiment.

    A dark red cylinder (r = 2.5 cm, h = 13 cm) with its centroid at the paper's TC
    (214.2, -3.9, 825.0) mm ("Positioning experiment") on a 76 cm table; the camera at
    ``eye`` aimed so that the TC projects to the paper's pixel (507, 306) ("Target recognition
    experiment"); the end-effector starting above the table at ``eec_start`` and moving onto
    the TC over ``num_frames`` = 73 frames (the paper's video), approach kept horizontal.
    ``tc_pixel`` moves where the TC appears; ``chain`` replaces the arm (a :class:`~dkpos.kinematics.Robot`
    or a :class:`~dkpos.kinematics.DHChain`; default the paper robot).
    The trajectory is cached per argument set (for the default arm); each call returns a fresh
    :class:`Scene`.
    """
    camera = camera if camera is not None else KinectV1()
    if not isinstance(num_frames, int) or num_frames < 1:
        raise ValueError(f"num_frames: expected an int >= 1, got {num_frames!r}")
    if len(eye) != 3 or len(eec_start) != 3 or len(tc_pixel) != 2:
        raise ValueError("eye, eec_start: expected 3 coordinates; tc_pixel: expected (u, v)")
    key = (tuple(float(v) for v in eye), tuple(float(v) for v in eec_start), tuple(float(v) for v in tc_pixel))
    traj, T = _default_cached(camera, key[0], num_frames, key[1], key[2], chain)
    return Scene(
        T_base_cam=T.clone(),
        trajectory=traj.clone(),
        eec_start=tuple(float(v) for v in eec_start),
        name="paper",
    )


_DEFAULT_CACHE: dict = {}


def _default_cached(camera, eye, num_frames, eec_start, tc_pixel, chain):
    key = (camera, eye, num_frames, eec_start, tc_pixel)
    if chain is not None or key not in _DEFAULT_CACHE:
        base = Scene()
        T = place_camera(
            torch.tensor(eye, dtype=torch.float64),
            torch.tensor(base.target_centroid, dtype=torch.float64),
            torch.tensor(tc_pixel, dtype=torch.float64),
            camera,
        )
        arm = chain_of(chain) if chain is not None else paper_robot().chain
        start = torch.tensor([eec_start], dtype=torch.float64)
        goal = torch.tensor([base.target_centroid], dtype=torch.float64)
        q, _ = _trajectories(arm, start, goal, num_frames)
        if chain is not None:  # a custom arm: not cached
            return q[0], T
        _DEFAULT_CACHE[key] = (q[0], T)
    return _DEFAULT_CACHE[key]


def _uniform(g: torch.Generator, n: int, lo: float, hi: float) -> Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g, dtype=torch.float64)


def sample_scenes(
    n: int,
    seed: int = 0,
    camera: KinectV1 | None = None,
    num_frames: int = VIDEO_FRAMES,
    chain: Robot | DHChain | None = None,
    classes: tuple[str, ...] = TARGET_CLASSES,
) -> list[Scene]:
    """``n`` random scenes, reproducible from ``seed``.

    Per scene: a target class (uniform over ``classes``), size, dark saturated colour, yaw and
    position on the table within reach; the table height; the light; the textures; the camera
    eye (jittered about :data:`DEFAULT_CAMERA_EYE`) aimed so the target lands within the right
    half of the image; and an end-effector start point 18-30 cm from the target, to either side of
    it, 3-10 cm higher,
    with its approach trajectory. Starts whose trajectory is out of reach or cuts the table are
    redrawn (after six failures, with the target moved too). ``chain``: the arm (a
    :class:`~dkpos.kinematics.Robot`, whose radii the table check uses, or a bare
    :class:`~dkpos.kinematics.DHChain`); default the paper robot.
    """
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected an int >= 1, got {n!r}")
    camera = camera if camera is not None else KinectV1()
    for c in classes:
        if c not in TARGET_CLASSES:
            raise ValueError(f"classes: unknown class {c!r} (expected among {TARGET_CLASSES})")
    g = torch.Generator().manual_seed(int(seed))
    arm = chain if chain is not None else paper_robot()
    arm_chain = chain_of(arm)
    cls = torch.randint(len(classes), (n,), generator=g)
    table_top = _uniform(g, n, 0.70, 0.78)
    sizes, colors = [], []
    for i in range(n):
        kind = classes[int(cls[i])]
        u = torch.rand(4, generator=g, dtype=torch.float64).tolist()
        if kind == "cylinder":
            r, h = 0.018 + 0.022 * u[0], 0.08 + 0.09 * u[1]
            sizes.append((2 * r, 2 * r, h))
        elif kind == "box":
            sizes.append((0.04 + 0.05 * u[0], 0.04 + 0.05 * u[1], 0.07 + 0.07 * u[2]))
        else:
            r = 0.035 + 0.02 * u[0]
            sizes.append((2 * r, 2 * r, 2 * r))
        hsv = torch.rand(3, generator=g, dtype=torch.float64).tolist()
        colors.append(dark_saturated_color(hsv[0], 0.75 + 0.25 * hsv[1], 0.35 + 0.2 * hsv[2]))
    size_t = torch.tensor(sizes, dtype=torch.float64)
    x = _uniform(g, n, 0.19, 0.29)
    y = _uniform(g, n, -0.15, 0.15)
    goal = torch.stack([x, y, table_top + size_t[:, 2] / 2], -1)
    yaw = _uniform(g, n, -math.pi, math.pi)
    eye = torch.tensor(DEFAULT_CAMERA_EYE, dtype=torch.float64) + torch.stack(
        [_uniform(g, n, -0.12, 0.12), _uniform(g, n, -0.10, 0.10), _uniform(g, n, -0.10, 0.10)], -1
    )
    # where the TC lands: the paper's (507, 306) of 640x480, +-8% of the image size
    W, H = camera.width, camera.height
    pixel = torch.stack([_uniform(g, n, 0.71 * W, 0.87 * W), _uniform(g, n, 0.56 * H, 0.72 * H)], -1)
    # the light from above, in front of both walls (so neither wall is left in the dark)
    light = torch.stack([_uniform(g, n, 0.1, 0.5), _uniform(g, n, -0.75, -0.3), torch.ones(n, dtype=torch.float64)], -1)
    ambient = _uniform(g, n, 0.38, 0.52)
    tex_seed = torch.randint(0, 2**31 - 1, (n,), generator=g)
    extent = torch.tensor([0.15, 0.95, -0.45, 0.55], dtype=torch.float64).repeat(n, 1)
    thick = torch.full((n,), 0.03, dtype=torch.float64)

    # End-effector starts: rejection-sample until the whole trajectory is reachable and clear of the table.
    start = torch.zeros(n, 3, dtype=torch.float64)
    traj = torch.zeros(n, num_frames, arm_chain.n, dtype=torch.float64)
    todo = torch.arange(n)
    for attempt in range(16):
        m = todo.numel()
        if attempt >= 6:  # a hard spot: move the target too (nearer the arm, lower table)
            top_new = _uniform(g, m, 0.70, 0.74)
            table_top[todo] = top_new
            goal[todo] = torch.stack(
                [_uniform(g, m, 0.19, 0.25), _uniform(g, m, -0.12, 0.12), top_new + size_t[todo, 2] / 2], -1
            )
        # from either side (+-y), level with the target or nearer the arm (x offset <= 0), a little higher
        side = torch.where(torch.rand(m, generator=g) < 0.5, -1.0, 1.0).to(torch.float64)
        ang = _uniform(g, m, 0.5 * math.pi, 0.85 * math.pi) * side
        dist = _uniform(g, m, 0.18, 0.30)
        dz = _uniform(g, m, 0.03, 0.10)
        cand = goal[todo] + torch.stack([dist * torch.cos(ang), dist * torch.sin(ang), dz], -1)
        q, err = _trajectories(arm_chain, cand, goal[todo], num_frames)
        clear = arm_table_clearance(arm, q, extent[todo], table_top[todo], thick[todo])
        ok = (err.max(-1).values < 2e-3) & (clear > 0.005)
        start[todo[ok]] = cand[ok]
        traj[todo[ok]] = q[ok]
        todo = todo[~ok]
        if todo.numel() == 0:
            break
    if todo.numel():
        raise RuntimeError(f"sample_scenes: no clear trajectory found for scenes {todo.tolist()} (seed {seed})")
    T_cam = place_camera(eye, goal, pixel, camera)
    scenes = []
    for i in range(n):
        scenes.append(
            Scene(
                target_class=classes[int(cls[i])],
                target_size=tuple(float(v) for v in size_t[i]),
                target_color=colors[i],
                target_centroid=tuple(float(v) for v in goal[i]),
                target_yaw=float(yaw[i]),
                T_base_cam=T_cam[i].clone(),
                trajectory=traj[i].clone(),
                eec_start=tuple(float(v) for v in start[i]),
                table_extent=tuple(float(v) for v in extent[i]),
                light_direction=tuple(float(v) for v in light[i]),
                ambient=float(ambient[i]),
                diffuse=float(1.0 - ambient[i] + 0.05),
                texture_seed=int(tex_seed[i]),
                name=f"sample-{seed}-{i}",
            )
        )
    return scenes


def with_camera(scene: Scene, T_base_cam: Tensor) -> Scene:
    """A copy of ``scene`` seen from another camera pose ``(4,4)``."""
    check_shape("T_base_cam", T_base_cam, [4, 4])
    return replace(scene, T_base_cam=T_base_cam)


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene ``index`` in a run with ``seed`` (a large odd multiplier keeps runs apart)."""
    return int(seed) * 1_000_003 + int(index)
