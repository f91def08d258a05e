"""Soft and OT resampling, the Sinkhorn plan and the mixture-likelihood loss."""

from __future__ import annotations

import math
from unittest import mock

import filterpy.monte_carlo.resampling as fpr
import numpy as np
import pytest
import torch
from scipy.optimize import linprog
from scipy.stats import multivariate_normal

from dkpos.tracking import mixture_likelihood_loss, ot_resample, sinkhorn_plan, soft_resample


def _cloud(rng, b, m, d=2, spread=5.0):
    x = torch.from_numpy(rng.normal(size=(b, m, d)) * spread)
    lw = torch.from_numpy(rng.normal(size=(b, m)) * 1.5)
    return x, lw


def test_soft_alpha_one_is_plain_resampling_as_filterpy():
    rng = np.random.default_rng(0)
    x, lw = _cloud(rng, 2, 9)
    u = torch.from_numpy(rng.random(2))
    new_x, new_lw = soft_resample(x, lw, alpha=1.0, method="systematic", u=u)
    w = torch.softmax(lw, dim=-1).numpy()
    for j in range(2):
        with mock.patch.object(fpr, "random", lambda *a, j=j: float(u[j])):
            idx = fpr.systematic_resample(w[j])
        np.testing.assert_allclose(new_x[j].numpy(), x[j].numpy()[idx])
    np.testing.assert_allclose(new_lw.exp().numpy(), np.full((2, 9), 1 / 9), rtol=1e-12)


def test_soft_alpha_zero_keeps_the_weights():
    rng = np.random.default_rng(1)
    x, lw = _cloud(rng, 1, 6)
    u = torch.from_numpy(rng.random((1, 6)))
    new_x, new_lw = soft_resample(x, lw, alpha=0.0, method="stratified", u=u)
    # q uniform: stratified picks each particle once, in order; the weights are the old ones
    np.testing.assert_allclose(new_x.numpy(), x.numpy())
    np.testing.assert_allclose(new_lw.exp().numpy(), torch.softmax(lw, -1).numpy(), rtol=1e-12)


def test_soft_resample_weights_are_w_over_q():
    rng = np.random.default_rng(2)
    x, lw = _cloud(rng, 3, 8)
    a = 0.3
    u = torch.from_numpy(rng.random((3, 8)))
    new_x, new_lw = soft_resample(x, lw, alpha=a, method="multinomial", u=u)
    w = torch.softmax(lw, -1).numpy()
    q = a * w + (1 - a) / 8
    for j in range(3):
        cs = np.cumsum(q[j])
        cs[-1] = 1.0
        idx = np.searchsorted(cs, u[j].numpy())  # filterpy's multinomial rule
        np.testing.assert_allclose(new_x[j].numpy(), x[j].numpy()[idx])
        ref = w[j][idx] / q[j][idx]
        np.testing.assert_allclose(new_lw[j].exp().numpy(), ref / ref.sum(), rtol=1e-10)


def test_soft_resample_is_unbiased_for_the_weighted_mean():
    rng = np.random.default_rng(3)
    x, lw = _cloud(rng, 1, 10)
    n = 20000
    xs, lws = x.expand(n, 10, 2).contiguous(), lw.expand(n, 10).contiguous()
    gen = torch.Generator().manual_seed(0)
    new_x, new_lw = soft_resample(xs, lws, alpha=0.5, method="multinomial", generator=gen)
    # E[sum_j w'_j x'_j] = sum_i w_i x_i for the unnormalised importance weights w/q (self-normalised: bias O(1/M))
    wq = torch.exp(new_lw)
    est = (wq[..., None] * new_x).sum(1).mean(0)
    ref = (torch.softmax(lw, -1)[..., None] * x).sum(1)[0]
    spread = float((x - ref).norm(dim=-1).max())
    assert float((est - ref).norm()) < 0.05 * spread


def test_soft_resample_gradcheck():
    rng = np.random.default_rng(4)
    x, lw = _cloud(rng, 2, 5)
    u = torch.from_numpy(rng.random((2, 5)))
    x.requires_grad_(True)
    lw.requires_grad_(True)

    def f(x, lw):
        nx, nlw = soft_resample(x, lw, alpha=0.5, method="stratified", u=u)
        return (torch.exp(nlw)[..., None] * nx).sum(1), nlw

    assert torch.autograd.gradcheck(f, (x, lw))


