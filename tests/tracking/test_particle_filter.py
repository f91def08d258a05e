"""The batched particle filter against a per-sequence numpy + filterpy reference and filterpy's Kalman filter."""

from __future__ import annotations

from unittest import mock

import filterpy.monte_carlo.resampling as fpr
import numpy as np
import pytest
import torch
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.config import ConfigError, load_config
from dkpos.tracking import (
    ParticleFilter,
    ParticleFilterConfig,
    TrackResult,
    filter_step,
    initial_state,
    mixture_likelihood_loss,
    run_filter,
)


def _clone(gen: torch.Generator) -> torch.Generator:
    g = torch.Generator()
    g.set_state(gen.get_state())
    return g


def _cv_track(b, t, v=(3.0, -2.0), p0=(200.0, 300.0), noise=1.0, seed=0, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    k = torch.arange(t, dtype=dtype)
    truth = torch.stack([p0[0] + v[0] * k, p0[1] + v[1] * k], dim=-1).expand(b, t, 2).clone()
    obs = truth + noise * torch.randn((b, t, 2), generator=gen, dtype=dtype)
    return truth, obs


def _reference_filter(obs, valid, cfg, gen):
    """Per-sequence numpy loop with filterpy's systematic resampling, fed the same random draws.

    The draws are taken from ``gen`` in the order the batched filter takes
    them: the initial cloud, then per frame the process noise and one uniform
    per sequence for systematic resampling (drawn every frame, used by the
    sequences that resample). A sequence first observed at frame k > 0 sits at
    the prior until then and takes its cloud from frame k's process noise.
    Returns the centres, the weighted means, the (B,T) resampling decisions and
    the smallest relative distance of a decision from its threshold: of an ESS
    from ``resample_threshold * M``, or of a systematic position ``(u + i) / M``
    from the cumulative weight that decides which particle it takes.
    """
    obs, valid = obs.numpy(), valid.numpy() & np.isfinite(obs.numpy()).all(-1)
    b, t, _ = obs.shape
    m, q, r = cfg.num_particles, cfg.process_noise_var, cfg.measurement_noise_var
    sd0 = np.sqrt(cfg.init_position_var)
    prior = np.asarray(cfg.prior_position, dtype=np.float64)
    # the filter draws its noise component-major, (B,D,M)
    eps0 = torch.randn((b, 2, m), generator=gen, dtype=torch.float64).transpose(1, 2).numpy()
    started = valid[:, 0].copy()
    x = np.where(started[:, None, None], np.nan_to_num(obs[:, 0, None, :]) + sd0 * eps0, prior)
    w = np.full((b, m), 1.0 / m)
    centers, means = [x.mean(1)], [x.mean(1)]
    resampled, margin = np.zeros((b, t), dtype=bool), np.inf
    for k in range(1, t):
        eps = torch.randn((b, 2, m), generator=gen, dtype=torch.float64).transpose(1, 2).numpy()
        u = torch.rand((b, 1), generator=gen, dtype=torch.float64).numpy()
        mean = np.zeros((b, 2))
        for j in range(b):
            if not started[j]:  # at the prior until the first observation, then a cloud around it
                if valid[j, k]:
                    x[j] = obs[j, k] + sd0 * eps[j]
                    started[j] = True
                mean[j] = x[j].mean(0)
                continue
            x[j] = x[j] + np.sqrt(q) * eps[j]
            if valid[j, k]:
                d = x[j] - obs[j, k]
                lw = np.log(w[j]) - 0.5 * (d * d).sum(-1) / r
                lw -= lw.max()
                w[j] = np.exp(lw) / np.exp(lw).sum()
            mean[j] = (w[j][:, None] * x[j]).sum(0)
            ess, thr = 1.0 / (w[j] ** 2).sum(), cfg.resample_threshold * m
            margin = min(margin, abs(ess - thr) / thr)
            if ess < thr:
                resampled[j, k] = True
                positions, cum = (float(u[j, 0]) + np.arange(m)) / m, np.cumsum(w[j])
                margin = min(margin, np.abs(positions[:, None] - cum[None, :-1]).min())
                with mock.patch.object(fpr, "random", lambda *a, uj=float(u[j, 0]): uj):
                    idx = fpr.systematic_resample(w[j])
                x[j] = x[j][idx]
                w[j] = 1.0 / m
        centers.append(x.mean(1))
        means.append(mean)
    return np.stack(centers, 1), np.stack(means, 1), resampled, margin


def test_matches_per_sequence_filterpy_reference():
    cfg = ParticleFilterConfig(num_particles=50, resample_threshold=0.8)
    truth, obs = _cv_track(4, 25, noise=2.0)
    valid = torch.ones(4, 25, dtype=torch.bool)
    valid[1, 5:9] = False
    valid[3, 20:] = False
    valid[0, :4] = False  # a late start: its cloud comes from frame 4's process noise
    obs[2, 11] = float("nan")  # missing by value: same as valid False
    gen = torch.Generator().manual_seed(3)
    res = ParticleFilter(cfg)(obs, valid, generator=_clone(gen))
    ref_center, ref_mean, ref_resampled, margin = _reference_filter(obs, valid, cfg, _clone(gen))
    # decisions, exactly: which frames resample (and, through the centres, which particles each draw takes)
    np.testing.assert_array_equal(res.resampled.numpy(), ref_resampled)
    assert res.resampled.any() and not res.resampled.all()
    # ... and no decision within rounding of its threshold (the weights' relative rounding, a few eps per frame over
    # 25 frames, stays below 1e-13), so a kernel or thread count that rounds otherwise cannot flip one
    assert margin > 1e-10
    # values: positions ~300 px; per frame the weighted mean of 50 particles rounds by ~50 eps |x| ~ 3e-12, and the
    # weights carry their rounding over the 25 frames (no step amplifies it: noise is added, weights renormalised)
    np.testing.assert_allclose(res.center.numpy(), ref_center, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.mean.numpy(), ref_mean, rtol=0, atol=1e-9)


def test_posterior_matches_filterpy_kalman_filter():
    # linear-Gaussian random walk: the Kalman filter is the exact posterior
    cfg = ParticleFilterConfig(num_particles=10000)
    b, t = 2, 15
    gen = torch.Generator().manual_seed(0)
    walk = torch.cumsum(np.sqrt(10.0) * torch.randn((b, t, 2), generator=gen, dtype=torch.float64), dim=1) + 100
    obs = walk + torch.randn((b, t, 2), generator=gen, dtype=torch.float64)
    valid = torch.ones(b, t, dtype=torch.bool)
    valid[0, 4:7] = False
    res = ParticleFilter(cfg)(obs, valid, generator=gen)
    ratios = []
    for j in range(b):
        kf = KalmanFilter(dim_x=2, dim_z=2)
        kf.x = obs[j, 0].numpy().copy()
        kf.F = np.eye(2)
        kf.H = np.eye(2)
        kf.P = cfg.init_position_var * np.eye(2)
        kf.Q = cfg.process_noise_var * np.eye(2)
        kf.R = cfg.measurement_noise_var * np.eye(2)
        for k in range(1, t):
            kf.predict()
            if valid[j, k]:
                kf.update(obs[j, k].numpy())
            sd = np.sqrt(kf.P[0, 0])
            ess = float(res.ess[j, k])
            # Monte Carlo error of a weighted estimate with effective sample size ESS: sd / sqrt(ESS)
            tol = 5.0 * sd / np.sqrt(ess)
            np.testing.assert_allclose(res.mean[j, k].numpy(), kf.x, atol=tol)
            np.testing.assert_allclose(res.center[j, k].numpy(), kf.x, atol=tol)
            x, w = res.particles[j, k].numpy(), res.weights[j, k].numpy()
            mu = (w[:, None] * x).sum(0)
            var = (w[:, None] * (x - mu) ** 2).sum(0)
            np.testing.assert_allclose(var, np.diag(kf.P), rtol=5.0 * np.sqrt(2.0 / ess))
            ratios.append(var / np.diag(kf.P))
    ratios = np.array(ratios)
    assert abs(ratios.mean() - 1) < 0.05  # on average over frames: no bias


def test_constant_velocity_track_converges():
    b, t, noise = 16, 60, 1.0
    truth, obs = _cv_track(b, t, noise=noise, seed=1)
    cfg = ParticleFilterConfig(
        num_particles=300,
        motion_model="position_velocity",
        process_noise_var=0.5,
        velocity_noise_var=0.05,
        measurement_noise_var=noise**2,
    )
    res = ParticleFilter(cfg)(obs, generator=torch.Generator().manual_seed(0))
    err = (res.center - truth).norm(dim=-1)
    raw = (obs - truth).norm(dim=-1)
    late = slice(30, None)
    # converged: well below the raw observation error, and the velocity is learnt
    assert float(err[:, late].mean()) < 0.8 * float(raw[:, late].mean())
    assert float(err[:, late].mean(1).max()) < 1.5 * float(raw[:, late].mean())  # every sequence, none lost
    vel = (res.weights[..., None] * res.particles[..., 2:]).sum(-2)
    np.testing.assert_allclose(vel[:, late].mean((0, 1)).numpy(), [3.0, -2.0], atol=0.1)
    assert float(err[:, -10:].mean()) < float(err[:, 1:6].mean())


def test_paper_filter_tracks_a_moving_point():
    # the paper's random-walk model (q = 10, r = 1) lags a moving point but stays on it
    b, t = 16, 73
    truth, obs = _cv_track(b, t, v=(1.5, 1.0), noise=1.0, seed=2)
    res = ParticleFilter()(obs, generator=torch.Generator().manual_seed(0))
    err = (res.center - truth).norm(dim=-1)
    assert float(err.mean()) < 3.0 * float(np.hypot(1.5, 1.0))
    assert float(err[:, 30:].amax()) < 10.0


def test_tracker_beats_raw_observations_on_a_noisy_track():
    # a random-walk track seen through 4 px noise, filtered with the matching model
    b, t, q, noise = 16, 73, 1.0, 4.0
    gen = torch.Generator().manual_seed(3)
    truth = 300 + torch.cumsum(np.sqrt(q) * torch.randn((b, t, 2), generator=gen, dtype=torch.float64), dim=1)
    obs = truth + noise * torch.randn((b, t, 2), generator=gen, dtype=torch.float64)
    cfg = ParticleFilterConfig(process_noise_var=q, measurement_noise_var=noise**2, init_position_var=noise**2)
    res = ParticleFilter(cfg)(obs, generator=torch.Generator().manual_seed(0))
    err = (res.center - truth).norm(dim=-1)[:, 10:]
    raw = (obs - truth).norm(dim=-1)[:, 10:]
    assert float(err.mean()) < 0.7 * float(raw.mean())
    assert float(err.quantile(0.95)) < 0.7 * float(raw.quantile(0.95))


def test_incremental_api_equals_whole_sequence():
    truth, obs = _cv_track(3, 12)
    valid = torch.rand(3, 12, generator=torch.Generator().manual_seed(5)) > 0.3
    for cfg in (ParticleFilterConfig(), ParticleFilterConfig(motion_model="position_velocity", resampling="soft")):
        pf = ParticleFilter(cfg)
        res = pf(obs, valid, generator=torch.Generator().manual_seed(9))
        state = pf.initial_state(3, obs[:, 0], valid[:, 0], generator=torch.Generator().manual_seed(9))
        centers = [state.center]
        for k in range(1, 12):
            state, est = pf.step(state, obs[:, k], valid[:, k])
            assert est.shape == (3, 2)
            centers.append(est)
        np.testing.assert_array_equal(torch.stack(centers, 1).numpy(), res.center.numpy())
        np.testing.assert_array_equal(state.log_likelihood.numpy(), res.log_likelihood.numpy())


def test_result_shapes_dtypes_and_weights():
    truth, obs = _cv_track(2, 7, dtype=torch.float32)
    for model, d in (("position", 2), ("position_velocity", 4)):
        res = ParticleFilter(ParticleFilterConfig(num_particles=30, motion_model=model))(obs)
        assert isinstance(res, TrackResult)
        assert res.center.shape == (2, 7, 2) and res.mean.shape == (2, 7, 2)
        assert res.particles.shape == (2, 7, 30, d) and res.weights.shape == (2, 7, 30)
        assert res.ess.shape == (2, 7) and res.observed.dtype == torch.bool and res.log_likelihood.shape == (2,)
        assert res.center.dtype == torch.float32 and res.particles.dtype == torch.float32
        np.testing.assert_allclose(res.weights.sum(-1).numpy(), 1.0, rtol=1e-5)
        # the centre is the unweighted particle mean: two float32 means of 30 positive terms summed in different
        # orders, each within 29 roundings (eps / 2) of the exact mean, so within 30 eps of each other
        rtol = 30 * torch.finfo(torch.float32).eps
        np.testing.assert_allclose(res.center.numpy(), res.particles[..., :2].mean(-2).numpy(), rtol=rtol)
        assert bool(((res.ess >= 1 - 1e-4) & (res.ess <= 30 + 1e-3)).all())


def test_all_observations_missing():
    obs = torch.full((2, 6, 2), float("nan"), dtype=torch.float64)
    res = ParticleFilter()(obs, torch.zeros(2, 6, dtype=torch.bool))
    prior = torch.tensor(ParticleFilterConfig().prior_position, dtype=torch.float64)
    assert not res.tracked.any() and not res.observed.any()
    np.testing.assert_allclose(res.center.numpy(), prior.expand(2, 6, 2).numpy())
    assert torch.isfinite(res.particles).all() and torch.isfinite(res.weights).all()
    assert (res.log_likelihood == 0).all()


def test_missing_after_start_predicts_only_and_late_start_initialises():
    truth, obs = _cv_track(2, 10, v=(0.0, 0.0))
    valid = torch.ones(2, 10, dtype=torch.bool)
    valid[0, 3:] = False  # lost after frame 2: predict only
    valid[1, :6] = False  # first seen at frame 6
    res = ParticleFilter()(obs, valid, generator=torch.Generator().manual_seed(0))
    assert res.tracked[0].all() and res.tracked[1].tolist() == [False] * 6 + [True] * 4
    # predict only: weights frozen (uniform after resampling), the cloud spreads like a random walk
    w = res.weights[0, 3:]
    np.testing.assert_allclose(w.numpy(), np.broadcast_to(w[:1].numpy(), w.shape))
    spread = res.particles[0, :, :, 0].var(-1)
    assert float(spread[-1]) > float(spread[3])
    np.testing.assert_allclose(res.center[1, 6].numpy(), obs[1, 6].numpy(), atol=1.5)
    assert torch.isfinite(res.center).all()


def test_all_weights_underflow():
    # an observation 1e5 px from every particle: every linear weight underflows, log-weights stay defined
    truth, obs = _cv_track(2, 8, v=(0.0, 0.0), noise=0.5)
    obs[0, 4] += 1e5
    obs[1, 4] = torch.tensor([1e30, -1e30], dtype=torch.float64)
    res = ParticleFilter()(obs, generator=torch.Generator().manual_seed(0))
    for t in (res.center, res.mean, res.weights, res.ess, res.particles):
        assert torch.isfinite(t).all()
    assert bool((res.ess >= 1 - 1e-9).all())
    assert float(res.log_likelihood[0]) < -1e8
    # the cloud cannot jump: the estimate stays near the truth
    assert float((res.center[:, 4] - truth[:, 4]).norm(dim=-1).max()) < 20.0


def test_one_particle():
    truth, obs = _cv_track(3, 9)
    for resampling in ("systematic", "residual", "soft", "ot"):
        res = ParticleFilter(ParticleFilterConfig(num_particles=1, resampling=resampling))(obs)
        np.testing.assert_allclose(res.center.numpy(), res.particles[:, :, 0].numpy())
        np.testing.assert_allclose(res.mean.numpy(), res.center.numpy())
        np.testing.assert_allclose(res.ess.numpy(), 1.0)
        assert torch.isfinite(res.log_likelihood).all()


def test_nan_observation_is_a_missing_one():
    truth, obs = _cv_track(2, 8)
    nan_obs = obs.clone()
    nan_obs[0, 3] = float("nan")
    nan_obs[1, 5, 1] = float("inf")
    valid = torch.ones(2, 8, dtype=torch.bool)
    masked = valid.clone()
    masked[0, 3] = False
    masked[1, 5] = False
    a = ParticleFilter()(nan_obs, valid, generator=torch.Generator().manual_seed(1))
    b = ParticleFilter()(obs, masked, generator=torch.Generator().manual_seed(1))
    np.testing.assert_array_equal(a.center.numpy(), b.center.numpy())
    assert a.observed.tolist() == masked.tolist()
    assert torch.isnan(a.observations[0, 3]).all() and torch.isfinite(a.center).all()


@settings(max_examples=25, deadline=None)
@given(
    b=st.integers(1, 3),
    t=st.integers(1, 6),
    m=st.integers(1, 8),
    model=st.sampled_from(["position", "position_velocity"]),
    resampling=st.sampled_from(["systematic", "stratified", "multinomial", "residual", "soft", "ot"]),
    data=st.data(),
)
def test_never_nan_for_any_observation_pattern(b, t, m, model, resampling, data):
    vals = st.one_of(st.floats(-1e6, 1e6), st.just(float("nan")), st.just(float("inf")), st.just(-1e300))
    obs = torch.tensor(data.draw(st.lists(vals, min_size=b * t * 2, max_size=b * t * 2)), dtype=torch.float64)
    valid = torch.tensor(data.draw(st.lists(st.booleans(), min_size=b * t, max_size=b * t)))
    cfg = ParticleFilterConfig(
        num_particles=m, motion_model=model, resampling=resampling, gate=data.draw(st.sampled_from([None, 0.5, 3.0]))
    )
    res = ParticleFilter(cfg)(obs.reshape(b, t, 2), valid.reshape(b, t), generator=torch.Generator().manual_seed(0))
    for x in (res.center, res.mean, res.particles, res.weights, res.ess, res.log_likelihood):
        assert not torch.isnan(x).any()
    assert res.center.shape == (b, t, 2)


def _small_case():
    gen = torch.Generator().manual_seed(0)
    obs = (torch.randn((2, 3, 2), generator=gen, dtype=torch.float64) + 10).requires_grad_(True)
    q = torch.tensor(10.0, dtype=torch.float64, requires_grad=True)
    r = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)
    return obs, q, r


