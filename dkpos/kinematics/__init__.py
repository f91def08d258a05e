"""dkpos.kinematics: batched, differentiable DH kinematics (the paper's "Kinematics analysis").

- :mod:`~dkpos.kinematics.dh`: :class:`DHLink`, :class:`DHChain` (forward kinematics, link frames,
  geometric Jacobian; standard and modified DH, revolute and prismatic joints; learnable tables).
- :mod:`~dkpos.kinematics.robots`: the paper's 5-DOF arm (:func:`paper_arm`) and presets
  (:func:`puma560`, :func:`ur5` standard DH; :func:`panda` modified DH).
"""

from dkpos.kinematics.dh import DH_PARAMETERS, DHChain, DHLink, dh_matrix
from dkpos.kinematics.robots import (
    PAPER_ARM_HOME,
    PAPER_TARGET_CENTROID,
    ArmConfig,
    panda,
    paper_arm,
    paper_arm_home,
    puma560,
    ur5,
)

__all__ = [
    "DH_PARAMETERS",
    "DHChain",
    "DHLink",
    "dh_matrix",
    "ArmConfig",
    "PAPER_ARM_HOME",
    "PAPER_TARGET_CENTROID",
    "paper_arm",
    "paper_arm_home",
    "puma560",
    "panda",
    "ur5",
]