def _sinkhorn_numpy(a, b, cost, eps, iters):
    """Plain scaling-form Sinkhorn (Cuturi 2013), an independent reference."""
    k = np.exp(-cost / eps)
    v = np.ones_like(b)
    for _ in range(iters):
        u = a / (k @ v)
        v = b / (k.T @ u)
    return u[:, None] * k * v[None, :]


def test_sinkhorn_plan_matches_scaling_form_and_marginals():
    rng = np.random.default_rng(5)
    x, lw = _cloud(rng, 2, 7, spread=1.0)
    eps, iters = 0.5, 200
    log_p = sinkhorn_plan(x, lw, epsilon=eps, iterations=iters)
    for j in range(2):
        xs = x[j].numpy()
        s = xs.std(axis=0).max()
        c = ((xs[:, None, :] - xs[None, :, :]) ** 2).sum(-1) / s**2
        a = torch.softmax(lw[j], -1).numpy()
        ref = _sinkhorn_numpy(a, np.full(7, 1 / 7), c, eps, iters)
        np.testing.assert_allclose(log_p[j].exp().numpy(), ref, rtol=1e-8, atol=1e-14)
    p = log_p.exp()
    np.testing.assert_allclose(p.sum(1).numpy(), np.full((2, 7), 1 / 7), rtol=1e-12)
    np.testing.assert_allclose(p.sum(2).numpy(), torch.softmax(lw, -1).numpy(), rtol=1e-6)


def test_ot_resample_small_epsilon_approaches_exact_transport():
    # exact OT plan from scipy's LP solver, then its barycentric projection
    rng = np.random.default_rng(6)
    m = 6
    x, lw = _cloud(rng, 1, m, spread=1.0)
    xs = x[0].numpy()
    a = torch.softmax(lw[0], -1).numpy()
    b = np.full(m, 1 / m)
    c = ((xs[:, None, :] - xs[None, :, :]) ** 2).sum(-1)
    a_eq = np.zeros((2 * m, m * m))
    for i in range(m):
        a_eq[i, i * m : (i + 1) * m] = 1.0
        a_eq[m + i, i::m] = 1.0
    lp = linprog(c.ravel(), A_eq=a_eq, b_eq=np.concatenate([a, b]), bounds=(0, None), method="highs")
    plan = lp.x.reshape(m, m)
    ref = m * plan.T @ xs
    new_x, new_lw = ot_resample(x, lw, epsilon=0.005, iterations=3000)
    np.testing.assert_allclose(new_x[0].numpy(), ref, atol=0.05 * xs.std())
    np.testing.assert_allclose(new_lw.exp().numpy(), np.full((1, m), 1 / m))


def test_ot_resample_preserves_mean_and_is_convex():
    rng = np.random.default_rng(7)
    x, lw = _cloud(rng, 4, 20, spread=30.0)
    new_x, _ = ot_resample(x, lw, epsilon=0.5, iterations=100)
    mean = (torch.softmax(lw, -1)[..., None] * x).sum(1)
    np.testing.assert_allclose(new_x.mean(1).numpy(), mean.numpy(), atol=1e-3 * 30)
    lo, hi = x.amin(1, keepdim=True), x.amax(1, keepdim=True)
    assert bool(((new_x >= lo - 1e-9) & (new_x <= hi + 1e-9)).all())
    # large epsilon: every new particle collapses to the weighted mean
    far_x, _ = ot_resample(x, lw, epsilon=1e4, iterations=20)
    np.testing.assert_allclose(far_x.numpy(), mean[:, None, :].expand_as(far_x).numpy(), atol=1e-2 * 30)


def test_ot_resample_gradcheck():
    rng = np.random.default_rng(8)
    x, lw = _cloud(rng, 2, 4, spread=1.0)
    x.requires_grad_(True)
    lw.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, lw: ot_resample(x, lw, epsilon=0.5, iterations=20)[0], (x, lw))


def test_ot_handles_zero_weights_and_single_particle():
    x = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]], dtype=torch.float64)
    lw = torch.tensor([[0.0, -torch.inf, 0.0]], dtype=torch.float64)
    new_x, _ = ot_resample(x, lw, epsilon=0.1, iterations=50)
    assert torch.isfinite(new_x).all()
    one, lw1 = ot_resample(x[:, :1], lw[:, :1])
    np.testing.assert_allclose(one.numpy(), x[:, :1].numpy())
    assert lw1.item() == 0.0