@pytest.mark.parametrize("resampling", ["soft", "ot"])
def test_gradcheck_estimate_wrt_observations_and_noise(resampling):
    cfg = ParticleFilterConfig(num_particles=4, resampling=resampling, resample_threshold=1.0, ot_iterations=20)
    obs, q, r = _small_case()

    def f(obs, q, r):
        res = run_filter(obs, None, cfg, torch.Generator().manual_seed(4), process_noise_var=q, measurement_noise_var=r)
        return res.center[:, -1], res.mean[:, -1], res.log_likelihood

    assert torch.autograd.gradcheck(f, (obs, q, r))


def test_gradcheck_position_velocity_noise():
    cfg = ParticleFilterConfig(num_particles=3, resampling="ot", motion_model="position_velocity", ot_iterations=15)
    obs, q, r = _small_case()
    qv = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)

    def f(q, qv):
        res = run_filter(obs.detach(), None, cfg, torch.Generator().manual_seed(2), q, r.detach(), qv)
        return res.center[:, -1]

    assert torch.autograd.gradcheck(f, (q, qv))


@pytest.mark.parametrize(
    "resampling,estimate,reaches",
    [("systematic", "center", False), ("systematic", "mean", False), ("soft", "mean", True), ("ot", "center", True)],
)
def test_gradient_to_earlier_observations_only_through_differentiable_resampling(resampling, estimate, reaches):
    # frames 1..T-2 act on the last estimate only through the weights, which hard resampling cuts; soft
    # resampling carries them in the weights (the weighted mean sees them), OT moves the particles themselves
    cfg = ParticleFilterConfig(num_particles=16, resampling=resampling, resample_threshold=1.0)
    truth, obs = _cv_track(2, 5)
    obs.requires_grad_(True)
    res = run_filter(obs, None, cfg, torch.Generator().manual_seed(0))
    (grad,) = torch.autograd.grad(getattr(res, estimate)[:, -1].sum(), obs)
    assert float(grad[:, 0].abs().sum()) > 0  # frame 0 seeds the cloud
    assert (float(grad[:, 1:4].abs().sum()) > 1e-8) == reaches


