"""Hard resampling against filterpy.monte_carlo, the residual scheme's unbiasedness, ESS."""

from __future__ import annotations

from unittest import mock

import filterpy.monte_carlo.resampling as fpr
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dkpos.tracking import (
    effective_sample_size,
    normalize_log_weights,
    resample_multinomial,
    resample_residual,
    resample_stratified,
    resample_systematic,
)


def _random_weights(rng, m, zero_frac=0.3):
    w = rng.random(m) ** 3
    w[rng.random(m) < zero_frac] = 0.0
    if w.sum() == 0:
        w[rng.integers(m)] = 1.0
    return w / w.sum()


def _filterpy(fn, w, u):
    """Run a filterpy resampler with its ``random`` replaced by fixed draws ``u``."""

    def fake_random(*size):
        return u[: size[0]].copy() if size else float(u[0])

    with mock.patch.object(fpr, "random", fake_random):
        return fn(w)


@pytest.mark.parametrize("trial", range(40))
def test_indices_equal_filterpy(trial):
    rng = np.random.default_rng(trial)
    b = 3
    m = int(rng.integers(1, 80))
    w = np.stack([_random_weights(rng, m) for _ in range(b)])
    u = rng.random((b, m))
    for j in range(b):
        ref_m = _filterpy(fpr.multinomial_resample, w[j], u[j])
        ref_s = _filterpy(fpr.stratified_resample, w[j], u[j])
        ref_y = _filterpy(fpr.systematic_resample, w[j], u[j, :1])
        wt, ut = torch.from_numpy(w), torch.from_numpy(u)
        np.testing.assert_array_equal(resample_multinomial(wt, ut)[j].numpy(), ref_m)
        np.testing.assert_array_equal(resample_stratified(wt, ut)[j].numpy(), ref_s)
        np.testing.assert_array_equal(resample_systematic(wt, ut[:, 0])[j].numpy(), ref_y)


def test_systematic_accepts_trailing_unit_dim_and_leading_dims():
    rng = np.random.default_rng(0)
    w = torch.from_numpy(np.stack([_random_weights(rng, 10) for _ in range(6)])).reshape(2, 3, 10)
    u = torch.from_numpy(rng.random((2, 3)))
    a = resample_systematic(w, u)
    np.testing.assert_array_equal(a.numpy(), resample_systematic(w, u[..., None]).numpy())
    assert a.shape == (2, 3, 10) and a.dtype == torch.int64
    for i in range(2):
        for j in range(3):
            ref = _filterpy(fpr.systematic_resample, w[i, j].numpy(), u[i, j : j + 1].numpy())
            np.testing.assert_array_equal(a[i, j].numpy(), ref)


def test_round_off_guard_never_selects_zero_weight_or_out_of_range():
    # The total is below one by round-off and the last particles have zero
    # weight: positions past the last cumulative sum must pick the last
    # particle of positive weight (filterpy's stratified/systematic loops
    # would index past the end here).
    m = 8
    w = torch.zeros(1, m, dtype=torch.float64)
    w[0, :3] = torch.tensor([0.3, 0.3, 0.4 - 1e-12], dtype=torch.float64)
    u = torch.full((1, m), 1.0 - 1e-15, dtype=torch.float64)
    for idx in (
        resample_multinomial(w, u),
        resample_stratified(w, u),
        resample_systematic(w, u[:, 0]),
        resample_residual(w, u),
    ):
        assert int(idx.max()) <= 2 and int(idx.min()) >= 0
        assert bool((w[0, idx[0]] > 0).all())


def test_zero_draw_skips_leading_zero_weights():
    w = torch.tensor([[0.0, 0.0, 0.5, 0.5]])
    u = torch.zeros(1, 4)
    assert resample_multinomial(w, u).tolist() == [[2, 2, 2, 2]]
    assert resample_systematic(w, u[:, 0]).tolist() == [[2, 2, 3, 3]]


