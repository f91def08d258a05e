"""Universal Robots UR5 (standard DH), as roboticstoolbox-python's ``models.DH.UR5``.

``a = [0, -0.425, -0.39225, 0, 0, 0]``, ``d = [0.089459, 0, 0, 0.10915, 0.09465, 0.0823]``,
``alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]`` (m, rad); every joint within +-pi here.
"""

from __future__ import annotations

import math

import torch

from dkpos.kinematics.dh import DHChain, DHLink
from dkpos.kinematics.ik_dls import dls_ik
from dkpos.kinematics.robots.base import Robot, named_configurations

__all__ = ["ur5", "ur5_robot"]


def ur5() -> DHChain:
    """The UR5 as a :class:`DHChain`."""
    h = math.pi / 2
    a = [0.0, -0.42500, -0.39225, 0.0, 0.0, 0.0]
    d = [0.089459, 0.0, 0.0, 0.10915, 0.09465, 0.0823]
    alpha = [h, 0.0, 0.0, h, -h, 0.0]
    links = [DHLink(a=a[i], d=d[i], alpha=alpha[i], qlim=(-math.pi, math.pi)) for i in range(6)]
    return DHChain(links, name="ur5")


def ur5_robot() -> Robot:
    """The UR5 as a :class:`~dkpos.kinematics.robots.Robot`, solved by damped least squares.

    Configurations (rad): roboticstoolbox's ``"qz"`` (zeros) and ``"qr"`` (arm horizontal along x),
    both stretched out (singular); ``"home"`` ours, bent: upper arm up, forearm horizontal, tool
    pointing down 0.49 m out along -x (this DH table's zero azimuth faces -x; ``qr`` turns the waist by
    pi to face +x). Drawn size (capsule radii, m): base 0.075, upper arm 0.055, forearm 0.045, the three wrist
    links 0.045, 0.045, 0.04; the tool flange 0.04.
    """
    h = math.pi / 2
    return Robot(
        name="ur5",
        chain=ur5(),
        home=torch.tensor([0.0, -h, h, -h, -h, 0.0], dtype=torch.float64),
        ik=dls_ik,
        link_radii=(0.075, 0.055, 0.045, 0.045, 0.045, 0.04),
        gripper_radius=0.04,
        configurations=named_configurations(qz=(0.0,) * 6, qr=(math.pi, 0.0, 0.0, 0.0, h, 0.0)),
    )