def test_learnable_noise_trains_towards_the_truth():
    gen = torch.Generator().manual_seed(0)
    b, t = 4, 15
    walk = torch.cumsum(np.sqrt(10.0) * torch.randn((b, t, 2), generator=gen), dim=1)
    obs = walk + 3.0 * torch.randn((b, t, 2), generator=gen)  # true measurement variance 9
    cfg = ParticleFilterConfig(learnable_noise=True, num_particles=32)
    pf = ParticleFilter(cfg)
    names = {n for n, _ in pf.named_parameters()}
    assert names == {"log_process_noise_var", "log_measurement_noise_var", "log_velocity_noise_var"}
    opt = torch.optim.Adam(pf.parameters(), lr=0.2)
    for i in range(10):
        opt.zero_grad()
        # the log marginal likelihood is differentiable in r through the likelihood itself
        loss = -pf(obs, generator=torch.Generator().manual_seed(i)).log_likelihood.mean()
        loss.backward()
        assert pf.log_measurement_noise_var.grad is not None and torch.isfinite(pf.log_measurement_noise_var.grad)
        opt.step()
    assert float(pf.measurement_noise_var.detach()) > 3.0  # moved from 1 towards 9
    fixed = ParticleFilter(ParticleFilterConfig())
    assert len(list(fixed.parameters())) == 0 and float(fixed.process_noise_var) == pytest.approx(10.0)


