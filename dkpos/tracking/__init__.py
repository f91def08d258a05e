"""dkpos.tracking: the batched, differentiable particle filter for the end-effector centre.

- :mod:`~dkpos.tracking.resampling`: multinomial, stratified, systematic and
  (unbiased) residual resampling on ``(B,M)`` weights, the effective sample size.
- :mod:`~dkpos.tracking.differentiable`: soft (Karkus et al.) and
  optimal-transport (Corenflos et al.) resampling, the mixture-likelihood loss.
- :mod:`~dkpos.tracking.particle_filter`: :class:`ParticleFilter` (paper's
  M = 100, process noise 10, measurement noise 1) with a whole-sequence and an
  incremental (one frame at a time) form; its frames run in a fused C pass
  (``_native.c``) where they can.
- :mod:`~dkpos.tracking.association`: the end-effector measured at the distal tip
  of the motion blobs, with a calibrated radial bias, and the tracker that
  associates it (:func:`track_distal`).
- :mod:`~dkpos.tracking.evaluate`: EEC accuracy on simulated sequences.

Input rule (every public function of the package):

- **Weights and log-weights.** Weights are finite and non-negative; log-weights may be ``-inf``
  (a zero weight) but never NaN or ``+inf``. A set of ``M`` weights (one sequence, one row) must
  hold a particle of positive weight: a row of all zeros (all ``-inf``) has nothing to draw from
  or normalise, and is refused. :func:`effective_sample_size` alone reports such a row, as 0,
  since it is a diagnostic. Finite weights whose total would overflow or underflow are rescaled,
  not refused.
- **Particles** are finite (and, in a filter state, within ``finfo.max / 4M`` so that sums over
  them cannot overflow); ``particles`` and their ``log_weights`` share one dtype and device.
- **Filter states.** :func:`filter_step` checks every field of the given
  :class:`ParticleFilterState` against ``B``, ``M``, ``D`` (from ``state.particles`` and the
  config): shape, dtype (the particles' for the floating fields) and device, then the values:
  finite particles, log-weights by the rule above (a sequence whose log-weights are all
  ``-inf`` is an invalid state; the error names ``state.log_weights`` and the sequence index),
  a finite log-likelihood. The fused C frame, which reads and writes raw memory, additionally
  checks the dtype, layout, exact size and non-overlap of every buffer it is handed.
- **Noise variances** must be positive, finite and normal in the state's dtype (``1e40`` is
  refused in float32, where it is ``inf``); the config's initial variances and prior position
  must be finite there too.
- **Observations are per-sequence data, never a reason to raise.** An observation that is
  flagged invalid, not finite, beyond any image (``sqrt(finfo.max) / 4`` pixels), or so far
  from the cloud that it explains no particle (every likelihood underflows) is a missing one:
  that sequence is predicted only, and the rest of the batch is unaffected. Likewise a
  candidate blob (:func:`track_distal`) that is not finite is no candidate.
- **Errors** are ``ValueError`` (values, shapes, devices) or ``TypeError`` (types, dtypes)
  naming the argument or field, and for per-row faults the row (``weights[1]``,
  ``sequence 3``). No output holds NaN for input the rule accepts; empty batches (``B = 0``)
  and single particles (``M = 1``) are valid everywhere. Geometric maps
  (:func:`radial_correction`) take a NaN point to NaN (a missing point stays missing) but
  refuse non-finite parameters (anchor, offsets).
"""

from dkpos.tracking.association import (
    DistalTrack,
    DistalTrackerConfig,
    TipModel,
    blob_tips,
    calibrate_tip_model,
    radial_correction,
    track_distal,
    track_distal_masks,
)
from dkpos.tracking.differentiable import mixture_likelihood_loss, ot_resample, sinkhorn_plan, soft_resample
from dkpos.tracking.particle_filter import (
    ParticleFilter,
    ParticleFilterConfig,
    ParticleFilterState,
    TrackResult,
    filter_step,
    initial_state,
    native_available,
    observations_from_masks,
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
    "observations_from_masks",
    "native_available",
    "blob_tips",
    "radial_correction",
    "calibrate_tip_model",
    "TipModel",
    "DistalTrackerConfig",
    "DistalTrack",
    "track_distal",
    "track_distal_masks",
]
