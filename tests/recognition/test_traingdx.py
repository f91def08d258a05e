import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.recognition import BPNet, OutputCoding, StopRules, TrainGDX, check_stop, train_gdx
from dkpos.recognition.traingdx import BestTracker

from . import gdx_reference as ref


def _problem(n=60, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, 7, generator=g, dtype=torch.float64)
    labels = torch.randint(0, 3, (n,), generator=g)
    t = OutputCoding("paper").encode(labels, dtype=torch.float64)
    return x, t


def _numpy_params(net):
    ws = [layer.weight.detach().numpy().copy() for layer in net.layers]
    bs = [layer.bias.detach().numpy().copy() for layer in net.layers]
    return ws, bs


def _rel_diff(rec, other, key):
    """Per epoch, the norm-wise relative difference between two runs' records of ``key``."""
    a = np.asarray(rec[key], dtype=np.float64)
    a = a.reshape(len(a), -1)
    return np.linalg.norm(np.asarray(other[key]).reshape(a.shape) - a, axis=1) / np.linalg.norm(a, axis=1)


def _rounding_spread(rec, shadows, key):
    """Per epoch, the largest :func:`_rel_diff` so far between ``rec`` and the shadow runs.

    A shadow is the reference run on the same samples in another order: the same trajectory in exact arithmetic,
    with every sum over the samples rounded in another order, as another BLAS kernel or thread count rounds it.
    Their spread is thus a (Monte-Carlo arithmetic) estimate of the trajectory's rounding error: eps times its
    condition number, which stays ~1 while the steps are stable and grows ~30x an epoch once lr (~7 by epoch 134)
    passes the stability limit of the steepest direction, until the rejections bring lr back down.
    """
    return np.maximum.accumulate(np.max([_rel_diff(rec, s, key) for s in shadows], axis=0))