def test_mixture_loss_on_filter_output_has_gradients():
    truth, obs = _cv_track(2, 6)
    pf = ParticleFilter(ParticleFilterConfig(learnable_noise=True, num_particles=20)).double()
    res = pf(obs, generator=torch.Generator().manual_seed(0))
    loss = mixture_likelihood_loss(res.particles, res.weights, truth, bandwidth=2.0)
    loss.backward()
    assert float(pf.log_process_noise_var.grad.abs()) > 0


def test_float64_and_float32_agree():
    truth, obs = _cv_track(2, 10)
    a = ParticleFilter()(obs, generator=torch.Generator().manual_seed(0))
    b = ParticleFilter()(obs.float(), generator=torch.Generator().manual_seed(0))
    assert a.center.dtype == torch.float64 and b.center.dtype == torch.float32
    # not bitwise (different draws per dtype) but the same filter
    assert float((a.center - b.center.double()).norm(dim=-1).mean()) < 3.0


def test_filter_step_validates_state_and_obs():
    cfg = ParticleFilterConfig(num_particles=5)
    state = initial_state(cfg, 2, torch.zeros(2, 2), torch.ones(2, dtype=torch.bool))
    with pytest.raises(ValueError, match="obs"):
        filter_step(state, torch.zeros(3, 2), None, cfg)
    with pytest.raises(TypeError, match="valid"):
        filter_step(state, torch.zeros(2, 2), torch.ones(2), cfg)
    with pytest.raises(ValueError, match="state.particles"):
        filter_step(state, torch.zeros(2, 2), None, ParticleFilterConfig(num_particles=6))
    with pytest.raises(ValueError, match="measurement_noise_var"):
        filter_step(state, torch.zeros(2, 2), None, cfg, measurement_noise_var=-1.0)
    with pytest.raises(ValueError, match="batch_size"):
        initial_state(cfg, -1)
    empty = initial_state(cfg, 3, dtype=torch.float64)
    assert empty.particles.dtype == torch.float64 and not empty.tracked.any()


