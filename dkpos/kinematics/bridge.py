"""Bridge to pytorch-kinematics: a ``pk.SerialChain`` built in code from a :class:`DHChain`.

pytorch-kinematics reads URDF/SDF/MJCF, not DH tables. Going through a URDF
string loses precision (its parser works in float32, about 1e-8); building the
frames directly from ``pk.Frame``/``pk.Link``/``pk.Joint`` keeps float64 exact.

Each DH link is split around its joint motion ``J(q)`` (``Rz(q)`` for a
revolute joint, ``Tz(q)`` for a prismatic one), which commutes with the other
rotations and translations about/along the same z axis:

- standard DH: ``A = [Rz(theta0) Tz(d0)] J(q) [Tx(a) Rx(alpha)]``;
- modified DH: ``A = [Tx(a) Rx(alpha) Rz(theta0) Tz(d0)] J(q)``;

with ``theta0 = theta + offset, d0 = d`` (revolute) or ``theta0 = theta,
d0 = d + offset`` (prismatic). The pk joint ``i`` gets the fixed offset
``post_{i-1} @ pre_i`` (``post_0`` = the chain's base), and a fixed end frame
``"tool"`` carries ``post_n @ tool``. :func:`dh_split` returns these pieces;
:class:`DHChain` uses the same split for its fast forward kinematics.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from dkpos.kinematics.dh import DHChain, dh_split

if TYPE_CHECKING:
    import pytorch_kinematics as pk

__all__ = ["to_pytorch_kinematics"]


def to_pytorch_kinematics(
    chain: DHChain, dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu"
) -> pk.SerialChain:
    """Build a ``pytorch_kinematics.SerialChain`` equal to ``chain``.

    Args:
        chain: the DH chain (its current parameter values are copied; no gradient link).
        dtype, device: of the pk chain (float64 by default, so it matches ours to ~1e-16).

    Returns:
        A ``pk.SerialChain`` with joints named ``chain.joint_names`` (same order, same limits), root
        frame ``"base"`` and end frame ``"tool"``; ``pk_chain.forward_kinematics(q).get_matrix()`` equals
        ``chain.forward_kinematics(q)``.
    """
    import pytorch_kinematics as pk

    if not isinstance(chain, DHChain):
        raise TypeError(f"chain: expected a DHChain, got {type(chain).__name__}")
    with torch.no_grad():
        pre, post = dh_split(chain, torch.zeros((), dtype=torch.float64))
        base = chain.base.detach().to(torch.float64).cpu()
        tool = chain.tool.detach().to(torch.float64).cpu()
        pre, post = pre.cpu(), post.cpu()

    def tf(M: Tensor) -> pk.Transform3d:
        return pk.Transform3d(matrix=M.to(dtype)[None], dtype=dtype, device=device)

    root = pk.Frame("base", link=pk.Link("base"), joint=pk.Joint("base_fixed", dtype=dtype, device=device))
    parent = root
    prev_post = base
    for i in range(chain.n):
        kind = "prismatic" if bool(chain.prismatic[i]) else "revolute"
        lo, hi = (float(v) for v in chain.qlim[i])
        joint = pk.Joint(
            chain.joint_names[i],
            offset=tf(prev_post @ pre[i]),
            joint_type=kind,
            axis=(0.0, 0.0, 1.0),
            dtype=dtype,
            device=device,
            limits=(lo, hi),
        )
        frame = pk.Frame(f"link{i + 1}", link=pk.Link(f"link{i + 1}"), joint=joint)
        parent.add_child(frame)
        parent = frame
        prev_post = post[i]
    tool_joint = pk.Joint("tool_fixed", offset=tf(prev_post @ tool), dtype=dtype, device=device)
    end = pk.Frame("tool", link=pk.Link("tool"), joint=tool_joint)
    parent.add_child(end)
    return pk.SerialChain(pk.Chain(root, dtype=dtype, device=device), "tool", dtype=dtype, device=device)
