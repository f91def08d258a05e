"""dkpos.kinematics: batched, differentiable DH kinematics (the paper's "Kinematics analysis").

- :mod:`~dkpos.kinematics.dh`: :class:`DHLink`, :class:`DHChain` (forward kinematics, link frames,
  geometric Jacobian; standard and modified DH, revolute and prismatic joints; learnable tables).
- :mod:`~dkpos.kinematics.ik`: the solvers' names. :mod:`~dkpos.kinematics.ik_closed_form`: the paper
  arm's closed form (:func:`paper_arm_ik`, all branches; :func:`paper_arm_ik_position`, one per target
  for the closed loop); :mod:`~dkpos.kinematics.ik_dls`: damped least squares for any chain
  (:func:`dls_ik`); :mod:`~dkpos.kinematics.ik_common`: the shared result :class:`DLSResult`, the
  solver signature :data:`IKSolver`, :func:`wrap_angle`.
- :mod:`~dkpos.kinematics.bridge`: :func:`to_pytorch_kinematics` (a ``pk.SerialChain`` equal to a chain).
- :mod:`~dkpos.kinematics.calibration`: :func:`calibrate_dh` (fit DH parameters to observed poses).
- :mod:`~dkpos.kinematics.robots`: one file per arm and the registry :data:`ROBOTS` of :class:`Robot`
  records (chain, home, limits, IK solver, drawn size; :func:`robot` by name): the paper's 5-DOF arm
  (:func:`paper_arm`, :func:`paper_robot`) and presets (:func:`puma560`, :func:`ur5` standard DH;
  :func:`panda` modified DH).
"""

from dkpos.kinematics.bridge import to_pytorch_kinematics
from dkpos.kinematics.calibration import CalibrationResult, calibrate_dh
from dkpos.kinematics.dh import DH_PARAMETERS, DHChain, DHLink, dh_matrix, dh_split
from dkpos.kinematics.ik import (
    BRANCHES,
    DLSResult,
    IKResult,
    IKSolutions,
    IKSolver,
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
    ROBOTS,
    ArmConfig,
    ClosedFormSolver,
    Robot,
    panda,
    paper_arm,
    paper_arm_home,
    paper_robot,
    puma560,
    robot,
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
    "IKSolver",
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
    "ClosedFormSolver",
    "ROBOTS",
    "Robot",
    "paper_robot",
    "robot",
]
