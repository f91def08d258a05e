"""The end-effector measured at the distal tip of the motion blobs, and a tracker that associates it.

The end-effector ends the kinematic chain: of the arm's moving parts it is the one farthest from the
base. Three-frame differencing (``dkpos.vision.MotionDetector``) gives blobs on the moving links as
well as on the gripper, and a blob usually holds the gripper *and* the moving wrist/forearm behind it,
so a blob's centroid sits base-ward of the end-effector centre (EEC). This study measures the EEC at
the blobs' distal extreme instead, and tracks it:

- :func:`blob_tips`: per motion blob, the centroid of its pixels within a gripper's pixel radius of
  its pixel farthest from the arm base's pixel (from the camera calibration ``T_base_cam``); blobs
  ordered by that farthest distance (the *reach*), so tip 0 is the distal end of the moving region.
- :func:`radial_correction`: the tip's remaining bias, *along* the base-to-tip direction (the tip is
  a crescent of the gripper's moving rim, not its centre) and *across* it;
  :func:`calibrate_tip_model` measures both offsets and the scatter about them on calibration scenes.
- :func:`track_distal`: a constant-velocity particle filter (``dkpos.tracking.filter_step``) fed the
  distal tip. Per frame: the distal tip within the gate of the filter's prediction updates it.
  Otherwise the track is re-drawn on the distal tip at once when (a) another blob lies within the
  gate (the track sits on a proximal part of the arm) or (b) the distal tip lies more than
  ``distal_margin`` pixels farther from the base than the prediction (the end-effector
  re-appearing); else (c) no blob is near the prediction (the gripper moves too slowly for the
  differencing while proximal links still move), and the filter coasts on its prediction for at
  most ``switch_after`` frames before it is re-drawn on the distal tip. It is causal.

The frames it cannot fix set the 95th percentile of the error: at the start of a motion the first
blobs are often the links' edges while the slow gripper gives none, and when a link reaches farther
from the base than the gripper (towards the camera) the distal rule picks the link. Between them the
measurement's error is a slowly varying bias, which no causal filter averages out: the tracker gains
in the frames it coasts through. :mod:`dkpos.studies.tracking_accuracy` gives the accuracy table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Annotated

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_shape
from dkpos.config import Count, Finite, NonNegative, Positive, Range, check_fields
from dkpos.tracking import ParticleFilterConfig, ParticleFilterState, filter_step, initial_state
from dkpos.tracking._pf_core import _check_generator
from dkpos.vision import connected_components

__all__ = [
    "blob_tips",
    "radial_correction",
    "calibrate_tip_model",
    "TipModel",
    "DistalTrackerConfig",
    "DistalTrack",
    "track_distal",
    "track_distal_masks",
]


def blob_tips(
    masks: Tensor, anchor: Tensor, radius: float, max_blobs: int = 8, connectivity: int = 8
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The distal tip of each motion blob, blobs ordered by their reach from ``anchor``, farthest first.

    For each 8- (or 4-) connected blob: its farthest pixel from ``anchor`` (the mean of the
    pixels at that largest distance, if several), then the centroid of the blob's pixels
    within ``radius`` of that point.

    Args:
        masks: ``(B,T,1,H,W)`` bool motion masks.
        anchor: ``(B,2)`` floating, the arm base's pixel ``(u, v)`` in the masks' pixels (it
            may lie outside the image).
        radius: the gripper's radius in the masks' pixels (> 0).
        max_blobs: ``K``, how many blobs to keep per frame.
        connectivity: 8 or 4.

    Returns:
        ``(tips (B,T,K,2), reach (B,T,K), area (B,T,K) int64, valid (B,T,K) bool)``, in the
        masks' pixels (``u`` = column, ``v`` = row) and ``anchor``'s dtype; ``reach`` is the
        distance of the blob's farthest pixel from ``anchor``. Ties in reach: the lower label
        (earlier in raster order) first. Missing blobs have ``tips = 0``, ``reach = -1``.
        On ``masks``' device. Memory: the ``(B*T, H*W)`` labels, then per foreground pixel.
    """
    mk = check_shape("masks", masks, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
    if mk.dtype != torch.bool:
        raise TypeError(f"masks: expected a bool tensor, got {mk.dtype}")
    b, t, _, h, w = mk.shape
    a = check_shape("anchor", anchor, [b, 2], expected=f"({b},2)")
    check_floating("anchor", a)
    check_finite("anchor", a)
    if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not radius > 0:
        raise ValueError(f"radius: expected a positive number of pixels, got {radius!r}")
    if isinstance(max_blobs, bool) or not isinstance(max_blobs, int) or max_blobs < 1:
        raise ValueError(f"max_blobs: expected an int >= 1, got {max_blobs!r}")
    n, dt, dev = b * t, a.dtype, mk.device
    a = a.to(dev)
    labels, num = connected_components(mk.reshape(n, 1, h, w), connectivity=connectivity, return_num=True)
    kmax = max(int(num.max()) if n else 0, max_blobs)
    lab = labels.reshape(n, h * w)
    # work on the foreground pixels only (motion masks are sparse): blob id = frame * (kmax + 1) + label
    fi, pix = torch.nonzero(lab, as_tuple=True)
    gid = fi * (kmax + 1) + lab[fi, pix]
    pu, pv = (pix % w).to(dt), torch.div(pix, w, rounding_mode="floor").to(dt)
    an = a.repeat_interleave(t, dim=0)  # (n,2): frame i*t + k belongs to sequence i
    dist = torch.hypot(pu - an[fi, 0], pv - an[fi, 1])
    size = n * (kmax + 1)

    def per_blob(x: Tensor) -> Tensor:  # sums over each blob's pixels, (n*(kmax+1),)
        return torch.zeros(size, dtype=dt, device=dev).scatter_add_(0, gid, x)

    reach = torch.full((size,), -1.0, dtype=dt, device=dev).scatter_reduce_(0, gid, dist, "amax")
    at = (dist == reach[gid]).to(dt)  # the farthest pixel(s) of each blob
    cnt = per_blob(at).clamp(min=1.0)
    fu, fv = per_blob(at * pu) / cnt, per_blob(at * pv) / cnt
    nf = (((pu - fu[gid]) ** 2 + (pv - fv[gid]) ** 2) <= radius**2).to(dt)
    c = per_blob(nf).clamp(min=1.0)
    tu, tv = per_blob(nf * pu) / c, per_blob(nf * pv) / c
    area = per_blob(torch.ones_like(pu))
    reach, tu, tv, area = (x.reshape(n, kmax + 1) for x in (reach, tu, tv, area))
    reach, tu, tv, area = reach[:, 1:], tu[:, 1:], tv[:, 1:], area[:, 1:]  # drop the background
    # farthest reach first; equal reach: the lower label first (a stable sort keeps label order)
    order = torch.sort(reach, dim=1, descending=True, stable=True).indices[:, :max_blobs]

    def pick(x: Tensor) -> Tensor:
        return torch.gather(x, 1, order).reshape(b, t, max_blobs)

    ar = pick(area)
    ok = ar > 0
    tips = torch.stack([pick(tu), pick(tv)], dim=-1)
    tips = torch.where(ok[..., None], tips, torch.zeros_like(tips))
    rch = torch.where(ok, pick(reach), torch.full_like(ar, -1.0))
    return tips, rch, ar.to(torch.int64), ok


def _radial_frame(points: Tensor, anchor: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Unit ``along`` (anchor -> point) and ``across`` (along turned +90 deg in (u, v)) vectors, and where defined."""
    d = points - anchor
    r2 = (d * d).sum(dim=-1, keepdim=True)
    ok = r2 > 0
    e = d / torch.sqrt(torch.where(ok, r2, torch.ones_like(r2)))
    e = torch.where(ok, e, torch.zeros_like(e))
    return e, torch.stack([-e[..., 1], e[..., 0]], dim=-1), ok[..., 0]


def radial_correction(points: Tensor, anchor: Tensor, along: float | Tensor, across: float | Tensor) -> Tensor:
    """Shift ``points`` by ``along`` pixels away from ``anchor`` and ``across`` pixels perpendicular to that.

    ``across`` is along the base-to-point direction turned by +90 degrees in ``(u, v)``
    (``(-e_v, e_u)``; with ``v`` growing downwards that is clockwise on screen). A point on
    the anchor is left as it is.

    Args:
        points: ``(...,2)`` pixels.
        anchor: ``(B,2)`` pixels, broadcast over ``points``' middle dimensions (``points``
            ``(B,...,2)``), or anything broadcastable to ``points``.
        along, across: offsets in pixels (scalars or tensors broadcastable to ``points[..., 0]``).

    Returns:
        The corrected points, ``points``' shape and dtype; differentiable in all inputs. A
        NaN point (a missing one) maps to NaN, the others are unaffected; a non-finite anchor
        or offset raises ``ValueError``.
    """
    p = check_shape("points", points, ["...", 2], expected="(...,2)")
    check_floating("points", p)
    a = check_shape("anchor", anchor, ["...", 2], expected="(...,2)")
    check_floating("anchor", a)
    if a.device != p.device:
        raise ValueError(f"anchor: expected the points' device {p.device}, got {a.device}")
    check_finite("anchor", a.detach())
    a = a.to(p.dtype)
    if a.dim() == 2 and p.dim() > 2 and a.shape[0] == p.shape[0]:
        a = a.reshape(a.shape[0], *([1] * (p.dim() - 2)), 2)
    e, n, _ = _radial_frame(p, a)
    al = torch.as_tensor(along, dtype=p.dtype, device=p.device)
    ac = torch.as_tensor(across, dtype=p.dtype, device=p.device)
    for name, off in (("along", al), ("across", ac)):
        check_finite(name, off.detach())
    return p + al[..., None] * e + ac[..., None] * n


@dataclass(frozen=True)
class TipModel:
    """The distal tip's bias and scatter about the EEC (pixels), from :func:`calibrate_tip_model`."""

    along: float  # median EEC - tip offset along the base-to-tip direction
    across: float  # ... and across it
    sd_along: float  # robust (1.4826 MAD) scatter about them, along
    sd_across: float  # ... across
    frames: int  # inlier frames used


def calibrate_tip_model(
    tips: Tensor, valid: Tensor, truth: Tensor, anchor: Tensor, inlier_px: float = 30.0
) -> TipModel:
    """Measure the tip's offset from the true EEC in the radial frame (calibration scenes only).

    The offset ``truth - tip`` is split into the components along and across the
    base-to-tip direction; over the frames where the tip is within ``inlier_px`` of the
    truth (the gripper's own blob: the others are association errors, not bias) it takes
    their medians and the robust scatter about them.

    Args:
        tips: ``(B,T,2)`` the measurement (e.g. tip 0 of :func:`blob_tips`), pixels.
        valid: ``(B,T)`` bool.
        truth: ``(B,T,2)`` the true EEC, pixels.
        anchor: ``(B,2)`` the base pixel.
        inlier_px: the inlier radius, pixels.

    Returns:
        A :class:`TipModel`. Raises ``ValueError`` if no frame is an inlier.
    """
    p = check_shape("tips", tips, ["B", "T", 2], expected="(B,T,2)")
    check_floating("tips", p)
    valid = check_shape("valid", valid, list(p.shape[:2]), expected=str(tuple(p.shape[:2])))
    if valid.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool tensor, got {valid.dtype}")
    g = check_shape("truth", truth, list(p.shape), expected=str(tuple(p.shape)))
    check_floating("truth", g)
    a = check_shape("anchor", anchor, [p.shape[0], 2], expected=f"({p.shape[0]},2)")
    check_floating("anchor", a)
    for name, t in (("valid", valid), ("truth", g), ("anchor", a)):
        if t.device != p.device:
            raise ValueError(f"{name}: expected the tips' device {p.device}, got {t.device}")
    check_finite("anchor", a)
    g, a = g.to(p.dtype), a.to(p.dtype)
    if isinstance(inlier_px, bool) or not isinstance(inlier_px, (int, float)) or not inlier_px > 0:
        raise ValueError(f"inlier_px: expected > 0, got {inlier_px}")
    e, n, ok = _radial_frame(p, a[:, None])
    d = g - p
    use = valid & ok & (d.norm(dim=-1) < inlier_px)  # a NaN tip or truth is never an inlier
    if not bool(use.any()):
        raise ValueError("tips: no frame has a valid tip within inlier_px of the truth")
    al, ac = (d * e).sum(-1)[use].double(), (d * n).sum(-1)[use].double()
    med = torch.quantile  # the median of an even count is the mean of the middle two (torch.median: the lower)
    mal, mac = med(al, 0.5), med(ac, 0.5)
    return TipModel(
        along=float(mal),
        across=float(mac),
        sd_along=float(1.482602218505602 * med((al - mal).abs(), 0.5)),  # normal-consistent MAD
        sd_across=float(1.482602218505602 * med((ac - mac).abs(), 0.5)),
        frames=int(use.sum()),
    )


@dataclass
class DistalTrackerConfig:
    """Settings of :func:`track_distal` (pixels of the 640x480 image, one frame per step).

    None of these is in the paper (its filter is fed the largest blob's centroid). The tip's
    offsets and scatter are measured on the calibration scenes
    ``dkpos.sim.sample_scenes(16, seed=101)`` (:func:`dkpos.studies.tracking_accuracy.calibrate`); the
    filter's noises, the gate and the switching rules were chosen on those and on
    ``sample_scenes(48, seed=101)`` (small grids, mean and 95th-percentile error; the results
    were flat near these values). Both are disjoint from the evaluation scenes (seed 0).
    """

    # Variances are at most 1e12 px^2, as in ParticleFilterConfig (whose checks they also pass).
    tip_radius: Positive = 16.0  # gripper sphere (0.03 m) at ~1.2 m is ~13 px; 16 px measured best (8/12/16 tried)
    along_offset: Finite = -2.1  # calibrate_tip_model on the calibration scenes: EEC - tip, along base->tip
    across_offset: Finite = 2.5  # same, across
    num_particles: Annotated[int, Range(ge=1, le=100_000)] = 100  # paper: M = 100
    process_noise_var: Annotated[float, Range(gt=0, le=1e12)] = 1.0  # position noise, constant velocity (px^2)
    velocity_noise_var: Annotated[float, Range(gt=0, le=1e12)] = 0.5  # velocity random walk (px^2/frame^2)
    # the tip's scatter about the EEC on them: 1.4826 MAD 4.2 / 3.7 px
    measurement_noise_var: Annotated[float, Range(gt=0, le=1e12)] = 16.0
    gate: Positive = 4.0  # innovation gate, predictive standard deviations
    # re-draw the track on the distal tip after coasting this many frames (1, 5, 6, 7, 9, 12 tried)
    switch_after: Count = 9
    # ... or at once when the distal tip is this much farther from the base (10-40 tried), pixels
    distal_margin: NonNegative = 15.0
    max_blobs: Count = 8  # candidate blobs per frame

    def __post_init__(self) -> None:
        check_fields(self)

    def filter_config(self) -> ParticleFilterConfig:
        """The constant-velocity :class:`ParticleFilterConfig` it runs (gating is done here, not in the filter)."""
        r = float(self.measurement_noise_var)
        return ParticleFilterConfig(
            num_particles=self.num_particles,
            motion_model="position_velocity",
            process_noise_var=float(self.process_noise_var),
            velocity_noise_var=float(self.velocity_noise_var),
            measurement_noise_var=r,
            init_position_var=r,
            gate=None,
        )


@dataclass
class DistalTrack:
    """Output of :func:`track_distal` (pixels).

    Attributes:
        center: ``(B,T,2)`` the EEC estimate (geometric centre of the particles).
        tracked: ``(B,T)`` bool, whether the track had started by then.
        observations: ``(B,T,2)`` the candidate the filter used (NaN where none).
        observed: ``(B,T)`` bool, whether a candidate was used (an update or a re-draw).
        switched: ``(B,T)`` bool, whether the track was re-drawn on the distal tip there.
        particles: ``(B,T,M,4)`` the particle clouds ``(u, v, du, dv)`` after each frame (for
            :func:`dkpos.viz.plot_tracking`, which takes this result as it takes a ``TrackResult``).
    """

    center: Tensor
    tracked: Tensor
    observations: Tensor
    observed: Tensor
    switched: Tensor
    particles: Tensor


def _merge(mask: Tensor, new: ParticleFilterState, old: ParticleFilterState) -> ParticleFilterState:
    """``new`` where ``mask (B,)``, else ``old``, field by field (particles kept component-major)."""
    out = {}
    for f in fields(old):
        x, y = getattr(new, f.name), getattr(old, f.name)
        if not isinstance(x, Tensor):
            out[f.name] = y
        elif f.name == "particles":
            out[f.name] = torch.where(mask[:, None, None], x.transpose(1, 2), y.transpose(1, 2)).transpose(1, 2)
        else:
            out[f.name] = torch.where(mask.reshape(-1, *([1] * (x.dim() - 1))), x, y)
    return ParticleFilterState(**out)


def track_distal(
    candidates: Tensor,
    valid: Tensor,
    anchor: Tensor,
    cfg: DistalTrackerConfig | None = None,
    generator: torch.Generator | None = None,
) -> DistalTrack:
    """Track the EEC on the blobs' distal tips: update, re-draw or coast (see the module docstring).

    Args:
        candidates: ``(B,T,K,2)`` tip measurements (already :func:`radial_correction`-ed),
            candidate 0 the distal one (as :func:`blob_tips` orders them), pixels; non-finite
            ones count as missing, and ``K = 0`` is a sequence without any.
        valid: ``(B,T,K)`` bool.
        anchor: ``(B,2)`` the base pixel, finite.
        cfg: the settings (default :class:`DistalTrackerConfig`).
        generator: the filter's random generator (``None``: torch's global one).

    Returns:
        A :class:`DistalTrack`. Batched: the only Python loop is over the frames.
    """
    cfg = DistalTrackerConfig() if cfg is None else cfg
    if not isinstance(cfg, DistalTrackerConfig):
        raise TypeError(f"cfg: expected a DistalTrackerConfig, got {type(cfg).__name__}")
    c = check_shape("candidates", candidates, ["B", "T", "K", 2], expected="(B,T,K,2)")
    check_floating("candidates", c)
    b, t, k = c.shape[:3]
    if t < 1:
        raise ValueError("candidates: expected at least one frame (T >= 1), got T = 0")
    ok = check_shape("valid", valid, [b, t, k], expected=f"({b},{t},{k})")
    if ok.dtype != torch.bool:
        raise TypeError(f"valid: expected a bool tensor, got {ok.dtype}")
    if ok.device != c.device:
        raise ValueError(f"valid: expected the candidates' device {c.device}, got {ok.device}")
    a = check_shape("anchor", anchor, [b, 2], expected=f"({b},2)")
    check_floating("anchor", a)
    if a.device != c.device:
        raise ValueError(f"anchor: expected the candidates' device {c.device}, got {a.device}")
    check_finite("anchor", a)
    a = a.to(c.dtype)
    _check_generator("generator", generator, c.device)
    if k == 0:  # no candidate blob in any frame: one slot that is never valid
        c, ok, k = c.new_zeros((b, t, 1, 2)), ok.new_zeros((b, t, 1)), 1
    ok = ok & torch.isfinite(c).all(dim=-1)
    c = torch.where(ok[..., None], c, torch.zeros_like(c))
    fc = cfg.filter_config()
    q, r, g2 = float(cfg.process_noise_var), float(cfg.measurement_noise_var), float(cfg.gate) ** 2
    inf = torch.full((b, k), math.inf, dtype=c.dtype, device=c.device)
    state = initial_state(fc, b, c[:, 0, 0], ok[:, 0, 0], generator=generator)
    misses = torch.zeros(b, dtype=torch.int64, device=c.device)
    centers, tracked, used_obs, used, switched = [state.center], [state.tracked], [c[:, 0, 0]], [ok[:, 0, 0]], []
    clouds = [state.particles]
    switched.append(torch.zeros_like(ok[:, 0, 0]))
    for s in range(1, t):
        x, w = state.particles, torch.exp(state.log_weights)
        pred = x[..., :2] + x[..., 2:4]  # constant velocity, before the process noise
        mu = (w[..., None] * pred).sum(dim=1)
        var = (w * ((pred - mu[:, None]) ** 2).sum(dim=-1)).sum(dim=1) / 2 + q + r
        cs, oks = c[:, s], ok[:, s]
        d2 = torch.where(oks, ((cs - mu[:, None]) ** 2).sum(dim=-1) / var[:, None] / 2, inf)
        tip, seen, on = cs[:, 0], oks[:, 0], state.tracked
        agree = seen & (d2[:, 0] <= g2)  # the distal tip is where the track predicts
        held = (d2[:, 1:] <= g2).any(dim=-1)  # a blob other than the distal one is there
        beyond = (tip - a).norm(dim=-1) > (mu - a).norm(dim=-1) + cfg.distal_margin
        elsewhere = on & seen & ~agree
        misses = torch.where(elsewhere, misses + 1, torch.where(agree, torch.zeros_like(misses), misses))
        switch = elsewhere & (held | beyond | (misses >= cfg.switch_after))
        v = (agree | (~on & seen)) & ~switch  # an untracked sequence starts on the distal tip
        state = filter_step(state, tip, v, fc)
        if bool(switch.any()):
            fresh = initial_state(fc, b, tip, switch, generator=state.generator)
            state = _merge(switch, fresh, state)
            misses = torch.where(switch, torch.zeros_like(misses), misses)
        centers.append(state.center)
        tracked.append(state.tracked)
        used_obs.append(tip)
        used.append(v | switch)
        switched.append(switch)
        clouds.append(state.particles)
    obs_used = torch.stack(used, dim=1)
    obs = torch.where(
        obs_used[..., None],
        torch.stack(used_obs, dim=1),
        torch.full((b, t, 2), math.nan, dtype=c.dtype, device=c.device),
    )
    return DistalTrack(
        center=torch.stack(centers, dim=1),
        tracked=torch.stack(tracked, dim=1),
        observations=obs,
        observed=obs_used,
        switched=torch.stack(switched, dim=1),
        particles=torch.stack(clouds, dim=1),
    )


def track_distal_masks(
    masks: Tensor,
    anchor: Tensor,
    cfg: DistalTrackerConfig | None = None,
    scale: int = 1,
    generator: torch.Generator | None = None,
) -> DistalTrack:
    """:func:`blob_tips` -> :func:`radial_correction` -> :func:`track_distal` on motion masks.

    Args:
        masks: ``(B,T,1,H,W)`` bool motion masks (``dkpos.vision.MotionDetector``), rendered or
            captured at ``1/scale`` of the 640x480 image the settings are in.
        anchor: ``(B,2)`` floating, the arm base's pixel in the 640x480 image.
        cfg: the settings (default :class:`DistalTrackerConfig`).
        scale: the masks' downscale factor (pixel centres map as ``(p + 0.5) * scale - 0.5``).
        generator: the filter's random generator.

    Returns:
        A :class:`DistalTrack` in 640x480 pixels (``anchor``'s dtype).
    """
    cfg = DistalTrackerConfig() if cfg is None else cfg
    if not isinstance(cfg, DistalTrackerConfig):
        raise TypeError(f"cfg: expected a DistalTrackerConfig, got {type(cfg).__name__}")
    if isinstance(scale, bool) or not isinstance(scale, int) or scale < 1:
        raise ValueError(f"scale: expected an int >= 1, got {scale!r}")
    a = check_shape("anchor", anchor, ["B", 2], expected="(B,2)")
    check_floating("anchor", a)
    check_finite("anchor", a)
    tips, _, _, ok = blob_tips(masks, (a + 0.5) / scale - 0.5, cfg.tip_radius / scale, cfg.max_blobs)
    tips = (tips + 0.5) * scale - 0.5
    cand = radial_correction(tips, a.to(tips.device), cfg.along_offset, cfg.across_offset)
    cand = torch.where(ok[..., None], cand, torch.zeros_like(cand))
    return track_distal(cand, ok, a.to(tips.device), cfg, generator=generator)