def test_unnormalised_weights_are_scaled_by_their_total():
    rng = np.random.default_rng(3)
    w = torch.from_numpy(np.stack([_random_weights(rng, 20) for _ in range(4)]))
    u = torch.from_numpy(rng.random((4, 20)))
    for fn in (resample_multinomial, resample_stratified, resample_residual):
        np.testing.assert_array_equal(fn(w * 7.0, u).numpy(), fn(w, u).numpy())
    # scaling by a power of two is exact, so the comparison is exact
    scaled = resample_systematic(w * 4.0, u[:, 0])
    np.testing.assert_array_equal(scaled.numpy(), resample_systematic(w, u[:, 0]).numpy())


def test_a_row_of_all_zero_weights_is_refused_by_name():
    # a row with nothing to draw from is invalid input (the package's rule), never a made-up uniform draw
    w = torch.zeros(2, 5)
    w[1, 3] = 1.0
    u = torch.tensor([0.1, 0.3, 0.5, 0.7, 0.9]).expand(2, 5).contiguous()
    for fn in (resample_multinomial, resample_stratified, resample_residual):
        with pytest.raises(ValueError, match=r"weights\[0\] has none"):
            fn(w, u)
    with pytest.raises(ValueError, match=r"weights\[0\] has none"):
        resample_systematic(w, u[:, 0])
    assert resample_stratified(w[1:], u[1:])[0].tolist() == [3] * 5
    w3 = torch.ones(2, 3, 4)
    w3[1, 2] = 0.0
    with pytest.raises(ValueError, match=r"weights\[1, 2\] has none"):
        resample_systematic(w3)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nan_and_inf_weights_are_refused(bad):
    w = torch.rand(3, 6, dtype=torch.float64)
    w[2, 1] = bad
    for fn in (resample_multinomial, resample_stratified, resample_residual, resample_systematic):
        with pytest.raises(ValueError, match=r"weights\[2\]"):
            fn(w)


def test_finite_weights_whose_total_overflows_or_underflows():
    # rescaled by the row's largest weight: the indices of the same weights at a representable scale
    rng = np.random.default_rng(5)
    w = torch.from_numpy(_random_weights(rng, 16)).float()[None]
    u = torch.rand(1, 16, generator=torch.Generator().manual_seed(0))
    for fn in (resample_multinomial, resample_stratified, resample_residual):
        ref = fn(w / w.amax(), u)
        np.testing.assert_array_equal(fn(w / w.amax() * 3e38, u).numpy(), ref.numpy())
        tiny = fn(w / w.amax() * 2**-140, u)  # subnormal in float32
        assert bool((w.gather(1, tiny) > 0).all())
    ref = resample_systematic(w / w.amax(), u[:, 0])
    np.testing.assert_array_equal(resample_systematic(w / w.amax() * 3e38, u[:, 0]).numpy(), ref.numpy())


def test_residual_deterministic_part_and_unbiasedness():
    rng = np.random.default_rng(7)
    m, n_draws = 12, 20000
    w = _random_weights(rng, m, zero_frac=0.2)
    wt = torch.from_numpy(w).expand(n_draws, m).contiguous()
    gen = torch.Generator().manual_seed(1)
    idx = resample_residual(wt, generator=gen)
    counts = torch.nn.functional.one_hot(idx, m).sum(dim=1).double().numpy()  # (n_draws, M)
    floor = np.floor(m * w)
    # every draw keeps at least floor(M w_i) copies
    assert (counts >= floor - 1e-9).all()
    np.testing.assert_array_equal(counts.sum(axis=1), np.full(n_draws, m))
    # unbiased: mean copies = M w, to within 5 standard errors (the frac(M w) Bernoulli-like variance
    # bounds the spread of a nearly-never-drawn particle, whose sample variance may be 0)
    frac = m * w - floor
    se = np.sqrt((counts.var(axis=0) + frac * (1 - frac)) / n_draws)
    assert (np.abs(counts.mean(axis=0) - m * w) <= 5 * se + 1e-9).all()
    # the residual draws only land on particles with a fractional part
    extra = counts - floor
    assert (extra[:, (m * w - floor) == 0] == 0).all()


