"""Denavit-Hartenberg chains (the paper's "Kinematics analysis", Table 1).

Two conventions, per link:

- standard (distal) DH: ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; joint ``i``
  moves about/along the z axis of frame ``i-1``;
- modified (proximal, Craig) DH: ``A_i = Tx(a_{i-1}) Rx(alpha_{i-1}) Rz(theta_i) Tz(d_i)``
  (the link stores its own ``a``/``alpha``, i.e. those of the preceding
  common normal); joint ``i`` moves about/along the z axis of frame ``i``.

These are exactly roboticstoolbox-python's ``RevoluteDH``/``PrismaticDH`` and
``RevoluteMDH``/``PrismaticMDH``. For a revolute joint ``theta_i = q_i +
offset_i`` (plus the constant ``theta_i`` of the table, normally 0) and ``d_i``
is constant; for a prismatic joint ``d_i = q_i + offset_i`` (plus the constant
``d_i``) and ``theta_i`` is constant.

A :class:`DHChain` composes ``T_world_ee = base @ A_1 @ ... @ A_n @ tool``.
Units: metres and radians (prismatic joint values in metres). The table lives
in float64 buffers (or ``nn.Parameter``\\ s, for calibration); every method
casts it to the dtype and device of its input, so ``chain(q.float())`` returns
float32 and gradients flow back to float64 parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from dkpos._checks import check_finite, check_floating, check_same_device, check_same_dtype, check_shape, check_tensor

__all__ = ["DHLink", "DHChain", "dh_matrix", "DH_PARAMETERS"]

#: Names of the per-link DH parameters, in the order they are stored.
DH_PARAMETERS: tuple[str, ...] = ("a", "alpha", "d", "theta", "offset")


@dataclass(frozen=True)
class DHLink:
    """One row of a DH table.

    Attributes:
        a: link length (m): standard DH, along x_i; modified DH, ``a_{i-1}`` along x_{i-1}.
        alpha: link twist (rad), about the same x axis as ``a``.
        d: link offset (m) along z (constant part for a prismatic joint).
        theta: joint angle constant (rad) about z (constant part for a revolute joint, normally 0).
        offset: joint zero offset: added to ``q`` before it enters ``theta`` (revolute) or ``d`` (prismatic).
        prismatic: ``True`` for a sliding joint, ``False`` (default) for a revolute one.
        qlim: ``(low, high)`` joint limits in rad (m for prismatic); default ``(-pi, pi)`` / ``(-1, 1)``.
        modified: ``True`` for the modified (Craig) convention.
        name: optional joint name (used by the pytorch-kinematics bridge).
    """

    a: float = 0.0
    alpha: float = 0.0
    d: float = 0.0
    theta: float = 0.0
    offset: float = 0.0
    prismatic: bool = False
    qlim: tuple[float, float] | None = None
    modified: bool = False
    name: str | None = None

    def __post_init__(self) -> None:
        for field in DH_PARAMETERS:
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"DHLink.{field}: expected a finite number, got {v!r}")
        if self.qlim is not None:
            lo, hi = self.qlim
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"DHLink.qlim: expected finite (low, high) with low <= high, got {self.qlim!r}")

    @property
    def limits(self) -> tuple[float, float]:
        """The joint limits, with the defaults filled in."""
        if self.qlim is not None:
            return (float(self.qlim[0]), float(self.qlim[1]))
        return (-1.0, 1.0) if self.prismatic else (-math.pi, math.pi)


def dh_matrix(a: Tensor, alpha: Tensor, d: Tensor, theta: Tensor, modified: bool | Tensor = False) -> Tensor:
    """Homogeneous transform ``(...,4,4)`` of DH links, from their full parameters.

    Args:
        a, alpha, d, theta: ``(...)`` broadcastable floating tensors of one dtype and device, finite
            (m, rad, m, rad; ``ValueError`` naming the argument for NaN or inf); ``theta`` and ``d``
            already include the joint value.
        modified: ``False`` for standard DH ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, ``True`` for modified
            DH ``Tx(a) Rx(alpha) Rz(theta) Tz(d)``, or a bool tensor broadcastable to the others to choose
            per element.

    Returns:
        ``(...,4,4)`` with the broadcast leading shape. Differentiable in every argument.
    """
    args = {"a": a, "alpha": alpha, "d": d, "theta": theta}
    for name, v in args.items():
        check_tensor(name, v)
        check_floating(name, v)
        check_finite(name, v)
    check_same_dtype("a", a, alpha=alpha, d=d, theta=theta)
    check_same_device("a", a, alpha=alpha, d=d, theta=theta)
    if not isinstance(modified, bool):
        check_tensor("modified", modified)
        if modified.dtype != torch.bool:
            raise TypeError(f"modified: expected a bool or a bool tensor, got {modified.dtype}")
    try:
        torch.broadcast_shapes(a.shape, alpha.shape, d.shape, theta.shape)
    except RuntimeError:
        shapes = ", ".join(f"{k} {tuple(v.shape)}" for k, v in args.items())
        raise ValueError(f"a, alpha, d, theta: expected broadcastable shapes, got {shapes}") from None
    return _dh_matrix(a, alpha, d, theta, modified)


def _dh_matrix(a: Tensor, alpha: Tensor, d: Tensor, theta: Tensor, modified: bool | Tensor) -> Tensor:
    """:func:`dh_matrix` without the input checks (the chain's own, already valid, tensors)."""
    a, alpha, d, theta = torch.broadcast_tensors(a, alpha, d, theta)
    ct, st = torch.cos(theta), torch.sin(theta)
    ca, sa = torch.cos(alpha), torch.sin(alpha)
    zero = torch.zeros_like(ct)
    one = torch.ones_like(ct)
    std = None
    mdh = None
    if not (isinstance(modified, bool) and modified):
        std = torch.stack(
            [ct, -st * ca, st * sa, a * ct, st, ct * ca, -ct * sa, a * st, zero, sa, ca, d, zero, zero, zero, one],
            dim=-1,
        )
    if not (isinstance(modified, bool) and not modified):
        mdh = torch.stack(
            [ct, -st, zero, a, st * ca, ct * ca, -sa, -sa * d, st * sa, ct * sa, ca, ca * d, zero, zero, zero, one],
            dim=-1,
        )
    if std is None:
        out = mdh
    elif mdh is None:
        out = std
    else:
        out = torch.where(torch.as_tensor(modified, device=ct.device)[..., None], mdh, std)
    return out.reshape(*out.shape[:-1], 4, 4)


def _as_transform(name: str, T: Tensor | None) -> Tensor:
    if T is None:
        return torch.eye(4, dtype=torch.float64)
    T = torch.as_tensor(T)
    check_shape(name, T, [4, 4])
    check_floating(name, T)
    if not bool(torch.isfinite(T).all()):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype)
    if not torch.allclose(T[3].cpu(), bottom):
        raise ValueError(f"{name}: expected a homogeneous transform with last row [0,0,0,1], got {T[3].tolist()}")
    return T.detach().to(torch.float64).clone()


