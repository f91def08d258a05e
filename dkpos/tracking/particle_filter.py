"""Batched particle filter for the end-effector centre (paper, "End-effector state estimation").

The paper estimates the end-effector's image position ``x_t`` from the
centroid of its moving region (three-frame differencing) with a sequential
importance-resampling particle filter: ``M = 100`` particles, process noise
covariance 10 and measurement noise covariance 1 (pixels^2), and takes the
geometric centre of the particles as the end-effector centre (EEC, its
Figure 9). This module runs that filter on ``B`` sequences at once: every
operation is over the batch, the only loop is over time.

Model (pixels, one frame per step):

- ``"position"`` (the paper's): ``x_t = x_{t-1} + w``, ``w ~ N(0, q I)``.
- ``"position_velocity"``: state ``(u, v, du, dv)``, ``p_t = p_{t-1} + v_{t-1} + w_p``,
  ``v_t = v_{t-1} + w_v``, ``w_p ~ N(0, q I)``, ``w_v ~ N(0, q_v I)``; it tracks a
  moving point without lag.
- Observation ``y_t = p_t + e``, ``e ~ N(0, r I)``, when the frame has a motion
  blob (``valid``); frames without one are predicted only.

Per frame and sequence, in order: (re)initialise on the first valid
observation (the cloud is drawn around it, as in Figure 9a); otherwise
predict, optionally gate the observation (``cfg.gate``: an observation more
than ``gate`` predictive standard deviations from the cloud is ignored, and
after ``reinit_after`` such frames in a row the cloud is re-drawn around the
observation: the track was lost), weight by the likelihood (in log space, so
weights that would all underflow stay defined), compute the weighted mean,
resample when the effective sample size falls below ``resample_threshold * M``
and take the geometric centre of the resulting cloud. Before its first valid
observation a sequence reports ``prior_position`` with ``tracked = False``; a
NaN or infinite observation counts as missing; no output is ever NaN.

Gradients: the process noise enters by reparameterisation (``x + sqrt(q) eps``),
so the estimates are differentiable in the noise variances and the
observations. Hard resampling passes gradients only along the particles'
paths (not through the weights); ``"soft"`` resampling carries the earlier
observations' influence in the new weights, so it reaches the weighted
``mean`` (the geometric ``center`` ignores weights); ``"ot"`` resampling moves
the particles themselves, so it reaches both estimates.

Randomness: per frame the filter draws the process noise ``(B,D,M)`` and then the hard
resampler's uniforms, always in that order whatever the data (a sequence that starts takes
its cloud from its unused process noise; only a re-initialisation after the gate lost the
track draws more), so the same generator gives the same result frame by frame
(:func:`filter_step`) and over whole sequences (:func:`run_filter`).

Speed: the particles are stored component-major (``(B,D,M)``, exposed as ``(B,M,D)``
views); without autograd and with hard resampling a step runs in place (one fused predict,
the weights normalised once for the mean, the ESS and the resampling, every row resampled
and the few that should not be copied back by index), the default systematic resampling is
a histogram of closed-form counts rather than a binary search, :func:`run_filter` writes
each frame's cloud and weights straight into its output and, on a spare core, draws the
next frames' random numbers in a background thread; see ``benchmarks/bench_tracking.py``.
"""

from __future__ import annotations

import functools
import math
import os
import queue
import threading
from dataclasses import dataclass, replace
from numbers import Real
from typing import Annotated, Literal

import torch
from torch import Tensor, nn

from dkpos._checks import check_floating, check_shape, check_tensor
from dkpos.config import Count, Fraction, Positive, Range, check_fields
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
    "observations_from_masks",
    "native_available",
]

ResamplingName = Literal["systematic", "stratified", "multinomial", "residual", "soft", "ot"]


@dataclass
class ParticleFilterConfig:
    """Settings of the end-effector particle filter (pixels, one frame per step)."""

    # Variances are finite and at most 1e12 px^2 (a standard deviation of 1e6 px, far past any image), so
    # their products stay finite in float32.
    # paper, "End-effector state estimation" experiment: M = 100; at most 1e5 (the OT resampler costs M^2)
    num_particles: Annotated[int, Range(ge=1, le=100_000)] = 100
    # paper, same section: process noise covariance 10 (px^2)
    process_noise_var: Annotated[float, Range(gt=0, le=1e12)] = 10.0
    # paper, same section: measurement noise covariance 1 (px^2)
    measurement_noise_var: Annotated[float, Range(gt=0, le=1e12)] = 1.0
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


