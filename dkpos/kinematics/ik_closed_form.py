"""The paper arm's closed-form inverse kinematics (5 DOF: waist yaw, three parallel pitch joints, wrist roll).

The paper maps the positioning error to joint angles "by inverse kinematics modeling". For the arm of
:func:`~dkpos.kinematics.robots.paper_arm` that is a closed form:

- :func:`paper_arm_ik`: target position plus tool pitch and roll -> all four branches (front/over the
  back x elbow up/down) with validity masks;
- :func:`paper_arm_ik_position`: position only; picks the pitch (the reachable one closest to a
  preferred pitch) and the branch (closest to the current joints), for the closed loop;
- :class:`PaperArmIK`: the latter as an ``nn.Module`` bound to a chain.

Geometry (DH angles ``theta_i = q_i + offset_i``): in the vertical plane of the arm at azimuth
``theta1``, with radial coordinate ``R`` and height ``Z`` above the J2 axis, the wrist point (J4 axis)
is ``(R - r3 cos phi, Z - r3 sin phi)`` for the approach elevation ``phi = theta2 + theta3 + theta4 -
pi/2``; the planar two-link solution gives ``theta2, theta3``. The over-the-back branches use ``theta1
+ pi``, ``R -> -R`` and ``phi -> pi - phi``, and ``theta5 + pi`` so that the full tool pose is the
same. Unreachable targets never give NaN: the elbow cosine is clamped, which yields the reachable
wrist point closest to the asked one (arm stretched towards it, or folded), flagged ``valid = False``.

Where no chain (or no reference joints) is given, the functions use the arm registered with
:func:`set_default_arm`: :mod:`dkpos.kinematics.robots.paper_arm` registers the paper arm and its home
when it is imported (it imports this module for its solver, so this module does not import it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from dkpos._checks import check_finite, check_floating, check_same_device, check_shape
from dkpos.geometry.transforms import invert, transform_points
from dkpos.kinematics.dh import DHChain
from dkpos.kinematics.ik_common import safe_norm, scaled_norm, wrap

__all__ = [
    "BRANCHES",
    "IKResult",
    "IKSolutions",
    "PaperArmGeometry",
    "PaperArmIK",
    "paper_arm_geometry",
    "paper_arm_ik",
    "paper_arm_ik_position",
    "set_default_arm",
]

#: Branch order of :func:`paper_arm_ik`: (over the back?, elbow up?).
BRANCHES: tuple[tuple[str, str], ...] = (("front", "up"), ("front", "down"), ("back", "up"), ("back", "down"))


def _wrap_into_limits(q: Tensor, lim: Tensor) -> tuple[Tensor, Tensor]:
    """Shift each angle of ``q`` ``(...,n)`` by a multiple of 2 pi to the smallest value ``>= low``;
    return it and whether it is ``<= high`` (with a 1e-9 tolerance on both ends)."""
    lo, hi = lim[:, 0], lim[:, 1]
    tol = 1e-9
    shifted = q - 2 * math.pi * torch.floor((q - lo + tol) / (2 * math.pi))
    return shifted, shifted <= hi + tol


@dataclass
class IKSolutions:
    """All branches of the closed form.

    Attributes:
        q: ``(B,K,5)`` joint values (rad), branch order :data:`BRANCHES` (K = 4), wrapped into the
            joint limits where possible; never NaN.
        valid: ``(B,K)`` bool: reachable and within the joint limits.
        reachable: ``(B,K)`` bool: the wrist point is within the arm's reach (ignoring limits).
        within_limits: ``(B,K)`` bool.
    """

    q: Tensor
    valid: Tensor
    reachable: Tensor
    within_limits: Tensor


@dataclass
class IKResult:
    """One solution per target (position-only closed form).

    Attributes:
        q: ``(B,5)`` joint values (rad), always within the joint limits, never NaN.
        valid: ``(B,)`` bool: ``q`` reaches the target exactly (reachable, within limits).
        position_error: ``(B,)`` metres, ``|FK(q) - target|`` (0 up to round-off where valid).
        pitch: ``(B,)`` the tool pitch (approach elevation, rad) of ``q``.
        branch: ``(B,)`` long, index into :data:`BRANCHES`.
    """

    q: Tensor
    valid: Tensor
    position_error: Tensor
    pitch: Tensor
    branch: Tensor


@dataclass(frozen=True)
class PaperArmGeometry:
    """What the closed form needs from a chain of the paper arm's structure (metres, radians)."""

    d1: float
    r1: float
    r2: float
    r3: float
    offsets: tuple[float, float, float, float, float]
    roll_offset: float


