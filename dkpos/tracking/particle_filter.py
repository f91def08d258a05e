"""Batched particle filter for the end-effector centre (paper, "End-effector state estimation").

The paper tracks the end-effector's image position, observed as the centroid of its moving region,
with a sequential importance-resampling filter: ``M = 100`` particles, process noise covariance 10
and measurement noise covariance 1 (pixels^2); the estimate is the particles' geometric centre (the
EEC, its Figure 9). This module runs that filter on ``B`` sequences at once: every operation is over
the batch, the only loop is over time. Its settings and state are in :mod:`~dkpos.tracking._pf_core`.

Model (pixels, one frame per step): ``"position"`` (the paper's) ``x_t = x_{t-1} + w``,
``w ~ N(0, q I)``; ``"position_velocity"``, state ``(u, v, du, dv)``: ``p_t = p_{t-1} + v_{t-1} + w_p``,
``v_t = v_{t-1} + w_v``. Observation ``y_t = p_t + e``, ``e ~ N(0, r I)``, in frames that have one.

Per frame and sequence (:func:`_step_general`, in this order): start on the first valid observation
(the cloud drawn around it, Figure 9a); otherwise predict, gate the observation (``cfg.gate``; after
``reinit_after`` gated frames in a row the cloud is re-drawn on it: the track was lost), weight by
the likelihood (in log space), take the weighted mean and the effective sample size, resample when
it falls below ``resample_threshold * M``, take the geometric centre. Before its first valid
observation a sequence reports ``prior_position`` with ``tracked = False``; no output is ever NaN.

Gradients: the process noise enters by reparameterisation (``x + sqrt(q) eps``), so the estimates
are differentiable in the noise variances and the observations. Hard resampling passes gradients
along the particles' paths only; ``"soft"`` carries them in the weights too (so it reaches ``mean``),
``"ot"`` moves the particles (so it reaches ``center`` as well).

Randomness: per frame the process noise ``(B,D,M)``, then the hard resampler's uniforms, whatever
the data (a starting sequence takes its cloud from its unused process noise; only a re-initialisation
after the gate lost the track draws more), so one generator gives the same result frame by frame
(:func:`filter_step`) and over whole sequences (:func:`run_filter`). Without autograd and with hard
resampling a frame runs in place or in one fused C pass (:mod:`~dkpos.tracking._engines`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from dkpos._checks import check_floating, check_shape, check_tensor
from dkpos.tracking._engines import _native_applies, native_available, run_in_place, step_in_place
from dkpos.tracking._pf_core import (
    ParticleFilterConfig,
    ParticleFilterState,
    _check_config,
    _check_generator,
    _check_obs,
    _check_state,
    _cloud,
    _draw_cloud,
    _frame_draws,
    _gate,
    _obs_limit,
    _variances,
)
from dkpos.tracking.differentiable import ot_resample, soft_resample
from dkpos.tracking.resampling import _draw_indices

__all__ = [
    "ParticleFilterConfig",
    "ParticleFilterState",
    "TrackResult",
    "ParticleFilter",
    "initial_state",
    "filter_step",
    "run_filter",
    "native_available",
]


@dataclass
class TrackResult:
    """Output of :class:`ParticleFilter` over whole sequences.

    Attributes:
        center: ``(B,T,2)`` geometric centre of the particles per frame (the paper's EEC), pixels.
        mean: ``(B,T,2)`` weighted mean of the particles per frame (before resampling), pixels.
        particles: ``(B,T,M,D)`` the particle clouds after each frame (for plots); a
            view of component-major storage (``(T,B,D,M)`` from the in-place path,
            ``(B,T,D,M)`` with autograd or soft/OT resampling): ``.contiguous()`` for a copy.
        weights: ``(B,T,M)`` their normalised weights (likewise a view).
        ess: ``(B,T)`` effective sample size before resampling.
        observed: ``(B,T)`` bool, whether the frame's observation was used (valid, finite, not gated out).
        rejected: ``(B,T)`` bool, whether the frame's observation was gated out (``cfg.gate``).
        tracked: ``(B,T)`` bool, whether the sequence had been initialised by then.
        resampled: ``(B,T)`` bool, whether the frame resampled.
        log_likelihood: ``(B,)`` log marginal likelihood of the used observations.
        observations: ``(B,T,2)`` the observations the filter saw (NaN where none).
    """

    center: Tensor
    mean: Tensor
    particles: Tensor
    weights: Tensor
    ess: Tensor
    observed: Tensor
    rejected: Tensor
    tracked: Tensor
    resampled: Tensor
    log_likelihood: Tensor
    observations: Tensor


def initial_state(
    cfg: ParticleFilterConfig,
    batch_size: int,
    first_obs: Tensor | None = None,
    first_valid: Tensor | None = None,
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> ParticleFilterState:
    """State after the first frame: clouds drawn around the valid first observations.

    Args:
        cfg: the filter settings.
        batch_size: ``B``.
        first_obs: ``(B,2)`` first observations (pixels), or ``None`` for none.
        first_valid: ``(B,)`` bool, or ``None`` for "all valid" (non-finite
            observations count as missing either way).
        generator: random generator kept in the state for the following steps.
        dtype, device: of the state; default those of ``first_obs`` (float32/cpu without it).

    Returns:
        The state; sequences without a valid first observation sit at
        ``cfg.prior_position`` with ``tracked = False`` until they get one.
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 0:
        raise ValueError(f"batch_size: expected a non-negative int, got {batch_size!r}")
    if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise TypeError(f"dtype: expected a floating torch.dtype or None, got {dtype!r}")
    if first_obs is None:
        dtype = dtype or torch.get_default_dtype()
        first_obs = torch.full((batch_size, 2), float("nan"), dtype=dtype, device=device)
        if first_valid is None:
            first_valid = torch.zeros(batch_size, dtype=torch.bool, device=first_obs.device)
    else:
        check_tensor("first_obs", first_obs)
        check_floating("first_obs", first_obs)
        first_obs = first_obs.to(dtype=dtype or first_obs.dtype, device=device or first_obs.device)
        if first_valid is not None and device is not None:
            first_valid = check_tensor("first_valid", first_valid).to(first_obs.device)
    y, v = _check_obs(first_obs, first_valid, batch_size, name="first_obs")
    _check_config(cfg, y.dtype)
    _check_generator("generator", generator, y.device)
    b, m, d = batch_size, cfg.num_particles, cfg.state_dim
    prior = torch.tensor(cfg.prior_position, dtype=y.dtype, device=y.device).expand(b, 2)
    rest = torch.zeros((b, d, m), dtype=y.dtype, device=y.device)
    rest[:, :2] = prior[:, :, None]
    y_safe = torch.where(v[:, None], y, prior)
    cloud = _draw_cloud(y_safe, cfg, generator) if bool(v.any()) else rest
    xs = torch.where(v[:, None, None], cloud, rest)
    particles = xs.transpose(1, 2)  # (B,M,D) view of the component-major storage
    lw = torch.full((b, m), -math.log(m), dtype=y.dtype, device=y.device)
    center = xs[:, :2].mean(dim=-1)
    zeros_b = torch.zeros(b, dtype=torch.bool, device=y.device)
    return ParticleFilterState(
        particles=particles,
        log_weights=lw,
        tracked=v.clone(),
        center=center,
        mean=center,
        ess=torch.full((b,), float(m), dtype=y.dtype, device=y.device),
        resampled=zeros_b,
        observed=v.clone(),
        log_likelihood=torch.zeros(b, dtype=y.dtype, device=y.device),
        rejected=zeros_b,
        misses=torch.zeros(b, dtype=torch.int64, device=y.device),
        generator=generator,
    )


def filter_step(
    state: ParticleFilterState,
    obs: Tensor,
    valid: Tensor | None,
    cfg: ParticleFilterConfig,
    process_noise_var: float | Tensor | None = None,
    measurement_noise_var: float | Tensor | None = None,
    velocity_noise_var: float | Tensor | None = None,
) -> ParticleFilterState:
    """Advance every sequence by one frame (predict, update, resample) and return the new state.

    Args:
        state: the state after the previous frame (every field is checked, see Raises).
        obs: ``(B,2)`` floating observations (pixels), cast to the state's dtype; entries with
            ``valid`` False, non-finite values or coordinates beyond any image (``sqrt(finfo.max)/4``)
            are missing ones (predict only), as is one that explains no particle.
        valid: ``(B,)`` bool, or ``None`` for all valid.
        cfg: the filter settings.
        process_noise_var, measurement_noise_var, velocity_noise_var: scalar
            variances (px^2) overriding ``cfg``; tensors carry gradients.

    Returns:
        The new state (``state.center`` is the EEC estimate ``(B,2)``).

    Raises:
        TypeError, ValueError: naming the field or argument: a state field of the wrong shape
            (against ``B``, ``M``, ``D`` of ``state.particles`` and ``cfg``), dtype (the
            particles' for the floating fields) or device; non-finite particles; a sequence
            whose log-weights hold NaN or ``+inf``, or are all ``-inf`` (no particle of positive
            weight: the sequence index is named); a non-finite log-likelihood; a variance that
            is not positive, finite and normal in the state's dtype (e.g. 1e40 in float32).
    """
    if not isinstance(cfg, ParticleFilterConfig):
        raise TypeError(f"cfg: expected a ParticleFilterConfig, got {type(cfg).__name__}")
    x_prev = _check_state(state, cfg)
    _check_config(cfg, x_prev.dtype)
    y, v = _check_obs(obs, valid, x_prev.shape[0], like=x_prev)
    q, r, qv = _variances(cfg, x_prev, process_noise_var, measurement_noise_var, velocity_noise_var)
    return _step(state, y, v, cfg, q, r, qv)


def _step(
    state: ParticleFilterState, y: Tensor, v: Tensor, cfg: ParticleFilterConfig, q: Tensor, r: Tensor, qv: Tensor
) -> ParticleFilterState:
    """:func:`filter_step` on checked input: ``y (B,2)``, ``v (B,)`` already and-ed with finiteness.

    Every entry point goes through here, so :func:`filter_step` frame by frame and
    :func:`run_filter` agree bit for bit: without autograd and with hard resampling (tracking,
    benchmarks, the pipeline) the frame runs in place or in C
    (:func:`~dkpos.tracking._engines.step_in_place`), otherwise :func:`_step_general`; the two agree
    up to round-off.
    """
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in (state.particles, y, q, r, qv, state.log_weights))
    if not grad and cfg.resampling not in ("soft", "ot"):
        return step_in_place(state, y, v, cfg, q, r, qv)
    return _step_general(state, y, v, cfg, q, r, qv)