def test_filterpy_residual_is_biased_ours_is_not():
    # filterpy issue 290: it normalises w - floor(M w) instead of M w - floor(M w).
    m, n_draws = 4, 40000
    w = np.array([0.6, 0.2, 0.15, 0.05])
    rng = np.random.default_rng(0)
    ref_counts = np.zeros(m)
    for _ in range(2000):
        u = rng.random(m)
        idx = _filterpy(fpr.residual_resample, w.copy(), u)
        ref_counts += np.bincount(idx, minlength=m)
    ref_mean = ref_counts / 2000
    gen = torch.Generator().manual_seed(0)
    ours = resample_residual(torch.from_numpy(w).expand(n_draws, m).contiguous(), generator=gen)
    our_mean = torch.nn.functional.one_hot(ours, m).sum(dim=1).double().mean(dim=0).numpy()
    np.testing.assert_allclose(our_mean, m * w, atol=0.02)
    assert np.abs(ref_mean - m * w).max() > 0.1


def test_multinomial_and_stratified_frequencies():
    m, n = 6, 30000
    w = np.array([0.05, 0.25, 0.0, 0.4, 0.1, 0.2])
    gen = torch.Generator().manual_seed(2)
    for fn in (resample_multinomial, resample_stratified, resample_systematic):
        idx = fn(torch.from_numpy(w).expand(n, m).contiguous(), generator=gen)
        freq = torch.bincount(idx.flatten(), minlength=m).double().numpy() / (n * m)
        np.testing.assert_allclose(freq, w, atol=4e-3)


@settings(max_examples=60, deadline=None)
@given(
    w=arrays(np.float64, st.integers(1, 40), elements=st.floats(0, 1e6, allow_subnormal=False)),
    u=st.floats(0, 1, exclude_max=True),
)
def test_systematic_counts_are_floor_or_ceil(w, u):
    if w.sum() <= 0:
        w = np.ones_like(w)
    m = w.size
    idx = resample_systematic(torch.from_numpy(w)[None], torch.tensor([u], dtype=torch.float64))[0]
    assert int(idx.min()) >= 0 and int(idx.max()) < m
    assert bool((torch.from_numpy(w)[idx] > 0).all())
    assert bool((idx[1:] >= idx[:-1]).all())
    counts = np.bincount(idx.numpy(), minlength=m)
    mw = m * w / w.sum()
    assert (counts >= np.floor(mw - 1e-9)).all() and (counts <= np.ceil(mw + 1e-9)).all()


@settings(max_examples=60, deadline=None)
@given(
    w=arrays(np.float32, st.integers(1, 30), elements=st.floats(0, 2.0**100, width=32, allow_subnormal=False)),
    seed=st.integers(0, 2**31),
)
def test_every_scheme_gives_valid_indices(w, seed):
    wt = torch.from_numpy(w)[None]
    positive = wt[0] > 0
    gen = torch.Generator().manual_seed(seed)
    for fn in (resample_multinomial, resample_stratified, resample_systematic, resample_residual):
        if not bool(positive.any()):  # nothing to draw from: refused by name
            with pytest.raises(ValueError, match=r"weights\[0\] has none"):
                fn(wt, generator=gen)
            continue
        idx = fn(wt, generator=gen)
        assert idx.shape == wt.shape and idx.dtype == torch.int64
        assert int(idx.min()) >= 0 and int(idx.max()) < w.size
        assert bool(positive[idx[0]].all())


def test_bad_input():
    w = torch.full((2, 4), 0.25)
    with pytest.raises(ValueError, match="weights"):
        resample_systematic(torch.tensor([[0.5, -0.1, 0.6]]))
    with pytest.raises(ValueError, match="weights"):
        resample_multinomial(torch.zeros(3, 0))
    with pytest.raises(TypeError, match="weights"):
        resample_stratified(torch.ones(2, 4, dtype=torch.int64))
    with pytest.raises(TypeError, match="weights"):
        resample_residual([0.5, 0.5])
    with pytest.raises(ValueError, match="u"):
        resample_multinomial(w, torch.full((2, 3), 0.5))
    with pytest.raises(ValueError, match="u"):
        resample_stratified(w, torch.full((2, 4), 1.0))
    with pytest.raises(ValueError, match="u"):
        resample_systematic(w, torch.full((3,), 0.5))
    with pytest.raises(TypeError, match="u"):
        resample_systematic(w, torch.zeros(2, dtype=torch.int64))