class DHChain(nn.Module):
    """A serial chain of DH links, batched and differentiable.

    Args:
        links: the DH table, one :class:`DHLink` per joint (conventions may be mixed).
        base: ``(4,4)`` transform ``T_world_base`` applied before link 1 (default identity).
        tool: ``(4,4)`` transform ``T_n_tool`` applied after link n (default identity).
        learnable: if ``True``, the DH parameters ``a, alpha, d, theta, offset`` (each ``(n,)``) are
            ``nn.Parameter``\\ s; otherwise buffers. See :meth:`requires_grad_dh`.
        name: a label for reports.

    Attributes (tensors, float64 unless moved):
        a, alpha, d, theta, offset: ``(n,)`` DH parameters.
        prismatic, modified: ``(n,)`` bool.
        qlim: ``(n,2)`` joint limits (rad, or m for prismatic).
        base, tool: ``(4,4)``.
        links: the nominal table as given (after calibration the current values are in the tensors
            above; :meth:`dh_table` returns them).

    Speed: FK and the link frames run batch-last (``(3,4,N)``): per link, the joint rotation mixes
    two columns element-wise and the link's constant part is one small GEMM; the constants are
    memoised (:meth:`cached`), and without autograd the buffers are reused in place.
    """

    def __init__(
        self,
        links: Sequence[DHLink],
        base: Tensor | None = None,
        tool: Tensor | None = None,
        learnable: bool = False,
        name: str = "dh_chain",
    ) -> None:
        super().__init__()
        links = list(links)
        if not links:
            raise ValueError("links: expected at least one DHLink, got none")
        for i, link in enumerate(links):
            if not isinstance(link, DHLink):
                raise TypeError(f"links[{i}]: expected a DHLink, got {type(link).__name__}")
        self.name = name
        self.links = tuple(links)
        self.joint_names = tuple(link.name or f"joint{i + 1}" for i, link in enumerate(links))
        for field in DH_PARAMETERS:
            value = torch.tensor([float(getattr(link, field)) for link in links], dtype=torch.float64)
            if learnable:
                setattr(self, field, nn.Parameter(value))
            else:
                self.register_buffer(field, value)
        self.register_buffer("prismatic", torch.tensor([link.prismatic for link in links], dtype=torch.bool))
        self.register_buffer("modified", torch.tensor([link.modified for link in links], dtype=torch.bool))
        self.register_buffer("qlim", torch.tensor([link.limits for link in links], dtype=torch.float64))
        self.register_buffer("base", _as_transform("base", base))
        self.register_buffer("tool", _as_transform("tool", tool))
        self._prismatic_list = tuple(bool(link.prismatic) for link in links)
        self._any_prismatic = any(link.prismatic for link in links)
        self._any_revolute = not all(link.prismatic for link in links)
        self._cache: dict = {}
        mods = {link.modified for link in links}
        self._modified: bool | None = mods.pop() if len(mods) == 1 else None  # None: mixed

    # ------------------------------------------------------------------ table

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.links)

    @property
    def convention(self) -> str:
        """``"standard"``, ``"modified"`` or ``"mixed"``."""
        return {False: "standard", True: "modified", None: "mixed"}[self._modified]

    def requires_grad_dh(self, requires_grad: bool = True, names: Sequence[str] = DH_PARAMETERS) -> DHChain:
        """Make the DH parameters ``names`` learnable (``nn.Parameter``) or fixed; returns ``self``.

        Buffers become parameters (with ``requires_grad``) the first time; afterwards only the flag
        changes. Use it for calibration: ``chain.requires_grad_dh(names=("a", "d", "offset"))``.
        """
        for field in names:
            if field not in DH_PARAMETERS:
                raise ValueError(f"names: expected a subset of {DH_PARAMETERS}, got {field!r}")
        for field in names:
            value = getattr(self, field)
            if not isinstance(value, nn.Parameter):
                del self._buffers[field]
                setattr(self, field, nn.Parameter(value.detach().clone(), requires_grad=requires_grad))
            else:
                value.requires_grad_(requires_grad)
        return self

    def dh_table(self) -> dict[str, Tensor]:
        """The DH parameters as a dict of detached ``(n,)`` tensors."""
        return {field: getattr(self, field).detach().clone() for field in DH_PARAMETERS}

    def _params(self, like: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        kw = {"dtype": like.dtype, "device": like.device}
        return tuple(getattr(self, f).to(**kw) for f in DH_PARAMETERS)  # type: ignore[return-value]

    def _check_q(self, q: Tensor) -> Tensor:
        check_shape("q", q, ["...", self.n], expected=f"(...,{self.n})")
        check_floating("q", q)
        # a joint vector is a state, not a sample that may be missing: NaN or inf is refused
        check_finite("q", q)
        return q

    # ---------------------------------------------------------- kinematics

    def link_transforms(self, q: Tensor) -> Tensor:
        """The individual link transforms ``A_i`` ``(...,n,4,4)`` for finite joints ``q`` ``(...,n)``."""
        self._check_q(q)
        a, alpha, d, theta, offset = self._params(q)
        qv = q + offset
        if self._any_prismatic:
            pr = self.prismatic.to(q.device)
            theta_full = theta + torch.where(pr, torch.zeros_like(qv), qv)
            d_full = d + torch.where(pr, qv, torch.zeros_like(qv))
        else:
            theta_full = theta + qv
            d_full = d.expand_as(qv)
        modified = self.modified.to(q.device) if self._modified is None else self._modified
        return _dh_matrix(a, alpha, d_full, theta_full, modified)

    def _flat_q(self, q: Tensor) -> tuple[Tensor, tuple[int, ...]]:
        lead = tuple(q.shape[:-1])
        return q.reshape(-1, self.n), lead

    def _constants(self, like: Tensor) -> dict:
        """Everything FK needs that does not depend on ``q``, in ``like``'s dtype/device.

        Keys: ``pre, post`` ``(n,4,4)`` (see :func:`dh_split`), ``base, tool`` ``(4,4)``, ``q_shift``
        ``(n,)`` (``theta + offset`` for revolute joints, folded into ``q``), ``fk`` (the merged constant
        ``post_i @ pre_{i+1}`` of each link, ``post_n @ tool`` last, and ``fk_T0 = base @ pre_1``), ``frames``
        (the same for :meth:`link_frames`, unmerged); matrices stored transposed, as the batch-last
        products need them. Computed by :meth:`cached`.
        """
        return self.cached("fk_constants", like, lambda: self._compute_constants(like))

    def cached(self, name: str, like: Tensor | None, compute):
        """Memoise ``compute()`` while no DH parameter needs a gradient.

        The key is the dtype/device of ``like`` and the parameter tensors themselves with their
        version counters: an in-place update (an optimiser step, ``copy_`` under ``no_grad``) or
        ``.to()`` invalidates it. (Writing through ``.data`` bypasses version counters; don't.)
        Values computed under ``torch.inference_mode()`` are inference tensors, which autograd
        cannot save for backward: they are kept in a slot of their own and only served inside
        inference mode, so a chain used once for inference still trains afterwards.
        """
        tensors = [getattr(self, f) for f in DH_PARAMETERS] + [self.base, self.tool]
        needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
        if needs_grad:
            return compute()
        slot = (name, torch.is_inference_mode_enabled())
        key = (None if like is None else (like.dtype, like.device), tuple(t._version for t in tensors))
        hit = self._cache.get(slot)
        if hit is not None and hit[0] == key and all(a is b for a, b in zip(hit[2], tensors)):
            return hit[1]
        value = compute()
        self._cache[slot] = (key, value, tensors)
        return value

    def _compute_constants(self, like: Tensor) -> dict:
        pre, post = dh_split(self, like, fold_joint_angle=True)
        base = self.base.to(dtype=like.dtype, device=like.device)
        tool = self.tool.to(dtype=like.dtype, device=like.device)
        offset = self.offset.to(dtype=like.dtype, device=like.device)
        theta = self.theta.to(dtype=like.dtype, device=like.device)
        rev = (~self.prismatic.to(like.device)).to(like.dtype)
        q_shift = (offset + theta) * rev
        fk = [(post[i] @ pre[i + 1] if i + 1 < self.n else post[i] @ tool).T.contiguous() for i in range(self.n)]
        frames = [(pre[i].T.contiguous(), post[i].T.contiguous()) for i in range(self.n)]
        return {
            "pre": pre,
            "post": post,
            "base": base,
            "tool": tool,
            "q_shift": q_shift,
            "fk_T0": (base @ pre[0])[:3, :, None],
            "fk": fk,
            "frames": frames,
        }

    def link_frames(self, q: Tensor) -> Tensor:
        """Frames of every link ``(...,n+1,4,4)`` in the world frame.

        ``[..., 0, :, :]`` is the base frame (``base``), ``[..., i, :, :]`` the frame after link ``i``
        (``base @ A_1 @ ... @ A_i``). The tool transform is NOT applied.

        Args:
            q: finite joint values ``(...,n)`` (rad, or m for prismatic joints).
        """
        self._check_q(q)
        return self._link_frames(q)

    def _link_frames(self, q: Tensor) -> Tensor:
        """:meth:`link_frames` without the input checks (for solvers whose iterates are valid)."""
        qf, lead = self._flat_q(q)
        c = self._constants(q)
        base = c["base"]
        qt = (qf + c["q_shift"]).T  # (n,N): batch last, so every element-wise op is contiguous
        N = qf.shape[0]
        T = base[:3, :, None].expand(3, 4, N)  # batch last
        out = q.new_empty(N, self.n + 1, 4, 4)
        out[:, :, 3, :3] = 0.0
        out[:, :, 3, 3] = 1.0
        out[:, 0, :3, :] = base[:3]
        cos, sin = torch.cos(qt), torch.sin(qt)
        fast = _inplace_ok(q, c)
        S = q.new_empty(3, 4, N) if fast else None
        for i, (preT, postT) in enumerate(c["frames"]):
            S = _joint(torch.matmul(preT, T), qt[i], cos[i], sin[i], self._prismatic_list[i], S if fast else None)
            T = torch.matmul(postT, S)
            out[:, i + 1, :3, :] = T.permute(2, 0, 1)
        return out.reshape(*lead, self.n + 1, 4, 4)

    def forward_kinematics(self, q: Tensor) -> Tensor:
        """End-effector pose ``T_world_tool`` ``(...,4,4)`` for joints ``q`` ``(...,n)``.

        ``base @ A_1 @ ... @ A_n @ tool``; dtype and device follow ``q``, which must be finite
        (``ValueError`` naming ``q`` otherwise). Each link costs one small GEMM with a constant matrix
        and two fused multiply-adds over the batch (the constant parts of consecutive links are
        merged, see :func:`dh_split`), computed batch-last.
        """
        self._check_q(q)
        return self._forward_kinematics(q)

    def _forward_kinematics(self, q: Tensor) -> Tensor:
        """:meth:`forward_kinematics` without the input checks (for solvers whose iterates are valid)."""
        qf, lead = self._flat_q(q)
        c = self._constants(q)
        qt = (qf + c["q_shift"]).T
        N = qf.shape[0]
        T = c["fk_T0"].expand(3, 4, N)
        cos, sin = torch.cos(qt), torch.sin(qt)
        if _inplace_ok(q, c):  # no autograd: reuse buffers, write in place
            S = q.new_empty(3, 4, N)
            bufs = (q.new_empty(3, 4, N), q.new_empty(3, 4, N))
            for i, MT in enumerate(c["fk"]):
                _joint(T, qt[i], cos[i], sin[i], self._prismatic_list[i], S)
                T = torch.matmul(MT, S, out=bufs[i % 2])
        else:
            for i, MT in enumerate(c["fk"]):
                T = torch.matmul(MT, _joint(T, qt[i], cos[i], sin[i], self._prismatic_list[i], None))
        out = q.new_empty(qf.shape[0], 4, 4)
        out[:, :3, :] = T.permute(2, 0, 1)
        out[:, 3, :3] = 0.0
        out[:, 3, 3] = 1.0
        return out.reshape(*lead, 4, 4)

    def forward(self, q: Tensor) -> Tensor:
        """Same as :meth:`forward_kinematics`."""
        return self.forward_kinematics(q)

    def jacobian(self, q: Tensor) -> Tensor:
        """Geometric Jacobian ``(...,6,n)`` at the tool point, in the world (base-transformed) frame.

        Rows ``[v; w]``: linear velocity of the tool origin (m/s) and angular velocity (rad/s)
        per unit joint rate, so ``[v; w] = J @ qdot``. Revolute joint ``i`` with axis ``z`` through
        ``o``: ``[z x (p - o); z]``; prismatic: ``[z; 0]``. For standard DH the axis of joint ``i`` is
        z of frame ``i-1``, for modified DH z of frame ``i``. ``q`` ``(...,n)`` must be finite.
        """
        self._check_q(q)
        return self._jacobian(q)

    def _jacobian(self, q: Tensor) -> Tensor:
        """:meth:`jacobian` without the input checks."""
        frames = self._link_frames(q)
        p = (frames[..., -1, :, :] @ self.tool.to(dtype=q.dtype, device=q.device))[..., :3, 3]
        if self._modified is None:
            sel = self.modified.to(q.device)[:, None, None]
            axes_frames = torch.where(sel, frames[..., 1:, :, :], frames[..., :-1, :, :])
        elif self._modified:
            axes_frames = frames[..., 1:, :, :]
        else:
            axes_frames = frames[..., :-1, :, :]
        z = axes_frames[..., :3, 2]  # (...,n,3)
        o = axes_frames[..., :3, 3]
        jv_rev = torch.linalg.cross(z, p[..., None, :] - o)
        if self._any_prismatic:
            pr = self.prismatic.to(q.device)[:, None]
            jv = torch.where(pr, z, jv_rev)
            jw = torch.where(pr, torch.zeros_like(z), z)
        else:
            jv, jw = jv_rev, z
        return torch.cat([jv, jw], dim=-1).transpose(-1, -2)

    # ------------------------------------------------------------- helpers

    def within_limits(self, q: Tensor, tol: float = 1e-9) -> Tensor:
        """``(...)`` bool: every joint of ``q`` ``(...,n)`` within ``qlim`` (to ``tol``)."""
        self._check_q(q)
        lim = self.qlim.to(dtype=q.dtype, device=q.device)
        return ((q >= lim[:, 0] - tol) & (q <= lim[:, 1] + tol)).all(dim=-1)

    def clamp(self, q: Tensor) -> Tensor:
        """``q`` ``(...,n)`` clamped into ``qlim``."""
        self._check_q(q)
        lim = self.qlim.to(dtype=q.dtype, device=q.device)
        return torch.minimum(torch.maximum(q, lim[:, 0]), lim[:, 1])

    def random_configurations(self, batch: int, generator: torch.Generator | None = None, dtype=None) -> Tensor:
        """``(batch,n)`` joint values drawn uniformly within ``qlim`` (float64 by default)."""
        if isinstance(batch, bool) or not isinstance(batch, int) or batch < 0:
            raise ValueError(f"batch: expected a non-negative int, got {batch!r}")
        lim = self.qlim.detach()
        u = torch.rand(batch, self.n, generator=generator, dtype=torch.float64)
        q = lim[:, 0].cpu() + u * (lim[:, 1] - lim[:, 0]).cpu()
        return q.to(dtype=dtype or torch.float64, device=lim.device)

    def extra_repr(self) -> str:
        return f"name={self.name!r}, n={self.n}, convention={self.convention}"


def _inplace_ok(q: Tensor, constants: dict) -> bool:
    """Whether FK may write into reused buffers (nothing needs a gradient)."""
    if not torch.is_grad_enabled():
        return True
    return not (q.requires_grad or constants["fk_T0"].requires_grad or constants["fk"][0].requires_grad)


def _joint(T: Tensor, qv: Tensor, c: Tensor, s: Tensor, prismatic: bool, out: Tensor | None) -> Tensor:
    """``T @ J(qv)`` in batch-last layout: ``T`` ``(3,4,N)`` (rows of the top 3x4 block, batch last).

    Revolute ``J = Rz(qv)`` mixes columns 0 and 1 (``c, s = cos qv, sin qv``); prismatic ``J = Tz(qv)``
    adds ``qv`` times column 2 to column 3. The constant part of the link is then one GEMM,
    ``M^T @ (T J)``, done by the caller. With ``out`` ``(3,4,N)`` the result is written there in
    place (no autograd); otherwise a new tensor is built functionally.
    """
    T0, T1, T2, T3 = T[:, 0], T[:, 1], T[:, 2], T[:, 3]
    if out is None:
        if prismatic:
            return torch.stack([T0, T1, T2, torch.addcmul(T3, T2, qv)], dim=1)
        U0 = torch.addcmul(T0 * c, T1, s)
        U1 = torch.addcmul(T1 * c, T0, s, value=-1.0)
        return torch.stack([U0, U1, T2, T3], dim=1)
    if prismatic:
        out.copy_(T)
        out[:, 3].addcmul_(T2, qv)
        return out
    torch.mul(T0, c, out=out[:, 0])
    out[:, 0].addcmul_(T1, s)
    torch.mul(T1, c, out=out[:, 1])
    out[:, 1].addcmul_(T0, s, value=-1.0)
    out[:, 2:].copy_(T[:, 2:])
    return out


def dh_split(chain: DHChain, like: Tensor, fold_joint_angle: bool = False) -> tuple[Tensor, Tensor]:
    """Split each link of ``chain`` as ``A_i = pre_i @ J_i(q_i) @ post_i`` (constant ``pre``, ``post``).

    ``J_i`` is ``Rz(q_i)`` (revolute) or ``Tz(q_i)`` (prismatic). Standard DH:
    ``pre = Rz(theta0) Tz(d0)``, ``post = Tx(a) Rx(alpha)``; modified DH:
    ``pre = Tx(a) Rx(alpha) Rz(theta0) Tz(d0)``, ``post = I``; ``theta0 = theta + offset, d0 = d``
    for a revolute joint, ``theta0 = theta, d0 = d + offset`` for a prismatic one. With
    ``fold_joint_angle`` the revolute ``theta0`` is left out of ``pre`` (the caller adds it to ``q``).

    Args:
        chain: the chain; its parameters are cast to ``like``'s dtype and device (differentiably).
        like: any tensor giving dtype and device.

    Returns:
        ``pre, post``: ``(n,4,4)`` each.
    """
    a, alpha, d, theta, offset = chain._params(like)
    pr = chain.prismatic.to(like.device)
    md = chain.modified.to(like.device)
    zero = torch.zeros_like(a)
    rev_theta = zero if fold_joint_angle else theta + offset
    theta0 = torch.where(pr, theta, rev_theta)
    d0 = torch.where(pr, d + offset, d)
    a_pre = torch.where(md, a, zero)
    alpha_pre = torch.where(md, alpha, zero)
    pre = _dh_matrix(a_pre, alpha_pre, d0, theta0, True)  # Tx(a) Rx(alpha) Rz(theta0) Tz(d0)
    post = _dh_matrix(torch.where(md, zero, a), torch.where(md, zero, alpha), zero, zero, False)
    return pre, post