def test_forward_validates_input():
    pf = ParticleFilter()
    with pytest.raises(ValueError, match="observations"):
        pf(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="observations"):
        pf(torch.zeros(2, 0, 2))
    with pytest.raises(TypeError, match="observations"):
        pf(torch.zeros(2, 3, 2, dtype=torch.int64))
    with pytest.raises(ValueError, match="valid"):
        pf(torch.zeros(2, 3, 2), torch.ones(2, 4, dtype=torch.bool))
    with pytest.raises(TypeError, match="valid"):
        pf(torch.zeros(2, 3, 2), torch.ones(2, 3))


def test_config_defaults_yaml_and_validation(tmp_path):
    cfg = ParticleFilterConfig()
    assert (cfg.num_particles, cfg.process_noise_var, cfg.measurement_noise_var) == (100, 10.0, 1.0)
    from pathlib import Path

    yaml_path = Path(__file__).resolve().parents[2] / "configs" / "pipeline.yaml"  # its tracking section
    assert load_config(ParticleFilterConfig, yaml_path, section="tracking") == cfg
    over = load_config(ParticleFilterConfig, yaml_path, ["resampling=ot", "num_particles=20"], section="tracking")
    assert over.resampling == "ot" and over.num_particles == 20
    with pytest.raises(ConfigError):
        load_config(ParticleFilterConfig, yaml_path, ["resampling=nope"], section="tracking")
    for bad in (
        {"num_particles": 0},
        {"process_noise_var": 0.0},
        {"resample_threshold": 1.5},
        {"soft_alpha": -0.1},
        {"motion_model": "accel"},
        {"ot_iterations": 0},
        {"gate": 0.0},
        {"reinit_after": 0},
    ):
        with pytest.raises(ValueError):
            ParticleFilterConfig(**bad)
    assert "M=100" in repr(ParticleFilter(cfg))
    assert ParticleFilter(cfg).with_config(resampling="ot").cfg.resampling == "ot"