def paper_arm_geometry(chain: DHChain, tol: float = 1e-9) -> PaperArmGeometry:
    """Check that ``chain`` has the structure of :func:`paper_arm` and extract its lengths.

    Required (standard DH, all revolute, ``theta`` constants 0): ``alpha = [pi/2, 0, 0, pi/2, 0]``,
    ``a = [0, r1, r2, 0, 0]``, ``d = [d1, 0, 0, 0, r3]``; any joint offsets; any base transform; a tool
    transform of the form ``Rz(gamma) Tz(t)`` (then ``r3 -> r3 + t`` and the roll shifts by ``gamma``).
    Raises ``ValueError`` naming what differs. Memoised on the chain until its parameters change.
    """
    if not isinstance(chain, DHChain):
        raise TypeError(f"chain: expected a DHChain, got {type(chain).__name__}")
    return chain.cached(f"paper_arm_geometry_{tol}", None, lambda: _paper_arm_geometry(chain, tol))


def _paper_arm_geometry(chain: DHChain, tol: float) -> PaperArmGeometry:
    """:func:`paper_arm_geometry` without the memo."""
    if chain.n != 5:
        raise ValueError(f"chain: the closed form needs the paper arm's 5 joints, got {chain.n}")
    if bool(chain.prismatic.any()) or bool(chain.modified.any()):
        raise ValueError("chain: the closed form needs 5 revolute joints in standard DH")
    t = {k: v.detach().double().cpu() for k, v in chain.dh_table().items()}
    h = math.pi / 2
    want = {
        "alpha": [h, 0.0, 0.0, h, 0.0],
        "theta": [0.0] * 5,
    }
    for key, values in want.items():
        if (t[key] - torch.tensor(values, dtype=torch.float64)).abs().max() > tol:
            raise ValueError(f"chain: {key} = {t[key].tolist()} does not have the paper arm's structure {values}")
    a, d = t["a"], t["d"]
    if abs(a[0]) > tol or abs(a[3]) > tol or abs(a[4]) > tol or (d[1:4].abs() > tol).any():
        raise ValueError(
            f"chain: a = {a.tolist()}, d = {d.tolist()} do not have the structure a = [0, r1, r2, 0, 0], "
            "d = [d1, 0, 0, 0, r3]"
        )
    tool = chain.tool.detach().double().cpu()
    R = tool[:3, :3]
    gamma = math.atan2(float(R[1, 0]), float(R[0, 0]))
    c, s = math.cos(gamma), math.sin(gamma)
    Rz = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    if (R - Rz).abs().max() > 1e-9 or tool[:2, 3].abs().max() > 1e-12:
        raise ValueError("chain: the closed form needs a tool transform Rz(gamma) Tz(t) (roll and approach offset)")
    r1, r2 = float(a[1]), float(a[2])
    if r1 <= 0 or r2 <= 0:
        raise ValueError(f"chain: the closed form needs positive arm and forearm lengths, got r1={r1}, r2={r2}")
    return PaperArmGeometry(
        d1=float(d[0]),
        r1=r1,
        r2=r2,
        r3=float(d[4]) + float(tool[2, 3]),
        offsets=tuple(float(v) for v in t["offset"]),  # type: ignore[arg-type]
        roll_offset=gamma,
    )


