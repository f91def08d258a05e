import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.kinematics import (
    BRANCHES,
    PAPER_TARGET_CENTROID,
    paper_arm,
    paper_arm_geometry,
    paper_arm_ik,
    paper_arm_ik_position,
    puma560,
    wrap_angle,
)

REACH = 0.45 + 0.40 + 0.15
J2 = torch.tensor([0.0, 0.0, 0.076], dtype=torch.float64)


def _pitch_roll(chain, q):
    """Target pitch/roll of configurations ``q`` from their FK pose (the documented semantics)."""
    T = chain.forward_kinematics(q)
    p, approach = T[:, :3, 3], T[:, :3, 2]
    psi = torch.atan2(p[:, 1], p[:, 0])
    pitch = torch.atan2(approach[:, 2], approach[:, 0] * torch.cos(psi) + approach[:, 1] * torch.sin(psi))
    front = wrap_angle(q[:, 0] - psi).abs() < 1e-6
    roll = torch.where(front, q[:, 4], q[:, 4] - math.pi)
    return T, pitch, roll


def test_closed_form_round_trip_every_branch(tgen):
    chain = paper_arm()
    q = chain.random_configurations(10_000, tgen)
    T, pitch, roll = _pitch_roll(chain, q)
    sol = paper_arm_ik(T[:, :3, 3], pitch, roll)
    assert sol.q.shape == (10_000, 4, 5) and sol.valid.shape == (10_000, 4)
    assert bool(sol.reachable.all())
    assert bool(sol.valid.any(dim=1).all())  # the original configuration is one of the branches
    for k in range(len(BRANCHES)):
        Tk = chain.forward_kinematics(sol.q[:, k])
        assert (Tk[:, :3, 3] - T[:, :3, 3]).norm(dim=-1).max() < 1e-9, BRANCHES[k]
        assert (Tk[:, :3, :3] - T[:, :3, :3]).abs().max() < 1e-9, BRANCHES[k]  # same tool pose
        torch.testing.assert_close(sol.within_limits[:, k], chain.within_limits(sol.q[:, k]))
    # elbow up/down: the elbow (frame 2 origin) of the "up" branch is the higher of each pair
    z_elbow = chain.link_frames(sol.q.reshape(-1, 5))[:, 2, 2, 3].reshape(-1, 4)
    assert bool((z_elbow[:, 0] >= z_elbow[:, 1] - 1e-12).all())
    assert bool((z_elbow[:, 2] >= z_elbow[:, 3] - 1e-12).all())
    # front branches face the target, back branches turn the waist by pi
    psi = torch.atan2(T[:, 1, 3], T[:, 0, 3])
    assert wrap_angle(sol.q[:, 0, 0] - psi).abs().max() < 1e-9
    assert (wrap_angle(sol.q[:, 2, 0] - psi).abs() - math.pi).abs().max() < 1e-9


def test_closed_form_with_base_and_tool(tgen):
    base = torch.eye(4, dtype=torch.float64)
    base[:3, :3] = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    base[:3, 3] = torch.tensor([0.2, -0.1, 0.7])
    tool = torch.eye(4, dtype=torch.float64)
    c, s = math.cos(0.4), math.sin(0.4)
    tool[:2, :2] = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    tool[2, 3] = 0.05
    chain = paper_arm(base=base, tool=tool)
    geo = paper_arm_geometry(chain)
    assert geo.r3 == pytest.approx(0.2) and geo.roll_offset == pytest.approx(0.4)
    q = chain.random_configurations(500, tgen)
    p = chain.forward_kinematics(q)[:, :3, 3]
    for pitch in (0.0, -math.pi / 2, 0.7):
        sol = paper_arm_ik(p, pitch, 0.3, chain=chain)
        for k in range(4):
            ok = sol.reachable[:, k]
            err = (chain.forward_kinematics(sol.q[:, k])[:, :3, 3] - p).norm(dim=-1)
            assert err[ok].max() < 1e-9
    res = paper_arm_ik_position(p, chain=chain)
    assert res.valid.double().mean() > 0.99
    assert res.position_error[res.valid].max() < 1e-9


