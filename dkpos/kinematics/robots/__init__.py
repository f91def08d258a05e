"""Robots: one file per arm, and the registry of them.

Each file holds one arm: its DH chain (``paper_arm()``, ``puma560()``, ...), and a factory of its
:class:`Robot` record (home and named configurations, IK solver, drawn size). :data:`ROBOTS` maps a
name to that factory; :func:`robot` builds one by name. Adding an arm: a file here whose factory
returns a :class:`Robot`, and its line in :data:`ROBOTS` (with the import).

- :mod:`~dkpos.kinematics.robots.paper_arm`: the paper's 5-DOF arm (:class:`ArmConfig`, the DH table,
  its closed-form IK);
- :mod:`~dkpos.kinematics.robots.puma560`, :mod:`~dkpos.kinematics.robots.ur5` (standard DH) and
  :mod:`~dkpos.kinematics.robots.panda` (modified DH), solved by damped least squares.

Each file's chain factory is exported under the file's name, so the attribute
``dkpos.kinematics.robots.panda`` is the function :func:`panda`; reach a file's other names with
``from dkpos.kinematics.robots.panda import ...``.
"""

from __future__ import annotations

from collections.abc import Callable

from dkpos.kinematics.robots.base import Robot, named_configurations
from dkpos.kinematics.robots.panda import panda, panda_robot
from dkpos.kinematics.robots.paper_arm import (
    PAPER_ARM_HOME,
    PAPER_TARGET_CENTROID,
    ArmConfig,
    ClosedFormSolver,
    paper_arm,
    paper_arm_home,
    paper_robot,
)
from dkpos.kinematics.robots.puma560 import puma560, puma560_robot
from dkpos.kinematics.robots.ur5 import ur5, ur5_robot

__all__ = [
    "ROBOTS",
    "Robot",
    "robot",
    "named_configurations",
    "ArmConfig",
    "ClosedFormSolver",
    "PAPER_ARM_HOME",
    "PAPER_TARGET_CENTROID",
    "paper_arm",
    "paper_arm_home",
    "paper_robot",
    "puma560",
    "puma560_robot",
    "panda",
    "panda_robot",
    "ur5",
    "ur5_robot",
]

#: Robot factories by name; each returns a fresh :class:`Robot` whose ``name`` is its key.
ROBOTS: dict[str, Callable[..., Robot]] = {
    "paper_arm": paper_robot,
    "puma560": puma560_robot,
    "panda": panda_robot,
    "ur5": ur5_robot,
}


def robot(name: str, **kw) -> Robot:
    """The robot registered as ``name`` in :data:`ROBOTS`, built with the factory's keyword arguments
    ``kw`` (e.g. ``robot("paper_arm", config=ArmConfig(...))``)."""
    try:
        factory = ROBOTS[name]
    except (KeyError, TypeError):
        raise ValueError(f"robot: unknown name {name!r}, expected one of {sorted(ROBOTS)}") from None
    return factory(**kw)
