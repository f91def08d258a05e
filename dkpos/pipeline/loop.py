"""The closed loop with the simulator: observe -> estimate -> error -> IK step -> move -> render.

The arm first holds still for ``target.depth_frames`` frames while the target
is segmented, recognised and located; then every frame it steps towards the
current goal (see :mod:`~dkpos.pipeline.control`) until the pipeline's own
estimate says the end-effector centre is on the target centroid within the
permissible error, or the frame budget runs out. Success is judged apart,
against the simulator's ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from dkpos.kinematics.ik import paper_arm_ik_position
from dkpos.pipeline.control import control_step
from dkpos.pipeline.positioning import PipelineOutput, PositioningPipeline, Status

__all__ = ["LoopResult", "run_closed_loop"]


@dataclass
class LoopResult:
    """A closed-loop run of B scenes over T frames (base frame, metres).

    Attributes:
        output: the pipeline's own per-frame estimates and statuses.
        q: ``(B,T,n)`` the joints of every rendered frame.
        true_eec_base: ``(B,T,3)``; true_tc_base: ``(B,3)``; true_eec_px ``(B,T,2)``; true_tc_px ``(B,2)``.
        true_error: ``(B,T,3)`` true EEC - true TC.
        final_true_error, final_estimated_error: ``(B,3)`` at the last frame.
        success: ``(B,)`` bool, the true final error is within the permissible one on every axis.
        frames: selected rendered frames (index -> RGB ``(B,3,H,W)`` uint8) for figures.
    """

    output: PipelineOutput
    q: Tensor
    true_eec_base: Tensor
    true_tc_base: Tensor
    true_eec_px: Tensor
    true_tc_px: Tensor
    true_error: Tensor
    final_true_error: Tensor
    final_estimated_error: Tensor
    success: Tensor
    true_class: Tensor
    frames: dict[int, Tensor] = field(default_factory=dict)
    depth_frames: dict[int, Tensor] = field(default_factory=dict)


def run_closed_loop(
    pipeline: PositioningPipeline,
    renderer,
    scenes,
    q0: Tensor | None = None,
    generator: torch.Generator | None = None,
    T_base_cam: Tensor | None = None,
    keep_frames: tuple[int, ...] = (),
    keep_intermediates: bool = False,
    progress: bool = False,
) -> LoopResult:
    """Position the arm on the target in each of B simulated scenes.

    Args:
        pipeline: the perception + control chain (run in hard mode).
        renderer: a :class:`dkpos.sim.Renderer` (its arm is the true robot).
        scenes: a :class:`dkpos.sim.SceneBatch`.
        q0: ``(B,n)`` start joints; default each scene's trajectory start.
        generator: the sensor noise source (the pipeline's own randomness is seeded by its config).
        T_base_cam: ``(B,4,4)`` the camera pose the pipeline believes; default the true one
            (a calibrated camera). Pass a perturbed one to test calibration robustness.
        keep_frames: frame indices whose RGB is kept for figures (-1: the last).
        keep_intermediates: keep motion masks and particles in ``output.extras``.
        progress: show a progress bar.
    """
    cfg = pipeline.cfg.control
    B = len(scenes)
    if q0 is None:
        if scenes.trajectory is None:
            raise ValueError("q0: the scenes carry no trajectory, give start joints")
        q0 = scenes.trajectory[:, 0]
    q = q0.to(torch.float64)
    true_T = scenes.T_base_cam.to(torch.float64)
    session = pipeline.start(
        B, renderer.camera, true_T if T_base_cam is None else T_base_cam, keep_intermediates=keep_intermediates
    )
    rec = _Record(keep_frames)
    mover = _Mover(pipeline, B)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.max_frames, desc="closed loop", unit="frame")
    for t in range(cfg.max_frames):
        frame = renderer.render(scenes, q.to(scenes.dtype), generator=generator)
        session.observe(frame.rgb, frame.raw_depth, q)
        rec.add(t, frame, q)
        if bar is not None:
            bar.update(1)
        if not session.target_ready:
            continue
        if t == cfg.max_frames - 1:
            break
        q = mover.step(session, q)
        if bool((session.positioned | ~session.target.ok | mover.out_of_reach).all()):
            break
    if bar is not None:
        bar.close()
    rec.finish()
    out = session.finish(out_of_reach=mover.out_of_reach)
    # an arm that never moved was never seen moving: not "not converged"
    never_moved = mover.moved < cfg.min_motion_frames
    out.status = torch.where(
        never_moved & (out.status == int(Status.NOT_CONVERGED)),
        torch.full_like(out.status, int(Status.ARM_NOT_SEEN)),
        out.status,
    )
    return rec.result(out, session.estimated_error, pipeline.permissible)


class _Record:
    """The ground truth and joints of every rendered frame, and the frames kept for figures."""

    def __init__(self, keep_frames: tuple[int, ...]):
        self.keep = keep_frames
        self.qs: list[Tensor] = []
        self.eecs: list[Tensor] = []
        self.eec_px: list[Tensor] = []
        self.frames: dict[int, Tensor] = {}
        self.depths: dict[int, Tensor] = {}
        self.tc = self.tc_px = self.cls = None
        self.last = None

    def add(self, t: int, frame, q: Tensor) -> None:
        gt = frame.ground_truth
        self.qs.append(q.clone())
        self.eecs.append(gt["eec_base"].to(torch.float64))
        self.eec_px.append(gt["eec_px"].to(torch.float64))
        if self.tc is None:
            self.tc, self.tc_px, self.cls = gt["tc_base"].to(torch.float64), gt["tc_px"], gt["target_class"]
        if t in self.keep:
            self.frames[t] = frame.rgb.clone()
            self.depths[t] = gt["depth"].clone()
        self.last = frame

    def finish(self) -> None:
        if -1 in self.keep and self.last is not None:
            self.frames[-1] = self.last.rgb.clone()
            self.depths[-1] = self.last.ground_truth["depth"].clone()

    def result(self, out: PipelineOutput, estimated_error: Tensor, permissible: Tensor) -> LoopResult:
        true_eec = torch.stack(self.eecs, 1)
        true_err = true_eec - self.tc[:, None]
        final_true = true_err[:, -1]
        success = (final_true.abs() <= permissible.to(final_true.dtype)).all(-1)
        return LoopResult(
            output=out,
            q=torch.stack(self.qs, 1),
            true_eec_base=true_eec,
            true_tc_base=self.tc,
            true_eec_px=torch.stack(self.eec_px, 1),
            true_tc_px=self.tc_px,
            true_error=true_err,
            final_true_error=final_true,
            final_estimated_error=estimated_error,
            success=success,
            true_class=self.cls,
            frames=self.frames,
            depth_frames=self.depths,
        )


class _Mover:
    """The control side of the loop: one IK step towards the current goal per frame."""

    def __init__(self, pipeline: PositioningPipeline, batch: int):
        self.pipeline = pipeline
        self.out_of_reach = torch.zeros(batch, dtype=torch.bool)
        self.moved = torch.zeros(batch, dtype=torch.int64)

    def step(self, session, q: Tensor) -> Tensor:
        """The next joints ``(B,n)`` from ``q``; a target the arm cannot reach at all is reported, not chased."""
        p, cfg = self.pipeline, self.pipeline.cfg.control
        target_ok = session.target.ok
        goal = session.current_goal()
        reach = _reachable(p, goal, q)  # NaN goal: not reachable
        self.out_of_reach |= target_ok & ~session.has_measurement & ~reach
        active = target_ok & ~session.positioned & ~self.out_of_reach & torch.isfinite(goal).all(-1)
        step = control_step(p.robot if p.robot is not None else p.arm, q, goal, cfg, active)
        self.moved += (step.q - q).abs().amax(-1).gt(1e-9).to(torch.int64)
        return step.q


def _reachable(p: PositioningPipeline, goal: Tensor, q: Tensor) -> Tensor:
    """``(B,)`` bool: the arm's own IK reaches ``goal`` from ``q`` (the paper arm's closed form for a bare chain)."""
    if p.robot is not None:
        return p.robot.ik(p.arm, goal, q).converged
    return paper_arm_ik_position(goal, q_ref=q, chain=p.arm).valid