def test_effective_sample_size():
    rng = np.random.default_rng(4)
    w = np.stack([_random_weights(rng, 30) for _ in range(5)])
    ref = 1.0 / (w**2).sum(axis=1)
    np.testing.assert_allclose(effective_sample_size(torch.from_numpy(w)).numpy(), ref, rtol=1e-12)
    np.testing.assert_allclose(effective_sample_size(torch.from_numpy(w * 3.0)).numpy(), ref, rtol=1e-12)
    with np.errstate(divide="ignore"):
        lw = np.log(w) - 5000.0  # every weight underflows in linear form
    ess_log = effective_sample_size(torch.from_numpy(lw), log=True).numpy()
    np.testing.assert_allclose(ess_log, ref, rtol=1e-9)
    assert effective_sample_size(torch.full((1, 7), 0.3)).item() == pytest.approx(7.0)
    assert effective_sample_size(torch.zeros(1, 7)).item() == 0.0
    assert effective_sample_size(torch.full((1, 7), -torch.inf), log=True).item() == 0.0


def test_normalize_log_weights_degenerate_rows():
    lw = torch.tensor([[-1e4, -1e4 - 1.0, -torch.inf], [-7.0, -torch.inf, -torch.inf]], dtype=torch.float64)
    out = normalize_log_weights(lw)
    assert not torch.isnan(out).any()
    np.testing.assert_allclose(torch.logsumexp(out, dim=-1).numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(out[0, :2].exp().numpy(), [1 / (1 + np.exp(-1)), np.exp(-1) / (1 + np.exp(-1))])
    assert out[0, 2].item() == -np.inf and out[1].tolist() == [0.0, -np.inf, -np.inf]
    # the package's rule: -inf is a zero weight; NaN, +inf and a row with no mass are refused by name
    for bad, where in (
        ([[0.0, float("nan"), 1.0]], r"log_weights\[0\]"),
        ([[0.0, 1.0], [torch.inf, 0.0]], r"log_weights\[1\]"),
        ([[0.0, 1.0], [-torch.inf, -torch.inf]], r"log_weights\[1\] has none"),
    ):
        with pytest.raises(ValueError, match=where):
            normalize_log_weights(torch.tensor(bad, dtype=torch.float64))
    with pytest.raises(ValueError, match="M >= 1"):
        normalize_log_weights(torch.zeros(2, 0))
    assert normalize_log_weights(torch.zeros(0, 3)).shape == (0, 3)


def test_filter_fast_systematic_equals_the_exact_one():
    # the particle filter's histogram form of systematic resampling (no binary search)
    from dkpos.tracking.resampling import _systematic_fast

    rng = np.random.default_rng(11)
    for m in (1, 2, 7, 100, 333):
        w = torch.from_numpy(np.stack([_random_weights(rng, m) for _ in range(64)]))
        u = torch.from_numpy(rng.random((64, 1)))
        np.testing.assert_array_equal(_systematic_fast(w, u).numpy(), resample_systematic(w, u[:, 0]).numpy())


@settings(max_examples=60, deadline=None)
@given(
    w=arrays(np.float32, st.integers(1, 50), elements=st.floats(0, 2.0**60, width=32, allow_subnormal=False)),
    u=st.floats(0, 1, exclude_max=True, width=32),
)
def test_filter_fast_systematic_is_valid_in_float32(w, u):
    from dkpos.tracking.resampling import _systematic_fast

    if w.sum() <= 0:
        w = np.ones_like(w)
    idx = _systematic_fast(torch.from_numpy(w)[None], torch.tensor([[u]], dtype=torch.float32))[0]
    assert int(idx.min()) >= 0 and int(idx.max()) < w.size
    assert bool((torch.from_numpy(w)[idx] > 0).all()) and bool((idx[1:] >= idx[:-1]).all())
    counts = np.bincount(idx.numpy(), minlength=w.size)
    mw = w.size * w.astype(np.float64) / w.astype(np.float64).sum()
    assert (counts >= np.floor(mw) - 1).all() and (counts <= np.ceil(mw) + 1).all()  # +-1: float32 round-off
