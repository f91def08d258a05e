"""Hostile-input probes of ``dkpos.tracking``'s particle filter, its C frame and the observations it takes.

The rows of section 3 of the reliability probe (``shared/notes/reliability-probe.md``: ``filter_step``
on an all ``-inf``/NaN state, overflowing process noise, mixed dtypes, the too-small log-weights
buffer of D1), and the rest of each fault class over the filter's public API: every state field,
NaN/inf/empty/wrong-dtype/wrong-device input. The resamplers are probed in ``probes_resampling.py``.
The rule they check is the one stated in the ``dkpos.tracking`` package docstring.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from tests.reliability._probe import register

AREA = "tracking"
NAN, INF = float("nan"), float("inf")

#: ``filter_step``'s three implementations: the fused C frame (the default config, every sequence
#: tracked), the in-place torch path (a resampler the C frame lacks) and the autograd path.
PATHS = ("native", "torch", "autograd")


def _cfg(**kw):
    from dkpos.tracking import ParticleFilterConfig

    return ParticleFilterConfig(**kw)


def _path_cfg(path: str, **kw):
    return _cfg(resampling="multinomial", **kw) if path == "torch" else _cfg(**kw)


def _state(b: int = 2, dtype=torch.float32, cfg=None, obs: float = 100.0):
    """A healthy tracked state after two frames."""
    from dkpos.tracking import filter_step, initial_state

    cfg = cfg or _cfg()
    y = torch.full((b, 2), obs, dtype=dtype)
    st = initial_state(cfg, b, y, None, generator=torch.Generator().manual_seed(0))
    return filter_step(st, y, None, cfg)


def _step(path: str, state, obs, cfg, valid=None, **noise):
    from dkpos.tracking import filter_step

    if path == "autograd":
        noise.setdefault("process_noise_var", torch.tensor(cfg.process_noise_var, requires_grad=True))
    return filter_step(state, obs, valid, cfg, **noise)


def _finite_state(s) -> bool:
    """No NaN anywhere; log-weights ``-inf`` only as zero weights (a row's max is finite)."""
    return (
        bool(torch.isfinite(s.particles).all())
        and bool(torch.isfinite(s.log_weights.amax(dim=-1)).all())
        and not bool(torch.isnan(s.log_weights).any())
        and all(bool(torch.isfinite(getattr(s, f)).all()) for f in ("center", "mean", "ess", "log_likelihood"))
    )


def _finite_track(r) -> bool:
    return all(bool(torch.isfinite(getattr(r, f)).all()) for f in ("center", "mean", "particles", "weights", "ess"))


def _lw(b: int, m: int, value: float, dtype=torch.float32) -> torch.Tensor:
    return torch.full((b, m), value, dtype=dtype)


# --------------------------------------------------------------------------- the filter state (filter_step)

for _path in PATHS:

    def _p_all_minus_inf(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        st = dataclasses.replace(st, log_weights=_lw(2, 100, -INF))
        return _step(path, st, torch.full((2, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}) on a state whose log-weights are all -inf", names="log_weights")(
        _p_all_minus_inf
    )

    def _p_one_row_minus_inf(path=_path):
        cfg = _path_cfg(path)
        st = _state(b=3, cfg=cfg)
        lw = st.log_weights.clone()
        lw[1] = -INF
        return _step(path, dataclasses.replace(st, log_weights=lw), torch.full((3, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}): one sequence's log-weights all -inf names it", names="sequence 1")(
        _p_one_row_minus_inf
    )

    def _p_nan_lw(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        lw = st.log_weights.clone()
        lw[0, 3] = NAN
        return _step(path, dataclasses.replace(st, log_weights=lw), torch.full((2, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}) on a state with a NaN log-weight", names="log_weights")(_p_nan_lw)

    def _p_inf_lw(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        lw = st.log_weights.clone()
        lw[1, 7] = INF
        return _step(path, dataclasses.replace(st, log_weights=lw), torch.full((2, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}) on a state with a +inf log-weight", names="log_weights")(_p_inf_lw)

    def _p_nan_particles(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        x = st.particles.clone()
        x[1, 4, 0] = NAN
        return _step(path, dataclasses.replace(st, particles=x), torch.full((2, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}) on a state with a NaN particle", names="particles")(_p_nan_particles)

    def _p_inf_particles(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        x = st.particles.clone()
        x[0, 0, 1] = -INF
        return _step(path, dataclasses.replace(st, particles=x), torch.full((2, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}) on a state with an infinite particle", names="particles")(_p_inf_particles)

    def _p_short_lw(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        return _step(path, dataclasses.replace(st, log_weights=_lw(2, 5, -math.log(5))), torch.full((2, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}) with log-weights (2,5) instead of (2,100)", names="log_weights")(_p_short_lw)

    def _p_mixed_dtype(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        return _step(path, dataclasses.replace(st, log_weights=st.log_weights.double()), torch.full((2, 2), 100.0), cfg)

    register(AREA, f"filter_step ({_path}) with float64 log-weights and float32 particles", names="log_weights")(
        _p_mixed_dtype
    )

    def _p_noise_overflow(path=_path):
        cfg = _path_cfg(path)
        st = _state(cfg=cfg)
        noise = {"process_noise_var": torch.tensor(1e40, dtype=torch.float64, requires_grad=path == "autograd")}
        return _step(path, st, torch.full((2, 2), 100.0), cfg, **noise)

    register(AREA, f"filter_step ({_path}) with process_noise_var = 1e40 in float32", names="process_noise_var")(
        _p_noise_overflow
    )

    def _p_r_underflow(path=_path):
        cfg = _path_cfg(path)
        return _step(path, _state(cfg=cfg), torch.full((2, 2), 100.0), cfg, measurement_noise_var=1e-41)

    register(
        AREA,
        f"filter_step ({_path}) with a subnormal measurement_noise_var in float32",
        names="measurement_noise_var",
    )(_p_r_underflow)

    def _p_missing_one(path=_path):
        cfg = _path_cfg(path)
        obs = torch.tensor([[100.0, 100.0], [3e30, -3e30], [NAN, 100.0]])
        return _step(path, _state(b=3, cfg=cfg), obs, cfg)

    register(
        AREA,
        f"filter_step ({_path}): observations no particle explains or NaN are missing ones",
        ok=lambda s: _finite_state(s) and s.observed.tolist() == [True, False, False],
    )(_p_missing_one)

    def _p_empty(path=_path):
        cfg = _path_cfg(path)
        return _step(path, _state(b=0, cfg=cfg), torch.zeros(0, 2), cfg)

    register(AREA, f"filter_step ({_path}) with an empty batch", ok=lambda s: s.center.shape == (0, 2))(_p_empty)

    def _p_m1(path=_path):
        cfg = _path_cfg(path, num_particles=1)
        return _step(path, _state(cfg=cfg), torch.full((2, 2), 101.0), cfg)

    register(AREA, f"filter_step ({_path}) with M = 1", ok=_finite_state)(_p_m1)

    def _p_float64(path=_path):
        cfg = _path_cfg(path, motion_model="position_velocity")
        return _step(path, _state(b=3, dtype=torch.float64, cfg=cfg), torch.full((3, 2), 99.0), cfg)

    register(AREA, f"filter_step ({_path}) position_velocity in float64", ok=_finite_state)(_p_float64)


#: The other fields of ``ParticleFilterState``, each broken in one way (shape, dtype, value).
_FIELD_BREAKS = {
    "tracked": [("(3,)", lambda s: torch.ones(3, dtype=torch.bool)), ("float", lambda s: s.tracked.float())],
    "center": [("(2,3)", lambda s: torch.zeros(2, 3))],
    "mean": [("(2,)", lambda s: torch.zeros(2))],
    "ess": [("(2,2)", lambda s: torch.zeros(2, 2))],
    "resampled": [("int", lambda s: s.resampled.long())],
    "observed": [("(1,)", lambda s: torch.ones(1, dtype=torch.bool))],
    "log_likelihood": [
        ("NaN", lambda s: torch.full((2,), NAN)),
        ("(3,)", lambda s: torch.zeros(3)),
        ("float64", lambda s: s.log_likelihood.double()),
    ],
    "rejected": [("(2,1)", lambda s: torch.zeros(2, 1, dtype=torch.bool))],
    "misses": [("float", lambda s: s.misses.float()), ("negative", lambda s: torch.full((2,), -1))],
    "particles": [("(2,100)", lambda s: torch.zeros(2, 100)), ("int", lambda s: s.particles.long())],
    "log_weights": [("(2,100,1)", lambda s: s.log_weights[..., None]), ("on meta", lambda s: s.log_weights.to("meta"))],
}

for _field, _breaks in _FIELD_BREAKS.items():
    for _how, _make in _breaks:

        def _p_field(field=_field, make=_make):
            from dkpos.tracking import filter_step

            cfg = _cfg()
            st = _state(cfg=cfg)
            return filter_step(dataclasses.replace(st, **{field: make(st)}), torch.full((2, 2), 100.0), None, cfg)

        register(AREA, f"filter_step with state.{_field} {_how}", names=_field)(_p_field)


@register(AREA, "filter_step with state.generator not a Generator", names="generator")
def _():
    from dkpos.tracking import filter_step

    st = _state()
    return filter_step(dataclasses.replace(st, generator=42), torch.full((2, 2), 100.0), None, _cfg())


@register(AREA, "filter_step with a state that is not a ParticleFilterState", names="state")
def _():
    from dkpos.tracking import filter_step

    return filter_step({"particles": torch.zeros(2, 100, 2)}, torch.zeros(2, 2), None, _cfg())


@register(AREA, "filter_step with a cfg that is not a ParticleFilterConfig", names="cfg")
def _():
    from dkpos.tracking import filter_step

    return filter_step(_state(), torch.zeros(2, 2), None, {"num_particles": 100})


@register(AREA, "filter_step with obs on another device", names="obs")
def _():
    from dkpos.tracking import filter_step

    return filter_step(_state(), torch.zeros(2, 2, device="meta"), None, _cfg())


@register(AREA, "filter_step with valid on another device", names="valid")
def _():
    from dkpos.tracking import filter_step

    return filter_step(_state(), torch.zeros(2, 2), torch.ones(2, dtype=torch.bool, device="meta"), _cfg())


@register(AREA, "filter_step with int64 obs", names="obs")
def _():
    from dkpos.tracking import filter_step

    return filter_step(_state(), torch.zeros(2, 2, dtype=torch.int64), None, _cfg())


@register(AREA, "filter_step with a NaN process_noise_var tensor", names="process_noise_var")
def _():
    from dkpos.tracking import filter_step

    return filter_step(_state(), torch.zeros(2, 2), None, _cfg(), process_noise_var=torch.tensor(NAN))


@register(AREA, "filter_step with an infinite velocity_noise_var", names="velocity_noise_var")
def _():
    from dkpos.tracking import filter_step

    cfg = _cfg(motion_model="position_velocity")
    return filter_step(_state(cfg=cfg), torch.zeros(2, 2), None, cfg, velocity_noise_var=INF)


@register(
    AREA,
    "filter_step on unnormalised but finite log-weights",
    ok=lambda s: _finite_state(s) and abs(float(torch.logsumexp(s.log_weights, -1).abs().max())) < 1e-4,
)
def _():
    from dkpos.tracking import filter_step

    st = _state()
    st = dataclasses.replace(st, log_weights=st.log_weights + 1e3)
    return filter_step(st, torch.full((2, 2), 100.0), None, _cfg())


@register(AREA, "filter_step: the D1 reproducer's (1,4) log-weights buffer", names="log_weights")
def _():
    from dkpos.tracking import filter_step

    st = _state()
    lw = torch.full((1, 4), -math.log(4))
    return filter_step(dataclasses.replace(st, log_weights=lw), torch.full((2, 2), 100.0), None, _cfg())


@register(AREA, "filter_step: a (2,100) stride-0 view of a 1-element buffer as log-weights", ok=_finite_state)
def _():
    from dkpos.tracking import filter_step

    st = _state()
    lw = torch.zeros(1).expand(2, 100)  # stride 0: the right shape over one element of storage
    return filter_step(dataclasses.replace(st, log_weights=lw), torch.full((2, 2), 100.0), None, _cfg())


@register(AREA, "ParticleFilter.step on a NaN state", names="log_weights")
def _():
    from dkpos.tracking import ParticleFilter

    pf = ParticleFilter()
    st = pf.initial_state(2, torch.full((2, 2), 50.0))
    return pf.step(dataclasses.replace(st, log_weights=_lw(2, 100, NAN)), torch.full((2, 2), 50.0))


# --------------------------------------------------------------------------- initial_state, run_filter, module


@register(AREA, "initial_state with a NaN prior_position", names="prior_position")
def _():
    from dkpos.tracking import initial_state

    return initial_state(_cfg(prior_position=(NAN, 0.0)), 2)


@register(AREA, "initial_state with an infinite init_position_var", names="init_position_var")
def _():
    from dkpos.tracking import initial_state

    return initial_state(_cfg(init_position_var=INF), 2, torch.zeros(2, 2))


@register(AREA, "initial_state with init_velocity_var 1e40 in float32", names="init_velocity_var")
def _():
    from dkpos.tracking import initial_state

    cfg = _cfg(motion_model="position_velocity", init_velocity_var=1e40)
    return initial_state(cfg, 2, torch.zeros(2, 2))


@register(AREA, "initial_state with an int dtype", names="dtype")
def _():
    from dkpos.tracking import initial_state

    return initial_state(_cfg(), 2, dtype=torch.int64)


@register(AREA, "initial_state with first_valid of the wrong shape", names="valid")
def _():
    from dkpos.tracking import initial_state

    return initial_state(_cfg(), 2, torch.zeros(2, 2), torch.ones(3, dtype=torch.bool))


@register(AREA, "initial_state with a batch_size that is a float", names="batch_size")
def _():
    from dkpos.tracking import initial_state

    return initial_state(_cfg(), 2.0)


@register(AREA, "initial_state with NaN first observations", ok=lambda s: not s.tracked.any() and _finite_state(s))
def _():
    from dkpos.tracking import initial_state

    return initial_state(_cfg(), 2, torch.full((2, 2), NAN))


@register(AREA, "run_filter with process_noise_var = 1e40 in float32", names="process_noise_var")
def _():
    from dkpos.tracking import run_filter

    return run_filter(torch.full((2, 4, 2), 100.0), None, _cfg(process_noise_var=1e40))


@register(AREA, "run_filter with an infinite measurement_noise_var", names="measurement_noise_var")
def _():
    from dkpos.tracking import run_filter

    return run_filter(torch.full((2, 4, 2), 100.0), None, _cfg(), measurement_noise_var=INF)


@register(AREA, "run_filter with observations all NaN", ok=lambda r: _finite_track(r) and not r.tracked.any())
def _():
    from dkpos.tracking import run_filter

    return run_filter(torch.full((2, 4, 2), NAN), None, _cfg())


@register(
    AREA,
    "run_filter: one sequence whose observations explain no particle",
    ok=lambda r: _finite_track(r) and r.observed[0].all() and not r.observed[1, 1:].any(),
)
def _():
    from dkpos.tracking import run_filter

    obs = torch.full((2, 5, 2), 100.0)
    obs[1, 1:] = 3e30  # squared distances overflow float32: every likelihood is 0
    return run_filter(obs, None, _cfg(), generator=torch.Generator().manual_seed(0))


@register(
    AREA,
    "run_filter with M = 1, T = 1 and B = 0 and 1",
    ok=lambda r: r[0].center.shape == (0, 1, 2) and _finite_track(r[1]),
)
def _():
    from dkpos.tracking import run_filter

    cfg = _cfg(num_particles=1)
    return run_filter(torch.zeros(0, 1, 2), None, cfg), run_filter(torch.zeros(1, 1, 2), None, cfg)


@register(AREA, "run_filter with valid on another device", names="valid")
def _():
    from dkpos.tracking import run_filter

    return run_filter(torch.zeros(2, 3, 2), torch.ones(2, 3, dtype=torch.bool, device="meta"), _cfg())


@register(AREA, "run_filter with a generator that is not a Generator", names="generator")
def _():
    from dkpos.tracking import run_filter

    return run_filter(torch.zeros(2, 3, 2), None, _cfg(), generator=0)


@register(AREA, "run_filter with a huge prior_position in float32", names="prior_position")
def _():
    from dkpos.tracking import run_filter

    return run_filter(torch.full((2, 3, 2), NAN), None, _cfg(prior_position=(1e39, 0.0)))


@register(AREA, "ParticleFilter(learnable_noise) with process_noise_var 1e40 in float32", names="process_noise_var")
def _():
    from dkpos.tracking import ParticleFilter

    return ParticleFilter(_cfg(process_noise_var=1e40, learnable_noise=True))(torch.full((2, 3, 2), 100.0))


@register(AREA, "observations_from_masks with a NaN soft mask", names="masks")
def _():
    from dkpos.vision import observations_from_masks

    m = torch.zeros(1, 2, 1, 6, 6)
    m[0, 0, 0, 2:4, 2:4] = NAN
    return observations_from_masks(m)


@register(AREA, "observations_from_masks with a soft mask above 1", names="masks")
def _():
    from dkpos.vision import observations_from_masks

    m = torch.zeros(1, 2, 1, 6, 6)
    m[0, 0, 0, 2:4, 2:4] = 7.0
    return observations_from_masks(m)


@register(AREA, "observations_from_masks with 0x0 frames", ok=lambda r: r[0].shape == (1, 2, 2) and not r[1].any())
def _():
    from dkpos.vision import observations_from_masks

    return observations_from_masks(torch.zeros(1, 2, 1, 0, 0, dtype=torch.bool))


# --------------------------------------------------------------------------- configs changed after their checks


def _mutated(**changes):
    """A config whose fields were set after ``__post_init__`` checked them (a plain dataclass allows it)."""
    cfg = _cfg()
    for name, value in changes.items():
        setattr(cfg, name, value)
    return cfg


@register(AREA, "initial_state with init_position_var set to inf after construction", names="init_position_var")
def _():
    from dkpos.tracking import initial_state

    return initial_state(_mutated(init_position_var=INF), 2, torch.zeros(2, 2))


@register(AREA, "run_filter with prior_position set to NaN after construction", names="prior_position")
def _():
    from dkpos.tracking import run_filter

    return run_filter(torch.full((2, 3, 2), NAN), None, _mutated(prior_position=(NAN, 0.0)))


@register(AREA, "filter_step with process_noise_var set to 1e40 after construction", names="process_noise_var")
def _():
    from dkpos.tracking import filter_step

    cfg = _cfg()
    st = _state(cfg=cfg)
    cfg.process_noise_var = 1e40
    return filter_step(st, torch.full((2, 2), 100.0), None, cfg)


@register(AREA, "ParticleFilter.step with a state that is not a ParticleFilterState", names="state")
def _():
    from dkpos.tracking import ParticleFilter

    return ParticleFilter().step({"particles": torch.zeros(2, 100, 2)}, torch.zeros(2, 2))
