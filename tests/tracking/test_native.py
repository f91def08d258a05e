"""The fused C frame (``dkpos.tracking._native``) against the filter's torch path and filterpy.

The dev install builds the extension (setup.py); these tests fail, rather than skip, when it
is missing, so that a build that silently fell back to torch is noticed.
"""

from __future__ import annotations

from dataclasses import replace

import filterpy.monte_carlo as fmc
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.tracking import ParticleFilterConfig, initial_state, resample_systematic, run_filter
from dkpos.tracking._engines import _Hints, _step_fast, _step_native, native_available
from dkpos.tracking._pf_core import _WEIGHT_CUT, _frame_draws


def _workload(b, t, dtype, seed=0, missing=0.15):
    g = torch.Generator().manual_seed(seed)
    k = torch.arange(t, dtype=torch.float64)
    start = torch.rand(b, 1, 2, generator=g, dtype=torch.float64) * 400 + 100
    vel = (torch.rand(b, 1, 2, generator=g, dtype=torch.float64) - 0.5) * 4
    truth = start + vel * k[None, :, None]
    obs = truth + 1.5 * torch.randn(b, t, 2, generator=g, dtype=torch.float64)
    valid = torch.rand(b, t, generator=g) > missing
    return truth.to(dtype), obs.to(dtype), valid


def test_the_extension_is_built():
    assert native_available(), "dkpos.tracking._native is missing: reinstall with a C compiler (bash setup.sh)"


