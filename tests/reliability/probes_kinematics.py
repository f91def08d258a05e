"""Hostile-input probes of ``dkpos.kinematics``: DH chains, the closed-form and DLS solvers, calibration.

The kinematics rows of section 3 of the reliability probe (``shared/notes/reliability-probe.md``: FK,
Jacobian and ``dh_matrix`` with NaN or inf joints, a target at 1e300 m, an empty batch and one NaN
target among three in ``paper_arm_ik_position``, ``wrap_angle(NaN)``), defect D9 (a chain used under
``torch.inference_mode()`` could not be trained afterwards), and the rest of each fault class over
the public kinematics API. The rule they check is the "NaN policy" section of ``docs/DESIGN.md``:
joint vectors, DH parameters and solver settings refuse NaN or inf; an IK target without a position
is a per-sample failure (``valid``/``converged`` False) that leaves the other rows as they were.
"""

from __future__ import annotations

import math

import torch

from tests.reliability._probe import register

AREA = "kinematics"
NAN, INF = float("nan"), float("inf")
F64 = torch.float64


def _arm():
    from dkpos.kinematics import paper_arm

    return paper_arm()


def _q(b: int = 3, bad: float | None = None):
    q = torch.zeros(b, 5, dtype=F64)
    if bad is not None:
        q[b // 2, 2] = bad
    return q


# ----------------------------------------------------------------------------------- joints: refused


for _bad in (NAN, INF, -INF):
    for _method in ("forward_kinematics", "jacobian", "link_frames", "link_transforms", "within_limits", "clamp"):

        @register(AREA, f"DHChain.{_method} with a {_bad} joint", names="q")
        def _(method=_method, bad=_bad):
            return getattr(_arm(), method)(_q(bad=bad))

    for _arg in ("a", "alpha", "d", "theta"):

        @register(AREA, f"dh_matrix({_arg}={_bad})", names=_arg)
        def _(arg=_arg, bad=_bad):
            from dkpos.kinematics import dh_matrix

            z = torch.zeros(2, dtype=F64)
            kw = {"a": z, "alpha": z, "d": z, "theta": z, arg: torch.tensor([0.0, bad], dtype=F64)}
            return dh_matrix(**kw)

    @register(AREA, f"wrap_angle({_bad})", names="x")
    def _(bad=_bad):
        from dkpos.kinematics import wrap_angle

        return wrap_angle(torch.tensor([0.5, bad]))


@register(AREA, "dh_matrix: a Python float theta", names="theta")
def _():
    from dkpos.kinematics import dh_matrix

    z = torch.zeros(())
    return dh_matrix(z, z, z, 0.3)


@register(AREA, "dh_matrix: float64 alpha among float32", names="alpha")
def _():
    from dkpos.kinematics import dh_matrix

    z = torch.zeros(())
    return dh_matrix(z, z.double(), z, z)


@register(AREA, "dh_matrix: shapes that do not broadcast", names="theta")
def _():
    from dkpos.kinematics import dh_matrix

    z = torch.zeros(3)
    return dh_matrix(z, z, z, torch.zeros(4))


@register(
    AREA, "wrap_angle of finite angles stays in [-pi, pi)", ok=lambda r: bool(((r >= -math.pi) & (r < math.pi)).all())
)
def _():
    from dkpos.kinematics import wrap_angle

    return wrap_angle(torch.tensor([-1e6, -math.pi, 0.0, math.pi, 7.0, 1e6], dtype=F64))


@register(AREA, "DHChain: empty batches through FK, Jacobian, frames", ok=lambda r: r)
def _():
    arm = _arm()
    q = torch.zeros(0, 5, dtype=F64)
    return (
        arm.forward_kinematics(q).shape == (0, 4, 4)
        and arm.jacobian(q).shape == (0, 6, 5)
        and arm.link_frames(q).shape == (0, 6, 4, 4)
    )


# --------------------------------------------------------------------------------------- D9: inference


@register(AREA, "D9: a chain used under inference_mode still trains", ok=lambda r: r)
def _():
    arm = _arm()
    with torch.inference_mode():
        arm.forward_kinematics(torch.zeros(4, 5))
        arm.jacobian(torch.zeros(4, 5))
    q = torch.zeros(4, 5, requires_grad=True)
    arm.forward_kinematics(q).sum().backward()
    arm.jacobian(q).sum().backward()
    return q.grad is not None and bool(torch.isfinite(q.grad).all())


@register(AREA, "D9: the closed-form IK after inference_mode is differentiable", ok=lambda r: r)
def _():
    from dkpos.kinematics import paper_arm_ik_position

    arm = _arm()
    p = torch.tensor([[0.3, 0.1, 0.5]], dtype=F64)
    with torch.inference_mode():
        paper_arm_ik_position(p, chain=arm)
    pg = p.clone().requires_grad_(True)
    paper_arm_ik_position(pg, chain=arm).q.sum().backward()
    return pg.grad is not None and bool(torch.isfinite(pg.grad).all())


# -------------------------------------------------------------------------------- closed-form position IK


def _ik(p, **kw):
    from dkpos.kinematics import paper_arm_ik_position

    return paper_arm_ik_position(p, **kw)


@register(
    AREA,
    "paper_arm_ik_position([[1e300,0,0]]): valid False, finite q and true distance",
    ok=lambda r: (
        not bool(r.valid.any())
        and bool(torch.isfinite(r.q).all())
        and abs(float(r.position_error[0]) / 1e300 - 1) < 1e-9
    ),
)
def _():
    return _ik(torch.tensor([[1e300, 0.0, 0.0]], dtype=F64))


@register(
    AREA,
    "paper_arm_ik_position float32 [[1e30,0,0]]: finite distance",
    ok=lambda r: (
        not bool(r.valid.any()) and bool(torch.isfinite(r.position_error).all()) and bool(torch.isfinite(r.q).all())
    ),
)
def _():
    return _ik(torch.tensor([[1e30, 0.0, 0.0]]))


@register(
    AREA,
    "paper_arm_ik_position(zeros(0,3))",
    ok=lambda r: r.q.shape == (0, 5) and r.valid.shape == (0,) and r.position_error.shape == (0,),
)
def _():
    return _ik(torch.zeros(0, 3, dtype=F64))


def _one_bad_of_three(bad: float):
    good = torch.tensor([[0.3, 0.0, 0.5], [0.3, 0.1, 0.5]], dtype=F64)
    p = torch.tensor([[0.3, 0.0, 0.5], [bad, 0.0, 0.0], [0.3, 0.1, 0.5]], dtype=F64)
    return _ik(p), _ik(good)


for _bad in (NAN, INF):

    @register(AREA, f"paper_arm_ik_position: one {_bad} target among three is a per-sample failure", ok=lambda r: (
        r[0].valid.tolist() == [True, False, True] and torch.equal(r[0].q[[0, 2]], r[1].q)
        and bool(torch.isfinite(r[0].q).all()) and float(r[0].position_error[1]) == math.inf))  # fmt: skip
    def _(bad=_bad):
        return _one_bad_of_three(bad)

    @register(
        AREA,
        f"paper_arm_ik: a {_bad} target among three is not reachable",
        ok=lambda r: not bool(r.reachable[1].any()) and bool(r.reachable[0].any()) and bool(torch.isfinite(r.q).all()),
    )
    def _(bad=_bad):
        from dkpos.kinematics import paper_arm_ik

        p = torch.tensor([[0.3, 0.0, 0.5], [bad, 0.0, 0.0], [0.3, 0.1, 0.5]], dtype=F64)
        return paper_arm_ik(p, 0.0)


@register(AREA, "paper_arm_ik_position: a NaN target keeps q_ref (clamped) and the preferred pitch", ok=lambda r: r)
def _():
    from dkpos.kinematics import paper_arm_home

    q_ref = paper_arm_home()[None].clone()
    q_ref[0, 2] = -10.0  # outside the J3 limit: clamped
    r = _ik(torch.tensor([[NAN, 0.0, 0.0]], dtype=F64), q_ref=q_ref, preferred_pitch=0.2)
    lim = _arm().qlim
    return abs(float(r.q[0, 2]) - float(lim[2, 0])) < 1e-12 and abs(float(r.pitch[0]) - 0.2) < 1e-12


@register(AREA, "paper_arm_ik_position(q_ref with NaN)", names="q_ref")
def _():
    return _ik(torch.zeros(1, 3, dtype=F64), q_ref=torch.full((1, 5), NAN, dtype=F64))


@register(AREA, "paper_arm_ik_position(preferred_pitch=nan)", names="preferred_pitch")
def _():
    return _ik(torch.zeros(1, 3, dtype=F64), preferred_pitch=NAN)


@register(AREA, "paper_arm_ik(pitch=inf)", names="pitch")
def _():
    from dkpos.kinematics import paper_arm_ik

    return paper_arm_ik(torch.zeros(1, 3, dtype=F64), INF)


@register(AREA, "paper_arm_ik_position: q_ref on the meta device", names="q_ref")
def _():
    return _ik(torch.zeros(1, 3, dtype=F64), q_ref=torch.zeros(1, 5, dtype=F64, device="meta"))


@register(AREA, "paper_arm_ik_position(over_the_back='no')", names="over_the_back")
def _():
    return _ik(torch.zeros(1, 3, dtype=F64), over_the_back="no")


@register(AREA, "paper_arm_ik_position: integer targets", names="position")
def _():
    return _ik(torch.zeros(1, 3, dtype=torch.long))


# --------------------------------------------------------------------------------------------------- DLS


def _dls(target, **kw):
    from dkpos.kinematics import dls_ik

    return dls_ik(_arm(), target, generator=torch.Generator().manual_seed(0), **kw)


def _reachable(b: int = 3):
    arm = _arm()
    q = arm.random_configurations(b, torch.Generator().manual_seed(1))
    return arm.forward_kinematics(q)


@register(
    AREA,
    "dls_ik: a NaN position target among three is a per-sample failure",
    ok=lambda r: (
        r.converged.tolist() == [True, False, True]
        and float(r.position_error[1]) == math.inf
        and bool(torch.isfinite(r.q).all())
    ),
)
def _():
    t = _reachable()[:, :3, 3].clone()
    t[1, 0] = NAN
    return _dls(t)


@register(
    AREA,
    "dls_ik: an inf pose target among three is a per-sample failure",
    ok=lambda r: r.converged.tolist() == [True, False, True] and float(r.orientation_error[1]) == math.inf,
)
def _():
    t = _reachable().clone()
    t[1, 0, 0] = INF
    return _dls(t)


@register(AREA, "dls_ik: empty batch", ok=lambda r: r.q.shape == (0, 5) and r.converged.shape == (0,))
def _():
    return _dls(torch.zeros(0, 3, dtype=F64))


@register(AREA, "dls_ik(q0 with NaN)", names="q0")
def _():
    return _dls(_reachable(1)[:, :3, 3], q0=torch.full((1, 5), NAN, dtype=F64))


@register(AREA, "dls_ik(damping=nan)", names="damping")
def _():
    return _dls(_reachable(1)[:, :3, 3], damping=NAN)


@register(AREA, "dls_ik(generator=0)", names="generator")
def _():
    return _dls(_reachable(1)[:, :3, 3], generator=0)


# ----------------------------------------------------------------------------------- calibration, robots


@register(AREA, "calibrate_dh with no observation (N = 0)", names="q")
def _():
    from dkpos.kinematics import calibrate_dh

    return calibrate_dh(_arm(), torch.zeros(0, 5, dtype=F64), torch.zeros(0, 3, dtype=F64))


@register(AREA, "calibrate_dh with a NaN observation", names="observed")
def _():
    from dkpos.kinematics import calibrate_dh

    obs = torch.zeros(4, 3, dtype=F64)
    obs[2, 1] = NAN
    return calibrate_dh(_arm(), torch.zeros(4, 5, dtype=F64), obs)


@register(AREA, "calibrate_dh(orientation_weight=nan)", names="orientation_weight")
def _():
    from dkpos.kinematics import calibrate_dh

    return calibrate_dh(_arm(), torch.zeros(4, 5, dtype=F64), torch.zeros(4, 3, dtype=F64), orientation_weight=NAN)


@register(AREA, "DHLink(a=nan)", names="a")
def _():
    from dkpos.kinematics import DHLink

    return DHLink(a=NAN)


@register(AREA, "DHChain(base with NaN)", names="base")
def _():
    from dkpos.kinematics import DHChain, DHLink

    return DHChain([DHLink(a=0.1)], base=torch.full((4, 4), NAN, dtype=F64))


@register(AREA, "paper_arm_home(config with a NaN home angle)", names="home_deg")
def _():
    from dkpos.kinematics import ArmConfig, paper_arm_home

    cfg = ArmConfig()
    cfg.home_deg = [0.0, NAN, 0.0, 0.0, 0.0]  # changed after construction: the function checks it too
    return paper_arm_home(config=cfg)


@register(AREA, "random_configurations(batch=True)", names="batch")
def _():
    return _arm().random_configurations(True)
