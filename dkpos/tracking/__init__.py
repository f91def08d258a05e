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
