import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.kinematics import dls_ik, panda, paper_arm, puma560


def _targets(chain, n, seed):
    q = chain.random_configurations(n, torch.Generator().manual_seed(seed))
    return q, chain.forward_kinematics(q)


@pytest.mark.parametrize(
    "factory,n,pose",
    [(paper_arm, 200, False), (paper_arm, 100, True), (puma560, 100, False), (panda, 100, False)],
    ids=["paper-position", "paper-pose", "puma560-position", "panda-position"],
)
def test_dls_converges_on_random_reachable_targets(factory, n, pose):
    chain = factory()
    q_true, T = _targets(chain, n, 11)
    target = T if pose else T[:, :3, 3]
    res = dls_ik(chain, target, generator=torch.Generator().manual_seed(5))
    assert res.converged.double().mean() >= 0.99
    ok = res.converged
    assert res.position_error[ok].max() <= 1e-6
    # the reported errors are the real ones (independent FK check)
    T_res = chain.forward_kinematics(res.q)
    err = (T_res[:, :3, 3] - T[:, :3, 3]).norm(dim=-1)
    torch.testing.assert_close(err, res.position_error, rtol=0, atol=1e-12)
    if pose:
        dR = T_res[:, :3, :3].transpose(-1, -2) @ T[:, :3, :3]
        angle = torch.acos(((dR.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
        assert angle[ok].max() <= 1e-6
    assert bool(chain.within_limits(res.q).all())
    assert bool((res.iterations >= 1).all() | res.converged.all())


def test_dls_deterministic_and_starts_from_q0():
    chain = paper_arm()
    q_true, T = _targets(chain, 20, 3)
    a = dls_ik(chain, T[:, :3, 3], generator=torch.Generator().manual_seed(1))
    b = dls_ik(chain, T[:, :3, 3], generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(a.q, b.q)
    # already at the solution: zero iterations, unchanged
    c = dls_ik(chain, T, q0=q_true)
    assert bool(c.converged.all()) and int(c.iterations.max()) == 0
    torch.testing.assert_close(c.q, q_true)


def test_dls_unreachable_flagged_no_nan():
    chain = paper_arm()
    target = torch.tensor([[3.0, 0.0, 0.5], [0.0, 0.0, 5.0], [0.5, 0.2, 0.4]], dtype=torch.float64)
    res = dls_ik(chain, target, max_iterations=60, restarts=2, generator=torch.Generator().manual_seed(0))
    assert res.converged.tolist() == [False, False, True]
    assert bool(torch.isfinite(res.q).all())
    # the closest reachable point: about |p - J2| - reach away
    j2 = torch.tensor([0.0, 0.0, 0.076], dtype=torch.float64)
    expect = (target[:2] - j2).norm(dim=-1) - 1.0
    torch.testing.assert_close(res.position_error[:2], expect, rtol=0, atol=1e-4)


def test_dls_without_limits_and_float32():
    chain = puma560()
    _, T = _targets(chain, 30, 8)
    res = dls_ik(chain, T[:, :3, 3].float(), joint_limits=False, tolerance=1e-4, generator=torch.Generator())
    assert res.q.dtype == torch.float32
    assert res.converged.double().mean() >= 0.95


def test_dls_bad_input():
    chain = paper_arm()
    p = torch.zeros(2, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="target"):
        dls_ik(chain, torch.zeros(2, 4, dtype=torch.float64))
    with pytest.raises(TypeError, match="target"):
        dls_ik(chain, torch.zeros(2, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="q0"):
        dls_ik(chain, p, torch.zeros(2, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="max_iterations"):
        dls_ik(chain, p, max_iterations=0)
    with pytest.raises(ValueError, match="damping"):
        dls_ik(chain, p, damping=-1.0)
    with pytest.raises(TypeError, match="chain"):
        dls_ik("arm", p)


@settings(max_examples=25, deadline=None)
@given(xyz=st.lists(st.floats(-4.0, 4.0, allow_nan=False), min_size=3, max_size=3))
def test_property_dls_never_nan(xyz):
    chain = paper_arm()
    res = dls_ik(chain, torch.tensor([xyz], dtype=torch.float64), max_iterations=30, restarts=1)
    assert bool(torch.isfinite(res.q).all()) and bool(torch.isfinite(res.position_error).all())
    assert bool(chain.within_limits(res.q).all())
    assert res.position_error.item() >= 0 and not math.isnan(res.orientation_error.item())


def test_a_target_without_position_is_a_per_sample_failure():
    chain = paper_arm()
    q, T = _targets(chain, 3, 4)
    for target in (T[:, :3, 3].clone(), T.clone()):
        target[1].view(-1)[0] = float("nan")
        res = dls_ik(chain, target, generator=torch.Generator().manual_seed(0))
        assert res.converged.tolist() == [True, False, True]
        assert res.position_error[1] == math.inf and res.orientation_error[1] == math.inf
        assert torch.isfinite(res.q).all()
        alone = dls_ik(chain, target[[0, 2]], generator=torch.Generator().manual_seed(0))
        assert alone.converged.all()
    empty = dls_ik(chain, torch.zeros(0, 3, dtype=torch.float64))
    assert empty.q.shape == (0, 5)
