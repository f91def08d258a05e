"""The particle filter's shared pieces: its settings and state, their checks, each frame's draws.

:mod:`~dkpos.tracking.particle_filter` (the algorithm and its API) and :mod:`~dkpos.tracking._engines`
(the in-place and fused C frames) both build on this module, which imports neither of them. The
particles are stored component-major, ``(B,D,M)``, and exposed as ``(B,M,D)`` views.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from numbers import Real
from typing import Annotated, Literal

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_shape, check_tensor
from dkpos.config import Count, Fraction, Positive, Range, check_fields
from dkpos.paper import MEASUREMENT_NOISE_VAR, NUM_PARTICLES, PROCESS_NOISE_VAR

ResamplingName = Literal["systematic", "stratified", "multinomial", "residual", "soft", "ot"]


@dataclass
class ParticleFilterConfig:
    """Settings of the end-effector particle filter (pixels, one frame per step)."""

    # Variances are finite and at most 1e12 px^2 (a standard deviation of 1e6 px, far past any image), so
    # their products stay finite in float32.
    # paper, "End-effector state estimation" experiment: M = 100; at most 1e5 (the OT resampler costs M^2)
    num_particles: Annotated[int, Range(ge=1, le=100_000)] = NUM_PARTICLES
    # paper, same section: process noise covariance 10 (px^2)
    process_noise_var: Annotated[float, Range(gt=0, le=1e12)] = PROCESS_NOISE_VAR
    # paper, same section: measurement noise covariance 1 (px^2)
    measurement_noise_var: Annotated[float, Range(gt=0, le=1e12)] = MEASUREMENT_NOISE_VAR
    motion_model: Literal["position", "position_velocity"] = "position"  # paper: the state is the EEC position
    # not in the paper: velocity random walk of "position_velocity" (px^2/frame^2)
    velocity_noise_var: Annotated[float, Range(gt=0, le=1e12)] = 1.0
    # not in the paper: initial cloud around the first observation (Fig. 9a), = q; 0: all on the observation
    init_position_var: Annotated[float, Range(ge=0, le=1e12)] = 10.0
    # not in the paper: initial velocity spread of "position_velocity" (px^2/frame^2)
    init_velocity_var: Annotated[float, Range(ge=0, le=1e12)] = 4.0
    resampling: ResamplingName = "systematic"  # not in the paper: the lowest-variance standard scheme
    resample_threshold: Fraction = 0.5  # not in the paper: resample when ESS < threshold * M (the usual rule)
    soft_alpha: Fraction = 0.5  # Karkus et al. 2018: q = alpha w + (1 - alpha)/M
    soft_method: Literal["systematic", "stratified", "multinomial", "residual"] = "systematic"
    ot_epsilon: Positive = 0.5  # Corenflos et al. 2021: entropic regularisation (cost scaled to the cloud spread)
    ot_iterations: Annotated[int, Range(ge=1, le=10_000)] = 50  # Sinkhorn iterations, unrolled
    # not in the paper: ignore an observation more than `gate` predictive sd from the cloud (None: never)
    gate: Positive | None = None
    reinit_after: Count = 3  # not in the paper: re-draw the cloud on an observation after this many gated in a row
    learnable_noise: bool = False  # make the noise variances nn.Parameters (trained in log space)
    # estimate before any observation (pixels): the Kinect 640x480 centre
    prior_position: Annotated[tuple[float, float], Range()] = (319.5, 239.5)

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def state_dim(self) -> int:
        """2 for ``"position"``, 4 for ``"position_velocity"``."""
        return 2 if self.motion_model == "position" else 4


@dataclass
class ParticleFilterState:
    """The filter's state after a frame, for ``B`` sequences.

    Attributes:
        particles: ``(B,M,D)`` particles, pixels (``D`` = 2 or 4: ``u, v[, du, dv]``); the
            filter's own states hold a transposed view of ``(B,D,M)`` storage (any layout is accepted).
        log_weights: ``(B,M)`` normalised log-weights (``logsumexp = 0``).
        tracked: ``(B,)`` bool, whether the sequence has had a valid observation.
        center: ``(B,2)`` geometric centre of the particles (the paper's EEC estimate).
        mean: ``(B,2)`` weighted mean of the particles before resampling.
        ess: ``(B,)`` effective sample size before resampling.
        resampled: ``(B,)`` bool, whether this frame resampled.
        observed: ``(B,)`` bool, whether this frame's observation was used.
        log_likelihood: ``(B,)`` running log marginal likelihood of the used observations.
        rejected: ``(B,)`` bool, whether this frame's observation was gated out as an outlier.
        misses: ``(B,)`` int64, consecutive gated-out observations so far.
        generator: the random generator the next steps draw from (``None``: torch's global one).
    """

    particles: Tensor
    log_weights: Tensor
    tracked: Tensor
    center: Tensor
    mean: Tensor
    ess: Tensor
    resampled: Tensor
    observed: Tensor
    log_likelihood: Tensor
    rejected: Tensor
    misses: Tensor
    generator: torch.Generator | None = None


def _var(name: str, value: float | Tensor, like: Tensor) -> Tensor:
    """A scalar variance in ``like``'s dtype and device: positive, finite and normal there (so ``1/r`` is finite)."""
    if not isinstance(value, (Tensor, Real)) or isinstance(value, bool):
        raise TypeError(f"{name}: expected a number or a scalar tensor, got {type(value).__name__}")
    v = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if v.dim() != 0:
        raise ValueError(f"{name}: expected a scalar variance, got shape {tuple(v.shape)}")
    fi = torch.finfo(like.dtype)
    vd = float(v.detach())
    if not fi.tiny <= vd <= fi.max:  # NaN fails too
        given = float(value.detach()) if isinstance(value, Tensor) else value
        raise ValueError(
            f"{name}: expected a positive variance, finite and normal in {like.dtype} "
            f"([{fi.tiny:.3g}, {fi.max:.3g}]), got {given} ({vd} in {like.dtype})"
        )
    return v


def _variances(
    cfg: ParticleFilterConfig,
    like: Tensor,
    process_noise_var: float | Tensor | None,
    measurement_noise_var: float | Tensor | None,
    velocity_noise_var: float | Tensor | None,
) -> tuple[Tensor, Tensor, Tensor]:
    q = _var("process_noise_var", cfg.process_noise_var if process_noise_var is None else process_noise_var, like)
    r = _var(
        "measurement_noise_var",
        cfg.measurement_noise_var if measurement_noise_var is None else measurement_noise_var,
        like,
    )
    qv = _var("velocity_noise_var", cfg.velocity_noise_var if velocity_noise_var is None else velocity_noise_var, like)
    return q, r, qv


def _obs_limit(dtype: torch.dtype) -> float:
    """Largest coordinate (pixels) of a usable observation in ``dtype``: ``sqrt(max) / 4``.

    Particles and observations within it have squared distances that cannot overflow
    (4.6e18 px in float32, 3.4e153 in float64: far beyond any image).
    """
    return math.sqrt(torch.finfo(dtype).max) / 4


def _check_config(cfg: object, dtype: torch.dtype) -> ParticleFilterConfig:
    """The settings the filter's arithmetic relies on, in ``dtype`` (the dataclass checks the rest)."""
    if not isinstance(cfg, ParticleFilterConfig):
        raise TypeError(f"cfg: expected a ParticleFilterConfig, got {type(cfg).__name__}")
    prior = cfg.prior_position
    if not isinstance(prior, (tuple, list)):
        raise ValueError(f"prior_position: expected (u, v), got {prior!r}")
    args = (cfg.num_particles, cfg.init_position_var, cfg.init_velocity_var, tuple(prior), dtype)
    try:  # the values, not the object, are the key: a config may be changed after it was checked
        hash(args)
    except TypeError:  # an unhashable value: check it uncached
        _config_ok.__wrapped__(*args)
    else:
        _config_ok(*args)
    return cfg


@functools.lru_cache(maxsize=64, typed=True)
def _config_ok(m: object, init_position_var: object, init_velocity_var: object, prior: tuple, dtype: torch.dtype):
    """:func:`_check_config` on the values (cached: it runs once per frame of :func:`~dkpos.tracking.filter_step`)."""
    if isinstance(m, bool) or not isinstance(m, int) or m < 1:
        raise ValueError(f"num_particles: expected an int >= 1, got {m!r}")
    fmax = torch.finfo(dtype).max
    for name, val in (("init_position_var", init_position_var), ("init_velocity_var", init_velocity_var)):
        if isinstance(val, bool) or not isinstance(val, Real) or not 0.0 <= val <= fmax:
            raise ValueError(f"{name}: expected a non-negative variance, finite in {dtype} (<= {fmax:.3g}), got {val}")
    lim = _obs_limit(dtype)
    if len(prior) != 2 or not all(isinstance(c, Real) and not isinstance(c, bool) and abs(c) <= lim for c in prior):
        raise ValueError(f"prior_position: expected (u, v), finite pixels within +-{lim:.3g} in {dtype}, got {prior}")


def _check_generator(name: str, generator: object, device: torch.device) -> None:
    if generator is None:
        return
    if not isinstance(generator, torch.Generator):
        raise TypeError(f"{name}: expected a torch.Generator or None, got {type(generator).__name__}")
    if generator.device.type != device.type:
        raise ValueError(f"{name}: expected a generator on the state's device {device}, got one on {generator.device}")


#: The fields of :class:`ParticleFilterState` besides the particles: shape (in B, M), and dtype
#: (``None``: the particles').
_STATE_FIELDS = (
    ("log_weights", "BM", None),
    ("tracked", "B", torch.bool),
    ("center", "B2", None),
    ("mean", "B2", None),
    ("ess", "B", None),
    ("resampled", "B", torch.bool),
    ("observed", "B", torch.bool),
    ("log_likelihood", "B", None),
    ("rejected", "B", torch.bool),
    ("misses", "B", torch.int64),
)


def _refuse_field(name: str, t: object, letters: str, shape: tuple[int, ...], want: torch.dtype | None, x: Tensor):
    """Raise the error for state field ``name`` that is not a ``shape`` tensor of ``want`` on ``x``'s device."""
    t = check_tensor(f"state.{name}", t)
    if t.shape != shape:
        raise ValueError(
            f"state.{name}: expected ({','.join(letters)}) = {shape} (B, M from state.particles), got {tuple(t.shape)}"
        )
    if t.dtype != (want or x.dtype):
        why = " (the particles' dtype)" if want is None else ""
        raise TypeError(f"state.{name}: expected {want or x.dtype}{why}, got {t.dtype}")
    raise ValueError(f"state.{name}: expected the particles' device {x.device}, got {t.device}")


def _check_state(state: object, cfg: ParticleFilterConfig) -> Tensor:
    """Check every field of a given state against ``B``, ``M``, ``D`` and the particles; return the particles.

    Shapes, dtypes and devices of every field; the values the step computes with: the particles
    finite and within ``+-finfo.max / (4M)`` (so that sums over them cannot overflow; the
    filter's own clouds stay astronomically far from it), every sequence's log-weights without
    NaN or ``+inf`` and with a particle of positive weight, the log-likelihood finite (it is
    carried into the output), ``misses >= 0``. One host sync when the state is valid.
    """
    if not isinstance(state, ParticleFilterState):
        raise TypeError(f"state: expected a ParticleFilterState, got {type(state).__name__}")
    x = check_shape("state.particles", state.particles, ["B", "M", "D"], expected="(B,M,D)")
    check_floating("state.particles", x)
    b, m, d = x.shape
    if m != cfg.num_particles or d != cfg.state_dim:
        raise ValueError(
            f"state.particles: expected (B,{cfg.num_particles},{cfg.state_dim}) for this config, got {tuple(x.shape)}"
        )
    dt, dev = x.dtype, x.device
    shapes = {"BM": (b, m), "B": (b,), "B2": (b, 2)}
    for name, shape, want in _STATE_FIELDS:
        t = getattr(state, name)
        if not (isinstance(t, Tensor) and t.shape == shapes[shape] and t.dtype == (want or dt) and t.device == dev):
            _refuse_field(name, t, shape, shapes[shape], want, x)
    _check_generator("state.generator", state.generator, x.device)
    if b == 0:
        return x
    lim = torch.finfo(x.dtype).max / (4 * m)
    xd, lwd, lld = x.detach(), state.log_weights.detach(), state.log_likelihood.detach()
    # the filter's own particles are a (B,M,D) view of (B,D,M) storage: reduce over that, 10x faster
    xt = xd.transpose(1, 2)
    lo, hi = torch.aminmax(xt if xt.is_contiguous() else xd)
    lw_max = lwd.amax(dim=-1)  # NaN anywhere in a row makes its maximum NaN
    # one sync: a sum is finite iff every row maximum (log-likelihood) is, unless it overflows,
    # which only sends a valid state through the exact checks below
    lo_, hi_, lw_sum, ll_sum, misses = torch.stack(
        [lo, hi, lw_max.sum(), lld.sum(), state.misses.amin().to(lo.dtype)]
    ).tolist()
    if -lim <= lo_ and hi_ <= lim and math.isfinite(lw_sum) and math.isfinite(ll_sum) and misses >= 0:
        return x

    def first(bad: Tensor) -> int:
        return int(bad.nonzero()[0, 0])

    bad_x = ~((xd >= -lim) & (xd <= lim)).flatten(1).all(dim=1)
    if bool(bad_x.any()):
        i = first(bad_x)
        raise ValueError(
            f"state.particles: expected finite values within +-{lim:.3g} (finfo.max / 4M), got "
            f"{'NaN or inf' if not bool(torch.isfinite(xd[i]).all()) else 'a larger value'} in sequence {i}"
        )
    if bool(torch.isnan(lw_max).any()):
        raise ValueError(f"state.log_weights: expected no NaN, got NaN in sequence {first(torch.isnan(lw_max))}")
    if bool((lw_max == torch.inf).any()):
        raise ValueError(f"state.log_weights: expected no +inf, got +inf in sequence {first(lw_max == torch.inf)}")
    if bool((lw_max == -torch.inf).any()):
        raise ValueError(
            f"state.log_weights: sequence {first(lw_max == -torch.inf)} has no particle of positive weight "
            "(every log-weight is -inf), an invalid state (the filter itself treats an observation that "
            "explains no particle as a missing one, so its states always keep some weight)"
        )
    if not bool(torch.isfinite(lld).all()):
        i = first(~torch.isfinite(lld))
        raise ValueError(f"state.log_likelihood: expected finite values, got {float(lld[i])} in sequence {i}")
    if misses < 0:
        raise ValueError(f"state.misses: expected counts >= 0, got {int(state.misses.min())}")
    return x


def _check_obs(
    obs: object, valid: object | None, batch: int | None = None, like: Tensor | None = None, name: str = "obs"
) -> tuple[Tensor, Tensor]:
    """``(y, use)``: observations ``(B,2)`` (cast to ``like``'s dtype) and whether each is usable.

    Usable: ``valid`` and within :func:`_obs_limit` (so finite); the others count as missing.
    """
    y = check_shape(name, obs, ["B", 2], expected="(B,2)")
    check_floating(name, y)
    if batch is not None and y.shape[0] != batch:
        raise ValueError(f"{name}: expected batch size {batch}, got {y.shape[0]}")
    if like is not None:
        if y.device != like.device:
            raise ValueError(f"{name}: expected the state's device {like.device}, got {y.device}")
        y = y.to(like.dtype)
    if valid is None:
        v = torch.ones(y.shape[0], dtype=torch.bool, device=y.device)
    else:
        v = check_shape("valid", valid, ["B"], expected="(B,)")
        if v.dtype != torch.bool:
            raise TypeError(f"valid: expected a bool tensor, got {v.dtype}")
        if v.shape[0] != y.shape[0]:
            raise ValueError(f"valid: expected ({y.shape[0]},) to match {name}, got {tuple(v.shape)}")
        if v.device != y.device:
            raise ValueError(f"valid: expected the device of {name} {y.device}, got {v.device}")
    # a non-finite observation is a missing one (e.g. the centroid of an empty mask); so is one
    # beyond any image, whose squared distances would overflow
    return y, v & (y.abs() <= _obs_limit(y.dtype)).all(dim=-1)


#: In float32 the hard paths set a particle's weight to 0 when it is below exp(-40) = 4e-18 of
#: the heaviest one's: that cannot change a sum of weights about 1, while weights below about
#: exp(-87) are subnormal, and every later operation on a subnormal costs a microcode assist
#: (it makes the whole-frame ``exp`` about 10x slower). The fused C frame applies the same cut;
#: float64 and the autograd path keep every weight.
_WEIGHT_CUT = -40.0


def _cloud(center: Tensor, eps: Tensor, cfg: ParticleFilterConfig) -> Tensor:
    """``(B,D,M)`` particles around ``center (B,2)`` from standard normals ``eps (B,D,M)`` (component-major)."""
    pos = center[:, :, None] + math.sqrt(cfg.init_position_var) * eps[:, :2]
    if cfg.state_dim == 2:
        return pos
    return torch.cat([pos, math.sqrt(cfg.init_velocity_var) * eps[:, 2:]], dim=1)


def _draw_cloud(center: Tensor, cfg: ParticleFilterConfig, generator: torch.Generator | None) -> Tensor:
    """``(B,D,M)`` initial particles around ``center (B,2)``, freshly drawn (a lost track's new cloud)."""
    b, m = center.shape[0], cfg.num_particles
    eps = torch.randn((b, cfg.state_dim, m), generator=generator, dtype=center.dtype, device=center.device)
    return _cloud(center, eps, cfg)


def _frame_draws(
    cfg: ParticleFilterConfig, b: int, generator: torch.Generator | None, dtype: torch.dtype, device: torch.device
) -> tuple[Tensor, Tensor | None]:
    """One frame's random numbers, in their fixed order (the module docstring of ``particle_filter``).

    ``(eps (B,D,M) standard normals, u)``: ``u`` the hard resampler's uniforms, ``(B,1)`` for
    systematic and ``(B,M)`` otherwise, drawn whether or not a row resamples (so the order of
    the draws never depends on the data); ``None`` for ``"soft"``/``"ot"``, which draw their own.
    """
    m = cfg.num_particles
    eps = torch.randn((b, cfg.state_dim, m), generator=generator, dtype=dtype, device=device)
    if cfg.resampling in ("soft", "ot"):
        return eps, None
    u = torch.rand((b, 1 if cfg.resampling == "systematic" else m), generator=generator, dtype=dtype, device=device)
    return eps, u


def _gate(
    cfg: ParticleFilterConfig, pos_pred: Tensor, lw_prev: Tensor, y: Tensor, v: Tensor, use: Tensor, r: Tensor
) -> tuple[Tensor, Tensor]:
    """Innovation test of ``cfg.gate``: ``(use, rejected)``, both ``(B,)`` bool."""
    rejected = torch.zeros_like(use)
    if cfg.gate is not None and bool(use.any()):
        # innovation test against the predicted cloud: |y - mu|^2 / (var + r) per dimension
        w_prev = torch.exp(lw_prev)
        mu = torch.bmm(pos_pred, w_prev[:, :, None])[..., 0]
        var = (w_prev[:, None, :] * (pos_pred - mu[..., None]) ** 2).sum(dim=-1).mean(dim=-1)
        y0 = torch.where(v[:, None], y, mu)
        d2 = ((y0 - mu) ** 2).sum(dim=-1) / (var + r) / 2.0
        rejected = (use & (d2 > cfg.gate**2)).detach()
        use = use & ~rejected
    return use, rejected