def test_gate_rejects_outliers_and_reinitialises_a_lost_track():
    truth, obs = _cv_track(2, 30, v=(1.0, 0.0), noise=0.5)
    obs[0, 10] += 200.0  # one outlier: gated, predict only
    obs[1, 12:] += torch.tensor([150.0, -80.0], dtype=torch.float64)  # the object jumps: re-found after 3 misses
    truth[1, 12:] += torch.tensor([150.0, -80.0], dtype=torch.float64)
    cfg = ParticleFilterConfig(gate=5.0, reinit_after=3)
    res = ParticleFilter(cfg)(obs, generator=torch.Generator().manual_seed(0))
    assert res.rejected[0].nonzero().flatten().tolist() == [10]
    assert not res.observed[0, 10] and res.observed[0, 11]
    assert float((res.center[0, 10] - truth[0, 10]).norm()) < 10.0
    assert res.rejected[1].nonzero().flatten().tolist() == [12, 13]  # the third miss re-draws the cloud
    assert float((res.center[1, 16:] - truth[1, 16:]).norm(dim=-1).max()) < 10.0
    # without the gate the outlier pulls the cloud (by the most a 10 px^2 random walk allows)
    plain = ParticleFilter()(obs, generator=torch.Generator().manual_seed(0))
    assert not plain.rejected.any()
    assert float((plain.center[0, 10] - truth[0, 10]).norm()) > float((res.center[0, 10] - truth[0, 10]).norm())


