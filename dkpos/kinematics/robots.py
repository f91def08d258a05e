"""DH tables of the paper's 5-DOF arm and of a few well-known arms.

The paper's arm ("Kinematics analysis", Figure 6): five revolute joints, J1
waist yaw, J2 arm pitch, J3 forearm pitch, J4 wrist pitch, J5 wrist roll;
waist length 76 mm (J2's axis is 76 mm above the base origin, which sits at
the centre of J1); arm length r1, forearm length r2, wrist length r3. Its DH
Table 1 did not survive in the text, so the table below is ours, in the
standard convention, with lengths in metres:

====  ======  =====  ======  ========  ====================================
link  a       alpha  d       offset    joint
====  ======  =====  ======  ========  ====================================
1     0       pi/2   0.076   0         J1 waist yaw about the vertical z0
2     r1      0      0       0         J2 arm pitch (q2 > 0 raises the arm)
3     r2      0      0       0         J3 forearm pitch, relative to the arm
4     0       pi/2   0       pi/2      J4 wrist pitch, relative to the forearm
5     0       0      r3      0         J5 wrist roll about the approach axis
====  ======  =====  ======  ========  ====================================

Base frame: origin at the centre of J1 on the mounting surface, z up, x
forward (the arm's zero azimuth). At ``q = 0`` the arm is stretched
horizontally along +x at the height of J2, the gripper pointing forward. The
tool frame origin is the end-effector centre (EEC, the gripper centre); its z
axis is the approach direction, and the tool pitch ``q2 + q3 + q4`` is the
approach elevation above the horizontal.

Our lengths (a desk-size arm, the paper gives no values): r1 = 0.45 m,
r2 = 0.40 m, r3 = 0.15 m (wrist axis to the gripper centre). The paper's
target centroid (214.2, -3.9, 825.0) mm in the base frame lies 0.78 m from
J2, well inside the 0.05-0.85 m shell the wrist point can reach, so it is
reachable with a horizontal approach and over a wide range of pitches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import torch
from torch import Tensor

from dkpos.config import Length, Range, check_fields, check_rule
from dkpos.kinematics.dh import DHChain, DHLink

__all__ = [
    "ArmConfig",
    "paper_arm",
    "paper_arm_home",
    "PAPER_ARM_HOME",
    "PAPER_TARGET_CENTROID",
    "puma560",
    "panda",
    "ur5",
]

_DEG = math.pi / 180.0

#: The paper's target centroid in the base frame, metres (Table 4: (214.2, -3.9, 825.0) mm).
PAPER_TARGET_CENTROID: tuple[float, float, float] = (0.2142, -0.0039, 0.8250)


@dataclass
class ArmConfig:
    """Geometry and limits of the paper's 5-DOF arm (``configs/arm.yaml``).

    Lengths in metres, angles in degrees (as the key names say).
    """

    # "Kinematics analysis": "the waist length is 76 mm" (J2 axis height above the base origin).
    waist_length_m: Annotated[float, Range(ge=0, le=10)] = 0.076
    # r1, r2, r3: named in the paper, values not given; ours, chosen so the paper's target is
    # comfortably reachable (see dkpos.kinematics.robots).
    arm_length_m: Annotated[float, Range(ge=0, le=10)] = 0.45
    forearm_length_m: Annotated[float, Range(ge=0, le=10)] = 0.40
    wrist_length_m: Annotated[float, Range(ge=0, le=10)] = 0.15
    # Joint limits J1..J5 (degrees in [-360, 360]; not in the paper): full waist turn, arm above the mounting
    # plane, elbow +-150, wrist pitch +-135, full wrist roll. low <= high, joint by joint.
    qlim_low_deg: Annotated[list[float], Range(ge=-360, le=360), Length(5)] = field(
        default_factory=lambda: [-180.0, 0.0, -150.0, -135.0, -180.0]
    )
    qlim_high_deg: Annotated[list[float], Range(ge=-360, le=360), Length(5)] = field(
        default_factory=lambda: [180.0, 180.0, 150.0, 135.0, 180.0]
    )
    # Home configuration J1..J5 (degrees, within the limits): upper arm vertical, forearm and gripper
    # horizontal, forward.
    home_deg: Annotated[list[float], Range(ge=-360, le=360), Length(5)] = field(
        default_factory=lambda: [0.0, 90.0, -90.0, 0.0, 0.0]
    )
    # Position-only IK: the tool pitch (approach elevation, degrees) to keep when reachable.
    preferred_pitch_deg: Annotated[float, Range(ge=-180, le=180)] = 0.0

    def __post_init__(self) -> None:
        check_fields(self)
        low, high, home = self.qlim_low_deg, self.qlim_high_deg, self.home_deg
        check_rule(
            self, all(lo <= hi for lo, hi in zip(low, high)), ("qlim_low_deg", "qlim_high_deg"), "low <= high per joint"
        )
        check_rule(
            self,
            all(lo <= h <= hi for lo, h, hi in zip(low, home, high)),
            ("home_deg", "qlim_low_deg", "qlim_high_deg"),
            "every joint of home_deg within its limits",
        )


#: The home configuration of :func:`paper_arm`, radians: upper arm vertical, forearm and gripper
#: horizontal pointing forward (the EEC at (r2 + r3, 0, 0.076 + r1) = (0.55, 0, 0.526) m).
PAPER_ARM_HOME: tuple[float, ...] = tuple(v * _DEG for v in ArmConfig().home_deg)


def paper_arm(
    config: ArmConfig | None = None,
    base: Tensor | None = None,
    tool: Tensor | None = None,
    learnable: bool = False,
) -> DHChain:
    """The paper's 5-DOF arm as a :class:`DHChain` (standard DH, table in the module docstring).

    Args:
        config: lengths and limits (default :class:`ArmConfig`, i.e. ``configs/arm.yaml``).
        base: optional ``(4,4)`` ``T_world_base``.
        tool: optional ``(4,4)`` extra tool transform after the EEC frame (default identity).
        learnable: make the DH parameters ``nn.Parameter``\\ s (calibration).
    """
    cfg = config or ArmConfig()
    for key in ("waist_length_m", "arm_length_m", "forearm_length_m", "wrist_length_m"):
        v = getattr(cfg, key)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"config.{key}: expected a finite length >= 0, got {v!r}")
    if len(cfg.qlim_low_deg) != 5 or len(cfg.qlim_high_deg) != 5:
        raise ValueError("config.qlim_low_deg/qlim_high_deg: expected 5 values each")
    for key in ("qlim_low_deg", "qlim_high_deg"):
        for v in getattr(cfg, key):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"config.{key}: expected 5 finite angles (degrees), got {list(getattr(cfg, key))}")
    lim = [(lo * _DEG, hi * _DEG) for lo, hi in zip(cfg.qlim_low_deg, cfg.qlim_high_deg)]
    half = math.pi / 2
    links = [
        DHLink(a=0.0, alpha=half, d=cfg.waist_length_m, qlim=lim[0], name="J1_waist"),
        DHLink(a=cfg.arm_length_m, alpha=0.0, d=0.0, qlim=lim[1], name="J2_arm_pitch"),
        DHLink(a=cfg.forearm_length_m, alpha=0.0, d=0.0, qlim=lim[2], name="J3_forearm_pitch"),
        DHLink(a=0.0, alpha=half, d=0.0, offset=half, qlim=lim[3], name="J4_wrist_pitch"),
        DHLink(a=0.0, alpha=0.0, d=cfg.wrist_length_m, qlim=lim[4], name="J5_wrist_roll"),
    ]
    return DHChain(links, base=base, tool=tool, learnable=learnable, name="paper_arm")


def paper_arm_home(
    dtype: torch.dtype = torch.float64, device: torch.device | str | None = None, config: ArmConfig | None = None
) -> Tensor:
    """Home joint vector ``(5,)`` (rad) of :func:`paper_arm`: upper arm vertical, forearm and gripper
    horizontal pointing forward (+x), from where targets in front of the arm are reached smoothly."""
    cfg = config or ArmConfig()
    if len(cfg.home_deg) != 5:
        raise ValueError(f"config.home_deg: expected 5 values, got {len(cfg.home_deg)}")
    for v in cfg.home_deg:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"config.home_deg: expected 5 finite angles (degrees), got {list(cfg.home_deg)}")
    return torch.tensor([v * _DEG for v in cfg.home_deg], dtype=dtype, device=device)


def puma560() -> DHChain:
    """Unimation Puma 560 (standard DH), as roboticstoolbox-python's ``models.DH.Puma560``.

    Base height 26.45 in (0.67183 m) to the shoulder axis; at ``q = 0`` the tool is at
    (0.4521, -0.1500, 1.1036) m.
    """
    inch = 0.0254
    links = [
        DHLink(d=26.45 * inch, a=0.0, alpha=math.pi / 2, qlim=(-160 * _DEG, 160 * _DEG)),
        DHLink(d=0.0, a=0.4318, alpha=0.0, qlim=(-45 * _DEG, 225 * _DEG)),
        DHLink(d=0.15005, a=0.0203, alpha=-math.pi / 2, qlim=(-225 * _DEG, 45 * _DEG)),
        DHLink(d=0.4318, a=0.0, alpha=math.pi / 2, qlim=(-110 * _DEG, 170 * _DEG)),
        DHLink(d=0.0, a=0.0, alpha=-math.pi / 2, qlim=(-100 * _DEG, 100 * _DEG)),
        DHLink(d=0.0, a=0.0, alpha=0.0, qlim=(-266 * _DEG, 266 * _DEG)),
    ]
    return DHChain(links, name="puma560")


def panda() -> DHChain:
    """Franka Emika Panda (modified DH), as roboticstoolbox-python's ``models.DH.Panda``.

    7 joints; flange 0.107 m after joint 7 and the tool ``Tz(0.103) Rz(-pi/4)`` (the gripper centre).
    """
    h = math.pi / 2
    links = [
        DHLink(a=0.0, d=0.333, alpha=0.0, qlim=(-2.8973, 2.8973), modified=True),
        DHLink(a=0.0, d=0.0, alpha=-h, qlim=(-1.7628, 1.7628), modified=True),
        DHLink(a=0.0, d=0.316, alpha=h, qlim=(-2.8973, 2.8973), modified=True),
        DHLink(a=0.0825, d=0.0, alpha=h, qlim=(-3.0718, -0.0698), modified=True),
        DHLink(a=-0.0825, d=0.384, alpha=-h, qlim=(-2.8973, 2.8973), modified=True),
        DHLink(a=0.0, d=0.0, alpha=h, qlim=(-0.0175, 3.7525), modified=True),
        DHLink(a=0.088, d=0.107, alpha=h, qlim=(-2.8973, 2.8973), modified=True),
    ]
    c, s = math.cos(-math.pi / 4), math.sin(-math.pi / 4)
    tool = torch.tensor(
        [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.103], [0.0, 0.0, 0.0, 1.0]], dtype=torch.float64
    )
    return DHChain(links, tool=tool, name="panda")


def ur5() -> DHChain:
    """Universal Robots UR5 (standard DH, a = [0, -0.425, -0.39225, 0, 0, 0],
    d = [0.089459, 0, 0, 0.10915, 0.09465, 0.0823], alpha = [pi/2, 0, 0, pi/2, -pi/2, 0])."""
    h = math.pi / 2
    a = [0.0, -0.42500, -0.39225, 0.0, 0.0, 0.0]
    d = [0.089459, 0.0, 0.0, 0.10915, 0.09465, 0.0823]
    alpha = [h, 0.0, 0.0, h, -h, 0.0]
    links = [DHLink(a=a[i], d=d[i], alpha=alpha[i], qlim=(-math.pi, math.pi)) for i in range(6)]
    return DHChain(links, name="ur5")
