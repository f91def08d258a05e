"""End-to-end training of the positioning chain: the objective, on the pipeline's own stage modules.

:class:`EndToEndPositioning` takes a :class:`~dkpos.pipeline.positioning.PositioningPipeline`, switches
its stages to soft mode (:meth:`~dkpos.pipeline.positioning.PositioningPipeline.set_soft`), unfreezes the
parameters an :class:`EndToEndConfig` names, and gives the loss and Adam's parameter groups. What is
learned lives in the pipeline's modules: the motion and segmentation thresholds and their temperatures,
the particle filter's noise variances, the camera correction ``T_base_cam @ exp(xi)`` (``xi`` an se(3)
6-vector in the camera frame), the arm's DH joint offsets and link lengths, the classifier's weights.
Inference after training is the same pipeline in hard mode (``set_soft(False)``); nothing is copied.

The loss (:meth:`EndToEndPositioning.loss`) is the base-frame error of the EEC (the filtered one and the
observation) and of the TC against the simulator's ground truth, the classification cross-entropy, and
the kinematic consistency ``|FK(q) - EEC_vision|``, which needs no ground truth and is what pins the
camera pose to the arm. The experiment that uses it (a camera off by 3 cm / 3 deg and thresholds off by
50%, learned back) is :mod:`dkpos.pipeline.e2e_training`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Annotated, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dkpos._checks import check_shape
from dkpos.config import NonNegative, Positive, Range, check_fields
from dkpos.geometry.transforms import se3_exp, transform_points
from dkpos.pipeline.soft import SoftOutput
from dkpos.types import RGBDSequence

__all__ = ["EndToEndConfig", "EndToEndPositioning"]


@dataclass
class EndToEndConfig:
    """What is learned and how the soft path is shaped (``configs/end_to_end.yaml``; none of it is in the paper).

    Thresholds and temperatures of the image steps are in 8-bit grey levels (the motion threshold
    ``vision.motion.threshold`` of the pipeline is in [0,1] grey: ``T * 255`` levels here).
    """

    # ---- learnable groups (each switchable)
    # the differencing threshold T (paper: 0.0118). Off by default: with the colour-gated observation the
    # positioning loss only ever asks for more motion weight, so it drives T below the noise floor.
    learn_motion_threshold: bool = False
    learn_motion_temperature: bool = True
    learn_target_threshold: bool = True  # the segmentation's fixed threshold (pipeline: 68 levels)
    learn_target_temperature: bool = True
    learn_camera: bool = True  # T_base_cam correction, se(3) in the camera frame
    learn_dh_offsets: bool = False  # joint zero offsets of `dh_offset_joints`
    # joint indices in [0, 4]; J5 (wrist roll) does not move the EEC: no gradient
    dh_offset_joints: Annotated[tuple[int, ...], Range(ge=0, le=4)] = (0, 1, 2, 3)
    learn_link_lengths: bool = False  # r1, r2 (a of J2, J3), the waist and the wrist length (d of J1, J5)
    learn_noise: bool = True  # particle-filter noise variances (log)
    learn_classifier: bool = True  # the BP net's weights (cross-entropy)
    # ---- soft path
    motion_temperature: Positive = 1.0  # initial sigmoid width of the differencing, grey levels
    target_temperature: Positive = 4.0  # initial sigmoid width of the segmentation threshold, grey levels
    min_temperature: Positive = 0.25  # temperatures are kept above this (grey levels)
    morph_temperature: Positive | None = None  # None: min/max morphology (sub-gradients); else log-mean-exp width
    candidate_margin: NonNegative = 2.0  # component candidates: fused <= threshold + margin * temperature
    # component choice ~ area^(1/t); t -> 0 is the largest component. Training anneals t geometrically from
    # selection_temperature_start to selection_temperature: a soft choice early lets a wrong threshold see that
    # shrinking the background components moves the TC onto the target (with a hard choice the gradient
    # only sees the winning component, and its sign varies from scene to scene).
    selection_temperature: Positive = 0.2
    selection_temperature_start: Positive | None = 0.6
    class_temperature: Positive = 0.01  # soft class probabilities softmax(-d^2 / t), d the distance to each code
    # Gauss-Newton steps of the weighted gripper fit (then as many on the inliers)
    sphere_iterations: Annotated[int, Range(ge=1, le=100)] = 6
    resampling: Literal["ot", "soft"] = "ot"  # differentiable resampling of the particle filter
    num_particles: Annotated[int, Range(ge=1, le=10_000)] = 32  # fewer than the hard filter's 100: OT costs O(M^2)
    # ---- loss weights and scale
    length_scale_m: Positive = 0.01  # errors are measured in units of this (1 cm -> 1)
    w_eec: NonNegative = 0.5  # filtered EEC (particle centre, lifted) vs the true EEC
    w_observation: NonNegative = 1.0  # the frame's gripper-fit EEC vs the true EEC
    w_tc: NonNegative = 1.0  # TC vs the true target centroid
    w_class: NonNegative = 0.1  # cross-entropy of the soft class output
    w_kinematic: NonNegative = 0.0  # |FK(q) - EEC_observed|: no ground truth needed (self-calibration)
    # whether the TC term may move the camera: off, the camera learns from the EEC terms only (many frames of
    # an accurate gripper fit), while the TC term trains the target chain; a TC still wrong because of a
    # wrong threshold would otherwise drag the camera with it
    camera_from_tc: bool = False
    huber_delta: Positive = 3.0  # Huber transition of the per-point error (in length_scale_m units)
    # ---- optimisation (per-group learning rates of Adam; units per step)
    lr_threshold: Positive = 3.0  # grey levels
    lr_temperature: Positive = 0.05  # log grey levels
    lr_camera: Positive = 4e-3  # rad and m
    lr_dh: Positive = 1e-3  # rad and m
    lr_noise: Positive = 0.05  # log px^2
    lr_classifier: Positive = 1e-3

    def __post_init__(self) -> None:
        check_fields(self)


def _huber(err: Tensor, delta: float) -> Tensor:
    """Huber of a non-negative error (quadratic below ``delta``, linear above)."""
    return torch.where(err <= delta, 0.5 * err * err, delta * (err - 0.5 * delta))


def _norm(x: Tensor) -> Tensor:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    return ((x * x).sum(-1) + 1e-12).sqrt()


class EndToEndPositioning(nn.Module):
    """The end-to-end objective on a pipeline's stage modules (see the module docstring).

    Args:
        pipeline: the :class:`~dkpos.pipeline.positioning.PositioningPipeline` to train (changed in place:
            its stages go to soft mode and the parameters ``cfg`` names are unfrozen).
        cfg: what is learned and the soft-mode settings.

    Example:
        >>> e2e = EndToEndPositioning(pipeline, EndToEndConfig())
        >>> out = e2e(seq, T_base_cam=believed)            # the pipeline in soft mode
        >>> terms = e2e.loss(out, seq.ground_truth); terms["total"].backward()
        >>> pipeline.set_soft(False)(seq, T_base_cam=believed)  # inference: the same modules, hard
    """

    def __init__(self, pipeline, cfg: EndToEndConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or EndToEndConfig()
        seg = pipeline.cfg.vision.segment
        if seg.threshold != "fixed":
            raise ValueError(
                f"pipeline.cfg.vision.segment.threshold: the soft mode needs 'fixed', got {seg.threshold!r}"
            )
        self.pipeline = p = pipeline
        motion, segmentation = p.motion, p.target.segmentation
        with torch.no_grad():
            motion.log_temperature.fill_(math.log(cfg.motion_temperature))
            segmentation.log_temperature.fill_(math.log(cfg.target_temperature))
        motion.min_temperature = segmentation.min_temperature = cfg.min_temperature
        motion.morph_temperature = cfg.morph_temperature
        motion.threshold.requires_grad_(cfg.learn_motion_threshold)
        motion.log_temperature.requires_grad_(cfg.learn_motion_temperature)
        segmentation.level.requires_grad_(cfg.learn_target_threshold)
        segmentation.log_temperature.requires_grad_(cfg.learn_target_temperature)
        segmentation.candidate_margin = cfg.candidate_margin
        p.target.recognition.class_temperature = cfg.class_temperature
        p.end_effector.soft_iterations = cfg.sphere_iterations
        p.camera_xi.requires_grad_(cfg.learn_camera)
        self._dh_masks = self._unfreeze_arm(p.arm)
        _unfreeze_noise(p.tracker, cfg.learn_noise)
        p.classifier.requires_grad_(cfg.learn_classifier)
        soft_tracking = replace(
            p.cfg.tracking, resampling=cfg.resampling, num_particles=cfg.num_particles, learnable_noise=cfg.learn_noise
        )
        p.set_soft(True, tracking=soft_tracking)
        self.set_progress(0.0)

    def _unfreeze_arm(self, arm) -> dict[str, Tensor]:
        """Make the chosen DH entries learnable; the others stay frozen through gradient masks."""
        c, masks = self.cfg, {}
        if c.learn_dh_offsets:
            m = torch.zeros(arm.n, dtype=torch.float64)
            m[list(c.dh_offset_joints)] = 1.0
            masks["offset"] = m
        if c.learn_link_lengths:
            masks["a"] = (arm.a.detach().abs() > 0).to(torch.float64)
            masks["d"] = (arm.d.detach().abs() > 0).to(torch.float64)
        arm.requires_grad_dh(bool(masks), names=tuple(masks))
        for name, mask in masks.items():
            getattr(arm, name).register_hook(lambda g, mask=mask: g * mask.to(g))
        return masks

    def set_progress(self, fraction: float) -> None:
        """Anneal the component-choice temperature for training progress ``fraction`` in [0, 1]."""
        c = self.cfg
        f = min(max(float(fraction), 0.0), 1.0)
        if c.selection_temperature_start is None:
            t = float(c.selection_temperature)
        else:
            a, b = math.log(c.selection_temperature_start), math.log(c.selection_temperature)
            t = math.exp(a + (b - a) * f)
        self.pipeline.target.segmentation.selection_temperature = t

    @property
    def selection_temperature(self) -> float:
        return self.pipeline.target.segmentation.selection_temperature

    def camera_correction(self) -> Tensor:
        """``(4,4)`` float64 ``exp(xi)``: the corrected pose is ``T_base_cam @ exp(xi)``."""
        return se3_exp(self.pipeline.camera_xi)

    def corrected_camera(self, T_base_cam: Tensor) -> Tensor:
        """``T_base_cam (...,4,4) @ exp(xi)``, detached (for reports; the pipeline applies it itself)."""
        check_shape("T_base_cam", T_base_cam, ["...", 4, 4])
        return (T_base_cam.to(torch.float64) @ self.camera_correction().detach()).to(T_base_cam.dtype)

    def learned_values(self) -> dict:
        """The current values in the pipeline's units (for reports)."""
        p = self.pipeline
        tr = p.tracker
        out = {
            "motion_threshold": float(p.motion.threshold.detach()),
            "motion_temperature_levels": float(p.motion.temperature.detach()),
            "target_threshold": float(p.target.segmentation.level.detach()),
            "target_temperature_levels": float(p.target.segmentation.temperature.detach()),
            "camera_xi": [float(v) for v in p.camera_xi.detach()],
            "process_noise_var": float(tr.process_noise_var.detach()),
            "measurement_noise_var": float(tr.measurement_noise_var.detach()),
            "velocity_noise_var": float(tr.velocity_noise_var.detach()),
        }
        for name in self._dh_masks:
            out["dh_" + name] = [float(v) for v in getattr(p.arm, name).detach()]
        return out

    def parameter_groups(self) -> list[dict]:
        """Adam parameter groups with the per-group learning rates of the config (only unfrozen ones).

        The motion threshold is in [0,1] grey units, so its rate is ``lr_threshold / 255`` (grey levels).
        """
        c, p = self.cfg, self.pipeline
        groups = [
            ([p.motion.threshold], c.lr_threshold / 255.0, "motion_threshold"),
            ([p.target.segmentation.level], c.lr_threshold, "target_threshold"),
            ([p.motion.log_temperature, p.target.segmentation.log_temperature], c.lr_temperature, "temperatures"),
            ([p.camera_xi], c.lr_camera, "camera"),
            ([getattr(p.arm, n) for n in self._dh_masks], c.lr_dh, "dh"),
            (list(p.tracker.parameters()), c.lr_noise, "noise"),
            (list(p.classifier.parameters()), c.lr_classifier, "classifier"),
        ]
        out = []
        for params, lr, name in groups:
            ps = [q for q in params if isinstance(q, nn.Parameter) and q.requires_grad]
            if ps:
                out.append({"params": ps, "lr": lr, "name": name})
        return out

    def forward(
        self,
        seq: RGBDSequence,
        T_base_cam: Tensor | None = None,
        q: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> SoftOutput:
        """The pipeline in soft mode on ``seq`` (:func:`~dkpos.pipeline.soft.run_soft`).

        With ``cfg.camera_from_tc`` the TC term may also move the camera (its base-frame TC goes through the
        differentiable pose).
        """
        if not self.pipeline.soft:
            self.pipeline.set_soft(True)
        out = self.pipeline(seq, T_base_cam=T_base_cam, q=q, generator=generator)
        if self.cfg.camera_from_tc:
            out.tc_base = transform_points(out.T_base_cam, out.tc_cam)
        return out

    def loss(self, out: SoftOutput, ground_truth: dict) -> dict[str, Tensor]:
        """Loss terms (scalars) against the simulator's ground truth; ``"total"`` is their weighted sum.

        Terms (errors in units of ``cfg.length_scale_m``, Huber per point, mean over valid entries):
        ``eec`` (filtered EEC vs ``eec_base``), ``observation`` (gripper-fit EEC vs ``eec_base``), ``tc``
        (vs ``tc_base``), ``class`` (cross-entropy vs ``target_class``), ``kinematic`` (FK(q) vs the
        observed EEC; uses no ground truth). Also ``*_mm`` diagnostics (detached mean errors).
        """
        c = self.cfg
        s = c.length_scale_m
        B, T = out.eec_base.shape[:2]
        zero = out.tc_base.sum() * 0.0
        terms: dict[str, Tensor] = {}

        def masked_mean(err: Tensor, valid: Tensor) -> Tensor:
            n = valid.sum()
            return torch.where(valid, _huber(err / s, c.huber_delta), torch.zeros_like(err)).sum() / n.clamp_min(1)

        def mm(err: Tensor, valid: Tensor) -> Tensor:
            with torch.no_grad():
                return torch.where(valid, err, torch.zeros_like(err)).sum() / valid.sum().clamp_min(1) * 1000.0

        if "eec_base" in ground_truth:
            gt = ground_truth["eec_base"].to(out.eec_base)
            check_shape("ground_truth['eec_base']", gt, [B, T, 3], expected=f"({B},{T},3)")
            e_f = _norm(torch.where(out.eec_valid[..., None], out.eec_base - gt, torch.zeros_like(gt)))
            e_o = _norm(torch.where(out.eec_obs_valid[..., None], out.eec_obs_base - gt, torch.zeros_like(gt)))
            terms["eec"] = masked_mean(e_f, out.eec_valid)
            terms["observation"] = masked_mean(e_o, out.eec_obs_valid)
            terms["eec_mm"] = mm(e_f, out.eec_valid)
            terms["observation_mm"] = mm(e_o, out.eec_obs_valid)
        else:
            terms["eec"] = terms["observation"] = zero
        if "tc_base" in ground_truth:
            gt = ground_truth["tc_base"].to(out.tc_base)
            e_t = _norm(torch.where(out.tc_valid[:, None], out.tc_base - gt, torch.zeros_like(gt)))
            terms["tc"] = masked_mean(e_t, out.tc_valid)
            terms["tc_mm"] = mm(e_t, out.tc_valid)
        else:
            terms["tc"] = zero
        if "target_class" in ground_truth:
            y = ground_truth["target_class"].to(torch.long).to(out.class_logits.device)
            ce = F.cross_entropy(out.class_logits, y.clamp_min(0), reduction="none")
            ok = out.tc_valid & (y >= 0)
            terms["class"] = torch.where(ok, ce, torch.zeros_like(ce)).sum() / ok.sum().clamp_min(1)
            terms["accuracy"] = ((out.class_logits.argmax(-1) == y) & ok).sum().detach() / ok.sum().clamp_min(1)
        else:
            terms["class"] = zero
        e_k = _norm(
            torch.where(out.eec_obs_valid[..., None], out.fk_base - out.eec_obs_base, torch.zeros_like(out.fk_base))
        )
        terms["kinematic"] = masked_mean(e_k, out.eec_obs_valid)
        terms["kinematic_mm"] = mm(e_k, out.eec_obs_valid)
        terms["total"] = (
            c.w_eec * terms["eec"]
            + c.w_observation * terms["observation"]
            + c.w_tc * terms["tc"]
            + c.w_class * terms["class"]
            + c.w_kinematic * terms["kinematic"]
        )
        return terms


def _unfreeze_noise(tracker, learn: bool) -> None:
    """The particle filter's log noise variances as parameters (trained when ``learn``)."""
    for name in ("log_process_noise_var", "log_measurement_noise_var", "log_velocity_noise_var"):
        value = getattr(tracker, name).detach().clone()
        if name in tracker._buffers:
            del tracker._buffers[name]
        elif name in tracker._parameters:
            del tracker._parameters[name]
        tracker.register_parameter(name, nn.Parameter(value, requires_grad=learn))