def _predict(xs_prev: Tensor, eps: Tensor, q: Tensor, qv: Tensor) -> Tensor:
    """The motion model on component-major particles ``(B,D,M)``, reparameterised (gradients reach ``q``)."""
    if xs_prev.shape[1] == 2:
        return xs_prev + eps * torch.sqrt(q)
    pos = xs_prev[:, :2] + xs_prev[:, 2:] + eps[:, :2] * torch.sqrt(q)
    vel = xs_prev[:, 2:] + eps[:, 2:] * torch.sqrt(qv)
    return torch.cat([pos, vel], dim=1)


def _update(
    pos_pred: Tensor, lw_prev: Tensor, y: Tensor, use: Tensor, r: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Weight by the Gaussian likelihood, in log space: ``(use, log-weights, weights, log-likelihood)``.

    One exp pass gives the normalised weights, the log-normaliser and (by the caller) the ESS. A row
    without a used observation has its likelihood scale set to 0, so it comes out as its (already
    normalised) previous weights; so does one whose observation explains no particle (every
    log-likelihood ``-inf``), which then counts as missing.
    """
    all_use = bool(use.all())
    y_safe = y if all_use else torch.where(use[:, None], y, torch.zeros_like(y))
    diff = pos_pred - y_safe[:, :, None]
    diff = diff * diff
    sq = diff[:, 0] + diff[:, 1]  # (B,M)
    scale = (0.5 / r) if all_use else (0.5 / r) * use.to(sq.dtype)[:, None]
    joint = lw_prev - sq * scale  # (B,M); the log-normaliser of r is added to the likelihood below
    peak = joint.amax(dim=-1, keepdim=True).detach()
    finite_peak = bool(torch.isfinite(peak).all())
    if not finite_peak:  # an observation so far that every log-likelihood is -inf: treated as missing
        bad = ~torch.isfinite(peak)
        use = use & ~bad[:, 0]
        joint = torch.where(bad, lw_prev, joint)
        peak = torch.where(bad, joint.amax(dim=-1, keepdim=True).detach(), peak)
    e = torch.exp(joint - peak)
    total = e.sum(dim=-1, keepdim=True)
    log_norm = peak + torch.log(total)
    w = e / total
    lw = joint - log_norm
    step_ll = log_norm[:, 0] - torch.log(2 * math.pi * r)
    if not (all_use and finite_peak):
        step_ll = torch.where(use, step_ll, torch.zeros_like(step_ll))
    return use, lw, w, step_ll


def _resample(
    xs: Tensor,
    lw: Tensor,
    w: Tensor,
    cfg: ParticleFilterConfig,
    generator: torch.Generator | None,
    need: Tensor | None,
    u: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Resample component-major particles ``xs (B,D,M)`` where ``need (B,)`` is True (all when ``None``).

    ``u``: the hard resampler's uniforms (see :func:`_frame_draws`).
    """
    m = xs.shape[2]
    if cfg.resampling in ("ot", "soft"):
        x = xs.transpose(1, 2)
        if cfg.resampling == "ot":
            x_res, lw_res = ot_resample(x, lw, epsilon=cfg.ot_epsilon, iterations=cfg.ot_iterations)
        else:
            x_res, lw_res = soft_resample(x, lw, alpha=cfg.soft_alpha, method=cfg.soft_method, generator=generator)
        xs_res = x_res.transpose(1, 2).contiguous()
        if need is None:
            return xs_res, lw_res
        return torch.where(need[:, None, None], xs_res, xs), torch.where(need[:, None], lw_res, lw)
    idx = _draw_indices(w.detach(), cfg.resampling, generator, u)
    if need is None:
        lw_new = torch.full_like(lw, -math.log(m))
    else:  # rows that keep their particles gather themselves
        idx = torch.where(need[:, None], idx, torch.arange(m, device=idx.device))
        lw_new = torch.where(need[:, None], -math.log(m), lw)
    return torch.gather(xs, 2, idx[:, None, :].expand(-1, xs.shape[1], -1)), lw_new


def _step_general(
    state: ParticleFilterState, y: Tensor, v: Tensor, cfg: ParticleFilterConfig, q: Tensor, r: Tensor, qv: Tensor
) -> ParticleFilterState:
    """:func:`_step` with autograd and any resampling (out of place, so gradients flow)."""
    xs_prev = state.particles.transpose(1, 2)
    b, d, m = xs_prev.shape
    gen = state.generator
    tracked = state.tracked
    lw_prev = state.log_weights
    all_tracked = bool(tracked.all())

    # predict; untracked sequences stay put at the prior
    eps, u = _frame_draws(cfg, b, gen, xs_prev.dtype, xs_prev.device)
    xs_pred = _predict(xs_prev, eps, q, qv)
    if not all_tracked:
        xs_pred = torch.where(tracked[:, None, None], xs_pred, xs_prev)
    pos_pred = xs_pred[:, :2]  # (B,2,M)

    # gate the observation, then weight by its likelihood
    use, rejected = _gate(cfg, pos_pred, lw_prev, y, v, v & tracked, r)
    misses = torch.where(rejected, state.misses + 1, torch.where(use, torch.zeros_like(state.misses), state.misses))
    use, lw, w, step_ll = _update(pos_pred, lw_prev, y, use, r)
    mean = torch.bmm(pos_pred, w[:, :, None])[..., 0]
    ess = 1.0 / (w * w).sum(dim=-1)

    # resample where the cloud has degenerated
    need = tracked & (ess < cfg.resample_threshold * m)
    if bool(need.any()):
        xs_new, lw_new = _resample(xs_pred, lw, w, cfg, gen, None if bool(need.all()) else need, u)
    else:
        xs_new, lw_new = xs_pred, lw

    # (re)initialise sequences whose first valid observation is this one, or that lost the track
    lost = rejected & (misses >= cfg.reinit_after)
    any_lost = bool(lost.any()) if cfg.gate is not None else False
    start = (v & ~tracked) | lost
    any_start = (not all_tracked or any_lost) and bool(start.any())
    if any_lost:
        misses = torch.where(lost, torch.zeros_like(misses), misses)
    if any_start:  # a new track's cloud comes from its unused process noise; a lost track's is drawn afresh
        y_start = torch.where(start[:, None], y, torch.zeros_like(y))
        cloud = _draw_cloud(y_start, cfg, gen) if any_lost else _cloud(y_start, eps, cfg)
        xs_new = torch.where(start[:, None, None], cloud, xs_new)
        lw_new = torch.where(start[:, None], torch.full_like(lw_new, -math.log(m)), lw_new)

    # the estimate: the geometric centre of the cloud
    center = xs_new[:, :2].mean(dim=-1)
    if any_start:
        mean = torch.where(start[:, None], center, mean)
        ess = torch.where(start, torch.full_like(ess, float(m)), ess)
    return ParticleFilterState(
        particles=xs_new.transpose(1, 2),
        log_weights=lw_new,
        tracked=tracked | start,
        center=center,
        mean=mean,
        ess=ess,
        resampled=need,
        observed=use | start,
        log_likelihood=state.log_likelihood + step_ll,
        rejected=rejected & ~lost,
        misses=misses,
        generator=gen,
    )


def run_filter(
    observations: Tensor,
    valid: Tensor | None,
    cfg: ParticleFilterConfig,
    generator: torch.Generator | None = None,
    process_noise_var: float | Tensor | None = None,
    measurement_noise_var: float | Tensor | None = None,
    velocity_noise_var: float | Tensor | None = None,
    prefetch: bool | None = None,
    native: bool | None = None,
) -> TrackResult:
    """Filter whole sequences: :func:`initial_state` on frame 0, then :func:`filter_step` per frame.

    Args:
        observations: ``(B,T,2)`` motion-blob centroids ``(u, v)``, pixels; ``T >= 1``.
        valid: ``(B,T)`` bool (frame has a motion blob), or ``None`` for all
            valid; non-finite observations (and those beyond any image, see
            :func:`filter_step`) count as missing.
        cfg: the filter settings.
        generator: random generator (``None``: torch's global one).
        process_noise_var, measurement_noise_var, velocity_noise_var: see :func:`filter_step`.
        prefetch: draw the frames' random numbers ahead in a background thread (the same
            numbers in the same order, so the result is identical); ``None``: on CPU when it
            has more cores than torch's intra-op threads (``torch.get_num_threads()``). Used
            only without autograd, with hard resampling and no gate.
        native: run the frames where every sequence is tracked through the fused C frame
            (:func:`native_available`; CPU, float32/float64, no autograd, no gate, systematic
            or stratified resampling), the same numbers up to round-off; ``None``: wherever
            it applies; ``False``: torch only; ``True``: insist (``RuntimeError`` otherwise).

    Returns:
        A :class:`TrackResult`, equal to what :func:`initial_state` and :func:`filter_step`
        give frame by frame with the same generator.
    """
    y = check_shape("observations", observations, ["B", "T", 2], expected="(B,T,2)")
    check_floating("observations", y)
    _check_config(cfg, y.dtype)
    b, t = y.shape[:2]
    if t < 1:
        raise ValueError("observations: expected at least one frame (T >= 1), got T = 0")
    if valid is None:
        valid = torch.ones((b, t), dtype=torch.bool, device=y.device)
    v = check_shape("valid", valid, [b, t], expected=f"(B,T) = ({b},{t})")
    if v.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool tensor, got {v.dtype}")
    if v.device != y.device:
        raise ValueError(f"valid: expected the observations' device {y.device}, got {v.device}")
    _check_generator("generator", generator, y.device)
    v = v & (y.abs() <= _obs_limit(y.dtype)).all(dim=-1)  # see _check_obs
    state = initial_state(cfg, b, y[:, 0], v[:, 0], generator=generator)
    q, r, qv = _variances(cfg, y, process_noise_var, measurement_noise_var, velocity_noise_var)
    grad = torch.is_grad_enabled() and any(x.requires_grad for x in (y, q, r, qv))
    if native and not _native_applies(cfg, y, grad):
        raise RuntimeError(
            "native=True: the fused C frame needs the built extension (native_available()), CPU "
            "float32/float64 input, no autograd, no gate and systematic or stratified resampling"
        )
    if grad or cfg.resampling in ("soft", "ot"):
        states = [state]
        for k in range(1, t):
            state = _step(state, y[:, k], v[:, k], cfg, q, r, qv)
            states.append(state)
        # the clouds are stored component-major (B,T,D,M) and exposed as the (B,T,M,D) view
        particles = torch.stack([s.particles.transpose(1, 2) for s in states], dim=1).transpose(2, 3)
        weights = torch.exp(torch.stack([s.log_weights for s in states], dim=1))
    else:
        states, particles, weights = run_in_place(state, y, v, cfg, q, r, qv, generator, prefetch, native)
        state = states[-1]

    def stack(attr: str) -> Tensor:
        return torch.stack([getattr(s, attr) for s in states], dim=1)

    return TrackResult(
        center=stack("center"),
        mean=stack("mean"),
        particles=particles,
        weights=weights,
        ess=stack("ess"),
        observed=stack("observed"),
        rejected=stack("rejected"),
        tracked=stack("tracked"),
        resampled=stack("resampled"),
        log_likelihood=state.log_likelihood,
        observations=torch.where(v[..., None], y, torch.full_like(y, float("nan"))),
    )


def _log_param(value: float, learnable: bool) -> Tensor:
    t = torch.tensor(math.log(value), dtype=torch.float64)
    return nn.Parameter(t) if learnable else t


class ParticleFilter(nn.Module):
    """The paper's particle filter over ``B`` sequences (see the module docstring).

    With ``cfg.learnable_noise`` the three noise variances are parameters
    (stored as logs: ``log_process_noise_var``, ...), trainable through the
    reparameterised prediction, the likelihood and ``"soft"``/``"ot"``
    resampling, e.g. by :func:`~dkpos.tracking.mixture_likelihood_loss` or by
    ``-TrackResult.log_likelihood``. It takes observations; from motion masks, the vision stage's
    ``observations_from_masks`` makes them: ``pf(*observations_from_masks(masks))``.

    Example:
        >>> pf = ParticleFilter(ParticleFilterConfig())
        >>> res = pf(obs, valid, generator=torch.Generator().manual_seed(0))
        >>> res.center  # (B,T,2)
    """

    def __init__(self, cfg: ParticleFilterConfig | None = None):
        super().__init__()
        self.cfg = cfg if cfg is not None else ParticleFilterConfig()
        for name in ("process_noise_var", "measurement_noise_var", "velocity_noise_var"):
            p = _log_param(getattr(self.cfg, name), self.cfg.learnable_noise)
            if isinstance(p, nn.Parameter):
                self.register_parameter("log_" + name, p)
            else:
                self.register_buffer("log_" + name, p)

    @property
    def process_noise_var(self) -> Tensor:
        """Scalar process noise variance (px^2)."""
        return torch.exp(self.log_process_noise_var)

    @property
    def measurement_noise_var(self) -> Tensor:
        """Scalar measurement noise variance (px^2)."""
        return torch.exp(self.log_measurement_noise_var)

    @property
    def velocity_noise_var(self) -> Tensor:
        """Scalar velocity noise variance of ``"position_velocity"`` (px^2/frame^2)."""
        return torch.exp(self.log_velocity_noise_var)

    def _noise(self, like: Tensor) -> dict[str, Tensor]:
        return {
            "process_noise_var": self.process_noise_var.to(like.dtype),
            "measurement_noise_var": self.measurement_noise_var.to(like.dtype),
            "velocity_noise_var": self.velocity_noise_var.to(like.dtype),
        }

    def forward(
        self, observations: Tensor, valid: Tensor | None = None, generator: torch.Generator | None = None
    ) -> TrackResult:
        """Filter ``observations (B,T,2)`` with validity ``valid (B,T)``; see :func:`run_filter`."""
        check_tensor("observations", observations)
        return run_filter(observations, valid, self.cfg, generator=generator, **self._noise(observations))

    def initial_state(
        self,
        batch_size: int,
        first_obs: Tensor | None = None,
        first_valid: Tensor | None = None,
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
        device: torch.device | str | None = None,
    ) -> ParticleFilterState:
        """State after the first frame, for the incremental form; see :func:`initial_state`."""
        return initial_state(self.cfg, batch_size, first_obs, first_valid, generator, dtype, device)

    def step(
        self, state: ParticleFilterState, obs: Tensor, valid: Tensor | None = None
    ) -> tuple[ParticleFilterState, Tensor]:
        """One frame for every sequence: ``(new state, EEC estimate (B,2))`` (the particle centre)."""
        if not isinstance(state, ParticleFilterState):
            raise TypeError(f"state: expected a ParticleFilterState, got {type(state).__name__}")
        check_tensor("state.particles", state.particles)
        new = filter_step(state, obs, valid, self.cfg, **self._noise(state.particles))
        return new, new.center

    def with_config(self, **changes) -> ParticleFilter:
        """A new filter with some settings changed (``pf.with_config(resampling="ot")``)."""
        return ParticleFilter(replace(self.cfg, **changes))

    def extra_repr(self) -> str:
        c = self.cfg
        return (
            f"M={c.num_particles}, model={c.motion_model}, q={c.process_noise_var}, r={c.measurement_noise_var}, "
            f"resampling={c.resampling}, threshold={c.resample_threshold}, learnable={c.learnable_noise}"
        )
