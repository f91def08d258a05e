"""Unimation Puma 560 (standard DH), as roboticstoolbox-python's ``models.DH.Puma560``.

Six revolute joints; base height 26.45 in (0.67183 m) to the shoulder axis; a spherical wrist (joints
4-6 meet at the wrist centre, the tool point). At ``q = 0`` the tool is at (0.4521, -0.1500, 1.1036) m.
"""

from __future__ import annotations

import math

import torch

from dkpos.kinematics.dh import DHChain, DHLink
from dkpos.kinematics.ik_dls import dls_ik
from dkpos.kinematics.robots.base import Robot, named_configurations

__all__ = ["puma560", "puma560_robot"]

_DEG = math.pi / 180.0


def puma560() -> DHChain:
    """The Puma 560 as a :class:`DHChain`, with the joint limits of roboticstoolbox's model."""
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


def puma560_robot() -> Robot:
    """The Puma 560 as a :class:`~dkpos.kinematics.robots.Robot`, solved by damped least squares.

    Configurations (rad), those of roboticstoolbox: ``"qz"`` zeros, ``"qr"`` ready (arm straight up),
    ``"qs"`` stretched horizontally; ``"home"`` its nominal ``qn`` (shoulder 45 deg, elbow folded over,
    wrist 45 deg), with the elbow written as -pi instead of pi to lie within the limits (same pose).
    Drawn size (capsule radii, m): pedestal 0.08, upper arm 0.07, shoulder-elbow offset 0.05, forearm
    0.045; the wrist flange 0.035.
    """
    h = math.pi / 2
    return Robot(
        name="puma560",
        chain=puma560(),
        home=torch.tensor([0.0, h / 2, -math.pi, 0.0, h / 2, 0.0], dtype=torch.float64),
        ik=dls_ik,
        link_radii=(0.08, 0.07, 0.05, 0.045),
        gripper_radius=0.035,
        configurations=named_configurations(
            qz=(0.0,) * 6, qr=(0.0, h, -h, 0.0, 0.0, 0.0), qs=(0.0, 0.0, -h, 0.0, 0.0, 0.0)
        ),
    )