@dataclass(frozen=True)
class _DefaultArm:
    chain: Callable[[], DHChain]  # builds the chain used where none is given
    home: tuple[float, ...]  # (5,) rad, the reference joints used where no q_ref is given


_DEFAULT_ARM: list[_DefaultArm] = []


def set_default_arm(chain: Callable[[], DHChain], home: tuple[float, ...]) -> None:
    """Register the arm used where no ``chain`` is given (``chain()`` builds a fresh one each time) and
    its reference joints ``home`` (5 values, rad) used where no ``q_ref`` is given."""
    if not callable(chain):
        raise TypeError(f"chain: expected a callable returning a DHChain, got {type(chain).__name__}")
    if len(home) != 5:
        raise ValueError(f"home: expected 5 joint values, got {len(home)}")
    _DEFAULT_ARM[:] = [_DefaultArm(chain=chain, home=tuple(home))]


def _default_arm() -> _DefaultArm:
    if not _DEFAULT_ARM:
        raise RuntimeError("no default arm registered: import dkpos.kinematics, or pass chain and q_ref")
    return _DEFAULT_ARM[0]


def _default_chain(chain: DHChain | None) -> DHChain:
    return _default_arm().chain() if chain is None else chain


def _check_position(position: Tensor) -> tuple[Tensor, Tensor | None]:
    """IK targets ``(B,3)``: a target with a NaN or inf coordinate is a per-sample failure, not an error.

    Returns the targets with those rows replaced by the origin (so the batched solve stays finite) and
    the ``(B,)`` finite mask, or ``None`` when every target is finite.
    """
    check_shape("position", position, ["B", 3], expected="(B,3)")
    check_floating("position", position)
    finite = torch.isfinite(position).all(-1)
    if bool(finite.all()):
        return position, None
    return torch.where(finite[:, None], position, torch.zeros_like(position)), finite


def _as_batch(name: str, x: Tensor | float, like: Tensor) -> Tensor:
    x = torch.as_tensor(x, dtype=like.dtype, device=like.device)
    if x.dim() == 0:
        x = x.expand(like.shape[0])
    check_shape(name, x, [like.shape[0]], expected=f"() or ({like.shape[0]},)")
    check_finite(name, x)
    return x


def _planar(geo: PaperArmGeometry, R: Tensor, Z: Tensor, phi: Tensor, elbow_up: Tensor):
    """Planar solve: radial ``R``, height ``Z`` above J2, approach elevation ``phi`` (broadcast);
    ``elbow_up`` selects the elbow above the line from J2 to the wrist point.

    Returns DH angles ``theta2, theta3, theta4`` and the reachability flag; never NaN.
    """
    rw = R - geo.r3 * torch.cos(phi)
    zw = Z - geo.r3 * torch.sin(phi)
    c3 = (torch.addcmul(zw * zw, rw, rw) - (geo.r1**2 + geo.r2**2)) * (0.5 / (geo.r1 * geo.r2))
    eps = torch.finfo(c3.dtype).eps
    reachable = c3.abs() <= 1 + 64 * eps
    c3c = c3.clamp(-1.0, 1.0)
    s3 = torch.sqrt((1 - c3c * c3c).clamp_min(eps * eps))
    # elbow up = the elbow above the J2-wrist line: theta3 < 0 when the wrist is in front of J2 in
    # this plane (rw >= 0), theta3 > 0 when it is behind
    s3 = torch.where(elbow_up == (rw >= 0), -s3, s3)
    th3 = torch.atan2(s3, c3c)
    # atan2(0, 0) has no gradient: move an exact zero (wrist point on the J2 axis) off the origin
    rw_s = rw + ((rw == 0) & (zw == 0))
    th2 = torch.atan2(zw, rw_s) - torch.atan2(geo.r2 * s3, geo.r1 + geo.r2 * c3c)
    th4 = (phi + math.pi / 2) - th2 - th3
    return th2, th3, th4, reachable