def test_mixture_likelihood_loss_matches_scipy():
    rng = np.random.default_rng(9)
    b, t, m = 2, 3, 5
    x = rng.normal(size=(b, t, m, 4)) * 3
    w = rng.random((b, t, m))
    w /= w.sum(-1, keepdims=True)
    y = rng.normal(size=(b, t, 2)) * 3
    bw = 1.7
    ref = np.zeros((b, t))
    for i in range(b):
        for k in range(t):
            dens = sum(
                w[i, k, j] * multivariate_normal(x[i, k, j, :2], bw**2 * np.eye(2)).pdf(y[i, k]) for j in range(m)
            )
            ref[i, k] = -np.log(dens)
    loss = mixture_likelihood_loss(torch.from_numpy(x), torch.from_numpy(w), torch.from_numpy(y), bandwidth=bw)
    assert loss.item() == pytest.approx(ref.mean(), rel=1e-10)
    valid = torch.tensor([[True, False, True], [False, False, True]])
    loss_v = mixture_likelihood_loss(
        torch.from_numpy(x), torch.from_numpy(np.log(w)), torch.from_numpy(y), bandwidth=bw, valid=valid, log=True
    )
    assert loss_v.item() == pytest.approx(ref[valid.numpy()].mean(), rel=1e-10)
    none = mixture_likelihood_loss(
        torch.from_numpy(x), torch.from_numpy(w), torch.from_numpy(y), valid=torch.zeros(b, t, dtype=torch.bool)
    )
    assert none.item() == 0.0


def test_mixture_likelihood_loss_gradcheck_and_far_target():
    rng = np.random.default_rng(10)
    x = torch.from_numpy(rng.normal(size=(2, 4, 2))).requires_grad_(True)
    w = torch.from_numpy(rng.random((2, 4)) + 0.1).requires_grad_(True)
    y = torch.from_numpy(rng.normal(size=(2, 2))).requires_grad_(True)
    bw = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, w, y, bw: mixture_likelihood_loss(x, w, y, bandwidth=bw), (x, w, y, bw))
    far = mixture_likelihood_loss(x.detach(), w.detach(), y.detach() + 1e5)
    assert math.isfinite(far.item()) and far.item() > 1e8


def test_bad_input():
    x = torch.zeros(2, 3, 2)
    lw = torch.zeros(2, 3)
    with pytest.raises(ValueError, match="alpha"):
        soft_resample(x, lw, alpha=1.5)
    with pytest.raises(ValueError, match="method"):
        soft_resample(x, lw, method="nope")
    with pytest.raises(ValueError, match="log_weights"):
        soft_resample(x, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="particles"):
        ot_resample(torch.zeros(3, 2), lw)
    with pytest.raises(ValueError, match="epsilon"):
        ot_resample(x, lw, epsilon=0.0)
    with pytest.raises(ValueError, match="iterations"):
        sinkhorn_plan(x, lw, iterations=0)
    with pytest.raises(TypeError, match="particles"):
        ot_resample(torch.zeros(2, 3, 2, dtype=torch.int64), lw)
    with pytest.raises(ValueError, match="target"):
        mixture_likelihood_loss(x, lw.exp(), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="bandwidth"):
        mixture_likelihood_loss(x, lw.exp(), torch.zeros(2, 2), bandwidth=-1.0)
    with pytest.raises(TypeError, match="valid"):
        mixture_likelihood_loss(x, lw.exp(), torch.zeros(2, 2), valid=torch.ones(2))


def test_sinkhorn_kernel_path_equals_log_domain_path(monkeypatch):
    import dkpos.tracking.differentiable as dmod

    rng = np.random.default_rng(12)
    x, lw = _cloud(rng, 3, 9, spread=4.0)
    lw[0, :4] = -torch.inf  # zero weights
    x[2, 0] += 1e3  # a far outlier
    fast = sinkhorn_plan(x, lw, epsilon=0.5, iterations=30)
    with monkeypatch.context() as mp:
        mp.setattr(dmod, "_KERNEL_LOG_MIN", -1.0)  # force the log-domain iterations
        slow = sinkhorn_plan(x, lw, epsilon=0.5, iterations=30)
    np.testing.assert_allclose(fast.exp().numpy(), slow.exp().numpy(), rtol=1e-9, atol=1e-15)

    # a tiny epsilon makes kernel entries underflow: the log domain takes over, still finite
    def boom(*args):
        raise AssertionError("the kernel path must not be used when its entries underflow")

    monkeypatch.setattr(dmod, "_sinkhorn_kernel", boom)
    tiny = sinkhorn_plan(x, lw, epsilon=1e-3, iterations=30)
    assert torch.isfinite(tiny).any() and not torch.isnan(tiny).any()
    assert torch.isfinite(ot_resample(x, lw, epsilon=1e-3, iterations=30)[0]).all()