def test_unreachable_targets_are_flagged_never_nan():
    raw = torch.tensor([[1.0, 0.2, 0.5], [0.3, -1.0, 0.1], [0.0, 0.0, 1.0]])
    direction = torch.nn.functional.normalize(raw, dim=-1)
    far = J2 + direction.double() * torch.tensor([[1.3], [2.0], [5.0]], dtype=torch.float64)
    sol = paper_arm_ik(far, 0.0, 0.0)
    assert not bool(sol.reachable.any()) and not bool(sol.valid.any())
    assert bool(torch.isfinite(sol.q).all())
    res = paper_arm_ik_position(far)
    assert not bool(res.valid.any()) and bool(torch.isfinite(res.q).all())
    assert bool(paper_arm().within_limits(res.q).all())
    fk_err = (paper_arm().forward_kinematics(res.q)[:, :3, 3] - far).norm(dim=-1)
    torch.testing.assert_close(res.position_error, fk_err, rtol=0, atol=1e-12)
    # the closest reachable point: arm stretched towards the target
    dist = (far - J2).norm(dim=-1)
    torch.testing.assert_close(res.position_error, dist - REACH, rtol=0, atol=1e-9)
    # inside the dead zone around J2 (elbow limit +-150 deg)
    near = J2[None] + torch.tensor([[0.01, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    res = paper_arm_ik_position(near)
    assert not bool(res.valid.any()) and bool(torch.isfinite(res.q).all()) and bool((res.position_error > 0).all())


def test_position_only_picks_preferred_pitch_and_nearest_branch(tgen):
    chain = paper_arm()
    q = chain.random_configurations(1000, tgen)
    T, pitch, _ = _pitch_roll(chain, q)
    p = T[:, :3, 3]
    # with the configuration's own pitch preferred and itself as reference, it must come back
    res = paper_arm_ik_position(p, preferred_pitch=pitch, q_ref=q)
    assert bool(res.valid.all())
    assert res.position_error.max() < 1e-9
    torch.testing.assert_close(res.q, q, rtol=0, atol=1e-7)
    torch.testing.assert_close(wrap_angle(res.pitch - pitch), torch.zeros_like(pitch), rtol=0, atol=1e-7)
    # default: horizontal approach where reachable, nearest to home
    res = paper_arm_ik_position(p)
    fk_err = (chain.forward_kinematics(res.q)[:, :3, 3] - p).norm(dim=-1)
    torch.testing.assert_close(res.position_error, fk_err, rtol=0, atol=1e-12)
    assert res.valid.double().mean() > 0.995
    assert res.position_error[res.valid].max() < 1e-9
    assert bool(chain.within_limits(res.q).all())
    sol_pitch0 = paper_arm_ik(p, 0.0)
    has_pitch0 = sol_pitch0.valid.any(dim=1)
    assert res.pitch[has_pitch0].abs().max() < 1e-9  # keeps the preferred pitch whenever it can
    # never over the back when asked
    res_front = paper_arm_ik_position(p, over_the_back=False)
    assert bool((res_front.branch < 2).all())
    assert res_front.position_error[res_front.valid].max() < 1e-9


def test_paper_target_centroid_reachable_comfortably():
    p = torch.tensor([PAPER_TARGET_CENTROID], dtype=torch.float64)
    res = paper_arm_ik_position(p)
    assert bool(res.valid.all()) and res.position_error.item() < 1e-12
    assert res.pitch.abs().item() < 1e-12 and res.branch.item() == 0
    reachable = [bool(paper_arm_ik(p, math.radians(a)).valid.any()) for a in range(-90, 91, 10)]
    assert sum(reachable) >= 12  # a wide range of approach pitches works


def test_closed_form_float32_and_on_axis():
    p = torch.tensor([[0.0, 0.0, 0.9], [0.4, 0.1, 0.3]], dtype=torch.float32)
    sol = paper_arm_ik(p, torch.tensor([0.5, -1.0]), 0.0, azimuth_ref=torch.tensor([0.7, 0.0]))
    assert sol.q.dtype == torch.float32 and bool(torch.isfinite(sol.q).all())
    assert sol.q[0, 0, 0].item() == pytest.approx(0.7)  # free azimuth on the base axis: the reference
    err = (paper_arm().forward_kinematics(sol.q[:, 0])[:, :3, 3] - p).norm(dim=-1)
    assert err.max() < 1e-5


def test_gradcheck_closed_form():
    p = torch.tensor([[0.35, 0.12, 0.55], [0.2, -0.3, 0.4]], dtype=torch.float64, requires_grad=True)
    pitch = torch.tensor([0.2, -0.4], dtype=torch.float64, requires_grad=True)
    roll = torch.tensor([0.1, 0.3], dtype=torch.float64, requires_grad=True)
    assert bool(paper_arm_ik(p, pitch, roll).reachable.all())
    assert torch.autograd.gradcheck(lambda p, a, b: paper_arm_ik(p, a, b).q, (p, pitch, roll))
    assert torch.autograd.gradcheck(lambda p: paper_arm_ik_position(p).q, (p,))


def test_bad_input():
    p = torch.zeros(2, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="position"):
        paper_arm_ik(torch.zeros(2, 2, dtype=torch.float64), 0.0)
    with pytest.raises(TypeError, match="position"):
        paper_arm_ik_position(torch.zeros(2, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="pitch"):
        paper_arm_ik(p, torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="q_ref"):
        paper_arm_ik_position(p, q_ref=torch.zeros(2, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="chain"):
        paper_arm_ik(p, 0.0, chain=puma560())
    with pytest.raises(ValueError, match="pitch_samples"):
        paper_arm_ik_position(p, pitch_samples=-1)
    with pytest.raises(ValueError, match="q_ref"):
        paper_arm_ik_position(p, q_ref=torch.full((2, 5), float("nan"), dtype=torch.float64))
    with pytest.raises(ValueError, match="pitch"):
        paper_arm_ik(p, float("nan"))


def test_a_target_without_position_is_a_per_sample_failure():
    # one NaN (or inf) target among three: its row is flagged, the other two are solved as alone
    good = torch.tensor([[0.3, 0.0, 0.5], [0.3, 0.1, 0.5]], dtype=torch.float64)
    for bad in (float("nan"), float("inf")):
        p = torch.tensor([[0.3, 0.0, 0.5], [bad, 0.0, 0.0], [0.3, 0.1, 0.5]], dtype=torch.float64)
        res = paper_arm_ik_position(p)
        ref = paper_arm_ik_position(good)
        assert res.valid.tolist() == [True, False, True]
        torch.testing.assert_close(res.q[[0, 2]], ref.q)
        torch.testing.assert_close(res.position_error[[0, 2]], ref.position_error)
        assert torch.isfinite(res.q).all() and res.position_error[1] == math.inf
        assert bool(paper_arm().within_limits(res.q).all())
        sol = paper_arm_ik(p, 0.0)
        assert not sol.valid[1].any() and not sol.reachable[1].any() and torch.isfinite(sol.q).all()
        torch.testing.assert_close(sol.q[[0, 2]], paper_arm_ik(good, 0.0).q)
    empty = paper_arm_ik_position(torch.zeros(0, 3, dtype=torch.float64))
    assert empty.q.shape == (0, 5) and empty.valid.shape == (0,)


def test_a_far_target_has_its_finite_distance():
    for dtype, x in ((torch.float64, 1e300), (torch.float32, 1e30)):
        res = paper_arm_ik_position(torch.tensor([[x, 0.0, 0.0]], dtype=dtype))
        assert not res.valid.any() and torch.isfinite(res.q).all()
        assert torch.isfinite(res.position_error).all()
        torch.testing.assert_close(res.position_error, torch.tensor([x], dtype=dtype), rtol=1e-6, atol=0)


@settings(max_examples=60, deadline=None)
@given(
    xyz=st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3),
    pitch=st.floats(-4.0, 4.0, allow_nan=False),
    pref=st.floats(-2.0, 2.0, allow_nan=False),
)
def test_property_any_position_gives_finite_flagged_solutions(xyz, pitch, pref):
    chain = paper_arm()
    p = torch.tensor([xyz], dtype=torch.float64)
    sol = paper_arm_ik(p, pitch, 0.0)
    assert bool(torch.isfinite(sol.q).all())
    for k in range(4):
        err = (chain.forward_kinematics(sol.q[:, k])[:, :3, 3] - p).norm()
        if bool(sol.reachable[0, k]):
            assert err < 1e-8
    res = paper_arm_ik_position(p, preferred_pitch=pref)
    assert bool(torch.isfinite(res.q).all()) and bool(chain.within_limits(res.q).all())
    assert bool(torch.isfinite(res.position_error).all())
    if bool(res.valid[0]):
        assert res.position_error.item() < 1e-8
    else:
        # nothing valid: the point is outside the reachable set of every candidate pitch
        assert not bool(paper_arm_ik(p, res.pitch, 0.0).valid.any())
    np.testing.assert_array_less(-1e-12, res.position_error.numpy())


def test_paper_arm_ik_module_matches_function(tgen):
    from dkpos.kinematics import PaperArmIK

    chain = paper_arm()
    q = chain.random_configurations(50, tgen)
    p = chain.forward_kinematics(q)[:, :3, 3]
    module = PaperArmIK(chain, preferred_pitch=-0.3, over_the_back=False)
    a = module(p, q_ref=q)
    b = paper_arm_ik_position(p, -0.3, q_ref=q, chain=chain, over_the_back=False)
    torch.testing.assert_close(a.q, b.q)
    assert torch.equal(a.valid, b.valid)
    with pytest.raises(ValueError, match="chain"):
        PaperArmIK(puma560())


def test_gradients_finite_on_the_base_axis_and_out_of_reach():
    p = torch.tensor([[0.0, 0.0, 0.9], [3.0, 0.0, 0.5], [0.0, 0.0, 0.076]], dtype=torch.float64, requires_grad=True)
    sol = paper_arm_ik(p, 0.3, 0.0)
    sol.q.sum().backward()
    assert bool(torch.isfinite(p.grad).all())
    p.grad = None
    res = paper_arm_ik_position(p)
    (res.q.sum() + res.position_error.sum()).backward()
    assert bool(torch.isfinite(p.grad).all())