def _azimuth(x: Tensor, y: Tensor, fallback: Tensor) -> tuple[Tensor, Tensor]:
    """``atan2(y, x)``, or ``fallback`` exactly on the base axis (where the azimuth is free); and the
    radius. Finite gradients everywhere (the on-axis point is moved off the origin of atan2/hypot)."""
    on_axis = (x == 0) & (y == 0)
    xs = x + on_axis
    psi = torch.where(on_axis, fallback, torch.atan2(y, xs))
    return psi, torch.hypot(xs, y).masked_fill(on_axis, 0.0)


def _local(chain: DHChain, position: Tensor) -> Tensor:
    """World -> arm base coordinates (skipped when the base transform is the identity)."""

    def inverse():
        base = chain.base.detach()
        if bool((base == torch.eye(4, dtype=base.dtype, device=base.device)).all()):
            return None
        return invert(chain.base.to(dtype=position.dtype, device=position.device))

    base_inv = chain.cached("base_inverse", position, inverse)
    return position if base_inv is None else transform_points(base_inv, position)


def _assemble(geo, th1, th2, th3, th4, th5, lim) -> tuple[Tensor, Tensor]:
    off = torch.tensor(geo.offsets, dtype=th1.dtype, device=th1.device)
    q = torch.stack(torch.broadcast_tensors(th1, th2, th3, th4, th5), dim=-1) - off
    return _wrap_into_limits(q, lim)


def paper_arm_ik(
    position: Tensor,
    pitch: Tensor | float,
    roll: Tensor | float = 0.0,
    chain: DHChain | None = None,
    azimuth_ref: Tensor | float = 0.0,
) -> IKSolutions:
    """All closed-form solutions of the paper arm for a tool position, pitch and roll.

    Args:
        position: ``(B,3)`` target of the tool point (the EEC), metres, in the world frame
            (``chain.base`` is undone first).
        pitch: ``()`` or ``(B,)`` approach elevation above the base's horizontal plane (rad, positive
            up; ``-pi/2`` points straight down).
        roll: ``()`` or ``(B,)`` rotation of the tool about its approach axis (rad); 0 puts the tool x axis
            in the arm's vertical plane, on the upper side. Equal to ``q5`` on the front branches of
            :func:`paper_arm` (``q5 + pi`` over the back), so every branch gives the same tool pose.
        chain: a chain with the paper arm's structure (default :func:`paper_arm`), see
            :func:`paper_arm_geometry`.
        azimuth_ref: ``()`` or ``(B,)`` waist angle to use when the target is on the base axis, where
            the azimuth is free.

    Returns:
        :class:`IKSolutions` with ``K = 4`` branches in :data:`BRANCHES` order. Batched, no loop;
        differentiable where valid. A target with a NaN or infinite coordinate is not reachable
        (``valid = reachable = False`` on its row, finite ``q``); the other rows are unaffected.
    """
    chain = _default_chain(chain)
    position, finite = _check_position(position)
    B = position.shape[0]
    k = _ik_constants(chain, position)
    geo = k["geo"]
    pitch = _batch_arg("pitch", pitch, position)
    roll = _batch_arg("roll", roll, position)
    az_ref = _batch_arg("azimuth_ref", azimuth_ref, position)
    p = _local(chain, position)
    az_ref = az_ref[:, 0].expand(B) if isinstance(az_ref, Tensor) else torch.full_like(p[:, 0], az_ref)
    psi, rxy = _azimuth(p[:, 0], p[:, 1], az_ref)
    back_pi, sign = k["back_pi"], k["sign"]  # (4,): 0/pi and +1/-1 for front/back branches
    R = sign * rxy[:, None]
    phi = back_pi + sign * pitch  # back branches: pi - pitch
    th2, th3, th4, reachable = _planar(geo, R, (p[:, 2] - geo.d1)[:, None], phi, k["up"])
    th1 = psi[:, None] + back_pi
    th5 = (roll - geo.roll_offset) + back_pi
    q = torch.stack(torch.broadcast_tensors(th1, th2, th3, th4, th5), dim=-1) - k["off"]
    q, ok = _wrap_into_limits(q, k["lim"])
    within = ok.all(dim=-1)
    if finite is not None:
        reachable = reachable & finite[:, None]
    return IKSolutions(q=q, valid=reachable & within, reachable=reachable, within_limits=within)


