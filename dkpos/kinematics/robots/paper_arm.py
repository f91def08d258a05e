"""The paper's 5-DOF arm ("Kinematics analysis", Figure 6): DH table, limits, home, IK solver, drawn size.

Five revolute joints: J1 waist yaw, J2 arm pitch, J3 forearm pitch, J4 wrist
pitch, J5 wrist roll; waist length 76 mm (J2's axis is 76 mm above the base
origin, which sits at the centre of J1); arm length r1, forearm length r2,
wrist length r3. The paper's DH Table 1 did not survive in the text, so the
table below is ours, in the standard convention, with lengths in metres:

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
from dkpos.kinematics.ik_closed_form import paper_arm_ik_position, set_default_arm
from dkpos.kinematics.ik_common import DLSResult
from dkpos.kinematics.robots.base import Robot, named_configurations
from dkpos.paper import TARGET_CENTROID_MM, WAIST_LENGTH_M

__all__ = [
    "ArmConfig",
    "ClosedFormSolver",
    "paper_arm",
    "paper_arm_home",
    "paper_robot",
    "PAPER_ARM_HOME",
    "PAPER_TARGET_CENTROID",
]

_DEG = math.pi / 180.0

#: The paper's target centroid in the base frame, metres (Table 4: (214.2, -3.9, 825.0) mm).
PAPER_TARGET_CENTROID: tuple[float, float, float] = tuple(v / 1000.0 for v in TARGET_CENTROID_MM)


@dataclass
class ArmConfig:
    """Geometry and limits of the paper's 5-DOF arm (``configs/arm.yaml``).

    Lengths in metres, angles in degrees (as the key names say).
    """

    # "Kinematics analysis": "the waist length is 76 mm" (J2 axis height above the base origin).
    waist_length_m: Annotated[float, Range(ge=0, le=10)] = WAIST_LENGTH_M
    # r1, r2, r3: named in the paper, values not given; ours, chosen so the paper's target is
    # comfortably reachable (see the module docstring).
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


# The closed form falls back on this arm where a caller gives no chain or no reference joints.
set_default_arm(paper_arm, PAPER_ARM_HOME)


@dataclass(frozen=True)
class ClosedFormSolver:
    """The paper arm's closed form (:func:`~dkpos.kinematics.ik_closed_form.paper_arm_ik_position`) as a
    :class:`~dkpos.kinematics.robots.Robot` solver ``ik(chain, target (B,3) m, q0 (B,5) rad) -> DLSResult``.

    ``converged`` is the closed form's ``valid`` (reachable within the limits), ``q0`` its ``q_ref`` (the
    branch nearest it wins); ``orientation_error``, ``iterations`` and ``restarts_used`` are zeros.

    Attributes:
        preferred_pitch: the tool pitch (approach elevation, rad) kept where reachable.
        over_the_back: allow the over-the-back branches (waist turned by pi).
    """

    preferred_pitch: float = 0.0
    over_the_back: bool = True

    def __call__(self, chain: DHChain, target: Tensor, q0: Tensor) -> DLSResult:
        res = paper_arm_ik_position(
            target, self.preferred_pitch, q_ref=q0, chain=chain, over_the_back=self.over_the_back
        )
        zeros = torch.zeros(res.valid.shape, dtype=torch.long, device=res.valid.device)
        return DLSResult(
            q=res.q,
            converged=res.valid,
            position_error=res.position_error,
            orientation_error=torch.zeros_like(res.position_error),
            iterations=zeros,
            restarts_used=zeros.clone(),
        )


def paper_robot(config: ArmConfig | None = None) -> Robot:
    """The paper's arm as a :class:`~dkpos.kinematics.robots.Robot`: :func:`paper_arm` and
    :func:`paper_arm_home` of ``config`` (default :class:`ArmConfig`), the closed form keeping
    ``config.preferred_pitch_deg``, and the drawn size of the simulator (a desk-size arm: waist 5 cm,
    upper arm 3.5 cm, forearm 3 cm, wrist 2 cm capsule radii, a 3 cm gripper sphere).

    Named configurations: ``"home"``, ``"qz"`` (all zeros: stretched horizontally forward).
    """
    cfg = config or ArmConfig()
    chain = paper_arm(cfg)
    return Robot(
        name="paper_arm",
        chain=chain,
        home=paper_arm_home(config=cfg),
        ik=ClosedFormSolver(preferred_pitch=cfg.preferred_pitch_deg * math.pi / 180.0),
        link_radii=(0.05, 0.035, 0.03, 0.02),  # waist, upper arm, forearm, wrist
        gripper_radius=0.03,
        configurations=named_configurations(qz=(0.0,) * 5),
    )
