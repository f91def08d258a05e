"""The arm as the simulator draws it: capsules between the link-frame origins, a sphere at the tool point.

The radii come from the :class:`~dkpos.kinematics.Robot` (``link_radii``, ``gripper_radius``); a bare
:class:`~dkpos.kinematics.DHChain` is drawn with the paper robot's. :class:`ArmStyle` adds the colours
and the mount, and may override the radii.
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from dkpos._checks import check_floating
from dkpos.kinematics import DHChain, Robot, paper_robot

__all__ = ["ArmStyle", "arm_radii", "arm_segments", "chain_of"]


@dataclass(frozen=True)
class ArmStyle:
    """How the arm is drawn: colours (linear RGB in [0,1]), the mount (m), the highlight, and optional
    radii (m) that replace the robot's (``None``: the robot's ``link_radii`` / ``gripper_radius``)."""

    link_radii: tuple[float, ...] | None = None  # per drawn segment, base to tool
    gripper_radius: float | None = None  # the end-effector sphere, centred on the EEC
    link_color: tuple[float, float, float] = (0.74, 0.75, 0.78)  # light metallic gray
    gripper_color: tuple[float, float, float] = (0.98, 0.45, 0.05)  # orange
    base_color: tuple[float, float, float] = (0.55, 0.56, 0.60)
    base_radius: float = 0.09
    base_height: float = 0.05
    specular: float = 0.25
    shininess: float = 24.0

    def for_arm(self, arm: Robot | DHChain) -> ArmStyle:
        """This style with the radii it leaves open taken from ``arm`` (see :func:`arm_radii`)."""
        links, grip = arm_radii(arm, self)
        return replace(self, link_radii=links, gripper_radius=grip)


@functools.cache
def _paper_radii() -> tuple[tuple[float, ...], float]:
    r = paper_robot()
    return r.link_radii, r.gripper_radius


def arm_radii(arm: Robot | DHChain, style: ArmStyle | None = None) -> tuple[tuple[float, ...], float]:
    """The link radii and gripper radius (m) that draw ``arm``: the style's where it sets them, else the
    robot's; a bare chain takes the paper robot's."""
    links, grip = (arm.link_radii, arm.gripper_radius) if isinstance(arm, Robot) else _paper_radii()
    if style is not None and style.link_radii is not None:
        links = tuple(style.link_radii)
    if style is not None and style.gripper_radius is not None:
        grip = style.gripper_radius
    return links, grip


def chain_of(arm: Robot | DHChain) -> DHChain:
    """The kinematic chain of a :class:`Robot`, or ``arm`` itself."""
    return arm.chain if isinstance(arm, Robot) else arm


def arm_segments(arm: Robot | DHChain, q: Tensor, style: ArmStyle | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Capsules drawing the arm at joints ``q (...,n)`` (rad), base frame.

    The segments join consecutive distinct link-frame origins (zero-length links, e.g. a wrist
    whose pitch and roll axes meet, are skipped) up to the tool point (the EEC), where the
    gripper sphere (a zero-length capsule) sits. Radii from :func:`arm_radii`; a robot with fewer
    link radii than segments repeats its last one.

    Returns:
        ``a (...,S,3)``, ``b (...,S,3)`` end points (m) and ``radius (S,)`` (m); the last segment is
        the gripper.
    """
    check_floating("q", q)
    chain = chain_of(arm)
    link_radii, gripper_radius = arm_radii(arm, style)
    frames = chain.link_frames(q)  # (...,n+1,4,4)
    tool = chain.forward_kinematics(q)[..., :3, 3]
    pts = torch.cat([frames[..., :3, 3], tool[..., None, :]], dim=-2)  # (...,n+2,3)
    keep = _distinct_points(chain)
    pts = pts[..., keep, :]
    a = pts[..., :-1, :]
    b = pts[..., 1:, :]
    S = a.shape[-2]
    radii = list(link_radii)
    if len(radii) < S:
        radii = radii + [radii[-1]] * (S - len(radii))
    radii = radii[:S]
    eec = pts[..., -1:, :]
    a = torch.cat([a, eec], dim=-2)
    b = torch.cat([b, eec], dim=-2)
    r = torch.tensor([*radii, gripper_radius], dtype=q.dtype, device=q.device)
    return a, b, r


_DISTINCT_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _distinct_points(chain) -> list[int]:
    """Indices of the link-frame origins (plus the tool point) that are not on top of the previous one.

    For a DH chain the distance between consecutive frame origins does not depend on ``q``, so it is
    measured once at ``q = 0``.
    """
    try:
        return _DISTINCT_CACHE[chain]
    except (KeyError, TypeError):
        pass
    with torch.no_grad():
        q0 = torch.zeros(1, chain.n, dtype=torch.float64)
        frames = chain.link_frames(q0)[0, :, :3, 3]
        tool = chain.forward_kinematics(q0)[0, :3, 3]
        pts = torch.cat([frames, tool[None]], 0)
    keep = [0]
    for i in range(1, pts.shape[0]):
        if float((pts[i] - pts[keep[-1]]).norm()) > 1e-6:
            keep.append(i)
    if keep[-1] != pts.shape[0] - 1:  # the tool point coincides with the last frame: keep the tool point
        keep[-1] = pts.shape[0] - 1
    try:
        _DISTINCT_CACHE[chain] = keep
    except TypeError:
        pass
    return keep