def _ik_constants(chain: DHChain, like: Tensor) -> dict:
    """Per-chain constants of the closed form in ``like``'s dtype/device (memoised on the chain)."""

    def compute() -> dict:
        kw = {"dtype": like.dtype, "device": like.device}
        geo = paper_arm_geometry(chain)
        return {
            "geo": geo,
            "lim": chain.qlim.detach().to(**kw),
            "off": torch.tensor(geo.offsets, **kw),
            "back_pi": torch.tensor([0.0, 0.0, math.pi, math.pi], **kw),
            "sign": torch.tensor([1.0, 1.0, -1.0, -1.0], **kw),
            "up": torch.tensor([True, False, True, False], device=like.device),
            # position-only candidates: (plane, pitch, elbow) grids
            "plane_sign": torch.tensor([1.0, -1.0], **kw),
            "up2": torch.tensor([True, False], device=like.device),
            "back2": torch.tensor([False, True], device=like.device)[None, :, None, None],
            "home": torch.tensor(_default_arm().home, **kw),
        }

    return chain.cached("paper_arm_ik_constants", like, compute)


def _batch_arg(name: str, x: Tensor | float, like: Tensor) -> Tensor | float:
    """A per-target scalar argument: a finite Python number stays one (broadcast for free), a tensor
    ``()`` or ``(B,)`` becomes ``(1|B, 1)``."""
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        if not math.isfinite(x):
            raise ValueError(f"{name}: expected a finite number, got {x!r}")
        return float(x)
    if not isinstance(x, Tensor):
        raise TypeError(f"{name}: expected a float or a tensor, got {type(x).__name__}")
    B = like.shape[0]
    if x.dim() == 0:
        x = x.reshape(1)
    check_shape(name, x, [B], expected=f"() or ({B},)")
    check_finite(name, x)
    return x.to(dtype=like.dtype, device=like.device)[:, None]


def _pitch_interval(geo: PaperArmGeometry, R: Tensor, Z: Tensor, c3_min: float):
    """Centre ``beta`` and half-widths ``[lo, hi]`` of the pitches whose wrist point is reachable.

    With ``(R, Z) = rho (cos beta, sin beta)``, the wrist distance is
    ``D^2 = rho^2 + r3^2 - 2 rho r3 cos(phi - beta)`` and must lie in ``[L^2, U^2]``,
    ``U = r1 + r2``, ``L^2 = r1^2 + r2^2 + 2 r1 r2 c3_min``. Returns also ``feasible``.
    """
    at_origin = (R == 0) & (Z == 0)
    rho = safe_norm(torch.stack(torch.broadcast_tensors(R, Z), dim=-1))
    beta = torch.atan2(Z, R + at_origin)
    U2 = (geo.r1 + geo.r2) ** 2
    L2 = geo.r1**2 + geo.r2**2 + 2 * geo.r1 * geo.r2 * c3_min
    denom = (2 * rho * geo.r3).clamp_min(1e-300)
    cmin = (rho * rho + geo.r3**2 - U2) / denom
    cmax = (rho * rho + geo.r3**2 - L2) / denom
    feasible = (cmin <= 1) & (cmax >= -1) & (cmin <= cmax)
    lo = torch.acos(cmax.clamp(-1.0, 1.0))
    hi = torch.acos(cmin.clamp(-1.0, 1.0))
    return beta, lo, hi, feasible