@pytest.mark.parametrize(
    "cfg",
    [
        ParticleFilterConfig(num_particles=40, resample_threshold=0.8),
        ParticleFilterConfig(num_particles=40, motion_model="position_velocity", velocity_noise_var=0.3),
        ParticleFilterConfig(num_particles=40, resampling="stratified", gate=3.0),
        ParticleFilterConfig(num_particles=40, resampling="residual"),
    ],
)
def test_in_place_path_equals_the_autograd_path(cfg):
    # the same filter runs in place without autograd and out of place with it: same draws, same numbers
    truth, obs = _cv_track(5, 20, noise=1.5)
    obs[1, 8:] += 60.0  # a jump (gated and re-found with a gate)
    valid = torch.ones(5, 20, dtype=torch.bool)
    valid[2, :5] = False  # a late start
    valid[3, 9:13] = False
    fast = run_filter(obs, valid, cfg, torch.Generator().manual_seed(1))
    slow = run_filter(obs.clone().requires_grad_(True), valid, cfg, torch.Generator().manual_seed(1))
    assert slow.center.requires_grad and not fast.center.requires_grad
    for name in ("center", "mean", "ess", "weights", "particles", "log_likelihood"):
        np.testing.assert_allclose(getattr(fast, name).numpy(), getattr(slow, name).detach().numpy(), atol=1e-8)
    for name in ("observed", "rejected", "tracked", "resampled"):
        assert torch.equal(getattr(fast, name), getattr(slow, name))