def test_traingdx_matches_numpy_reference_step_for_step():
    x, t = _problem()
    net = BPNet(generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    ws, bs = _numpy_params(net)
    kw = dict(mc=0.8, goal=0.0, epochs=200, min_grad=0.0, lr=0.01)
    rec = ref.traingdx(ws, bs, net.transfer, x.numpy(), t.numpy(), **kw)
    perms = [np.random.default_rng(s).permutation(len(x)) for s in (0, 1)]
    shadows = [ref.traingdx(ws, bs, net.transfer, x.numpy()[p], t.numpy()[p], **kw) for p in perms]
    ours_X = []

    def cb(epoch, hist):
        ours_X.append(torch.cat([p.detach().flatten() for p in net.parameters()]).numpy().copy())

    res = train_gdx(net, x, t, momentum=0.8, rules=StopRules(goal=0.0, epochs=200, min_grad=0.0), callback=cb)
    h = res.history
    assert res.stop_reason == "epochs" and res.epochs == 200
    assert len(h.perf) == len(rec["perf"]) == 201
    # the reference has both accepted and rejected steps, so the rejection path is exercised
    assert any(rec["accepted"]) and not all(rec["accepted"])
    # decisions, exactly: lr is a product of lr_inc and lr_dec factors taken in the order of the decisions, by the
    # same Python float multiplications in both, so equal decisions give equal bits
    assert h.accepted == rec["accepted"] == shadows[0]["accepted"] == shadows[1]["accepted"]
    assert h.lr == rec["lr"]
    # values, each within 100x the rounding spread of the reference (torch's rounding has stayed within 2x of it on
    # every kernel set tried) plus a floor of a few dozen ulps for the epochs where the spread is 0
    eps = np.finfo(np.float64).eps
    for key, ours in (("perf", h.perf), ("grad_norm", h.grad_norm), ("X", ours_X), ("trial_perf", h.trial_perf)):
        rtol = 50 * eps + 100 * _rounding_spread(rec, shadows, key)
        err = _rel_diff(rec, {key: ours}, key)
        assert (err <= rtol).all(), (key, np.flatnonzero(err > rtol)[:5], err.max(), rtol[-1])
    # rounding cannot have flipped a decision: each trial's perf ratio is farther from its thresholds (1.04 to
    # accept, 1 to raise lr) than the perf tolerance of that epoch
    ratio = np.array(rec["trial_perf"]) / np.array(rec["perf"][:-1])
    margin = np.minimum(np.abs(ratio / 1.04 - 1), np.abs(ratio - 1))
    assert (margin > 50 * eps + 100 * _rounding_spread(rec, shadows, "trial_perf")).all()


def test_numpy_backprop_matches_autograd():
    # the reference's hand-written gradient is itself checked against autograd once
    x, t = _problem(20, seed=3)
    net = BPNet(sizes=(7, 5, 4, 3), transfer=("tansig", "logsig", "purelin"), dtype=torch.float64)
    ws, bs = _numpy_params(net)
    perf, gW, gb = ref.perf_and_grad(ws, bs, net.transfer, x.numpy(), t.numpy())
    loss = torch.nn.functional.mse_loss(net(x), t)
    loss.backward()
    # a mean of 60 squares, and gradients summed over 20 samples through 3 layers: each off by a few dozen ulps of
    # the terms it sums, which for entries that cancel to 1e-5 of the largest is ~1e-11 of their own size
    assert math.isclose(perf, loss.item(), rel_tol=1e-12)
    for layer, w, b in zip(net.layers, gW, gb):
        np.testing.assert_allclose(layer.weight.grad.numpy(), w, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(layer.bias.grad.numpy(), b, rtol=1e-10, atol=1e-14)


def test_rejected_step_restores_parameters_and_resets_momentum():
    # a quadratic whose first trial step overshoots: perf2/perf > 1.04 must reject
    p = torch.nn.Parameter(torch.tensor([1.0], dtype=torch.float64))
    opt = TrainGDX([p], lr=5.0, momentum=0.0)

    def closure():
        opt.zero_grad()
        loss = (p**2).sum()
        loss.backward()
        return loss

    opt.step(closure)  # gX = -2, dX = -10 -> p = -9, perf 81 vs 1: rejected
    assert opt.last_accepted is False
    assert p.item() == 1.0
    assert opt.lr == pytest.approx(3.5)
    assert opt.state[p]["dX"].item() == pytest.approx(3.5 * -2.0)
    assert opt.perf == 1.0 and opt.last_trial_perf == 81.0
    opt.param_groups[0]["lr"] = 0.1
    opt.step(closure)  # momentum 0: dX = 0.1 * -2 -> p = 0.8, improving: lr *= 1.05
    assert opt.last_accepted is True
    assert p.item() == pytest.approx(0.8)
    assert opt.lr == pytest.approx(0.105)
    assert opt.perf == pytest.approx(0.64)


def test_accepted_small_increase_keeps_lr():
    # perf2/perf in (1, 1.04]: accepted, lr unchanged
    p = torch.nn.Parameter(torch.tensor([1.0], dtype=torch.float64))
    opt = TrainGDX([p], lr=1.01, momentum=0.0)  # step to -1.02 -> perf 1.0404 (ratio 1.0404 > 1.04 rejects)
    opt2 = TrainGDX([torch.nn.Parameter(torch.tensor([1.0], dtype=torch.float64))], lr=1.005, momentum=0.0)

    def make(o, q):
        def closure():
            o.zero_grad()
            loss = (q**2).sum()
            loss.backward()
            return loss

        return closure

    opt.step(make(opt, p))
    assert opt.last_accepted is False
    q = opt2.param_groups[0]["params"][0]
    opt2.step(make(opt2, q))  # -> -1.01, perf 1.0201: accepted without lr increase
    assert opt2.last_accepted is True
    assert q.item() == pytest.approx(-1.01)
    assert opt2.lr == 1.005


def test_nonfinite_trial_is_rejected():
    p = torch.nn.Parameter(torch.tensor([1.0], dtype=torch.float64))
    opt = TrainGDX([p], lr=0.1)
    calls = []

    def closure():
        opt.zero_grad()
        loss = (p**2).sum() if not calls else (p**2).sum() * float("nan")
        calls.append(1)
        loss.backward()
        return loss

    opt.step(closure)
    assert opt.last_accepted is False and p.item() == 1.0


def test_step_requires_closure_and_validates_hyperparameters():
    p = torch.nn.Parameter(torch.zeros(1))
    with pytest.raises(ValueError, match="closure"):
        TrainGDX([p]).step()
    for kw in ({"lr": 0.0}, {"lr_inc": 0.5}, {"lr_dec": 1.5}, {"momentum": 2.0}, {"max_perf_inc": 0.9}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            TrainGDX([p], **kw)


def test_state_dict_round_trip_continues_identically():
    x, t = _problem(30, seed=5)

    def run(net, opt, n):
        def closure():
            opt.zero_grad()
            loss = torch.nn.functional.mse_loss(net(x), t)
            loss.backward()
            return loss

        for _ in range(n):
            opt.step(closure)

    a = BPNet(generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    b = BPNet(generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    oa = TrainGDX(a.parameters(), momentum=0.8)
    run(a, oa, 10)
    b.load_state_dict(a.state_dict())
    ob = TrainGDX(b.parameters(), momentum=0.8)
    ob.load_state_dict(oa.state_dict())
    run(a, oa, 10)
    run(b, ob, 10)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    assert oa.lr == ob.lr and oa.perf == ob.perf


def test_check_stop_order_and_reasons():
    r = StopRules(goal=1e-3, epochs=10, min_grad=1e-4, max_fail=2)
    assert check_stop(r, 0, 1.0, 1.0) is None
    assert check_stop(r, 10, 1e-4, 0.0, 5) == "goal"  # goal first
    assert check_stop(r, 10, 1.0, 0.0, 5) == "epochs"
    assert check_stop(r, 3, 1.0, 1e-5, 5) == "min_grad"
    assert check_stop(r, 3, 1.0, 1.0, 2) == "max_fail"
    assert check_stop(r, 3, float("nan"), 1.0) == "nonfinite"


def test_goal_and_min_grad_stop_training():
    x, t = _problem(30)
    net = BPNet(generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    res = train_gdx(net, x, t, rules=StopRules(goal=10.0))
    assert res.stop_reason == "goal" and res.epochs == 0
    res = train_gdx(net, x, t, rules=StopRules(goal=0.0, min_grad=1e6))
    assert res.stop_reason == "min_grad" and res.epochs == 0


def test_validation_stop_restores_best_net():
    # validation targets opposite to the training ones: validation perf rises as training proceeds
    x, t = _problem(40, seed=1)
    net = BPNet(generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    xv, tv = x.clone(), 1.0 - t
    seen = {}

    def cb(epoch, hist):
        seen[epoch] = {k: v.clone() for k, v in net.state_dict().items()}

    res = train_gdx(net, x, t, rules=StopRules(goal=0.0, epochs=500, max_fail=3), val=(xv, tv), callback=cb)
    assert res.stop_reason == "max_fail"
    vperf = np.array(res.history.vperf)
    assert res.best_epoch == int(np.argmin(vperf))
    assert res.epochs > res.best_epoch
    for k, v in net.state_dict().items():
        assert torch.equal(v, seen[res.best_epoch][k])


def test_best_tracker_counts_failures_like_matlab():
    m = torch.nn.Linear(1, 1)
    tr = BestTracker()
    assert [tr.update(e, 1.0, v, m) for e, v in enumerate([3.0, 2.0, 2.0, 2.5, 2.6, 1.0])] == [0, 0, 0, 1, 2, 0]
    assert tr.best_epoch == 5


@settings(max_examples=25, deadline=None)
@given(
    lr=st.floats(1e-4, 2.0),
    mc=st.floats(0.0, 0.99),
    seed=st.integers(0, 10_000),
)
def test_perf_never_rises_more_than_max_perf_inc(lr, mc, seed):
    # property: every accepted step keeps perf2/perf <= max_perf_inc; a rejected step leaves perf unchanged
    x, t = _problem(16, seed=seed % 7)
    net = BPNet(sizes=(7, 4, 3), transfer=("logsig", "purelin"), generator=torch.Generator().manual_seed(seed))
    net = net.double()
    res = train_gdx(net, x, t, lr=lr, momentum=mc, rules=StopRules(goal=0.0, epochs=15, min_grad=0.0))
    perf = np.array(res.history.perf)
    ratio = perf[1:] / perf[:-1]
    acc = np.array(res.history.accepted)
    assert np.all(ratio[acc] <= 1.04 + 1e-12)
    assert np.all(ratio[~acc] == 1.0)
