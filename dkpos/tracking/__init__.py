"""dkpos.tracking: the batched, differentiable particle filter for the end-effector centre.

- :mod:`~dkpos.tracking.resampling`: multinomial, stratified, systematic and
  (unbiased) residual resampling on ``(B,M)`` weights, the effective sample size.
- :mod:`~dkpos.tracking.differentiable`: soft (Karkus et al.) and
  optimal-transport (Corenflos et al.) resampling, the mixture-likelihood loss.
- :mod:`~dkpos.tracking.particle_filter`: :class:`ParticleFilter` (paper's M = 100, process noise
  10, measurement noise 1) in a whole-sequence and an incremental (one frame at a time) form; it
  takes observations, not images (the vision stage's ``observations_from_masks`` makes them from motion masks).

Input rule (every public function of the package):

- **Weights and log-weights** are finite and non-negative; log-weights may be ``-inf`` (a zero
  weight), never NaN or ``+inf``. A set of ``M`` weights (one row) must hold a particle of positive
  weight; a row of all zeros (all ``-inf``) is refused, except by :func:`effective_sample_size`, a
  diagnostic, which reports it as 0. Finite weights whose total would overflow or underflow are rescaled.
- **Particles** are finite (in a filter state within ``finfo.max / 4M``, so that sums over them cannot
  overflow); ``particles`` and their ``log_weights`` share one dtype and device.
- **Filter states.** :func:`filter_step` checks every field of the :class:`ParticleFilterState` against
  ``B``, ``M``, ``D`` (from ``state.particles`` and the config): shape, dtype and device, then the values
  (finite particles, log-weights by the rule above, naming the sequence; a finite log-likelihood). The
  fused C frame also checks the dtype, layout, exact size and non-overlap of every buffer it is handed.
- **Noise variances** are positive, finite and normal in the state's dtype (``1e40`` is refused in
  float32); the config's initial variances and prior position are finite there too.
- **Observations are per-sequence data, never a reason to raise.** One flagged invalid, not finite,
  beyond any image (``sqrt(finfo.max) / 4`` pixels) or explaining no particle (every likelihood
  underflows) is a missing one: that sequence is predicted only, the rest of the batch is unaffected.
- **Errors** are ``ValueError`` (values, shapes, devices) or ``TypeError`` (types, dtypes) naming the
  argument or field, and for per-row faults the row (``weights[1]``, ``sequence 3``). No output holds
  NaN for input the rule accepts; empty batches (``B = 0``) and single particles (``M = 1``) are valid.
"""

from dkpos.tracking.differentiable import mixture_likelihood_loss, ot_resample, sinkhorn_plan, soft_resample
from dkpos.tracking.particle_filter import (
    ParticleFilter,
    ParticleFilterConfig,
    ParticleFilterState,
    TrackResult,
    filter_step,
    initial_state,
    native_available,
    run_filter,
)
from dkpos.tracking.resampling import (
    RESAMPLERS,
    effective_sample_size,
    normalize_log_weights,
    resample_multinomial,
    resample_residual,
    resample_stratified,
    resample_systematic,
)

__all__ = [
    "resample_multinomial",
    "resample_stratified",
    "resample_systematic",
    "resample_residual",
    "effective_sample_size",
    "normalize_log_weights",
    "RESAMPLERS",
    "soft_resample",
    "ot_resample",
    "sinkhorn_plan",
    "mixture_likelihood_loss",
    "ParticleFilter",
    "ParticleFilterConfig",
    "ParticleFilterState",
    "TrackResult",
    "initial_state",
    "filter_step",
    "run_filter",
    "native_available",
]