@pytest.mark.parametrize(
    "cfg",
    [
        ParticleFilterConfig(),
        ParticleFilterConfig(motion_model="position_velocity", velocity_noise_var=0.5),
        ParticleFilterConfig(resampling="stratified", resample_threshold=0.8),
        ParticleFilterConfig(num_particles=37),  # not a multiple of the kernel's 8 lanes
        ParticleFilterConfig(num_particles=1),
    ],
)
def test_float64_native_equals_the_torch_path(cfg):
    # in float64 the two give the same numbers up to round-off, late starts and gaps included
    truth, obs, valid = _workload(24, 30, torch.float64)
    valid[:3, :6] = False  # late starts: those frames run in torch until every sequence is tracked
    obs[5, 9] = float("nan")
    a = run_filter(obs, valid, cfg, torch.Generator().manual_seed(4), native=True)
    b = run_filter(obs, valid, cfg, torch.Generator().manual_seed(4), native=False)
    for name in ("center", "mean", "ess", "weights", "particles", "log_likelihood"):
        np.testing.assert_allclose(getattr(a, name).numpy(), getattr(b, name).numpy(), rtol=1e-9, atol=1e-9)
    for name in ("observed", "tracked", "resampled"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_native_frame_equals_filterpy_systematic_resampling():
    # one frame: the kernel's copies are filterpy's systematic_resample indices for the same uniform
    cfg = ParticleFilterConfig(resample_threshold=1.0)  # every row resamples
    b, m = 64, cfg.num_particles
    g = torch.Generator().manual_seed(0)
    y = torch.rand(b, 2, generator=g, dtype=torch.float64) * 300 + 100
    state = initial_state(cfg, b, y, generator=g)
    eps, u = _frame_draws(cfg, b, g, torch.float64, "cpu")
    h = _Hints.of(torch.tensor(10.0), torch.tensor(1.0), torch.tensor(1.0))
    out = torch.empty(b, 2, m, dtype=torch.float64)
    w = torch.empty(b, m, dtype=torch.float64)
    obs = y + torch.randn(b, 2, generator=g, dtype=torch.float64)
    new = _step_native(state, obs, torch.ones(b, dtype=torch.bool), cfg, h, out, w, torch.empty_like(w), (eps, u))
    pred = state.particles.transpose(1, 2) + np.sqrt(10.0) * eps  # (B,2,M)
    d2 = ((pred - obs[:, :, None]) ** 2).sum(1)
    lw = state.log_weights - d2 / 2
    wts = torch.softmax(lw, dim=-1)
    for j in range(b):
        fmc_u = float(u[j, 0])
        positions = (fmc_u + np.arange(m)) / m
        idx = np.searchsorted(np.cumsum(wts[j].numpy()), positions, side="right")  # filterpy's loop, vectorised
        ours = resample_systematic(wts[j : j + 1], u=u[j : j + 1])[0].numpy()
        np.testing.assert_array_equal(ours, idx)
        np.testing.assert_allclose(new.particles[j].numpy(), pred[j].T[idx].numpy(), rtol=0, atol=1e-9)
    assert bool(new.resampled.all())
    np.testing.assert_allclose(w.numpy(), 1.0 / m)
    # and filterpy itself on one row, with its own draw replaced by ours
    from unittest import mock

    import filterpy.monte_carlo.resampling as fpr

    with mock.patch.object(fpr, "random", lambda *a: float(u[0, 0])):
        np.testing.assert_array_equal(fmc.systematic_resample(wts[0].numpy()), resample_systematic(wts[:1], u=u[:1])[0])


def test_float32_native_frame_agrees_with_the_torch_frame():
    # the same state and draws through both frames: equal up to float32 round-off; a row whose
    # resampling index flips at a tie differs, which must be rare
    cfg = ParticleFilterConfig()
    b = 512
    truth, obs, valid = _workload(b, 12, torch.float32, seed=1, missing=0.0)
    g = torch.Generator().manual_seed(2)
    q, r, qv = torch.tensor(10.0), torch.tensor(1.0), torch.tensor(1.0)
    h = _Hints.of(q, r, qv)
    state = initial_state(cfg, b, obs[:, 0], generator=g)
    for k in range(1, 8):
        state = _step_fast(state, obs[:, k], valid[:, k], cfg, q, r, qv, None, None, h)
    eps, u = _frame_draws(cfg, b, g, torch.float32, "cpu")
    wn, wt = torch.empty(b, 100), torch.empty(b, 100)
    out, lw_out = torch.empty(b, 2, 100), torch.empty(b, 100)
    nat = _step_native(state, obs[:, 8], valid[:, 8], cfg, h, out, wn, lw_out, (eps.clone(), u))
    ref = _step_fast(state, obs[:, 8], valid[:, 8], cfg, q, r, qv, None, wt, h, (eps.clone(), u))
    np.testing.assert_allclose(nat.mean.numpy(), ref.mean.numpy(), atol=2e-3)
    np.testing.assert_allclose(nat.ess.numpy(), ref.ess.numpy(), rtol=1e-4)
    np.testing.assert_allclose(nat.log_likelihood.numpy(), ref.log_likelihood.numpy(), rtol=1e-5, atol=1e-3)
    assert torch.equal(nat.resampled, ref.resampled) and bool(nat.resampled.any())
    same_rows = (nat.particles - ref.particles).abs().amax(dim=(1, 2)) < 1e-3
    assert float(same_rows.float().mean()) > 0.97
    np.testing.assert_allclose(nat.center[same_rows].numpy(), ref.center[same_rows].numpy(), atol=1e-3)
    np.testing.assert_allclose(wn.numpy(), wt.numpy(), atol=1e-6)


def test_float32_whole_runs_agree_statistically():
    # float32 round-off flips an occasional resampling index, after which a sequence follows other
    # draws: the two paths are then different samples of the same filter
    truth, obs, valid = _workload(400, 40, torch.float32, seed=3)
    cfg = ParticleFilterConfig()
    a = run_filter(obs, valid, cfg, torch.Generator().manual_seed(0), native=True)
    b = run_filter(obs, valid, cfg, torch.Generator().manual_seed(0), native=False)
    ea = (a.center - truth).norm(dim=-1).mean()
    eb = (b.center - truth).norm(dim=-1).mean()
    assert abs(float(ea - eb)) < 0.02 * float(eb)
    assert float((a.center - b.center).abs().amax(dim=(1, 2)).lt(1e-2).float().mean()) > 0.5


def test_weight_cut_in_float32():
    # weights below exp(-40) of the heaviest are exactly 0 in both hard paths, never subnormal
    cfg = ParticleFilterConfig(process_noise_var=400.0, resample_threshold=0.0)  # wide clouds, kept weights
    truth, obs, valid = _workload(32, 6, torch.float32, missing=0.0)
    for native in (True, False):
        res = run_filter(obs, valid, cfg, torch.Generator().manual_seed(1), native=native)
        w = res.weights[:, 1:]
        assert bool((w == 0).any())
        tiny = torch.finfo(torch.float32).tiny
        assert not bool(((w > 0) & (w < tiny)).any())
        peak = w.amax(dim=-1, keepdim=True)
        assert bool(((w == 0) | (w >= peak * np.exp(_WEIGHT_CUT) * 0.999)).all())


def test_observation_nobody_explains_counts_as_missing():
    # an observation so far away that every log-likelihood is -inf keeps the prior weights
    truth, obs, valid = _workload(6, 10, torch.float64, missing=0.0)
    obs[2, 5] = 1e200  # squared distance overflows to inf
    for native in (True, False):
        res = run_filter(obs, valid, ParticleFilterConfig(), torch.Generator().manual_seed(0), native=native)
        assert not bool(res.observed[2, 5]) and bool(res.observed[2, 4])
        assert torch.isfinite(res.center).all() and torch.isfinite(res.log_likelihood).all()


def test_native_true_where_it_cannot_apply_is_an_error():
    truth, obs, valid = _workload(2, 5, torch.float64)
    for cfg in (ParticleFilterConfig(gate=3.0), ParticleFilterConfig(resampling="residual")):
        with pytest.raises(RuntimeError, match="native=True"):
            run_filter(obs, valid, cfg, native=True)
    with pytest.raises(RuntimeError, match="native=True"):
        run_filter(obs.requires_grad_(True), valid, ParticleFilterConfig(), native=True)


def test_empty_batch():
    res = run_filter(torch.zeros(0, 5, 2), torch.zeros(0, 5, dtype=torch.bool), ParticleFilterConfig(), native=None)
    assert res.center.shape == (0, 5, 2)


@settings(max_examples=25, deadline=None)
@given(
    b=st.integers(1, 6),
    t=st.integers(2, 8),
    m=st.integers(1, 20),
    model=st.sampled_from(["position", "position_velocity"]),
    resampling=st.sampled_from(["systematic", "stratified"]),
    data=st.data(),
)
def test_native_never_nan(b, t, m, model, resampling, data):
    vals = st.one_of(st.floats(-1e6, 1e6, width=32), st.just(float("nan")))
    obs = torch.tensor(data.draw(st.lists(vals, min_size=b * t * 2, max_size=b * t * 2)), dtype=torch.float32)
    obs = obs.reshape(b, t, 2)
    valid = torch.tensor(data.draw(st.lists(st.booleans(), min_size=b * t, max_size=b * t))).reshape(b, t)
    valid[:, 0] = True  # every sequence tracked from frame 0, so frames 1.. run in C
    obs[:, 0] = torch.nan_to_num(obs[:, 0])
    cfg = ParticleFilterConfig(num_particles=m, motion_model=model, resampling=resampling)
    res = run_filter(obs, valid, cfg, torch.Generator().manual_seed(0), native=True)
    for name in ("center", "mean", "particles", "weights", "ess", "log_likelihood"):
        assert torch.isfinite(getattr(res, name)).all(), name
    np.testing.assert_allclose(res.weights.sum(-1).numpy(), 1.0, rtol=1e-4)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("u0", [0.0, 1e-7, 0.5, 1.0 - 2**-24])
def test_zero_weight_particles_are_never_copied(dtype, u0):
    # leading and trailing zero weights (log-weight -inf), extreme uniforms: the copies come
    # from the positive-weight particles only, as often as resample_systematic says
    cfg = ParticleFilterConfig(num_particles=50, resample_threshold=1.0)
    b, m = 16, cfg.num_particles
    g = torch.Generator().manual_seed(0)
    lw = torch.randn(b, m, generator=g, dtype=dtype)
    lw[:, :7] = -torch.inf
    lw[:, -5:] = -torch.inf
    lw[3, 8:] = -torch.inf  # one positive particle only
    lw = torch.log_softmax(lw, dim=-1)
    ids = torch.arange(m, dtype=dtype).expand(b, m)
    state = initial_state(cfg, b, torch.zeros(b, 2, dtype=dtype), generator=g)
    state = replace(state, particles=torch.stack([ids, ids], dim=-1), log_weights=lw)
    eps = torch.zeros(b, 2, m, dtype=dtype)  # predict = identity: a copy's value is its index
    u = torch.full((b, 1), u0, dtype=dtype)
    h = _Hints.of(torch.tensor(10.0), torch.tensor(1.0), torch.tensor(1.0))
    out, w = torch.empty(b, 2, m, dtype=dtype), torch.empty(b, m, dtype=dtype)
    new = _step_native(
        state,
        torch.zeros(b, 2, dtype=dtype),
        torch.zeros(b, dtype=torch.bool),
        cfg,
        h,
        out,
        w,
        torch.empty_like(w),
        (eps, u),
    )
    idx = new.particles[..., 0].round().long()
    assert bool(torch.isfinite(lw.gather(1, idx)).all())
    expected = resample_systematic(torch.exp(lw), u=u)
    assert torch.equal(idx, expected)


def test_native_frame_refuses_wrong_buffers():
    cfg = ParticleFilterConfig(num_particles=8)
    g = torch.Generator().manual_seed(0)
    state = initial_state(cfg, 3, torch.zeros(3, 2), generator=g)
    h = _Hints.of(torch.tensor(10.0), torch.tensor(1.0), torch.tensor(1.0))
    y, v = torch.zeros(3, 2), torch.ones(3, dtype=torch.bool)
    good = (torch.empty(3, 2, 8), torch.empty(3, 8), torch.empty(3, 8))
    bad_layout = (torch.empty(3, 8, 2).transpose(1, 2), good[1], good[2])
    bad_dtype = (good[0], torch.empty(3, 8, dtype=torch.float64), good[2])
    with pytest.raises(ValueError, match="out_particles: expected a contiguous CPU tensor"):
        _step_native(state, y, v, cfg, h, *bad_layout)
    with pytest.raises(TypeError, match="out_weights: expected torch.float32"):
        _step_native(state, y, v, cfg, h, *bad_dtype)
    with pytest.raises(ValueError, match="lw_out overlaps lw_prev"):
        _step_native(state, y, v, cfg, h, good[0], good[1], state.log_weights)
    _step_native(state, y, v, cfg, h, *good)  # and the right ones work