@pytest.mark.parametrize("model", ["position", "position_velocity"])
def test_prefetched_draws_give_the_same_result(model):
    # drawing the frames' numbers ahead in a thread takes the same numbers in the same order
    truth, obs = _cv_track(6, 30, noise=1.0, dtype=torch.float32)
    valid = torch.rand(6, 30, generator=torch.Generator().manual_seed(2)) > 0.2
    valid[0, :7] = False
    cfg = ParticleFilterConfig(num_particles=64, motion_model=model)
    a = run_filter(obs, valid, cfg, torch.Generator().manual_seed(5), prefetch=True)
    b = run_filter(obs, valid, cfg, torch.Generator().manual_seed(5), prefetch=False)
    for name in ("center", "mean", "particles", "weights", "log_likelihood", "resampled", "tracked"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    pf = ParticleFilter(cfg)
    state = pf.initial_state(6, obs[:, 0], valid[:, 0], generator=torch.Generator().manual_seed(5))
    for k in range(1, 30):
        state, est = pf.step(state, obs[:, k], valid[:, k])
        assert torch.equal(est, a.center[:, k])


def test_prefetch_hands_a_drawing_error_to_the_caller():
    import threading

    import dkpos.tracking._engines as pfm

    real, calls = pfm._frame_draws, []

    def failing(*args):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("draw failed")
        return real(*args)

    truth, obs = _cv_track(2, 10)
    before = threading.active_count()
    with mock.patch.object(pfm, "_frame_draws", failing):
        with pytest.raises(RuntimeError, match="draw failed"):
            run_filter(obs, None, ParticleFilterConfig(num_particles=8), prefetch=True)
    assert threading.active_count() == before  # the drawing thread was joined
