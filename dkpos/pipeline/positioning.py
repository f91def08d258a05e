"""The positioning chain (paper, Figure 1) as one module, frame by frame.

:class:`PositioningPipeline` holds the stages and their settings;
:meth:`PositioningPipeline.start` opens a :class:`PositioningSession` for a
batch of B sequences, fed one frame at a time. The same session serves a
recorded sequence (:meth:`PositioningPipeline.forward`, open loop) and the
closed loop with the simulator (:mod:`dkpos.pipeline.loop`), so both share
every line of perception.

Per frame ``t`` the session, for all B sequences at once:

1. converts the raw depth with the Kinect model (metric depth is taken as it is) and the RGB to
   median-filtered gray;
2. during the first ``target.depth_frames`` frames, gathers depth, then runs
   the target chain once (the target is static): segmentation, 7 features,
   BP recognition, grey-weighted TC, cleaned target cloud, its centroid;
3. once three frames are in, takes the motion mask of frame ``t-1``
   (three-frame differencing needs its successor), the end-effector
   observation there, and advances the particle filter: its particle centre
   is the EEC of frame ``t-1`` (pixels), lifted to 3-D with the depth;
4. forms the error EEC - TC in the base frame and, when the joints are known,
   the control goal ``FK(q_{t-1}) + (TC - EEC)`` (see :mod:`~dkpos.pipeline.control`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import torch
from torch import Tensor, nn

from dkpos._checks import check_finite, check_shape
from dkpos.geometry.camera import KinectV1, check_metric_depth, lift_pixels, raw_to_depth
from dkpos.geometry.transforms import check_rigid, invert, se3_exp, transform_points
from dkpos.kinematics import DHChain, Robot, paper_robot
from dkpos.pipeline.config import PipelineConfig
from dkpos.pipeline.end_effector import EndEffectorStage, MotionStage, check_raw_range
from dkpos.pipeline.target import TargetEstimate, TargetStage
from dkpos.recognition import Classifier, load_default_classifier
from dkpos.tracking import ParticleFilter, ParticleFilterConfig
from dkpos.types import RGBDSequence
from dkpos.vision import preprocess_gray

__all__ = ["Status", "PipelineConfig", "PositioningPipeline", "PositioningSession", "PipelineOutput"]


class Status(IntEnum):
    """Per-sequence outcome."""

    POSITIONED = 0  # the estimated error is within the permissible one
    NOT_CONVERGED = 1  # frame budget spent, error still too large
    TARGET_NOT_FOUND = 2  # no target segmented or recognised
    OUT_OF_REACH = 3  # the target centroid is outside the arm's workspace
    ARM_NOT_SEEN = 4  # the end-effector was never observed (no motion, out of view)
    TARGET_IMPLAUSIBLE = 5  # something was segmented, but nothing of a target's size standing on the support


@dataclass
class PipelineOutput:
    """Per-frame results of B sequences of T frames (base frame, metres, pixels).

    Attributes:
        eec_px: ``(B,T,2)`` EEC (particle centre), pixels; ``eec_observed`` ``(B,T)`` bool.
        eec_base: ``(B,T,3)`` EEC in the base frame (NaN before the first observation).
        tc_px: ``(B,2)``; tc_base: ``(B,3)``; target_label, target_score, target_recognised ``(B,)``.
        error_base: ``(B,T,3)`` estimated EEC - TC (NaN where unknown).
        status: ``(B,)`` int64 :class:`Status`.
        positioned_frame: ``(B,)`` int64, first frame counted as positioned (-1: never).
        target: the :class:`~dkpos.pipeline.target.TargetEstimate` (masks, clouds).
        extras: intermediate products on request (motion masks, particles).
    """

    eec_px: Tensor
    eec_observed: Tensor
    eec_base: Tensor
    tc_px: Tensor
    tc_base: Tensor
    target_label: Tensor
    target_score: Tensor
    target_recognised: Tensor
    error_base: Tensor
    status: Tensor
    positioned_frame: Tensor
    target: TargetEstimate | None = None
    extras: dict = field(default_factory=dict)


class PositioningPipeline(nn.Module):
    """The paper's system as one chain of stage modules: perception -> geometry -> error -> inverse kinematics.

    Stages (each an ``nn.Module`` whose thresholds, noise levels and corrections are frozen parameters):
    ``motion`` (:class:`~dkpos.pipeline.end_effector.MotionStage`), ``end_effector``
    (:class:`~dkpos.pipeline.end_effector.EndEffectorStage`), ``tracker``
    (:class:`~dkpos.tracking.ParticleFilter`), ``target`` (:class:`~dkpos.pipeline.target.TargetStage`:
    segmentation, recognition, localisation), ``camera_xi`` (the se(3) correction of the camera pose, the
    lift to the base frame) and ``arm`` (the DH chain the control law inverts).

    Hard mode (the default) is the inference path: bool masks, the arg-max choices, exact. Soft mode
    (:meth:`set_soft`) makes every thresholding and choice differentiable, for end-to-end training
    (:mod:`dkpos.pipeline.end_to_end`); unfreezing a parameter and training it changes the hard path too,
    since both run the same modules.

    Args:
        cfg: the settings (defaults: the paper's values).
        classifier: a :class:`dkpos.recognition.Classifier` (default: the shipped model, or
            ``cfg.classifier``'s checkpoint).
        arm: the arm: a :class:`~dkpos.kinematics.Robot` (its chain, IK solver and size), or a bare
            :class:`~dkpos.kinematics.DHChain` (solved by the control settings' IK); default the paper's arm of
            ``cfg.arm`` (:func:`~dkpos.kinematics.paper_robot`).
    """

    def __init__(self, cfg: PipelineConfig | None = None, classifier=None, arm: Robot | DHChain | None = None):
        super().__init__()
        self.cfg = cfg or PipelineConfig()
        for name, sub in (("motion", self.cfg.vision.motion), ("segment", self.cfg.vision.segment)):
            if sub.temperature is not None:
                raise ValueError(
                    f"vision.{name}.temperature: the pipeline's stages are hard or soft as a whole "
                    f"(set_soft()); expected null, got {sub.temperature}"
                )
        if classifier is None:
            classifier = Classifier.load(self.cfg.classifier) if self.cfg.classifier else load_default_classifier()
        self.motion = MotionStage(self.cfg.vision.motion)
        self.end_effector = EndEffectorStage(self.cfg.end_effector)
        self.target = TargetStage(self.cfg.vision, self.cfg.target, classifier)
        self.tracker = ParticleFilter(self.cfg.tracking)
        self.camera_xi = nn.Parameter(torch.zeros(6, dtype=torch.float64), requires_grad=False)
        if arm is None:
            arm = paper_robot(self.cfg.arm)
        #: the robot record (None for a bare chain) and its kinematic chain, the DH model the control inverts
        self.robot: Robot | None = arm if isinstance(arm, Robot) else None
        self.arm: DHChain = arm.chain if isinstance(arm, Robot) else arm
        self._hard_tracking: ParticleFilterConfig = self.cfg.tracking
        self._soft_tracking: ParticleFilterConfig = self.cfg.tracking
        self.soft = False

    @property
    def classifier(self):
        """The target classifier (:class:`dkpos.recognition.Classifier`)."""
        return self.target.recognition.classifier

    def set_soft(self, soft: bool = True, tracking: ParticleFilterConfig | None = None) -> PositioningPipeline:
        """Switch every stage to the soft (differentiable) or the hard mode; returns ``self``.

        ``tracking``: the particle filter's settings in soft mode (a differentiable resampling, e.g.
        ``resampling="ot"``), kept for later ``set_soft(True)`` calls; the hard settings come back with
        ``set_soft(False)``.
        """
        self.soft = bool(soft)
        if tracking is not None:
            self._soft_tracking = tracking
        for stage in (self.motion, self.end_effector, self.target.segmentation, self.target.recognition):
            stage.soft = self.soft
        self.tracker.cfg = self._soft_tracking if self.soft else self._hard_tracking
        return self

    def camera_pose(self, T_base_cam: Tensor) -> Tensor:
        """``T_base_cam (B,4,4) @ exp(camera_xi)``: the believed camera pose with the learned correction.

        Exactly ``T_base_cam`` while the correction is frozen at zero (the default).
        """
        xi = self.camera_xi
        if not xi.requires_grad and not bool(xi.any()):
            return T_base_cam
        return T_base_cam.to(torch.float64) @ se3_exp(xi).to(T_base_cam.device)

    @property
    def permissible(self) -> Tensor:
        return torch.tensor(self.cfg.permissible_mm, dtype=torch.float64) / 1000.0

    def start(
        self,
        batch_size: int,
        camera: KinectV1,
        T_base_cam: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_intermediates: bool = False,
    ) -> PositioningSession:
        """A hard-mode session for ``batch_size`` sequences seen by ``camera`` at ``T_base_cam`` ``(B,4,4)``."""
        if self.soft:
            raise RuntimeError("start: a session runs the hard chain; call set_soft(False) first")
        if T_base_cam is None:
            if self.cfg.T_base_cam is None:
                raise ValueError("T_base_cam: the data carries no camera pose and cfg.T_base_cam is not set")
            T_base_cam = torch.tensor(self.cfg.T_base_cam, dtype=torch.float64).expand(batch_size, 4, 4)
        check_shape("T_base_cam", T_base_cam, [batch_size, 4, 4], expected=f"({batch_size},4,4)")
        check_rigid("T_base_cam", T_base_cam)
        if generator is None:
            generator = torch.Generator().manual_seed(self.cfg.seed)
        with torch.no_grad():
            T = self.camera_pose(T_base_cam.to(torch.float64))
        return PositioningSession(self, batch_size, camera, T, generator, keep_intermediates)

    def forward(
        self,
        seq: RGBDSequence,
        T_base_cam: Tensor | None = None,
        q: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_intermediates: bool = False,
    ):
        """Open loop over a recorded or rendered sequence.

        Args:
            seq: ``B`` sequences of ``T`` frames.
            T_base_cam: ``(B,4,4)`` the believed camera pose; default the sequence's ground truth, else
                ``cfg.T_base_cam``.
            q: ``(B,T,n)`` recorded joint angles, if any (enables the vision-corrected estimate).

        Returns:
            hard mode: :class:`PipelineOutput`; soft mode: the differentiable
            :class:`~dkpos.pipeline.soft.SoftOutput` (:func:`~dkpos.pipeline.soft.run_soft`).
        """
        if not isinstance(seq, RGBDSequence):
            raise TypeError(f"seq: expected an RGBDSequence, got {type(seq).__name__}")
        if T_base_cam is None and "T_base_cam" in seq.ground_truth:
            T_base_cam = seq.ground_truth["T_base_cam"]
        if self.soft:
            from dkpos.pipeline.soft import run_soft

            return run_soft(self, seq, T_base_cam=T_base_cam, q=q, generator=generator)
        B, T = seq.batch_size, seq.num_frames
        if q is not None:
            n = self.arm.n
            check_shape("q", q, [B, T, n], expected=f"({B},{T},{n}) joints for every frame of the sequence")
        follows = seq.follows_previous()  # the three-frame window restarts after a skipped frame
        session = self.start(B, seq.camera, T_base_cam, generator, keep_intermediates)
        depth = seq.raw_depth if seq.raw_depth is not None else seq.depth
        for t in range(T):
            session.observe(seq.rgb[:, t], depth[:, t], None if q is None else q[:, t], follows=follows[:, t])
        return session.finish()


class PositioningSession:
    """Frame-by-frame state of the pipeline for B sequences (see :class:`PositioningPipeline`)."""

    def __init__(self, pipeline, batch_size, camera, T_base_cam, generator, keep_intermediates):
        self.p = pipeline
        self.cfg: PipelineConfig = pipeline.cfg
        self.B = batch_size
        self.camera = camera
        self.T_base_cam = T_base_cam
        self.T_cam_base = invert(T_base_cam)
        # Raw readings are 11-bit: a 2048-entry table converts a frame by indexing, no tan per pixel.
        self._depth_lut = raw_to_depth(torch.arange(2048), camera).to(torch.float32)
        self.generator = generator
        self.keep = keep_intermediates
        self.t = 0
        self._gray: list[Tensor] = []  # the last two frames' gray
        self._prev: tuple[Tensor, Tensor, Tensor | None] | None = None  # rgb, depth (raw or m), q of frame t-1
        self._depths: list[Tensor] = []
        self._first_rgb: Tensor | None = None
        self.target: TargetEstimate | None = None
        self.tc_cam = torch.full((batch_size, 3), math.nan, dtype=torch.float64)
        self.tc_base = self.tc_cam.clone()
        self.pf_state = None
        self._last_depth = torch.full((batch_size,), math.nan, dtype=torch.float64)
        # per-frame records
        self.eec_px: list[Tensor] = []
        self.eec_observed: list[Tensor] = []
        self.eec_base: list[Tensor] = []
        self.error_base: list[Tensor] = []
        self.q_hist: list[Tensor | None] = []
        self.motion_masks: list[Tensor] = []
        self.particles: list[Tensor] = []
        # closed-loop state: the latest vision-corrected goal
        self.goal = torch.full((batch_size, 3), math.nan, dtype=torch.float64)
        self.has_measurement = torch.zeros(batch_size, dtype=torch.bool)
        self.ever_observed = torch.zeros(batch_size, dtype=torch.bool)
        self.within = torch.zeros(batch_size, dtype=torch.int64)
        self.positioned_frame = torch.full((batch_size,), -1, dtype=torch.int64)
        self.estimated_error = torch.full((batch_size, 3), math.nan, dtype=torch.float64)
        self._est_hist: list[Tensor] = []
        self._run = torch.zeros(batch_size, dtype=torch.int64)  # consecutive frames ending at the latest

    # ------------------------------------------------------------------ helpers
    def _check_frame(self, rgb: Tensor, depth: Tensor, q: Tensor | None) -> None:
        B = self.B
        H, W = self.camera.height, self.camera.width
        check_shape("rgb", rgb, [B, 3, None, None], expected=f"({B},3,H,W)")
        if tuple(rgb.shape[-2:]) != (H, W):
            raise ValueError(
                f"rgb: frames of {rgb.shape[-1]}x{rgb.shape[-2]} px do not match the camera's {W}x{H} "
                "(a downscaled stream needs a camera scaled with it)"
            )
        metric = depth.is_floating_point()
        check_shape("depth" if metric else "raw_depth", depth, [B, 1, H, W], expected=f"({B},1,{H},{W})")
        if rgb.is_floating_point():
            if rgb.numel() and not (
                bool(torch.isfinite(rgb).all()) and 0.0 <= float(rgb.min()) <= float(rgb.max()) <= 1.0
            ):
                raise ValueError("rgb: expected float values in [0,1] (or uint8 in [0,255]), got values outside or NaN")
        elif rgb.dtype != torch.uint8:
            raise TypeError(f"rgb: expected uint8 or a floating dtype, got {rgb.dtype}")
        if depth.dtype == torch.bool or depth.is_complex():
            raise TypeError(f"raw_depth: expected integer raw 11-bit readings or float metres, got {depth.dtype}")
        if self.target is None:
            # Whole frames are converted while the target is located; later frames are read at the few
            # end-effector pixels, and checked there (a whole-frame scan per frame would cost ~10%).
            if metric:
                check_metric_depth("depth", depth)
            else:
                check_raw_range("raw_depth", depth)
        if q is not None:
            n = self.p.arm.n
            check_shape("q", q, [B, n], expected=f"({B},{n})")
            check_finite("q", q)

    @property
    def target_ready(self) -> bool:
        return self.target is not None

    @property
    def positioned(self) -> Tensor:
        """``(B,)`` bool, the sequence has been declared positioned."""
        return self.positioned_frame >= 0

    def _fk(self, q: Tensor) -> Tensor:
        return self.p.arm.forward_kinematics(q.to(torch.float64))[:, :3, 3]

    def _run_target(self) -> None:
        depth = torch.cat(self._depths, dim=1)  # (B,K,H,W)
        up_cam = self.T_cam_base[:, :3, 2]  # base z axis seen from the camera
        self.target = self.p.target(self._first_rgb, depth, self.camera, up_cam=up_cam)
        self.tc_cam = torch.where(
            self.target.ok[:, None], self.target.centroid.to(torch.float64), torch.full_like(self.tc_cam, math.nan)
        )
        self.tc_base = transform_points(self.T_base_cam, self.tc_cam)
        self._depths = []

    # ------------------------------------------------------------------ main step
    @torch.no_grad()
    def observe(self, rgb: Tensor, depth: Tensor, q: Tensor | None = None, follows: Tensor | None = None) -> None:
        """Feed frame ``t`` of every sequence.

        Args:
            rgb: ``(B,3,H,W)`` uint8, or float in [0,1]; ``H,W`` the camera's image size.
            depth: ``(B,1,H,W)`` integer raw 11-bit readings in [0, 2047] (2047: none), converted with the
                camera's depth model, or float metric depth (m, NaN: none; used as float32).
            q: ``(B,n)`` joints of this frame (rad), if known.
            follows: ``(B,)`` bool, this frame directly follows the previous one fed (default: all
                do). Where it does not (a frame was skipped or dropped in between), the three-frame
                window restarts there: no motion is measured across the gap.
        """
        self._check_frame(rgb, depth, q)
        if depth.is_floating_point():
            depth = depth.to(torch.float32)  # the precision the raw table gives
        if self.B == 0:  # an empty batch has nothing to perceive, but it keeps count of the frames
            self.t += 1
            return
        if follows is None:
            self._run += 1
        else:
            check_shape("follows", follows, [self.B], expected=f"({self.B},) bool")
            self._run = torch.where(follows.to(torch.bool), self._run + 1, torch.ones_like(self._run))
        gray = preprocess_gray(rgb, self.cfg.vision.motion.median_ksize)
        if self.t == 0:
            self._first_rgb = rgb
        if self.target is None:
            self._depths.append(depth if depth.is_floating_point() else torch.take(self._depth_lut, depth))
            if len(self._depths) >= self.cfg.target.depth_frames:
                self._run_target()

        nan2 = torch.full((self.B, 2), math.nan, dtype=torch.float64)
        if len(self._gray) == 2 and self._prev is not None:
            prev_rgb, prev_depth, prev_q = self._prev
            m = self.p.motion(self._gray[0], self._gray[1], gray)
            m = m & (self._run >= 3).view(-1, 1, 1, 1)  # the window t-2..t spans no gap
            lut = None if prev_depth.is_floating_point() else self._depth_lut
            obs = self.p.end_effector(m, prev_rgb, prev_depth, self.camera, depth_lut=lut)
            uv = obs.uv.to(torch.float64)
            if self.pf_state is None:
                self.pf_state = self.p.tracker.initial_state(
                    self.B, uv, obs.valid, generator=self.generator, dtype=torch.float64
                )
                center = self.pf_state.center
            else:
                self.pf_state, center = self.p.tracker.step(self.pf_state, uv, obs.valid)
            tracked = self.pf_state.tracked
            # The particle centre is the EEC pixel (paper); its depth is the latest fitted one.
            self._last_depth = torch.where(obs.valid, obs.point[:, 2], self._last_depth)
            eec_cam = lift_pixels(center, self._last_depth, self.camera)
            eec_base = transform_points(self.T_base_cam, eec_cam)
            known = tracked & torch.isfinite(self._last_depth)
            eec_base = torch.where(known[:, None], eec_base, torch.full_like(eec_base, math.nan))
            self.ever_observed |= obs.valid
            self._record(torch.where(tracked[:, None], center, nan2), obs.valid, eec_base)
            if self.keep:
                self.motion_masks.append(m)
                self.particles.append(self.pf_state.particles[..., :2].clone())
            # A fresh measurement paired with the joints of the same frame re-aims the goal. The goal uses
            # the measured centre itself: the particle centre lags an arm moving ~10 px/frame by a few
            # pixels (its random walk has sigma sqrt(10) px), a centimetre at 1 m.
            measured_base = transform_points(self.T_base_cam, obs.point)
            source = measured_base if self.cfg.goal_from == "measurement" else eec_base
            measured = obs.valid & torch.isfinite(source).all(-1) & torch.isfinite(self.tc_base).all(-1)
            if prev_q is not None:
                goal = self._fk(prev_q) + (self.tc_base - source)
                self.goal = torch.where(measured[:, None], goal, self.goal)
            self.has_measurement |= measured
        elif self.t >= 1:
            self._record(
                nan2, torch.zeros(self.B, dtype=torch.bool), torch.full((self.B, 3), math.nan, dtype=torch.float64)
            )

        self._gray = (self._gray + [gray])[-2:]
        self._prev = (rgb, depth, q)
        self.q_hist.append(None if q is None else q.to(torch.float64))
        self._update_estimate(q)
        self.t += 1

    def _record(self, eec_px: Tensor, observed: Tensor, eec_base: Tensor) -> None:
        self.eec_px.append(eec_px)
        self.eec_observed.append(observed)
        self.eec_base.append(eec_base)
        err = eec_base - self.tc_base
        self.error_base.append(err)

    def initial_goal(self) -> Tensor:
        """The target centroid in the base frame: the goal before the end-effector is seen."""
        return self.tc_base

    def current_goal(self) -> Tensor:
        """``(B,3)`` the control goal: vision-corrected when measured, else the TC."""
        return torch.where(self.has_measurement[:, None], self.goal, self.tc_base)

    def _update_estimate(self, q: Tensor | None) -> None:
        """Estimated current error and the positioned test."""
        if q is not None:
            est = self._fk(q) - self.current_goal()  # EEC - TC, predicted at this frame
            est = torch.where(self.has_measurement[:, None], est, torch.full_like(est, math.nan))
        elif self.error_base:
            est = self.error_base[-1]
        else:
            return
        self.estimated_error = est
        self._est_hist.append(est)
        tol = self.p.permissible.to(est.dtype) * self.cfg.control.tolerance_fraction
        inside = (est.abs() <= tol).all(-1) & torch.isfinite(est).all(-1)
        self.within = torch.where(inside, self.within + 1, torch.zeros_like(self.within))
        newly = (self.within >= self.cfg.control.settle_frames) & (self.positioned_frame < 0)
        self.positioned_frame = torch.where(
            newly, torch.full_like(self.positioned_frame, self.t), self.positioned_frame
        )

    # ------------------------------------------------------------------ results
    def finish(self, out_of_reach: Tensor | None = None) -> PipelineOutput:
        """Stack the per-frame records into a :class:`PipelineOutput` and decide each status."""
        B = self.B
        if B == 0:
            return _empty_output(self.t, self.T_base_cam)
        if self.target is None and self._depths:
            self._run_target()
        T = self.t
        nan2 = torch.full((B, 2), math.nan, dtype=torch.float64)
        nan3 = torch.full((B, 3), math.nan, dtype=torch.float64)
        # The estimate of frame t is produced at frame t+1: the last frame has none.
        eec_px = torch.stack(self.eec_px + [nan2], 1)[:, :T] if T else torch.zeros(B, 0, 2)
        eec_base = torch.stack(self.eec_base + [nan3], 1)[:, :T] if T else torch.zeros(B, 0, 3)
        observed = torch.stack(self.eec_observed + [torch.zeros(B, dtype=torch.bool)], 1)[:, :T]
        error = torch.stack(self.error_base + [nan3], 1)[:, :T]
        status = torch.full((B,), int(Status.NOT_CONVERGED), dtype=torch.int64)
        status = torch.where(self.positioned, torch.full_like(status, int(Status.POSITIONED)), status)
        status = torch.where(~self.ever_observed, torch.full_like(status, int(Status.ARM_NOT_SEEN)), status)
        if out_of_reach is not None:
            status = torch.where(out_of_reach, torch.full_like(status, int(Status.OUT_OF_REACH)), status)
        target_ok = self.target.ok if self.target is not None else torch.zeros(B, dtype=torch.bool)
        status = torch.where(~target_ok, torch.full_like(status, int(Status.TARGET_NOT_FOUND)), status)
        if self.target is not None and self.target.implausible is not None:
            implausible = self.target.implausible
            status = torch.where(implausible, torch.full_like(status, int(Status.TARGET_IMPLAUSIBLE)), status)
        tgt = self.target
        extras = {"estimated_error": self.estimated_error, "T_base_cam": self.T_base_cam}
        if len(self._est_hist) == T:
            # (B,T,3): the error the controller sees, FK(q_t) - goal (vision-corrected kinematics)
            extras["controller_error"] = torch.stack(self._est_hist, 1)
        if self.keep:
            if self.motion_masks:
                extras["motion_masks"] = torch.stack(self.motion_masks, 1)
                extras["particles"] = torch.stack(self.particles, 1)
        return PipelineOutput(
            eec_px=eec_px,
            eec_observed=observed,
            eec_base=eec_base,
            tc_px=tgt.tc_px.to(torch.float64) if tgt is not None else nan2,
            tc_base=self.tc_base,
            target_label=tgt.label if tgt is not None else torch.full((B,), -1, dtype=torch.int64),
            target_score=tgt.score if tgt is not None else torch.zeros(B),
            target_recognised=tgt.recognised if tgt is not None else torch.zeros(B, dtype=torch.bool),
            error_base=error,
            status=status,
            positioned_frame=self.positioned_frame,
            target=tgt,
            extras=extras,
        )


def _empty_output(T: int, T_base_cam: Tensor) -> PipelineOutput:
    """The :class:`PipelineOutput` of a batch of no sequences over ``T`` frames."""
    f64, i64 = torch.float64, torch.int64
    return PipelineOutput(
        eec_px=torch.zeros(0, T, 2, dtype=f64),
        eec_observed=torch.zeros(0, T, dtype=torch.bool),
        eec_base=torch.zeros(0, T, 3, dtype=f64),
        tc_px=torch.zeros(0, 2, dtype=f64),
        tc_base=torch.zeros(0, 3, dtype=f64),
        target_label=torch.zeros(0, dtype=i64),
        target_score=torch.zeros(0),
        target_recognised=torch.zeros(0, dtype=torch.bool),
        error_base=torch.zeros(0, T, 3, dtype=f64),
        status=torch.zeros(0, dtype=i64),
        positioned_frame=torch.zeros(0, dtype=i64),
        extras={"T_base_cam": T_base_cam},
    )