def paper_arm_ik_position(
    position: Tensor,
    preferred_pitch: Tensor | float = 0.0,
    q_ref: Tensor | None = None,
    chain: DHChain | None = None,
    pitch_samples: int = 72,
    over_the_back: bool = True,
) -> IKResult:
    """Position-only closed form: one joint vector per target, for the closed loop.

    The pitch is free (a 5-DOF arm with a roll joint reaches a point with a one-parameter family of
    approach elevations). Among the candidates -- for each plane (front/back) the reachable pitch
    closest to ``preferred_pitch`` (analytic projection onto the reachable interval), and a grid of
    ``pitch_samples`` pitches as a fall-back when joint limits cut that interval -- times both elbows,
    the valid one (reachable, within limits) with the smallest pitch deviation wins, ties (all four
    branches share the preferred pitch) going to the one nearest ``q_ref`` (wrapped joint distance).
    ``q5`` is kept from ``q_ref`` (the roll does not move the EEC).

    Args:
        position: ``(B,3)`` EEC targets (m), world frame.
        preferred_pitch: ``()`` or ``(B,)`` rad (0: horizontal approach).
        q_ref: ``(B,5)`` current joints; default the home configuration
            :data:`~dkpos.kinematics.robots.PAPER_ARM_HOME`, registered with :func:`set_default_arm`
            (so the front, elbow-up branch wins).
        chain: a chain of the paper arm's structure (default :func:`paper_arm`).
        pitch_samples: size of the fall-back pitch grid (>= 0).
        over_the_back: allow the over-the-back branches (waist turned by pi); ``False`` keeps the arm
            facing the target.

    Returns:
        :class:`IKResult`. Unreachable targets come back with ``valid = False`` and the candidate
        (clamped into the limits) whose EEC is closest to the target; never NaN, never an exception
        for a bad sample. A target with a NaN or infinite coordinate gets ``valid = False``,
        ``q = q_ref`` clamped into the limits, ``position_error = inf`` (no distance to it),
        the preferred pitch and branch 0; the other rows are unaffected. A far target gives its
        true (finite) distance: the norm is computed without overflow.
    """
    chain = _default_chain(chain)
    geo = paper_arm_geometry(chain)
    position, finite = _check_position(position)
    if isinstance(pitch_samples, bool) or not isinstance(pitch_samples, int) or pitch_samples < 0:
        raise ValueError(f"pitch_samples: expected an int >= 0, got {pitch_samples!r}")
    if not isinstance(over_the_back, bool):
        raise TypeError(f"over_the_back: expected a bool, got {type(over_the_back).__name__}")
    B = position.shape[0]
    dtype, device = position.dtype, position.device
    pref = _as_batch("preferred_pitch", preferred_pitch, position)
    k = _ik_constants(chain, position)
    if q_ref is None:
        q_ref = k["home"].expand(B, 5)
    check_shape("q_ref", q_ref, [B, 5], expected=f"({B},5)")
    check_floating("q_ref", q_ref)
    check_same_device("position", position, q_ref=q_ref)
    check_finite("q_ref", q_ref)  # the current joints are a state: unlike a target, NaN is an error
    q_ref = q_ref.to(dtype)
    lim = chain.qlim.to(dtype=dtype, device=device)
    off = k["off"]
    if B == 0:
        z = position.new_zeros(0)
        none = torch.zeros(0, dtype=torch.bool, device=device)
        first = torch.zeros(0, dtype=torch.long, device=device)
        return IKResult(q=position.new_zeros((0, 5)), valid=none, position_error=z, pitch=z.clone(), branch=first)

    p = _local(chain, position)
    psi, rxy = _azimuth(p[:, 0], p[:, 1], q_ref[:, 0] + off[0])
    Z = p[:, 2] - geo.d1
    # elbow cosine bound from the J3 limits (both elbows must fit): |theta3| <= max reachable angle
    lo3, hi3 = (float(v) + geo.offsets[2] for v in chain.qlim[2])
    c3_min = math.cos(min(math.pi, max(abs(lo3), abs(hi3))))

    # Stage 1, candidates: planes (front, back) x {the projected pitch} x elbows (up, down).
    plane_sign = k["plane_sign"]  # (2,)
    R = plane_sign[None, :] * rxy[:, None]  # (B,2)
    pref_plane = torch.stack([pref, math.pi - pref], dim=-1)  # (B,2) preferred pitch in each plane
    beta, lo, hi, feasible = _pitch_interval(geo, R, Z[:, None], c3_min)
    delta = wrap(pref_plane - beta)
    sgn = torch.where(delta >= 0, 1.0, -1.0).to(dtype)
    proj = beta + sgn * torch.minimum(torch.maximum(delta.abs(), lo), hi)
    proj = torch.where(feasible, proj, beta)  # unreachable: stretch towards the target
    ctx = (geo, lim, off, psi, R, Z, p, pref, q_ref, bool(over_the_back), k)
    q_best, valid_best, pitch_best, branch, position_error = _best_candidate(ctx, proj[:, :, None])
    # Stage 2, only where joint limits rejected every stage-1 candidate: add a grid of pitches.
    if pitch_samples > 0 and not bool(valid_best.all()):
        idx = torch.nonzero(~valid_best).flatten()
        grid = torch.arange(pitch_samples, dtype=dtype, device=device) * (2 * math.pi / pitch_samples) - math.pi
        phi = torch.cat([proj[idx, :, None], grid.expand(idx.numel(), 2, pitch_samples)], dim=-1)
        sub = tuple(t[idx] if isinstance(t, Tensor) and t is not lim and t is not off else t for t in ctx)
        q2, v2, p2, b2, e2 = _best_candidate(sub, phi)
        q_best, valid_best, pitch_best, branch, position_error = (
            q_best.index_copy(0, idx, q2),
            valid_best.index_copy(0, idx, v2),
            pitch_best.index_copy(0, idx, p2),
            branch.index_copy(0, idx, b2),
            position_error.index_copy(0, idx, e2),
        )
    if finite is not None:  # targets with no position: the current joints, flagged
        bad = ~finite
        q_best = torch.where(bad[:, None], torch.minimum(torch.maximum(q_ref, lim[:, 0]), lim[:, 1]), q_best)
        valid_best = valid_best & finite
        position_error = torch.where(bad, torch.full_like(position_error, math.inf), position_error)
        pitch_best = torch.where(bad, wrap(pref), pitch_best)
        branch = torch.where(bad, torch.zeros_like(branch), branch)
    return IKResult(q=q_best, valid=valid_best, position_error=position_error, pitch=pitch_best, branch=branch)


