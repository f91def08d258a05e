"""Property tests over the public tracking API with hostile input (the tracking package's input rule).

Random batch sizes (0 and 1 included), particle counts (1 included), float32/float64, NaN,
``+-inf``, huge and subnormal values in observations, weights, log-weights and particles.
Every call either returns finite, well-formed output, or raises ``ValueError``/``TypeError``
naming the argument at fault, and it raises exactly when the input breaks the rule; a
per-sequence failure (a missing observation) never raises.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dkpos.tracking import (
    RESAMPLERS,
    ParticleFilterConfig,
    effective_sample_size,
    filter_step,
    initial_state,
    mixture_likelihood_loss,
    normalize_log_weights,
    ot_resample,
    run_filter,
    soft_resample,
)

NAN, INF = float("nan"), float("inf")
DTYPES = st.sampled_from([torch.float32, torch.float64])
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _values(dtype: torch.dtype, lo: float = -1e4, hi: float = 1e4):
    """Ordinary values mixed with NaN, infinities, huge and subnormal ones."""
    big = 3e38 if dtype == torch.float32 else 1e300
    return st.one_of(
        st.floats(lo, hi, allow_nan=False, width=32),
        st.sampled_from([NAN, INF, -INF, big, -big, 1e-45, 0.0]),
    )


def _tensor(data, shape, dtype, elements):
    n = math.prod(shape)
    return torch.tensor(data.draw(st.lists(elements, min_size=n, max_size=n)), dtype=dtype).reshape(shape)


def _names(err: Exception, *names: str) -> bool:
    return isinstance(err, (ValueError, TypeError)) and any(n in str(err) for n in names)


def _finite(*xs: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(x).all()) for x in xs)


@SETTINGS
@given(
    b=st.integers(0, 4),
    t=st.integers(1, 5),
    m=st.integers(1, 12),
    dtype=DTYPES,
    model=st.sampled_from(["position", "position_velocity"]),
    resampling=st.sampled_from(["systematic", "stratified", "multinomial", "residual", "soft", "ot"]),
    data=st.data(),
)
def test_run_filter_never_raises_on_observations_and_never_gives_nan(b, t, m, dtype, model, resampling, data):
    obs = _tensor(data, (b, t, 2), dtype, _values(dtype))
    valid = _tensor(data, (b, t), torch.bool, st.booleans())
    cfg = ParticleFilterConfig(num_particles=m, motion_model=model, resampling=resampling)
    res = run_filter(obs, valid, cfg, generator=torch.Generator().manual_seed(0))
    assert res.center.shape == (b, t, 2) and res.center.dtype == dtype
    assert _finite(res.center, res.mean, res.particles, res.weights, res.ess, res.log_likelihood)
    if b:
        assert bool(((res.weights.sum(-1) - 1).abs() < 1e-3).all())
    # only a valid, finite observation is ever used
    assert not bool((res.observed & ~(valid & torch.isfinite(obs).all(-1))).any())


def _state_case(data, b, m, dtype, resampling):
    cfg = ParticleFilterConfig(num_particles=m, resampling=resampling)
    y = torch.full((b, 2), 200.0, dtype=dtype)
    st_ = initial_state(cfg, b, y, None, generator=torch.Generator().manual_seed(1))
    st_ = filter_step(st_, y, None, cfg)
    lw, x = st_.log_weights.clone(), st_.particles.clone()
    # perturb a few entries of the log-weights and the particles with hostile values
    for _ in range(data.draw(st.integers(0, 3))):
        if b:
            i, j = data.draw(st.integers(0, b - 1)), data.draw(st.integers(0, m - 1))
            lw[i, j] = data.draw(st.sampled_from([NAN, INF, -INF, -1e30, 5.0]))
    if data.draw(st.booleans()) and b:
        lw[data.draw(st.integers(0, b - 1))] = -INF  # a sequence with no mass
    for _ in range(data.draw(st.integers(0, 2))):
        if b:
            i, j, k = data.draw(st.integers(0, b - 1)), data.draw(st.integers(0, m - 1)), data.draw(st.integers(0, 1))
            x[i, j, k] = data.draw(st.sampled_from([NAN, INF, -INF, 1e6]))
    return cfg, dataclasses.replace(st_, log_weights=lw, particles=x), lw, x


@SETTINGS
@given(
    b=st.integers(0, 4),
    m=st.integers(1, 12),
    dtype=DTYPES,
    resampling=st.sampled_from(["systematic", "stratified", "multinomial", "soft"]),
    data=st.data(),
)
def test_filter_step_refuses_exactly_the_invalid_states_by_name(b, m, dtype, resampling, data):
    cfg, state, lw, x = _state_case(data, b, m, dtype, resampling)
    obs = _tensor(data, (b, 2), dtype, _values(dtype))
    lw_ok = bool(torch.isfinite(lw.amax(-1)).all()) and not bool(torch.isnan(lw).any()) if b else True
    x_ok = _finite(x)
    try:
        new = filter_step(state, obs, None, cfg)
    except (ValueError, TypeError) as e:
        assert not (lw_ok and x_ok), f"a valid state refused: {e}"
        assert _names(e, "state.particles" if not x_ok else "state.log_weights"), str(e)
        if not x_ok or not lw_ok:
            assert "sequence" in str(e)
        return
    assert lw_ok and x_ok, "an invalid state accepted"
    assert _finite(new.particles, new.center, new.mean, new.ess, new.log_likelihood)
    assert not bool(torch.isnan(new.log_weights).any()) and _finite(new.log_weights.amax(-1))


def _weights(data, shape, dtype):
    return _tensor(data, shape, dtype, _values(dtype, 0.0, 1e3))


@SETTINGS
@given(
    b=st.integers(0, 4),
    m=st.integers(1, 12),
    dtype=DTYPES,
    name=st.sampled_from(sorted(RESAMPLERS)),
    data=st.data(),
)
def test_resamplers_refuse_exactly_the_invalid_weights(b, m, dtype, name, data):
    w = _weights(data, (b, m), dtype)
    bad = b > 0 and not (bool(torch.isfinite(w).all()) and bool((w >= 0).all()) and bool((w.amax(-1) > 0).all()))
    try:
        idx = RESAMPLERS[name](w, generator=torch.Generator().manual_seed(0))
    except (ValueError, TypeError) as e:
        assert bad, f"valid weights refused: {e}"
        assert _names(e, "weights"), str(e)
        return
    assert not bad, "invalid weights accepted"
    assert idx.shape == (b, m) and idx.dtype == torch.int64
    if b:
        assert bool(((idx >= 0) & (idx < m)).all()) and bool((w.gather(1, idx) > 0).all())


@SETTINGS
@given(b=st.integers(0, 4), m=st.integers(1, 12), dtype=DTYPES, data=st.data())
def test_normalize_and_ess_on_hostile_log_weights(b, m, dtype, data):
    lw = _tensor(data, (b, m), dtype, _values(dtype, -1e4, 50.0))
    has_nan_or_inf = bool((torch.isnan(lw) | (lw == INF)).any())
    no_mass = b > 0 and bool((lw.amax(-1) == -INF).any())
    try:
        out = normalize_log_weights(lw)
    except ValueError as e:
        assert has_nan_or_inf or no_mass, str(e)
        assert _names(e, "log_weights")
    else:
        assert not (has_nan_or_inf or no_mass)
        assert not bool(torch.isnan(out).any())
        if b:
            assert bool((torch.logsumexp(out, -1).abs() < 1e-3).all())
    try:
        ess = effective_sample_size(lw, log=True)
    except ValueError as e:
        assert has_nan_or_inf and _names(e, "weights"), str(e)
    else:
        assert not has_nan_or_inf
        assert _finite(ess) and bool(((ess == 0) | ((ess >= 1 - 1e-3) & (ess <= m * (1 + 1e-3)))).all())


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    b=st.integers(0, 3),
    m=st.integers(1, 8),
    dtype=DTYPES,
    which=st.sampled_from(["soft", "ot", "loss"]),
    data=st.data(),
)
def test_differentiable_resampling_and_loss_on_hostile_clouds(b, m, dtype, which, data):
    x = _tensor(data, (b, m, 2), dtype, _values(dtype, -100.0, 100.0))
    lw = _tensor(data, (b, m), dtype, _values(dtype, -50.0, 5.0))
    x_ok = _finite(x)
    lw_ok = not bool((torch.isnan(lw) | (lw == INF)).any()) and (b == 0 or bool((lw.amax(-1) > -INF).all()))
    try:
        if which == "soft":
            out = soft_resample(x, lw, alpha=0.5, generator=torch.Generator().manual_seed(0))
        elif which == "ot":
            out = ot_resample(x, lw, epsilon=0.5, iterations=10)
        else:
            out = (mixture_likelihood_loss(x, lw, torch.zeros(b, 2, dtype=dtype), log=True),)
    except (ValueError, TypeError) as e:
        assert not (x_ok and lw_ok), f"valid input refused: {e}"
        assert _names(e, "particles" if not x_ok else "weights"), str(e)
        return
    assert x_ok and lw_ok, "invalid input accepted"
    if which == "loss":
        # +inf is the loss of an observation that no particle explains (a likelihood that underflows to
        # 0, e.g. particles 3e38 px away in float32): a value, never NaN.
        assert not bool(torch.isnan(out[0]).any()) and bool((out[0] > -INF).all())
    else:
        assert _finite(out[0])
    if which != "loss" and b:
        assert not bool(torch.isnan(out[1]).any()) and _finite(torch.logsumexp(out[1], -1))
