"""Franka Emika Panda (modified DH), as roboticstoolbox-python's ``models.DH.Panda``.

Seven revolute joints; the flange 0.107 m after joint 7 and the tool ``Tz(0.103) Rz(-pi/4)`` (the
gripper centre).
"""

from __future__ import annotations

import math

import torch

from dkpos.kinematics.dh import DHChain, DHLink
from dkpos.kinematics.ik_dls import dls_ik
from dkpos.kinematics.robots.base import Robot

__all__ = ["panda", "panda_robot"]


def panda() -> DHChain:
    """The Panda as a :class:`DHChain` (tool at the gripper centre)."""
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


def panda_robot() -> Robot:
    """The Panda as a :class:`~dkpos.kinematics.robots.Robot`, solved by damped least squares.

    ``"home"`` is roboticstoolbox's ready configuration ``qr`` (rad); its ``qz`` (zeros) is outside
    joint 4's limits and not given. Drawn size (capsule radii, m, the links are about 12 cm thick):
    0.06 base to shoulder and shoulder to elbow, 0.055 the elbow offset, 0.05 the forearm, 0.045 the
    wrist, 0.04 the hand; the gripper 0.04.
    """
    return Robot(
        name="panda",
        chain=panda(),
        home=torch.tensor([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, math.pi / 4], dtype=torch.float64),
        ik=dls_ik,
        link_radii=(0.06, 0.06, 0.055, 0.05, 0.045, 0.04),
        gripper_radius=0.04,
    )