def _best_candidate(ctx, phi: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Evaluate pitches ``phi`` ``(B,2,P)`` (per plane) x both elbows; pick one per sample.

    Returns the joints (clamped into the limits), validity, pitch, branch index and the EEC distance
    to the target, by the closed-form planar forward kinematics of the chosen joints (exact for a
    chain that passed :func:`paper_arm_geometry`; distances do not depend on the base transform).
    """
    geo, lim, off, psi, R, Z, p, pref, q_ref, over_the_back, k = ctx
    B, _, P = phi.shape
    dtype = phi.dtype
    phi = phi[:, :, :, None].expand(B, 2, P, 2)  # (B,plane,P,elbow)
    th2, th3, th4, reachable = _planar(geo, R[:, :, None, None], Z[:, None, None, None], phi, k["up2"])
    back = k["back2"]
    th1 = (psi[:, None, None, None] + back.to(dtype) * math.pi).expand_as(th2)
    th5 = (q_ref[:, 4] + off[4])[:, None, None, None].expand_as(th2)
    q, ok = _assemble(geo, th1, th2, th3, th4, th5, lim)  # (B,2,P,2,5)
    allowed = torch.ones_like(back) if over_the_back else ~back
    valid = reachable & ok.all(-1) & allowed
    phys_pitch = torch.where(back, math.pi - phi, phi)
    dev = wrap(phys_pitch - pref[:, None, None, None]).abs()
    # joint distance to q_ref (wrapped), only as a tie-breaker between equally good pitches
    dist = wrap(q - q_ref[:, None, None, None, :]).norm(dim=-1)
    cost_valid = dev + 1e-3 * dist
    # invalid candidates: clamp into the limits and rank by the distance of their EEC to the target
    qc = torch.minimum(torch.maximum(q, lim[:, 0]), lim[:, 1])
    th = qc + off
    c2, c23 = torch.cos(th[..., 1]), torch.cos(th[..., 1] + th[..., 2])
    s2, s23 = torch.sin(th[..., 1]), torch.sin(th[..., 1] + th[..., 2])
    ap = th[..., 1] + th[..., 2] + th[..., 3] - math.pi / 2
    rr = geo.r1 * c2 + geo.r2 * c23 + geo.r3 * torch.cos(ap)
    zz = geo.d1 + geo.r1 * s2 + geo.r2 * s23 + geo.r3 * torch.sin(ap)
    pc = torch.stack([rr * torch.cos(th[..., 0]), rr * torch.sin(th[..., 0]), zz], dim=-1)
    err = safe_norm(pc - p[:, None, None, None, :])
    # any valid candidate (cost < 10) beats all invalid ones; disallowed branches come last
    # (ties among invalid ones, e.g. equally far, again go to the candidate nearest q_ref)
    cost = torch.where(valid, cost_valid, 1e6 + err + 1e-6 * dist + 1e9 * (~allowed).to(dtype))
    n_cand = 2 * P * 2  # sizes spelled out: -1 is ambiguous for an empty batch
    best = cost.reshape(B, n_cand).argmin(dim=1)
    q_best = qc.reshape(B, n_cand, 5).gather(1, best[:, None, None].expand(B, 1, 5))[:, 0]
    valid_best = valid.reshape(B, n_cand).gather(1, best[:, None])[:, 0]
    pitch_best = wrap(phys_pitch.reshape(B, n_cand).gather(1, best[:, None])[:, 0])
    branch = (best // (P * 2)) * 2 + best % 2
    # the chosen candidate's distance again, scaled: squares of a far target's coordinates overflow
    pc_best = pc.reshape(B, n_cand, 3).gather(1, best[:, None, None].expand(B, 1, 3))[:, 0]
    err_best = scaled_norm(pc_best - p)
    return q_best, valid_best, pitch_best, branch, err_best


class PaperArmIK(nn.Module):
    """The closed loop's inverse kinematics as a module: :func:`paper_arm_ik_position` on its chain.

    Args:
        chain: a chain of the paper arm's structure (default :func:`~dkpos.kinematics.robots.paper_arm`).
        preferred_pitch: rad (e.g. ``math.radians(ArmConfig.preferred_pitch_deg)``).
        over_the_back: allow the over-the-back branches.
    """

    def __init__(self, chain: DHChain | None = None, preferred_pitch: float = 0.0, over_the_back: bool = True):
        super().__init__()
        self.chain = _default_chain(chain)
        paper_arm_geometry(self.chain)  # fail early on a chain of another structure
        self.preferred_pitch = float(preferred_pitch)
        self.over_the_back = bool(over_the_back)

    def forward(self, position: Tensor, q_ref: Tensor | None = None) -> IKResult:
        """``position`` ``(B,3)`` EEC targets (m) -> :class:`IKResult`; ``q_ref`` ``(B,5)`` current joints."""
        return paper_arm_ik_position(
            position, self.preferred_pitch, q_ref=q_ref, chain=self.chain, over_the_back=self.over_the_back
        )
