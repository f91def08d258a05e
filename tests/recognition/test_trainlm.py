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
    np.testing.assert_allclose(out.numpy(), net(x).detach().numpy(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(J.numpy(), ref.jacobian(ws, bs, net.transfer, x.numpy()), rtol=1e-12, atol=1e-14)
    # the generic path (torch.func.jacrev at given parameter values) agrees with the closed form
    flat = torch.cat([p.detach().flatten() for p in net.parameters()])
    out2, J2 = jacobian(net, x, flat)
    torch.testing.assert_close(J2, J, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(out2, out, rtol=0, atol=1e-14)


def test_trainlm_matches_numpy_reference_step_for_step():
    x, t = _problem(60)
    # 67 weights for 180 errors: the net cannot interpolate, so every epoch takes a step (after ~8 epochs,
    # mu ~1e-6 on a near-singular J'J,
    # the two implementations' rounding starts to decide borderline accept/reject differently; cond(J'J + mu I)
    # reaches ~1e8, so float64 rounding shows at ~1e-8 relative in the weights)
    net = BPNet(sizes=(7, 5, 3, 3), generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ws, bs = _numpy_params(net)
    rec = ref.trainlm(ws, bs, net.transfer, x.numpy(), t.numpy(), epochs=6)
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
    np.testing.assert_allclose(h.lr, rec["mu"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(h.perf, rec["perf"], rtol=1e-7, atol=0)
    # the weights drift apart fastest along directions the outputs hardly see: compare them while mu >= 1e-4
    np.testing.assert_allclose(np.stack(ours_X)[:4], np.stack(rec["X"])[:4], rtol=1e-7, atol=1e-9)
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
