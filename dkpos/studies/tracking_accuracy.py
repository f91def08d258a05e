"""Accuracy of the end-effector trackers on simulated sequences with ground truth.

The paper's observation is the centroid of the largest motion blob of three-frame differencing
(``dkpos.vision.MotionDetector``), with a validity flag for frames without motion. On the simulator
(``dkpos.sim``) that centroid is biased (it is the centroid of the moving *region*, not the
end-effector centre) and, more than jittery, it is often the wrong blob: the moving links' edges
give blobs as large as the gripper's, so in many frames the largest blob lies on the upper arm,
100-250 px (640x480 pixels) from the gripper. A single-target filter can smooth the jitter but not
undo a wrong blob. So the table scores, beside the raw observations:

- the paper's filter and a constant-velocity one with a gate, each on the largest blob's centroid
  and on the centroid of the blob farthest from the arm base (:func:`distal_blob`);
- the distal-tip tracker of :mod:`dkpos.studies.distal` (:func:`~dkpos.studies.distal.track_distal`
  on the bias-corrected :func:`~dkpos.studies.distal.blob_tips`).

Calibration: every setting not from the paper was measured or chosen on calibration scenes, ground
truth being used only there: the distal tip's radial offsets and scatter on
``sample_scenes(16, seed=101)`` (:func:`calibrate`), the distal-tip tracker's noises, gate and
switching rules on those and on ``sample_scenes(48, seed=101)``. The table is computed on the
evaluation scenes (seed 0). Errors are in pixels of the 640x480 Kinect image (observations and truth
rendered at a lower resolution are mapped to it, so the noise settings keep their meaning), against
the renderer's true end-effector centre ``eec_px``, over the frames where the raw observation exists
(and the tracker has started).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_shape
from dkpos.geometry.camera import KinectV1, project
from dkpos.geometry.transforms import invert, transform_points
from dkpos.sim import Renderer, SceneBatch, downscaled_camera, sample_scenes
from dkpos.studies.distal import (
    DistalTrackerConfig,
    TipModel,
    blob_tips,
    calibrate_tip_model,
    radial_correction,
    track_distal,
)
from dkpos.tracking import ParticleFilterConfig, run_filter
from dkpos.vision import MotionDetector, connected_components

__all__ = [
    "SimulatedTracks",
    "AccuracyRow",
    "blob_candidates",
    "simulate_tracks",
    "distal_blob",
    "tracking_errors",
    "tracker_configs",
    "accuracy_table",
    "calibrate",
    "distal_tip_candidates",
    "CALIBRATION_SEED",
    "DISTAL_TIP_ROW",
]

#: Scene seed of the calibration scenes (``sample_scenes(16, CALIBRATION_SEED)``); evaluation uses seed 0.
CALIBRATION_SEED = 101


@dataclass
class SimulatedTracks:
    """Observations and ground truth of ``N`` simulated sequences (pixels of the full-size camera).

    Attributes:
        candidates: ``(N,T,K,2)`` centroids of the ``K`` largest motion blobs per frame, largest first.
        candidate_valid: ``(N,T,K)`` bool, whether that blob exists.
        truth: ``(N,T,2)`` the true end-effector centre ``eec_px``.
        base_px: ``(N,2)`` the arm base's image position (from the camera calibration ``T_base_cam``).
        scale: the rendering was at ``1/scale`` of the camera's size.
        tips: optional ``(N,T,K,2)`` the blobs' distal tips (:func:`~dkpos.studies.distal.blob_tips`),
            farthest-reaching first, not bias-corrected.
        tip_valid: optional ``(N,T,K)`` bool, whether that tip exists.
    """

    candidates: Tensor
    candidate_valid: Tensor
    truth: Tensor
    base_px: Tensor
    scale: int = 1
    tips: Tensor | None = None
    tip_valid: Tensor | None = None

    @property
    def observations(self) -> Tensor:
        """``(N,T,2)`` the paper's observation: the largest blob's centroid (0 where none)."""
        return self.candidates[:, :, 0]

    @property
    def valid(self) -> Tensor:
        """``(N,T)`` bool: the frame has a motion blob."""
        return self.candidate_valid[:, :, 0]

    @property
    def distal(self) -> Tensor:
        """``(N,T,2)`` the blob centroid farthest from the arm base (0 where none): see :func:`distal_blob`."""
        return distal_blob(self.candidates, self.candidate_valid, self.base_px)[0]


def distal_blob(candidates: Tensor, candidate_valid: Tensor, anchor: Tensor) -> tuple[Tensor, Tensor]:
    """The blob centroid farthest from ``anchor`` per frame: the distal end of the moving arm.

    The end-effector ends the kinematic chain, so of the arm's moving parts it is the one
    farthest from the base; in the image that is the blob farthest from the base's pixel,
    which the camera calibration (``T_base_cam``, needed anyway to map the EEC into the base
    frame) gives. It is an image-plane rule: foreshortening can break it.

    Args:
        candidates: ``(B,T,K,2)`` blob centroids, pixels.
        candidate_valid: ``(B,T,K)`` bool.
        anchor: ``(B,2)`` the base's pixel.

    Returns:
        ``(uv (B,T,2), valid (B,T))``; ``uv`` is 0 where the frame has no blob (non-finite
        candidates count as none).
    """
    c = check_shape("candidates", candidates, ["B", "T", "K", 2], expected="(B,T,K,2)")
    check_floating("candidates", c)
    b, t, k = c.shape[:3]
    cv = check_shape("candidate_valid", candidate_valid, [b, t, k], expected=str((b, t, k)))
    if cv.dtype != torch.bool:
        raise TypeError(f"candidate_valid: expected a bool tensor, got {cv.dtype}")
    a = check_shape("anchor", anchor, [b, 2], expected=f"({b},2)")
    check_floating("anchor", a)
    for name, x in (("candidate_valid", cv), ("anchor", a)):
        if x.device != c.device:
            raise ValueError(f"{name}: expected the candidates' device {c.device}, got {x.device}")
    check_finite("anchor", a)
    a = a.to(c.dtype)
    if k == 0:
        return c.new_zeros((b, t, 2)), cv.new_zeros((b, t))
    cv = cv & torch.isfinite(c).all(dim=-1)  # a non-finite centroid is no blob
    d = (torch.where(cv[..., None], c, torch.zeros_like(c)) - a[:, None, None, :]).norm(dim=-1)
    d = torch.where(cv, d, torch.full_like(d, -1.0))
    idx = d.argmax(dim=-1)
    uv = torch.gather(c, 2, idx[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
    ok = cv.any(dim=-1)
    return torch.where(ok[..., None], uv, torch.zeros_like(uv)), ok


def blob_candidates(masks: Tensor, max_blobs: int = 8, connectivity: int = 8) -> tuple[Tensor, Tensor, Tensor]:
    """Centroids and areas of the ``max_blobs`` largest motion blobs of each frame, largest first.

    Args:
        masks: ``(B,T,1,H,W)`` bool motion masks.
        max_blobs: ``K``, how many blobs to keep per frame.
        connectivity: 8 or 4.

    Returns:
        ``(uv (B,T,K,2) float pixels (u = column, v = row), area (B,T,K) int64, valid (B,T,K) bool)``.
        Blob 0 is the largest (ties: the first in raster order), the observation of
        :func:`~dkpos.vision.observations_from_masks`; missing blobs have ``uv = 0``.
    """
    mk = check_shape("masks", masks, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
    if mk.dtype != torch.bool:
        raise TypeError(f"masks: expected a bool tensor, got {mk.dtype}")
    if isinstance(max_blobs, bool) or not isinstance(max_blobs, int) or max_blobs < 1:
        raise ValueError(f"max_blobs: expected an int >= 1, got {max_blobs!r}")
    b, t, _, h, w = mk.shape
    n = b * t
    dt = torch.get_default_dtype()
    labels, num = connected_components(mk.reshape(n, 1, h, w), connectivity=connectivity, return_num=True)
    kmax = max(int(num.max()) if n else 0, max_blobs)
    lab = labels.reshape(n, h * w)
    yy, xx = torch.meshgrid(torch.arange(h, dtype=dt), torch.arange(w, dtype=dt), indexing="ij")
    area = torch.zeros((n, kmax + 1), dtype=dt).scatter_add_(1, lab, torch.ones_like(lab, dtype=dt))
    su = torch.zeros((n, kmax + 1), dtype=dt).scatter_add_(1, lab, xx.reshape(1, -1).expand(n, -1))
    sv = torch.zeros((n, kmax + 1), dtype=dt).scatter_add_(1, lab, yy.reshape(1, -1).expand(n, -1))
    area, su, sv = area[:, 1:], su[:, 1:], sv[:, 1:]  # drop the background
    # largest first; among equal areas the lower label (earlier in raster order) first, as largest_component
    key = area * (kmax + 1) - torch.arange(kmax, dtype=dt)
    order = torch.argsort(key, dim=1, descending=True)[:, :max_blobs]
    a = torch.gather(area, 1, order)
    ok = a > 0
    safe = torch.where(ok, a, torch.ones_like(a))
    uv = torch.stack([torch.gather(su, 1, order) / safe, torch.gather(sv, 1, order) / safe], dim=-1)
    uv = torch.where(ok[..., None], uv, torch.zeros_like(uv))
    return uv.reshape(b, t, max_blobs, 2), a.to(torch.int64).reshape(b, t, max_blobs), ok.reshape(b, t, max_blobs)


def simulate_tracks(
    n: int, seed: int = 0, scale: int = 2, max_blobs: int = 8, chunk: int = 2, tip_radius: float | None = None
) -> SimulatedTracks:
    """Render ``n`` sampled scenes (``dkpos.sim.sample_scenes(n, seed)``) and their motion blobs.

    Args:
        n: number of sequences (73 frames each; the blobs exist for frames ``1..T-2``).
        seed: scene seed (the sensor noise of sequences ``i..`` uses ``seed + i``).
        scale: render at ``1/scale`` of the Kinect's 640x480 (2: 320x240, about 4x faster
            than full size); positions are mapped back to 640x480 pixels.
        max_blobs: blobs kept per frame.
        chunk: sequences rendered together.
        tip_radius: the blobs' tip radius (pixels of 640x480) of :func:`~dkpos.studies.distal.blob_tips`
            (default ``DistalTrackerConfig().tip_radius``).

    Returns:
        :class:`SimulatedTracks` for frames ``1..T-2``, with the distal tips.
    """
    cam = downscaled_camera(KinectV1(), scale)
    scenes = sample_scenes(n, seed, camera=cam)
    renderer = Renderer(camera=cam)
    detector = MotionDetector()
    radius = DistalTrackerConfig().tip_radius if tip_radius is None else float(tip_radius)
    dt = torch.get_default_dtype()
    T_base_cam = torch.stack([torch.as_tensor(s.T_base_cam, dtype=torch.float64) for s in scenes])
    origin = torch.zeros((n, 3), dtype=torch.float64)
    base = project(transform_points(invert(T_base_cam), origin), KinectV1()).to(dt)  # 640x480 pixels
    base_small = (base + 0.5) / scale - 0.5  # in the downscaled camera's pixels

    def full(p: Tensor) -> Tensor:  # pixel centres of the downscaled camera -> 640x480 pixels
        return (p + 0.5) * scale - 0.5

    uvs, oks, truths, tips, tip_oks = [], [], [], [], []
    for i in range(0, n, chunk):
        seq = renderer.render_sequence(
            SceneBatch.from_scenes(scenes[i : i + chunk]), generator=torch.Generator().manual_seed(seed + i)
        )
        masks = detector(seq.rgb)
        uv, _, ok = blob_candidates(masks, max_blobs)
        tip, _, _, tip_ok = blob_tips(masks, base_small[i : i + chunk], radius / scale, max_blobs)
        uvs.append(uv)
        oks.append(ok)
        tips.append(tip)
        tip_oks.append(tip_ok)
        truths.append(seq.ground_truth["eec_px"][:, 1:-1].to(uv.dtype))

    ok, tip_ok = torch.cat(oks), torch.cat(tip_oks)
    uv = torch.where(ok[..., None], full(torch.cat(uvs)), torch.zeros(()))
    tip = torch.where(tip_ok[..., None], full(torch.cat(tips)), torch.zeros(()))
    return SimulatedTracks(
        candidates=uv,
        candidate_valid=ok,
        truth=full(torch.cat(truths)),
        base_px=base,
        scale=scale,
        tips=tip,
        tip_valid=tip_ok,
    )


@dataclass
class AccuracyRow:
    """EEC errors (pixels) of one tracker on a set of sequences, over the frames with an observation.

    ``raw_*`` is the paper's observation (the largest blob's centroid) on the same frames.
    """

    tracker: str
    frames: int
    raw_mean: float
    raw_p95: float
    tracker_mean: float
    tracker_p95: float


def tracking_errors(
    estimate: Tensor, tracked: Tensor, tracks: SimulatedTracks
) -> tuple[int, float, float, float, float]:
    """``(frames, raw mean, raw p95, tracker mean, tracker p95)`` (pixels) over frames with an observation.

    Args:
        estimate: ``(N,T,2)`` the tracker's (or an observation's) EEC estimates, pixels.
        tracked: ``(N,T)`` bool, frames where the estimate exists.
        tracks: the observations and truth; "raw" is the largest blob's centroid.
    """
    est = check_shape("estimate", estimate, list(tracks.truth.shape), expected=str(tuple(tracks.truth.shape)))
    check_floating("estimate", est)
    tr = check_shape("tracked", tracked, list(tracks.truth.shape[:2]), expected=str(tuple(tracks.truth.shape[:2])))
    if tr.dtype != torch.bool:
        raise TypeError(f"tracked: expected a bool tensor, got {tr.dtype}")
    both = tracks.valid & tracked
    if not bool(torch.isfinite(torch.where(both[..., None], est, torch.zeros_like(est))).all()):
        raise ValueError("estimate: expected finite values where tracked, got NaN or inf")
    if not bool(both.any()):
        raise ValueError("tracks: no frame has both an observation and an estimate")
    raw = (tracks.observations - tracks.truth).norm(dim=-1)[both].double()
    err = (estimate.to(tracks.truth.dtype) - tracks.truth).norm(dim=-1)[both].double()
    return (
        int(both.sum()),
        float(raw.mean()),
        float(torch.quantile(raw, 0.95)),
        float(err.mean()),
        float(torch.quantile(err, 0.95)),
    )


#: The :func:`accuracy_table` row of the raw distal tip, the distal-tip tracker's own observation.
DISTAL_TIP_ROW = "no filter: distal tip (bias-corrected)"

#: Which observation a tracker of :func:`accuracy_table` is fed.
OBSERVATIONS = ("largest", "distal", "tip")


def tracker_configs(measurement_sd: float = 6.0) -> dict[str, tuple[ParticleFilterConfig, str]]:
    """The trackers of :func:`accuracy_table`: name -> (config, observation).

    Observations: ``"largest"`` the paper's (the largest blob's centroid), ``"distal"`` the
    blob farthest from the arm base (:func:`distal_blob`), ``"tip"`` the bias-corrected distal
    tip (:func:`distal_tip_candidates`, candidate 0; without association: these rows show
    what :func:`~dkpos.studies.distal.track_distal`'s rule adds). The constant-velocity filter's
    measurement noise ``measurement_sd`` (pixels per axis) is the frame-to-frame scatter of
    the end-effector blob's centroid about the true centre measured on the calibration
    scenes (``sample_scenes(16, seed=101)``: 6.4 px in u, 3.8 px in v), disjoint from the
    evaluation scenes (seed 0); its process noise, gate (4 sd) and re-initialisation (after 3
    rejections) were chosen there too. The paper's filter is as published.
    """
    r = float(measurement_sd) ** 2
    cv = ParticleFilterConfig(
        motion_model="position_velocity",
        process_noise_var=1.0,
        velocity_noise_var=0.5,
        measurement_noise_var=r,
        init_position_var=r,
        gate=4.0,
        reinit_after=3,
    )
    paper = ParticleFilterConfig()
    return {
        "paper (q=10, r=1), largest blob": (paper, "largest"),
        f"const. velocity + gate (r={r:g}), largest blob": (cv, "largest"),
        "paper (q=10, r=1), distal blob": (paper, "distal"),
        f"const. velocity + gate (r={r:g}), distal blob": (cv, "distal"),
        "paper (q=10, r=1), distal tip": (paper, "tip"),
        f"const. velocity + gate (r={r:g}), distal tip": (cv, "tip"),
    }


def distal_tip_candidates(tracks: SimulatedTracks, cfg: DistalTrackerConfig | None = None) -> tuple[Tensor, Tensor]:
    """The bias-corrected blob tips of ``tracks``: ``(candidates (N,T,K,2), valid (N,T,K))``, 640x480 pixels.

    Candidate 0 is the distal tip (the observation of the distal-tip tracker, without
    association); ``cfg``'s ``along_offset`` / ``across_offset`` are removed in the radial
    frame (:func:`~dkpos.studies.distal.radial_correction`). Missing tips are 0.
    """
    cfg = DistalTrackerConfig() if cfg is None else cfg
    if tracks.tips is None or tracks.tip_valid is None:
        raise ValueError("tracks: no blob tips (tracks.tips is None); build them with simulate_tracks")
    c = radial_correction(tracks.tips, tracks.base_px, cfg.along_offset, cfg.across_offset)
    return torch.where(tracks.tip_valid[..., None], c, torch.zeros_like(c)), tracks.tip_valid


def calibrate(tracks: SimulatedTracks, inlier_px: float = 30.0) -> TipModel:
    """The distal tip's radial bias and scatter on calibration scenes (their ground truth is used).

    Use it only on the calibration scenes (``simulate_tracks(16, seed=CALIBRATION_SEED)``):
    the defaults of :class:`~dkpos.studies.distal.DistalTrackerConfig` are its result
    there (``along_offset``, ``across_offset``; ``measurement_noise_var`` ~ the scatter squared).
    """
    if tracks.tips is None or tracks.tip_valid is None:
        raise ValueError("tracks: no blob tips (tracks.tips is None); build them with simulate_tracks")
    return calibrate_tip_model(
        tracks.tips[:, :, 0], tracks.tip_valid[:, :, 0], tracks.truth, tracks.base_px, inlier_px=inlier_px
    )


def accuracy_table(
    tracks: SimulatedTracks,
    configs: dict[str, tuple[ParticleFilterConfig, str]] | None = None,
    seed: int = 0,
    distal_tracker: DistalTrackerConfig | None = None,
) -> list[AccuracyRow]:
    """Raw-observation and tracker EEC errors (pixels, mean and 95th percentile) per tracker.

    Args:
        tracks: from :func:`simulate_tracks`.
        configs: name -> ``(config, observation)`` (see :func:`tracker_configs`, the default).
        seed: the filters' random seed.
        distal_tracker: the settings of the distal-tip tracker (default
            :class:`~dkpos.studies.distal.DistalTrackerConfig`, calibrated on seed 101).

    Returns:
        One :class:`AccuracyRow` per tracker, after two rows for the raw observations
        themselves (their "tracker" columns are the observation's own error): the largest
        blob's centroid and the distal blob's; then, when ``tracks`` has blob tips, the raw
        distal tip (bias-corrected) and the distal-tip tracker (the configs' ``"tip"`` rows
        are skipped without tips). All rows are over the frames where the largest blob
        exists, so their ``raw_*`` columns are the same.
    """
    configs = tracker_configs() if configs is None else configs
    distal, distal_ok = distal_blob(tracks.candidates, tracks.candidate_valid, tracks.base_px)
    rows = [
        AccuracyRow("no filter: largest blob centroid", *tracking_errors(tracks.observations, tracks.valid, tracks)),
        AccuracyRow("no filter: distal blob centroid", *tracking_errors(distal, distal_ok, tracks)),
    ]
    for name, (cfg, kind) in configs.items():
        if kind not in OBSERVATIONS:
            raise ValueError(f"configs: unknown observation {kind!r} (expected one of {OBSERVATIONS})")
        if kind == "tip" and tracks.tips is None:
            continue  # no blob tips in these tracks: no tip rows
        if kind == "tip":
            cand, cand_ok = distal_tip_candidates(tracks, distal_tracker)
            obs, ok = cand[:, :, 0], cand_ok[:, :, 0]
        else:
            obs, ok = (tracks.observations, tracks.valid) if kind == "largest" else (distal, distal_ok)
        res = run_filter(obs, ok, cfg, generator=torch.Generator().manual_seed(seed))
        rows.append(AccuracyRow(name, *tracking_errors(res.center, res.tracked, tracks)))
    if tracks.tips is not None:
        dcfg = DistalTrackerConfig() if distal_tracker is None else distal_tracker
        cand, cand_ok = distal_tip_candidates(tracks, dcfg)
        rows.append(AccuracyRow(DISTAL_TIP_ROW, *tracking_errors(cand[:, :, 0], cand_ok[:, :, 0], tracks)))
        res = track_distal(cand, cand_ok, tracks.base_px, dcfg, generator=torch.Generator().manual_seed(seed))
        name = f"distal-tip tracker (const. velocity, r={dcfg.measurement_noise_var:g}, gate {dcfg.gate:g})"
        rows.append(AccuracyRow(name, *tracking_errors(res.center, res.tracked, tracks)))
    return rows
