"""Inverse kinematics: the paper arm's closed form and a batched damped-least-squares solver.

The paper maps the positioning error to joint angles "by inverse kinematics modeling". This module
gathers the solvers' public names; each lives in its own file:

- :mod:`~dkpos.kinematics.ik_closed_form`: the closed form of the 5-DOF arm of
  :func:`~dkpos.kinematics.robots.paper_arm` (:func:`paper_arm_ik`, all four branches;
  :func:`paper_arm_ik_position`, one per target for the closed loop; :class:`PaperArmIK`).
- :mod:`~dkpos.kinematics.ik_dls`: :func:`dls_ik`, Levenberg-Marquardt damped least squares for any
  :class:`~dkpos.kinematics.dh.DHChain`, position or full pose, joint limits, per-sample convergence
  flags and random restarts.
- :mod:`~dkpos.kinematics.ik_common`: the result record :class:`DLSResult`, the solver signature
  :data:`IKSolver` (``ik(chain, target (B,3), q0 (B,n)) -> DLSResult``, what a
  :class:`~dkpos.kinematics.robots.Robot` carries) and :func:`wrap_angle`.
"""

from dkpos.kinematics.ik_closed_form import (
    BRANCHES,
    IKResult,
    IKSolutions,
    PaperArmGeometry,
    PaperArmIK,
    paper_arm_geometry,
    paper_arm_ik,
    paper_arm_ik_position,
)
from dkpos.kinematics.ik_common import DLSResult, IKSolver, wrap_angle
from dkpos.kinematics.ik_dls import dls_ik

__all__ = [
    "IKSolutions",
    "IKResult",
    "IKSolver",
    "PaperArmIK",
    "DLSResult",
    "PaperArmGeometry",
    "paper_arm_geometry",
    "paper_arm_ik",
    "paper_arm_ik_position",
    "dls_ik",
    "wrap_angle",
    "BRANCHES",
]
