"""dkpos.kinematics: batched, differentiable DH kinematics (the paper's "Kinematics analysis").

- :mod:`~dkpos.kinematics.dh`: :class:`DHLink`, :class:`DHChain` (forward kinematics, link frames,
  geometric Jacobian; standard and modified DH, revolute and prismatic joints; learnable tables).
- :mod:`~dkpos.kinematics.ik`: the paper arm's closed form (:func:`paper_arm_ik`, all branches;
  :func:`paper_arm_ik_position`, one per target for the closed loop) and damped least squares for any
  chain (:func:`dls_ik`).
- :mod:`~dkpos.kinematics.bridge`: :func:`to_pytorch_kinematics` (a ``pk.SerialChain`` equal to a chain).
- :mod:`~dkpos.kinematics.calibration`: :func:`calibrate_dh` (fit DH parameters to observed poses).
- :mod:`~dkpos.kinematics.robots`: the paper's 5-DOF arm (:func:`paper_arm`) and presets
  (:func:`puma560`, :func:`ur5` standard DH; :func:`panda` modified DH).
"""

from dkpos.kinematics.bridge import to_pytorch_kinematics
from dkpos.kinematics.calibration import CalibrationResult, calibrate_dh
from dkpos.kinematics.dh import DH_PARAMETERS, DHChain, DHLink, dh_matrix, dh_split
from dkpos.kinematics.ik import (
    BRANCHES,
    DLSResult,
    IKResult,
    IKSolutions,
    PaperArmGeometry,
    PaperArmIK,
    dls_ik,
    paper_arm_geometry,
    paper_arm_ik,
    paper_arm_ik_position,
    wrap_angle,
)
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
    "dh_split",
    "to_pytorch_kinematics",
    "CalibrationResult",
    "calibrate_dh",
    "BRANCHES",
    "DLSResult",
    "IKResult",
    "IKSolutions",
    "PaperArmGeometry",
    "PaperArmIK",
    "dls_ik",
    "paper_arm_geometry",
    "paper_arm_ik",
    "paper_arm_ik_position",
    "wrap_angle",
    "ArmConfig",
    "PAPER_ARM_HOME",
    "PAPER_TARGET_CENTROID",
    "paper_arm",
    "paper_arm_home",
    "puma560",
    "panda",
    "ur5",
]
