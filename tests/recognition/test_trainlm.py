"""trainlm (Levenberg-Marquardt) against a NumPy re-implementation, and its stopping rules."""

import math

import numpy as np
import pytest
import torch

from dkpos.recognition import BPNet, OutputCoding
from dkpos.recognition.trainlm import LMRules, jacobian, train_lm

from . import lm_reference as ref
from .test_traingdx import _numpy_params, _problem


def test_jacobian_matches_hand_written_backprop():
    x, _ = _problem(12, seed=4)
    net = BPNet(sizes=(7, 5, 4, 3), transfer=("tansig", "logsig", "purelin"), dtype=torch.float64)
    ws, bs = _numpy_params(net)
    out, J = jacobian(net, x)
    assert J.shape == (12 * 3, sum(p.numel() for p in net.parameters()))
    # each entry is a product of <= 4 O(1) factors, through a sum of <= 5 terms per hidden layer: the closed forms
    # (and jacrev) agree to a few ulps whatever the summation order; 1e-12 leaves >100x
    np.testing.assert_allclose(out.numpy(), net(x).detach().numpy(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(J.numpy(), ref.jacobian(ws, bs, net.transfer, x.numpy()), rtol=1e-12, atol=1e-14)
    # the generic path (torch.func.jacrev at given parameter values) agrees with the closed form
    flat = torch.cat([p.detach().flatten() for p in net.parameters()])
    out2, J2 = jacobian(net, x, flat)
    torch.testing.assert_close(J2, J, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(out2, out, rtol=0, atol=1e-14)


def _lm_rtol(conds, P):
    """Relative tolerance, per epoch, between two float64 LM runs that take the same decisions.

    Each epoch solves (J'J + mu I) dx = J'e; a backward-stable P x P solve has a relative forward error up to about
    P * eps * cond(J'J + mu I) (the P covers the LU and the J'J product blocked in another order by another BLAS).
    That error enters X and is carried into every later epoch, so the tolerance after k steps sums the bound over
    the k accepted solves. J here has near-null directions (cond(J) ~1e16+), so cond(J'J + mu I) ~ ||J'J|| / mu
    reaches ~2e8 in 6 epochs. The 1e-13 floor covers the forward passes (a few ulps of perf at identical weights).
    """
    eps = np.finfo(np.float64).eps
    return 1e-13 + P * eps * np.concatenate([[0.0], np.cumsum([c[-1] for c in conds])])


def test_trainlm_matches_numpy_reference_step_for_step():
    x, t = _problem(60)
    # 67 weights for 180 errors: the net cannot interpolate, so every epoch takes a step. After ~8 epochs mu is
    # ~1e-6 on a near-singular J'J and the two implementations' values drift apart by ~1e-5: 6 epochs keep every
    # decision far from its threshold (checked below), so the decisions must agree exactly.
    net = BPNet(sizes=(7, 5, 3, 3), generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ws, bs = _numpy_params(net)
    rec = ref.trainlm(ws, bs, net.transfer, x.numpy(), t.numpy(), epochs=6, cond=True)
    ours_X = []

    def cb(epoch, hist):
        if epoch > 0:
            ours_X.append(torch.cat([p.detach().flatten() for p in net.parameters()]).numpy().copy())

    res = train_lm(net, x, t, rules=LMRules(goal=0.0, epochs=6, min_grad=0.0), callback=cb)
    h = res.history
    assert res.stop_reason == "epochs" and res.epochs == 6
    # mu moves both ways on this problem, so the rejection (mu *= mu_inc) path is exercised
    mus = np.array(rec["mu"])
    assert (np.diff(mus) > 0).any() and (np.diff(mus) < 0).any()
    # decisions, exactly: mu is a product of mu_dec and mu_inc factors taken in the order of the accept/reject
    # decisions, computed by the same Python float multiplications in both, so equal decisions give equal bits
    assert h.accepted == rec["accepted"] == [True] * 6
    assert h.lr == rec["mu"]
    P = ours_X[0].size
    rtol = _lm_rtol(rec["cond"], P)
    # rounding cannot have flipped a decision: every trial's perf is farther from its threshold (the epoch's perf)
    # than the values may drift, the tolerance of the epoch's earlier steps plus that of the trial's own solve
    eps = np.finfo(np.float64).eps
    for k, (trials, conds) in enumerate(zip(rec["trials"], rec["cond"])):
        for p2, c in zip(trials, conds):
            assert abs(p2 - rec["perf"][k]) / rec["perf"][k] > rtol[k] + P * eps * c
    # values, with the tolerance growing with the step count; the weights norm-wise, since they drift fastest along
    # directions the outputs hardly see (small weights there differ by more than their own size times the rtol)
    perf_err = np.abs(np.array(h.perf) - rec["perf"]) / np.array(rec["perf"])
    assert (perf_err <= rtol).all(), (perf_err, rtol)
    X_err = np.linalg.norm(np.stack(ours_X) - rec["X"], axis=1) / np.linalg.norm(rec["X"], axis=1)
    assert (X_err <= rtol[1:]).all(), (X_err, rtol[1:])
    assert all(a >= b for a, b in zip(h.perf, h.perf[1:]))  # every accepted step lowers the MSE


def test_trainlm_fits_a_separable_problem_to_the_goal_quickly():
    g = torch.Generator().manual_seed(0)
    labels = torch.arange(3).repeat(20)
    x = (labels[:, None].double() / 2 + 0.05 * torch.rand(60, 7, generator=g, dtype=torch.float64)).clamp(0, 1)
    t = OutputCoding("paper").encode(labels, dtype=torch.float64)
    net = BPNet(generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    res = train_lm(net, x, t, rules=LMRules(goal=1e-10, epochs=200))
    assert res.stop_reason == "goal" and res.epochs < 100
    assert float((net(x) - t).detach().square().mean()) <= 1e-10


def test_stopping_rules_and_bad_input():
    x, t = _problem(30)
    net = BPNet(generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    res = train_lm(net, x, t, rules=LMRules(goal=0.0, epochs=0))
    assert res.stop_reason == "epochs" and res.epochs == 0 and len(res.history.perf) == 1
    res = train_lm(net, x, t, rules=LMRules(goal=0.0, epochs=50, min_grad=1e3))
    assert res.stop_reason == "min_grad" and res.epochs == 0
    res = train_lm(net, x, t, rules=LMRules(goal=0.0, epochs=50, mu_max=2e-3))
    assert res.stop_reason in ("mu_max", "epochs")
    with pytest.raises(ValueError, match="target"):
        train_lm(net, x, t[:5])
    bad = x.clone()
    bad[0, 0] = math.nan
    with pytest.raises(ValueError, match="x"):
        train_lm(net, bad, t)
    with pytest.raises(ValueError, match="mu"):
        LMRules(mu_dec=2.0)
    with pytest.raises(ValueError, match="epochs"):
        LMRules(epochs=-1)