# --------------------------------------------------------------------------- functional core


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
    """:func:`_check_config` on the values (cached: it runs once per frame of :func:`filter_step`)."""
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
#: (the whole-frame ``exp`` was 10x slower with them). The fused C frame applies the same cut;
#: float64 and the autograd path keep every weight.
_WEIGHT_CUT = -40.0


def _output_buffer(shape: tuple[int, ...], like: Tensor) -> Tensor:
    """An uninitialised tensor for a whole sequence's clouds or weights (tens of MB at B = 1000).

    On CPU it comes from NumPy, which asks the kernel for transparent huge pages for large
    arrays (``madvise(MADV_HUGEPAGE)``; torch's allocator does so only with
    ``THP_MEM_ALLOC_ENABLE=1``): the first writes then fault in 2 MB pages rather than 4 kB
    ones, which takes a measurable share of the run otherwise.
    """
    if like.device.type == "cpu" and like.dtype in (torch.float32, torch.float64):
        import numpy as np

        npdt = np.float32 if like.dtype == torch.float32 else np.float64
        return torch.from_numpy(np.empty(shape, dtype=npdt))
    return torch.empty(shape, dtype=like.dtype, device=like.device)


def _cloud(center: Tensor, eps: Tensor, cfg: ParticleFilterConfig) -> Tensor:
    """``(B,D,M)`` particles around ``center (B,2)`` from standard normals ``eps (B,D,M)`` (component-major)."""
    pos = center[:, :, None] + math.sqrt(cfg.init_position_var) * eps[:, :2]
    if cfg.state_dim == 2:
        return pos
    return torch.cat([pos, math.sqrt(cfg.init_velocity_var) * eps[:, 2:]], dim=1)


def _draw_cloud(center: Tensor, cfg: ParticleFilterConfig, generator: torch.Generator | None) -> Tensor:
    """``(B,D,M)`` initial particles around ``center (B,2)``, freshly drawn (see :func:`_step`)."""
    b, m = center.shape[0], cfg.num_particles
    eps = torch.randn((b, cfg.state_dim, m), generator=generator, dtype=center.dtype, device=center.device)
    return _cloud(center, eps, cfg)


