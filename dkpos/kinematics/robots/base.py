"""The :class:`Robot` record: one arm's kinematic model, named configurations, IK solver and drawn size."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import Tensor

from dkpos.kinematics.dh import DHChain
from dkpos.kinematics.ik_common import IKSolver

__all__ = ["Robot", "named_configurations"]


@dataclass(frozen=True, eq=False)
class Robot:
    """One arm, everything the pipeline and the simulator need to know about it.

    Attributes:
        name: the registry key (:data:`dkpos.kinematics.ROBOTS`).
        chain: the kinematic model; its ``qlim`` ``(n,2)`` (rad, m for prismatic joints) are the joint
            limits (:attr:`qlim`).
        home: ``(n,)`` the rest configuration (rad), within the limits.
        ik: the position IK solver, ``ik(chain, target (B,3) m, q0 (B,n) rad) -> DLSResult``
            (:data:`~dkpos.kinematics.ik_common.IKSolver`): the paper arm's closed form, or
            :func:`~dkpos.kinematics.ik_dls.dls_ik` for any chain.
        link_radii: capsule radius (m) of each drawn link segment, base to tool: one per segment that
            :func:`dkpos.sim.arm.arm_segments` draws (between consecutive distinct link-frame origins,
            the last ending at the tool point).
        gripper_radius: radius (m) of the sphere drawn at the tool point (the end-effector centre).
        configurations: named joint vectors ``(n,)`` (rad); ``"home"`` is always among them.
    """

    name: str
    chain: DHChain
    home: Tensor
    ik: IKSolver
    link_radii: tuple[float, ...]
    gripper_radius: float
    configurations: Mapping[str, Tensor] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.chain, DHChain):
            raise TypeError(f"chain: expected a DHChain, got {type(self.chain).__name__}")
        if not callable(self.ik):
            raise TypeError(f"ik: expected a callable ik(chain, target, q0), got {type(self.ik).__name__}")
        if "home" in self.configurations:
            raise ValueError("configurations: give the home configuration as `home`, not as configurations['home']")
        named = {"home": self.home, **dict(self.configurations)}
        for key, q in named.items():
            _check_configuration(self.chain, "home" if key == "home" else f"configurations[{key!r}]", q)
        radii = tuple(self.link_radii)
        if not radii or not all(_positive(r) for r in radii):
            raise ValueError(f"link_radii: expected one or more positive radii (m), got {self.link_radii!r}")
        if not _positive(self.gripper_radius):
            raise ValueError(f"gripper_radius: expected a positive radius (m), got {self.gripper_radius!r}")
        object.__setattr__(self, "link_radii", tuple(float(r) for r in radii))
        object.__setattr__(self, "gripper_radius", float(self.gripper_radius))
        object.__setattr__(self, "configurations", named)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.chain.n

    @property
    def qlim(self) -> Tensor:
        """``(n,2)`` joint limits (low, high), rad (m for prismatic joints): the chain's."""
        return self.chain.qlim

    def config(self, name: str) -> Tensor:
        """The named configuration ``(n,)`` (rad), e.g. ``"home"``."""
        try:
            return self.configurations[name]
        except KeyError:
            raise KeyError(f"{self.name}: no configuration {name!r}; known: {sorted(self.configurations)}") from None


def _positive(r: object) -> bool:
    return isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and r > 0


def _check_configuration(chain: DHChain, name: str, q: Tensor) -> None:
    if not isinstance(q, Tensor) or q.shape != (chain.n,) or not q.is_floating_point():
        raise ValueError(f"{name}: expected a floating ({chain.n},) joint vector, got {q!r}")
    if not bool(torch.isfinite(q).all()) or not bool(chain.within_limits(q)):
        raise ValueError(f"{name}: expected finite joints within the limits, got {q.tolist()}")


def named_configurations(**named: tuple[float, ...] | list[float]) -> dict[str, Tensor]:
    """Named joint vectors (rad) as float64 tensors, for :attr:`Robot.configurations`."""
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in named.items()}