def _frame_draws(
    cfg: ParticleFilterConfig, b: int, generator: torch.Generator | None, dtype: torch.dtype, device: torch.device
) -> tuple[Tensor, Tensor | None]:
    """One frame's random numbers, in their fixed order (see :func:`_step`).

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


class _Prefetch:
    """Draws the frames' random numbers ahead, in a background thread, in their fixed order.

    :func:`run_filter` uses it on CPU when no step draws anything else (no gate): the
    generator then gives exactly the numbers the frame-by-frame form draws, while the
    Mersenne-Twister work (about a third of a step) overlaps the filter's arithmetic
    (torch releases the GIL inside its kernels).
    """

    def __init__(self, frames: int, draw) -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=4)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(frames, draw), daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        """Queue ``item`` unless the consumer has closed the stream; ``False`` once it has."""
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, frames: int, draw) -> None:
        try:
            for _ in range(frames):
                if not self._put(draw()):
                    return
        except BaseException as exc:  # handed to the consumer
            self._put(exc)

    def get(self) -> tuple[Tensor, Tensor | None]:
        item = self._queue.get()
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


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


@dataclass
class _Hints:
    """What :func:`_step_fast` needs beyond the state, computed once per sequence by :func:`run_filter`.

    ``all_tracked`` / ``all_valid``: ``True``/``False`` when known for the frame, ``None`` to test it.
    """

    sqrt_q: float
    sqrt_qv: float
    half_inv_r: float
    log_2pi_r: float
    all_tracked: bool | None = None
    all_valid: bool | None = None

    @staticmethod
    def of(q: Tensor, r: Tensor, qv: Tensor) -> _Hints:
        rf = float(r)
        return _Hints(math.sqrt(float(q)), math.sqrt(float(qv)), 0.5 / rf, math.log(2 * math.pi * rf))


def _step(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    q: Tensor,
    r: Tensor,
    qv: Tensor,
    out_particles: Tensor | None = None,
    out_weights: Tensor | None = None,
    hints: _Hints | None = None,
    draws: tuple[Tensor, Tensor | None] | None = None,
    native: bool | None = None,
    lw_out: Tensor | None = None,
) -> ParticleFilterState:
    """:func:`filter_step` on checked input: ``y (B,2)``, ``v (B,)`` already and-ed with finiteness.

    Internally the particles are component-major, ``xs (B,D,M)``: every per-particle
    operation then runs over contiguous rows of ``M`` values (several times faster on
    CPU than over ``(B,M,D)`` with its size-2 inner dimension); the state exposes
    them as the ``(B,M,D)`` view ``xs.transpose(1, 2)``.

    Random draws, in a fixed order that does not depend on the data: per frame the
    process noise ``(B,D,M)``, then the hard resampler's uniforms (:func:`_frame_draws`;
    ``draws`` passes them in, as :func:`run_filter`'s prefetching does); a sequence that
    starts this frame takes its cloud from its (otherwise unused) process noise; only a
    re-initialisation after the gate lost the track draws more (a fresh cloud, after the
    frame's draws). ``"soft"`` resampling draws its own uniforms after the process noise.

    Three implementations, with the same random draws in the same order: the fused C frame
    :func:`_step_native` where it applies (:func:`_native_applies`, and every sequence
    tracked; ``native=False`` turns it off), the in-place :func:`_step_fast` when nothing
    needs a gradient and the resampling is hard (the usual case: tracking, benchmarks, the
    pipeline), and :func:`_step_general` otherwise. The first two agree up to round-off;
    since every entry point goes through here, :func:`filter_step` frame by frame and
    :func:`run_filter` agree bit for bit. ``out_particles (B,D,M)`` / ``out_weights (B,M)``,
    when given, receive the new particles and their normalised weights (the fast paths
    write them there directly); ``lw_out (B,M)``, the native frame's log-weights.
    """
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in (state.particles, y, q, r, qv, state.log_weights))
    if (native is None or native) and _native_applies(cfg, state.particles, grad):
        h = hints if hints is not None else _Hints.of(q, r, qv)
        all_tracked = h.all_tracked if h.all_tracked is not None else bool(state.tracked.all())
        if all_tracked:
            b, m, d = state.particles.shape
            like = state.particles
            if out_particles is None:
                out_particles = torch.empty((b, d, m), dtype=like.dtype)
            if out_weights is None:
                out_weights = torch.empty((b, m), dtype=like.dtype)
            if lw_out is None:
                lw_out = torch.empty((b, m), dtype=like.dtype)
            return _step_native(state, y, v, cfg, h, out_particles, out_weights, lw_out, draws)
    if not grad and cfg.resampling not in ("soft", "ot"):
        return _step_fast(state, y, v, cfg, q, r, qv, out_particles, out_weights, hints, draws)
    new = _step_general(state, y, v, cfg, q, r, qv, draws)
    if out_particles is not None:
        out_particles.copy_(new.particles.transpose(1, 2))
    if out_weights is not None:
        out_weights.copy_(torch.exp(new.log_weights))
    return new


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


def _step_fast(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    q: Tensor,
    r: Tensor,
    qv: Tensor,
    out_particles: Tensor | None,
    out_weights: Tensor | None,
    hints: _Hints | None = None,
    draws: tuple[Tensor, Tensor | None] | None = None,
) -> ParticleFilterState:
    """:func:`_step_general` without autograd and with hard resampling, in place where it can be.

    The same draws in the same order and the same arithmetic up to round-off: the
    process noise is scaled in place; the weights are normalised once and reused for
    the mean, the ESS and the resampling; every row is resampled and the few that
    should not be are copied back by index. ``hints`` (from :func:`run_filter`) carry
    what is known for the whole sequence (the scalars, whether every row is tracked and
    observed) so that the common frame runs a short, fixed list of tensor operations
    with one host sync (whether any row resamples).
    """
    xs_prev = state.particles.transpose(1, 2)
    b, d, m = xs_prev.shape
    gen = state.generator
    tracked = state.tracked
    lw_prev = state.log_weights
    h = hints if hints is not None else _Hints.of(q, r, qv)
    all_tracked = h.all_tracked if h.all_tracked is not None else bool(tracked.all())
    all_valid = h.all_valid if h.all_valid is not None else bool(v.all())

    eps, u = draws if draws is not None else _frame_draws(cfg, b, gen, xs_prev.dtype, xs_prev.device)
    # predict: x + sqrt(q) eps, in the noise buffer itself unless a starting sequence needs its noise
    xs_pred = eps if all_tracked else torch.empty_like(eps)
    if d == 2:
        torch.add(xs_prev, eps, alpha=h.sqrt_q, out=xs_pred)
    else:
        torch.add(xs_prev[:, :2], eps[:, :2], alpha=h.sqrt_q, out=xs_pred[:, :2]).add_(xs_prev[:, 2:])
        torch.add(xs_prev[:, 2:], eps[:, 2:], alpha=h.sqrt_qv, out=xs_pred[:, 2:])
    if not all_tracked:  # untracked sequences stay put at the prior
        xs_pred = torch.where(tracked[:, None, None], xs_pred, xs_prev)
    pos_pred = xs_pred[:, :2]  # (B,2,M)

    if cfg.gate is None:
        use = v if all_tracked else v & tracked
        rejected, misses = state.rejected, state.misses  # all False / 0 without a gate
        all_use = all_valid and all_tracked
    else:
        use, rejected = _gate(cfg, pos_pred, lw_prev, y, v, v & tracked, r)
        misses = torch.where(rejected, state.misses + 1, torch.where(use, torch.zeros_like(state.misses), state.misses))
        all_use = bool(use.all())

    # update: joint = lw - |x - y|^2 / (2 r) (scale 0 where there is no observation)
    y_safe = y if all_use else torch.where(use[:, None], y, torch.zeros_like(y))
    diff = torch.sub(pos_pred, y_safe[:, :, None]).square_()
    sq = torch.add(diff[:, 0], diff[:, 1])  # (B,M)
    if all_use:
        joint = torch.add(lw_prev, sq, alpha=-h.half_inv_r)
    else:
        joint = torch.addcmul(lw_prev, sq, use.to(sq.dtype)[:, None], value=-h.half_inv_r)
    peak = joint.amax(dim=-1, keepdim=True)
    # one sync for "every peak finite": a sum of log-weights (all <= 0) is finite iff each one is,
    # unless it overflows, which only sends the frame down the guarded branch
    finite_peak = math.isfinite(float(peak.sum()))
    if not finite_peak:  # an observation so far that every log-likelihood is -inf: treated as missing
        bad = ~torch.isfinite(peak)
        use = use & ~bad[:, 0]
        joint = torch.where(bad, lw_prev, joint)
        peak = torch.where(bad, joint.amax(dim=-1, keepdim=True), peak)
    w = torch.sub(joint, peak, out=out_weights)  # the frame's weights, written where they are kept
    if w.dtype == torch.float32:  # relative weights below exp(_WEIGHT_CUT) are 0 (see there)
        low = w < _WEIGHT_CUT
        w.clamp_(min=_WEIGHT_CUT).exp_().masked_fill_(low, 0.0)
    else:
        w.exp_()
    total = w.sum(dim=-1, keepdim=True)
    log_norm = torch.log(total).add_(peak)
    w.div_(total)  # normalised weights
    lw = joint.sub_(log_norm)  # normalised log-weights (joint is a fresh tensor)
    step_ll = log_norm[:, 0].sub_(h.log_2pi_r)
    if not (all_use and finite_peak):
        step_ll = torch.where(use, step_ll, torch.zeros_like(step_ll))

    mean = torch.matmul(pos_pred, w[:, :, None])[..., 0]
    ess = torch.mul(w, w).sum(dim=-1).reciprocal_()

    # resample where the cloud has degenerated: every row is resampled, then the rows that
    # keep their particles (few, in the paper's setting) are copied back by index
    need = torch.lt(ess, cfg.resample_threshold * m)
    if not all_tracked:
        need &= tracked
    n_need = int(need.sum())
    if n_need:
        idx = _draw_indices(w, cfg.resampling, gen, u)
        xs_new = torch.gather(xs_pred, 2, idx[:, None, :].expand(-1, d, -1), out=out_particles)
        if n_need < b:
            keep = torch.logical_not(need).nonzero()[:, 0]
            lw_kept, w_kept = lw.index_select(0, keep), w.index_select(0, keep)
        lw.fill_(-math.log(m))
        w.fill_(1.0 / m)
        if n_need < b:
            xs_new.index_copy_(0, keep, xs_pred.index_select(0, keep))
            lw.index_copy_(0, keep, lw_kept)
            w.index_copy_(0, keep, w_kept)
    else:
        xs_new = xs_pred

    # (re)initialise sequences whose first valid observation is this one, or that lost the track
    if cfg.gate is None:
        lost, any_lost = None, False
    else:
        lost = rejected & (misses >= cfg.reinit_after)
        any_lost = bool(lost.any())
    if all_tracked and not any_lost:
        start, any_start = None, False
    else:
        start = v & ~tracked if lost is None else (v & ~tracked) | lost
        any_start = bool(start.any())
    if any_lost:
        misses = torch.where(lost, torch.zeros_like(misses), misses)
    if any_start:  # a new track's cloud comes from its unused process noise; a lost track's is drawn afresh
        y_start = torch.where(start[:, None], y, torch.zeros_like(y))
        cloud = _draw_cloud(y_start, cfg, gen) if any_lost else _cloud(y_start, eps, cfg)
        xs_new = torch.where(start[:, None, None], cloud, xs_new)
        lw.masked_fill_(start[:, None], -math.log(m))
        w.masked_fill_(start[:, None], 1.0 / m)
    if out_particles is not None and xs_new is not out_particles:
        xs_new = out_particles.copy_(xs_new)
    center = xs_new[:, :2].mean(dim=-1)
    if any_start:
        mean = torch.where(start[:, None], center, mean)
        ess = torch.where(start, torch.full_like(ess, float(m)), ess)
    return ParticleFilterState(
        particles=xs_new.transpose(1, 2),
        log_weights=lw,
        tracked=tracked if start is None else tracked | start,
        center=center,
        mean=mean,
        ess=ess,
        resampled=need,
        observed=use if start is None else use | start,
        log_likelihood=state.log_likelihood + step_ll,
        rejected=rejected if lost is None else rejected & ~lost,
        misses=misses,
        generator=gen,
    )


try:  # the fused CPU frame (setup.py builds it; optional: without it every frame runs in torch)
    from dkpos.tracking import _native
except ImportError:  # pragma: no cover - depends on the install
    _native = None


def native_available() -> bool:
    """Whether the fused CPU frame (``dkpos.tracking._native``, a C extension) was built."""
    return _native is not None


def _native_applies(cfg: ParticleFilterConfig, y: Tensor, grad: bool) -> bool:
    """Whether :func:`_step_native` can run this filter's frames (once every sequence is tracked)."""
    return (
        _native is not None
        and not grad
        and y.device.type == "cpu"
        and y.dtype in (torch.float32, torch.float64)
        and cfg.gate is None
        and cfg.resampling in ("systematic", "stratified")
        and cfg.num_particles <= _NATIVE_MAX_M
    )


#: The fused frame's buffers, in the order ``_native.step`` takes their addresses, with their
#: shapes (in B, D, M; ``U``: 1 for systematic resampling, M for stratified) and dtypes
#: (``None``: the particles'). The first six are read, the rest written.
_NATIVE_BUFFERS = (
    ("xs_prev", "BDM", None),
    ("eps", "BDM", None),
    ("u", "BU", None),
    ("lw_prev", "BM", None),
    ("y", "B2", None),
    ("v", "B", torch.bool),
    ("out_particles", "BDM", None),
    ("out_weights", "BM", None),
    ("lw_out", "BM", None),
    ("mean", "B2", None),
    ("ess", "B", None),
    ("need", "B", torch.bool),
    ("center", "B2", None),
    ("step_ll", "B", None),
    ("used", "B", torch.bool),
)
_NATIVE_READ = 6

#: The kernel's histogram bins hold particle indices in int32.
_NATIVE_MAX_M = 2**31 - 2


def _check_native_buffers(buffers: tuple[Tensor, ...], b: int, d: int, m: int, stratified: bool) -> None:
    """Everything the C frame assumes of its buffers, which it reads and writes by raw address.

    Each is a contiguous CPU tensor of its dtype and exact shape (so of the size the kernel
    walks: ``B*D*M``, ``B*M``, ...), and no written buffer overlaps any other buffer. Raises
    ``TypeError`` (dtype) or ``ValueError`` naming the buffer; nothing that fails here reaches C.
    """
    if d not in (2, 4) or not 1 <= m <= _NATIVE_MAX_M or b < 0:
        raise ValueError(f"_step_native: expected D in (2, 4) and 1 <= M <= {_NATIVE_MAX_M}, got B={b}, D={d}, M={m}")
    dims = {"B": b, "D": d, "M": m, "U": m if stratified else 1, "2": 2}
    dt = buffers[0].dtype
    if dt not in (torch.float32, torch.float64):
        raise TypeError(f"_step_native: xs_prev: expected torch.float32 or torch.float64, got {dt}")
    spans = []
    for i, (t, (name, shape, want)) in enumerate(zip(buffers, _NATIVE_BUFFERS, strict=True)):
        want = dt if want is None else want
        expected = tuple(dims[c] for c in shape)
        if not isinstance(t, Tensor):
            raise TypeError(f"_step_native: {name}: expected a tensor, got {type(t).__name__}")
        if t.dtype != want:
            raise TypeError(f"_step_native: {name}: expected {want}, got {t.dtype} {tuple(t.shape)}")
        if t.device.type != "cpu" or not t.is_contiguous() or t.shape != expected:
            raise ValueError(
                f"_step_native: {name}: expected a contiguous CPU tensor of shape {expected}, got "
                f"{'a contiguous' if t.is_contiguous() else 'a non-contiguous'} {t.device} {tuple(t.shape)}"
            )
        if t.numel():
            start = t.data_ptr()
            spans.append((start, start + t.numel() * t.element_size(), i >= _NATIVE_READ, name))
    # sweep by start address: a buffer overlaps an earlier one iff it starts before that one's end;
    # read-only buffers may share memory, a written one may share it with nothing
    spans.sort()
    end_read = end_written = 0
    last_read = last_written = ""
    for start, end, written, name in spans:
        if start < end_written or (written and start < end_read):
            other = last_written if start < end_written else last_read
            raise ValueError(f"_step_native: {name} overlaps {other} in memory (the kernel writes one of them)")
        if written and end > end_written:
            end_written, last_written = end, name
        elif not written and end > end_read:
            end_read, last_read = end, name


def _step_native(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    h: _Hints,
    out_particles: Tensor,
    out_weights: Tensor,
    lw_out: Tensor,
    draws: tuple[Tensor, Tensor | None] | None = None,
) -> ParticleFilterState:
    """:func:`_step_fast` for a frame where every sequence is tracked, in one fused C pass.

    The same draws (:func:`_frame_draws`) and the same arithmetic up to round-off (sums on
    8-wide vectors in a fixed lane order; systematic resampling in the torch path's
    histogram form, stratified by :func:`~dkpos.tracking.resample_stratified`'s search; the
    float32 weight cut of ``_WEIGHT_CUT``). Only for :func:`_native_applies` filters; ``y (B,2)``,
    ``v (B,)`` bool, ``out_particles (B,D,M)``, ``out_weights`` and ``lw_out (B,M)``
    contiguous, of the state's dtype; no written buffer may overlap another (so ``lw_out`` is
    not the state's log-weights). :func:`_check_native_buffers` checks all of it before the call.
    """
    xs_prev = state.particles.transpose(1, 2).contiguous()
    b, d, m = xs_prev.shape
    dt = xs_prev.dtype
    eps, u = draws if draws is not None else _frame_draws(cfg, b, state.generator, dt, xs_prev.device)
    lw_prev = state.log_weights.contiguous()
    y = y.contiguous()
    v = v.contiguous()
    mean = torch.empty((b, 2), dtype=dt)
    center = torch.empty((b, 2), dtype=dt)
    ess = torch.empty((b,), dtype=dt)
    step_ll = torch.empty((b,), dtype=dt)
    need = torch.empty((b,), dtype=torch.bool)
    used = torch.empty((b,), dtype=torch.bool)
    outputs = (out_particles, out_weights, lw_out, mean, ess, need, center, step_ll, used)
    buffers = (xs_prev, eps.contiguous(), u.contiguous(), lw_prev, y, v) + outputs
    _check_native_buffers(buffers, b, d, m, cfg.resampling == "stratified")
    _native.step(
        dt == torch.float64,
        b,
        d,
        m,
        cfg.resampling == "stratified",
        tuple(t.data_ptr() for t in buffers),
        h.sqrt_q,
        h.sqrt_qv,
        h.half_inv_r,
        h.log_2pi_r,
        cfg.resample_threshold * m,
    )
    return replace(
        state,
        particles=out_particles.transpose(1, 2),
        log_weights=lw_out,
        center=center,
        mean=mean,
        ess=ess,
        resampled=need,
        observed=used,
        log_likelihood=state.log_likelihood + step_ll,
    )


def _step_general(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    q: Tensor,
    r: Tensor,
    qv: Tensor,
    draws: tuple[Tensor, Tensor | None] | None = None,
) -> ParticleFilterState:
    """:func:`_step` with autograd and any resampling (out of place, so gradients flow)."""
    xs_prev = state.particles.transpose(1, 2)
    b, d, m = xs_prev.shape
    gen = state.generator
    tracked = state.tracked
    lw_prev = state.log_weights
    all_tracked = bool(tracked.all())

    # predict (reparameterised, so gradients reach q)
    eps, u = draws if draws is not None else _frame_draws(cfg, b, gen, xs_prev.dtype, xs_prev.device)
    if d == 2:
        xs_pred = xs_prev + eps * torch.sqrt(q)
    else:
        pos = xs_prev[:, :2] + xs_prev[:, 2:] + eps[:, :2] * torch.sqrt(q)
        vel = xs_prev[:, 2:] + eps[:, 2:] * torch.sqrt(qv)
        xs_pred = torch.cat([pos, vel], dim=1)
    if not all_tracked:  # untracked sequences stay put at the prior
        xs_pred = torch.where(tracked[:, None, None], xs_pred, xs_prev)
    pos_pred = xs_pred[:, :2]  # (B,2,M)

    use, rejected = _gate(cfg, pos_pred, lw_prev, y, v, v & tracked, r)
    misses = torch.where(rejected, state.misses + 1, torch.where(use, torch.zeros_like(state.misses), state.misses))

    # update with the Gaussian likelihood, in log space; one exp pass gives the normalised
    # weights, the log-normaliser and the ESS. A row without a used observation has its
    # likelihood scale set to 0, so it comes out as its (already normalised) previous weights.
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
    states = [state]
    if grad or cfg.resampling in ("soft", "ot"):
        for k in range(1, t):
            state = _step(state, y[:, k], v[:, k], cfg, q, r, qv)
            states.append(state)
        # the clouds are stored component-major (B,T,D,M) and exposed as the (B,T,M,D) view
        particles = torch.stack([s.particles.transpose(1, 2) for s in states], dim=1).transpose(2, 3)
        weights = torch.exp(torch.stack([s.log_weights for s in states], dim=1))
    else:
        # the fast path writes each frame's cloud and weights straight into frame-major storage
        # (T,B,D,M) / (T,B,M), exposed as the (B,T,M,D) / (B,T,M) views
        m, d = cfg.num_particles, cfg.state_dim
        parts = _output_buffer((t, b, d, m), y)
        wbuf = _output_buffer((t, b, m), y)
        parts[0].copy_(state.particles.transpose(1, 2))
        wbuf[0].copy_(torch.exp(state.log_weights))
        base = _Hints.of(q, r, qv)
        frame_all_valid = v.all(dim=0).tolist()  # one sync for the whole sequence
        all_tracked = False  # once every sequence is tracked it stays so
        use_native = _native_applies(cfg, y, grad) if native is None else bool(native)
        lw_pair = (torch.empty((b, m), dtype=y.dtype), torch.empty((b, m), dtype=y.dtype)) if use_native else None
        if prefetch is None:  # where a core is left over: by torch's own threads, or by the one-thread C frame
            spare = (os.cpu_count() or 1) > (1 if use_native else torch.get_num_threads())
            prefetch = y.device.type == "cpu" and t > 2 and spare
        # without a gate no step draws anything but its frame's numbers, so they can be drawn ahead
        pre = (
            _Prefetch(t - 1, lambda: _frame_draws(cfg, b, generator, y.dtype, y.device))
            if (prefetch and cfg.gate is None and t > 1)
            else None
        )
        try:
            for k in range(1, t):
                all_tracked = all_tracked or bool(state.tracked.all())
                hints = replace(base, all_tracked=all_tracked, all_valid=frame_all_valid[k])
                draws = pre.get() if pre is not None else None
                # the native frames' log-weights ping-pong between two buffers, never the previous frame's
                lw_out = lw_pair[k % 2] if use_native else None
                state = _step(
                    state, y[:, k], v[:, k], cfg, q, r, qv, parts[k], wbuf[k], hints, draws, use_native, lw_out
                )
                states.append(state)
        finally:
            if pre is not None:
                pre.close()
        particles = parts.permute(1, 0, 3, 2)
        weights = wbuf.transpose(0, 1)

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


def observations_from_masks(masks: Tensor, connectivity: int = 8) -> tuple[Tensor, Tensor]:
    """Observation per frame: the centroid of the largest motion blob (``dkpos.vision``).

    Args:
        masks: ``(B,T,1,H,W)`` motion masks: bool (hard), or float in [0,1]
            (soft: the blob is the largest component of ``mask > 0.5`` and its
            centroid is weighted by the soft values, so it is differentiable).
        connectivity: 8 (default) or 4, for the components.

    Returns:
        ``(uv (B,T,2) float pixels (u = column, v = row), valid (B,T) bool)``;
        ``valid`` is False for frames without motion (their ``uv`` is 0), and for frames of
        0 pixels. A soft mask with values outside [0, 1] (NaN included) raises ``ValueError``.
    """
    from dkpos.vision import largest_component, mask_centroid

    mk = check_shape("masks", masks, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
    if mk.dtype != torch.bool and not mk.is_floating_point():
        raise TypeError(f"masks: expected a bool or floating tensor, got {mk.dtype}")
    b, t, _, h, w = mk.shape
    if mk.is_floating_point() and mk.numel():
        lo, hi = torch.aminmax(mk.detach())
        if not bool((lo >= 0) & (hi <= 1)):  # NaN fails both
            raise ValueError(f"masks: expected soft values in [0, 1], got values in [{float(lo)}, {float(hi)}]")
    if b * t * h * w == 0:  # no frame, or frames without pixels: no motion anywhere
        dt = mk.dtype if mk.is_floating_point() else torch.get_default_dtype()
        return torch.zeros(b, t, 2, dtype=dt, device=mk.device), torch.zeros(b, t, dtype=torch.bool, device=mk.device)
    flat = mk.reshape(b * t, 1, h, w)
    uv, ok = mask_centroid(largest_component(flat, connectivity=connectivity))
    if mk.is_floating_point():
        uv = uv.to(mk.dtype)
    return uv.reshape(b, t, 2), ok.reshape(b, t)


# --------------------------------------------------------------------------- module


def _log_param(value: float, learnable: bool) -> Tensor:
    t = torch.tensor(math.log(value), dtype=torch.float64)
    return nn.Parameter(t) if learnable else t


class ParticleFilter(nn.Module):
    """The paper's particle filter over ``B`` sequences (see the module docstring).

    With ``cfg.learnable_noise`` the three noise variances are parameters
    (stored as logs: ``log_process_noise_var``, ...), trainable through the
    reparameterised prediction, the likelihood and ``"soft"``/``"ot"``
    resampling, e.g. by :func:`~dkpos.tracking.mixture_likelihood_loss` or by
    ``-TrackResult.log_likelihood``.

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

    def track_masks(self, masks: Tensor, generator: torch.Generator | None = None) -> TrackResult:
        """Filter motion masks ``(B,T,1,H,W)``: the observation is the largest blob's centroid.

        See :func:`observations_from_masks`; frames without motion are predicted only.
        """
        uv, ok = observations_from_masks(masks)
        return self.forward(uv, ok, generator=generator)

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
