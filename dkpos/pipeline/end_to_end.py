"""The positioning chain as one differentiable function, for end-to-end training (issue 10).

:class:`EndToEndPositioning` wraps a :class:`~dkpos.pipeline.positioning.PositioningPipeline` and
runs the same chain over a recorded or simulated :class:`~dkpos.types.RGBDSequence` with every
thresholding step made soft and every calibration value a parameter:

- **end-effector**: gray -> median -> three-frame difference with a *learnable* threshold and
  temperature (``sigmoid((|dI| - T) / tau)`` per difference, grey levels) -> the motion clean-up
  (open, close) and the motion reach (a dilation), differentiable (max-pool sub-gradients, or
  the log-mean-exp soft morphology of :mod:`dkpos.vision` with ``morph_temperature``) -> the
  gripper's colour-marker pixels weighted by the soft motion near them -> a *weighted* Gauss-Newton
  fit of the gripper sphere (known radius) to those pixels' points, the observation; its pixel
  feeds the particle filter (learnable noise, optimal-transport or soft resampling), whose centre
  is lifted with the fitted depth: the EEC, as :class:`~dkpos.pipeline.PositioningSession` does;
- **target**: the fused image of the hard segmentation (gray -> median -> morphology -> Canny
  fusion; no parameter upstream of the threshold, so it is data) -> a soft threshold with a
  *learnable* level and temperature -> a soft choice of the largest component (each component of
  the candidates weighted by ``area^(1/t)``, the hard arg-max as ``t -> 0``) -> the soft-mask
  weighted mean of the target's points (the visible surface) -> the class-aware correction: the
  centre lies behind the surface along the view ray by ``k_c * width``, ``width`` the region's
  minor extent, ``k_c`` a *learnable* factor per class, mixed by the classifier's soft output;
- the *learnable* camera correction ``T_base_cam @ exp(xi)`` (``xi`` an se(3) 6-vector, camera
  frame) and the *learnable* DH joint offsets / link lengths of the arm (forward kinematics).

The loss (:meth:`EndToEndPositioning.loss`) is the base-frame error of the EEC (the filtered one
and the observation) and of the TC against the simulator's ground truth, the classification
cross-entropy, and the kinematic consistency ``|FK(q) - EEC_vision|``, which needs no ground
truth and is what pins the camera pose to the arm. :meth:`EndToEndPositioning.apply_to` writes the
learned values back into the hard pipeline, which stays the inference path.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace
from typing import Annotated, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dkpos._checks import check_floating, check_shape
from dkpos.config import NonNegative, Positive, Range, check_fields
from dkpos.geometry.camera import KinectV1, raw_to_depth
from dkpos.geometry.transforms import axis_angle_to_matrix, skew, transform_points
from dkpos.types import RGBDSequence

__all__ = [
    "EndToEndConfig",
    "E2EOutput",
    "EndToEndPositioning",
    "se3_exp",
    "soft_threshold",
    "soft_component_weights",
    "weighted_sphere_fit",
    "camera_error",
]


# --------------------------------------------------------------------------- configuration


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
    learn_class_offsets: bool = True  # the class-aware centroid factors k_c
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
    # k_c, one per class: cylinder pi/4*sqrt(3), box, sphere 4/3
    class_offset_init: Annotated[tuple[float, float, float], Range(gt=0, le=10)] = (1.36, 1.0, 1.33)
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
    lr_class_offsets: Positive = 0.02

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class E2EOutput:
    """Soft-path results for B sequences of T frames (metres, base frame unless named ``_cam``).

    Frames ``1 .. T-2`` carry end-effector values (the motion mask of a frame needs both neighbours);
    the others are marked invalid.

    Attributes:
        eec_obs_cam, eec_obs_base: ``(B,T,3)`` the frame's gripper-fit EEC (0 where not observed).
        eec_obs_valid: ``(B,T)`` bool.
        eec_px: ``(B,T,2)`` the particle centre (pixels); eec_base ``(B,T,3)`` it lifted with the
            latest fitted depth; eec_valid ``(B,T)`` bool (tracked, depth known).
        tc_cam, tc_base: ``(B,3)``; tc_valid ``(B,)`` bool; tc_surface_cam ``(B,3)`` before the class correction.
        class_logits: ``(B,K)`` ``-d^2 / t``; class_probs ``(B,K)``.
        fk_base: ``(B,T,3)`` FK of the joints (NaN-free; zeros without joints).
        T_base_cam: ``(B,4,4)`` the corrected camera pose used.
        extras: intermediates (``motion`` soft masks ``(B,T-2,1,H,W)``, ``target_weights`` ``(B,1,H,W)``).
    """

    eec_obs_cam: Tensor
    eec_obs_base: Tensor
    eec_obs_valid: Tensor
    eec_px: Tensor
    eec_base: Tensor
    eec_valid: Tensor
    tc_cam: Tensor
    tc_base: Tensor
    tc_valid: Tensor
    tc_surface_cam: Tensor
    class_logits: Tensor
    class_probs: Tensor
    fk_base: Tensor
    T_base_cam: Tensor
    extras: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- functional pieces


def se3_exp(xi: Tensor) -> Tensor:
    """The SE(3) exponential of twists ``xi (...,6) = (v, w)`` (m, rad) -> ``(...,4,4)``.

    ``R = exp([w]x)`` (Rodrigues), ``t = V v`` with ``V = I + (1 - cos)/th^2 [w]x + (th - sin)/th^3 [w]x^2``;
    the series below a small angle keep it exact and differentiable at ``xi = 0`` (where it is I).
    """
    check_shape("xi", xi, ["...", 6], expected="(...,6)")
    check_floating("xi", xi)
    v, w = xi[..., :3], xi[..., 3:]
    th2 = (w * w).sum(-1)
    small = th2 < 1e-6
    th2s = torch.where(small, torch.ones_like(th2), th2)
    th = th2s.sqrt()
    b = torch.where(small, 0.5 - th2 / 24, (1 - torch.cos(th)) / th2s)
    c = torch.where(small, 1.0 / 6 - th2 / 120, (th - torch.sin(th)) / (th2s * th))
    K = skew(w)
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(K.shape)
    V = eye + b[..., None, None] * K + c[..., None, None] * (K @ K)
    R = axis_angle_to_matrix(w)
    t = (V @ v[..., None])[..., 0]
    top = torch.cat([R, t[..., None]], -1)
    bottom = torch.zeros(*xi.shape[:-1], 1, 4, dtype=xi.dtype, device=xi.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2)


def camera_error(T_a: Tensor, T_b: Tensor) -> tuple[Tensor, Tensor]:
    """Translation (m) and rotation (rad) distance between camera poses ``(...,4,4)``: ``(...,)`` each."""
    check_shape("T_a", T_a, ["...", 4, 4])
    check_shape("T_b", T_b, ["...", 4, 4])
    dt = (T_a[..., :3, 3] - T_b[..., :3, 3]).norm(dim=-1)
    R = T_a[..., :3, :3].transpose(-1, -2) @ T_b[..., :3, :3]
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return dt, torch.acos(cos)


def soft_threshold(x: Tensor, level: Tensor, temperature: Tensor, below: bool = False) -> Tensor:
    """``sigmoid((x - level) / temperature)`` (``below``: ``sigmoid((level - x) / temperature)``).

    Args:
        x: any shape, floating (grey levels).
        level, temperature: scalar tensors (grey levels; temperature > 0), differentiable.
        below: select the low side (the dark target).

    Returns:
        Same shape as ``x``, in (0,1); tends to the step ``x > level`` (``x < level``) as temperature -> 0.
    """
    check_floating("x", x)
    z = (x - level) / temperature
    return torch.sigmoid(-z if below else z)


def soft_component_weights(labels: Tensor, soft: Tensor, temperature: float) -> Tensor:
    """Per-pixel weights of a soft choice of the largest labelled component.

    Component ``k`` of image ``b`` gets ``s_k = A_k^(1/t) / sum_j A_j^(1/t)``, ``A_k`` the sum of the
    soft mask over it, so ``t -> 0`` picks the largest component and the choice is differentiable in
    the soft mask.

    Args:
        labels: ``(B,1,H,W)`` int64 component labels (0 = background), e.g. ``connected_components``.
        soft: ``(B,1,H,W)`` floating soft mask in [0,1].
        temperature: ``t`` > 0.

    Returns:
        ``(B,1,H,W)`` ``s_{label(p)}`` (0 on the background).
    """
    check_shape("labels", labels, ["B", 1, "H", "W"], expected="(B,1,H,W)")
    check_shape("soft", soft, [labels.shape[0], 1, labels.shape[2], labels.shape[3]], expected="(B,1,H,W)")
    check_floating("soft", soft)
    if not temperature > 0:
        raise ValueError(f"temperature: expected > 0, got {temperature}")
    B = labels.shape[0]
    flat = labels.reshape(B, -1)
    L = int(flat.max()) + 1 if flat.numel() else 1
    area = torch.zeros(B, L, dtype=soft.dtype, device=soft.device).scatter_add(1, flat, soft.reshape(B, -1))
    present = torch.zeros(B, L, dtype=torch.bool, device=soft.device)
    present.scatter_(1, flat, torch.ones_like(flat, dtype=torch.bool))
    present[:, 0] = False
    logit = torch.where(present, area.clamp_min(1e-12).log() / temperature, torch.full_like(area, -math.inf))
    none = ~present.any(1, keepdim=True)
    logit = torch.where(none, torch.zeros_like(logit), logit)  # no component: softmax of zeros, masked below
    s = torch.softmax(logit, dim=1) * present
    return s.gather(1, flat).reshape(labels.shape)


def weighted_sphere_fit(
    points: Tensor, weights: Tensor, radius: float, init: Tensor, iterations: int = 6, damping: float = 1e-9
) -> Tensor:
    """Centre of a sphere of known radius through weighted points (Gauss-Newton, unrolled, differentiable).

    Minimises ``sum_i w_i (|p_i - c| - r)^2``; with the radius fixed the fit is well conditioned on
    the small cap a camera sees. Rows whose weights vanish keep ``init``.

    Args:
        points: ``(N,P,3)`` metres (finite); weights ``(N,P)`` >= 0.
        radius: metres.
        init: ``(N,3)`` starting centres.
        iterations: Gauss-Newton steps.
        damping: Levenberg term on the normal equations.

    Returns:
        ``(N,3)`` centres, differentiable in points, weights and init.
    """
    check_shape("points", points, ["N", "P", 3], expected="(N,P,3)")
    check_shape("weights", weights, [points.shape[0], points.shape[1]], expected="(N,P)")
    check_shape("init", init, [points.shape[0], 3], expected="(N,3)")
    c = init
    eye = torch.eye(3, dtype=points.dtype, device=points.device)
    for _ in range(iterations):
        d = points - c[:, None]
        n = (d * d).sum(-1).clamp_min(1e-18).sqrt()
        res = n - radius
        J = -d / n[..., None]
        JtJ = (J * weights[..., None]).transpose(1, 2) @ J + damping * eye
        Jtr = (J * (weights * res)[..., None]).sum(1)
        c = c - torch.linalg.solve(JtJ, Jtr[..., None])[..., 0]
    return c


def _huber(err: Tensor, delta: float) -> Tensor:
    """Huber of a non-negative error (quadratic below ``delta``, linear above)."""
    return torch.where(err <= delta, 0.5 * err * err, delta * (err - 0.5 * delta))


def _norm(x: Tensor) -> Tensor:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    return ((x * x).sum(-1) + 1e-12).sqrt()


def _dilate(x: Tensor, k: int, tau: float | None) -> Tensor:
    if k <= 1:
        return x
    if tau is None:
        return F.max_pool2d(x, k, stride=1, padding=k // 2)
    from dkpos.vision import dilate

    return dilate(x, k, temperature=tau)


def _erode(x: Tensor, k: int, tau: float | None) -> Tensor:
    if k <= 1:
        return x
    if tau is None:
        return -F.max_pool2d(-x, k, stride=1, padding=k // 2)
    from dkpos.vision import erode

    return erode(x, k, temperature=tau)


def _morph(x: Tensor, op: str, k: int, tau: float | None) -> Tensor:
    """Differentiable binary-mask morphology (OpenCV border semantics: outside ignored)."""
    if op == "erode":
        return _erode(x, k, tau)
    if op == "dilate":
        return _dilate(x, k, tau)
    if op == "open":
        return _dilate(_erode(x, k, tau), k, tau)
    if op == "close":
        return _erode(_dilate(x, k, tau), k, tau)
    raise ValueError(f"op: expected erode, dilate, open or close, got {op!r}")


def _pack(mask: Tensor, values: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Gather the pixels of hard masks ``(N,1,H,W)``: ``(index (N,P) long, valid (N,P), P)``; values unused here."""
    N = mask.shape[0]
    m = mask.reshape(N, -1)
    n, pix = m.nonzero(as_tuple=True)
    counts = torch.bincount(n, minlength=N)
    P = max(int(counts.max()) if n.numel() else 0, 1)
    start = torch.cumsum(counts, 0) - counts
    slot = torch.arange(n.numel(), device=mask.device) - start[n]
    index = torch.zeros(N, P, dtype=torch.long, device=mask.device)
    valid = torch.zeros(N, P, dtype=torch.bool, device=mask.device)
    index[n, slot] = pix
    valid[n, slot] = True
    return index, valid, values


def _pixel_rays(camera: KinectV1, H: int, W: int, dtype, device) -> Tensor:
    v, u = torch.meshgrid(
        torch.arange(H, dtype=dtype, device=device), torch.arange(W, dtype=dtype, device=device), indexing="ij"
    )
    return torch.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, torch.ones_like(u)], -1)


# --------------------------------------------------------------------------- the module


def _param(value: float, learn: bool, dtype=torch.float64) -> Tensor:
    t = torch.tensor(float(value), dtype=dtype)
    return nn.Parameter(t) if learn else t


class EndToEndPositioning(nn.Module):
    """The soft, learnable positioning chain of a pipeline (see the module docstring).

    Args:
        pipeline: the hard :class:`~dkpos.pipeline.positioning.PositioningPipeline`; its settings are the
            starting values, its classifier and arm are copied (the pipeline itself is changed only by
            :meth:`apply_to`).
        cfg: what is learned and the soft-path settings.

    Example:
        >>> e2e = EndToEndPositioning(pipeline, EndToEndConfig())
        >>> out = e2e(seq, T_base_cam=believed)            # the soft path
        >>> terms = e2e.loss(out, seq.ground_truth); terms["total"].backward()
        >>> e2e.apply_to(pipeline)                          # thresholds, noise, arm, classifier into the hard path
        >>> pipeline(seq, T_base_cam=e2e.corrected_camera(believed))
    """

    def __init__(self, pipeline, cfg: EndToEndConfig | None = None):
        super().__init__()
        from dkpos.tracking import ParticleFilter

        self.cfg = cfg = cfg or EndToEndConfig()
        pcfg = pipeline.cfg
        self.pipeline_cfg = copy.deepcopy(pcfg)
        seg = pcfg.vision.segment
        if seg.threshold != "fixed":
            raise ValueError(
                f"pipeline.cfg.vision.segment.threshold: the soft path needs 'fixed', got {seg.threshold!r}"
            )
        self.motion_threshold = _param(255.0 * pcfg.vision.motion.threshold, cfg.learn_motion_threshold)
        self.log_motion_temperature = _param(math.log(cfg.motion_temperature), cfg.learn_motion_temperature)
        self.target_threshold = _param(seg.fixed_threshold, cfg.learn_target_threshold)
        self.log_target_temperature = _param(math.log(cfg.target_temperature), cfg.learn_target_temperature)
        xi = torch.zeros(6, dtype=torch.float64)
        self.camera_xi = nn.Parameter(xi) if cfg.learn_camera else xi
        k = torch.tensor(cfg.class_offset_init, dtype=torch.float64)
        self.class_offsets = nn.Parameter(k) if cfg.learn_class_offsets else k
        # the arm model: a copy whose DH tensors can be learned (entries outside the chosen joints are frozen)
        self.arm = copy.deepcopy(pipeline.arm)
        self._dh_masks: dict[str, Tensor] = {}
        n = self.arm.n
        if cfg.learn_dh_offsets:
            m = torch.zeros(n, dtype=torch.float64)
            m[list(cfg.dh_offset_joints)] = 1.0
            self._dh_masks["offset"] = m
        if cfg.learn_link_lengths:
            self._dh_masks["a"] = (self.arm.a.detach().abs() > 0).to(torch.float64)
            self._dh_masks["d"] = (self.arm.d.detach().abs() > 0).to(torch.float64)
        if self._dh_masks:
            self.arm.requires_grad_dh(True, names=tuple(self._dh_masks))
            for name, mask in self._dh_masks.items():
                getattr(self.arm, name).register_hook(lambda g, mask=mask: g * mask.to(g))
        else:
            self.arm.requires_grad_dh(False, names=())
        self.classifier = copy.deepcopy(pipeline.classifier)
        self.classifier.requires_grad_(cfg.learn_classifier)
        tcfg = replace(
            pcfg.tracking, resampling=cfg.resampling, num_particles=cfg.num_particles, learnable_noise=cfg.learn_noise
        )
        self.tracker = ParticleFilter(tcfg)
        #: the component-choice temperature in use (annealed by training, see ``set_progress``)
        self.selection_temperature = float(cfg.selection_temperature)
        if not cfg.learn_noise:
            self.tracker.requires_grad_(False)

    def set_progress(self, fraction: float) -> None:
        """Anneal the component-choice temperature for training progress ``fraction`` in [0, 1]."""
        c = self.cfg
        f = min(max(float(fraction), 0.0), 1.0)
        if c.selection_temperature_start is None:
            self.selection_temperature = float(c.selection_temperature)
        else:
            a, b = math.log(c.selection_temperature_start), math.log(c.selection_temperature)
            self.selection_temperature = math.exp(a + (b - a) * f)

    # ------------------------------------------------------------------ learned values
    @property
    def motion_temperature(self) -> Tensor:
        return self.log_motion_temperature.exp().clamp_min(self.cfg.min_temperature)

    @property
    def target_temperature(self) -> Tensor:
        return self.log_target_temperature.exp().clamp_min(self.cfg.min_temperature)

    def camera_correction(self) -> Tensor:
        """``(4,4)`` float64 ``exp(xi)``: the corrected pose is ``T_base_cam @ exp(xi)``."""
        return se3_exp(self.camera_xi)

    def corrected_camera(self, T_base_cam: Tensor) -> Tensor:
        """``T_base_cam (...,4,4) @ exp(xi)``, detached: the pose to give the hard pipeline."""
        check_shape("T_base_cam", T_base_cam, ["...", 4, 4])
        return (T_base_cam.to(torch.float64) @ self.camera_correction().detach()).to(T_base_cam.dtype)

    def learned_values(self) -> dict:
        """The current values in the pipeline's units (for reports)."""
        out = {
            "motion_threshold": float(self.motion_threshold.detach()) / 255.0,
            "motion_temperature_levels": float(self.motion_temperature.detach()),
            "target_threshold": float(self.target_threshold.detach()),
            "target_temperature_levels": float(self.target_temperature.detach()),
            "camera_xi": [float(v) for v in self.camera_xi.detach()],
            "class_offsets": [float(v) for v in self.class_offsets.detach()],
            "process_noise_var": float(self.tracker.process_noise_var.detach()),
            "measurement_noise_var": float(self.tracker.measurement_noise_var.detach()),
            "velocity_noise_var": float(self.tracker.velocity_noise_var.detach()),
        }
        for name in self._dh_masks:
            out["dh_" + name] = [float(v) for v in getattr(self.arm, name).detach()]
        return out

    def parameter_groups(self) -> list[dict]:
        """Adam parameter groups with the per-group learning rates of the config (only learnable ones)."""
        c = self.cfg
        groups = [
            ([self.motion_threshold, self.target_threshold], c.lr_threshold, "thresholds"),
            ([self.log_motion_temperature, self.log_target_temperature], c.lr_temperature, "temperatures"),
            ([self.camera_xi], c.lr_camera, "camera"),
            ([getattr(self.arm, n) for n in self._dh_masks], c.lr_dh, "dh"),
            (list(self.tracker.parameters()), c.lr_noise, "noise"),
            (list(self.classifier.parameters()), c.lr_classifier, "classifier"),
            ([self.class_offsets], c.lr_class_offsets, "class_offsets"),
        ]
        out = []
        for params, lr, name in groups:
            ps = [p for p in params if isinstance(p, nn.Parameter) and p.requires_grad]
            if ps:
                out.append({"params": ps, "lr": lr, "name": name})
        return out

    @torch.no_grad()
    def apply_to(self, pipeline) -> Tensor:
        """Write the learned values into the hard ``pipeline`` (its config, filter, arm, classifier).

        Thresholds go to ``cfg.vision.motion.threshold`` and ``cfg.vision.segment.fixed_threshold``,
        the noise variances to the tracker and ``cfg.tracking``, the DH values to ``pipeline.arm``, the
        classifier's weights to ``pipeline.classifier``; the camera correction is applied to
        ``cfg.T_base_cam`` when the pipeline has one. Returns the ``(4,4)`` camera correction: for data
        that carries its own pose, pass ``corrected_camera(T)`` as the pipeline's ``T_base_cam``.
        """
        pcfg = pipeline.cfg
        # new sub-config objects rather than in-place edits: config defaults may share instances
        vision = pcfg.vision
        pcfg.vision = replace(
            vision,
            motion=replace(vision.motion, threshold=float(self.motion_threshold.detach()) / 255.0),
            segment=replace(vision.segment, fixed_threshold=float(self.target_threshold.detach())),
        )
        if self.cfg.learn_noise:
            tr = pipeline.tracker
            values = {}
            for name in ("process_noise_var", "measurement_noise_var", "velocity_noise_var"):
                value = getattr(self.tracker, name).detach()
                getattr(tr, "log_" + name).copy_(value.log().to(getattr(tr, "log_" + name)))
                values[name] = float(value)
            pcfg.tracking = replace(pcfg.tracking, **values)
            tr.cfg = replace(tr.cfg, **values)
        for name in self._dh_masks:
            getattr(pipeline.arm, name).copy_(getattr(self.arm, name).detach())
        if self.cfg.learn_classifier:
            pipeline.classifier.load_state_dict(self.classifier.state_dict())
        corr = self.camera_correction().detach()
        if pcfg.T_base_cam is not None:
            T = torch.tensor(pcfg.T_base_cam, dtype=torch.float64) @ corr
            pcfg.T_base_cam = T.tolist()
        return corr

    # ------------------------------------------------------------------ the soft chain
    def forward(
        self,
        seq: RGBDSequence,
        T_base_cam: Tensor | None = None,
        q: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_intermediates: bool = False,
    ) -> E2EOutput:
        """Run the soft chain on ``seq``.

        Args:
            seq: ``B`` sequences of ``T >= 3`` frames (uint8 RGB, raw depth).
            T_base_cam: ``(B,4,4)`` the believed camera pose before the learned correction; default
                ``seq.ground_truth["T_base_cam"]``.
            q: ``(B,T,n)`` joints (for the kinematic term); default ``seq.ground_truth["q"]`` if present.
            generator: the particle filter's random source (default seeded by the pipeline's seed).
            keep_intermediates: keep the soft masks in ``extras``.

        Returns:
            :class:`E2EOutput` (float64 geometry).
        """
        from dkpos.pipeline.perception import preprocess_gray

        if not isinstance(seq, RGBDSequence):
            raise TypeError(f"seq: expected an RGBDSequence, got {type(seq).__name__}")
        B, T, _, H, W = seq.rgb.shape
        if T < 3:
            raise ValueError(f"seq: expected at least 3 frames (three-frame differencing), got {T}")
        if T_base_cam is None:
            if "T_base_cam" not in seq.ground_truth:
                raise ValueError("T_base_cam: the sequence carries no camera pose; pass one (B,4,4)")
            T_base_cam = seq.ground_truth["T_base_cam"]
        check_shape("T_base_cam", T_base_cam, [B, 4, 4], expected=f"({B},4,4)")
        if q is None:
            q = seq.ground_truth.get("q")
        if q is not None:
            check_shape("q", q, [B, T, self.arm.n], expected=f"({B},{T},{self.arm.n})")
        pcfg = self.pipeline_cfg
        cam = seq.camera
        dt = torch.float64
        dev = seq.rgb.device
        T_bc = T_base_cam.to(dt) @ self.camera_correction().to(device=dev)

        rgb = seq.rgb if not seq.rgb.is_floating_point() else (seq.rgb.clamp(0, 1) * 255).round().to(torch.uint8)
        flat_rgb = rgb.reshape(B * T, 3, H, W)
        lut = raw_to_depth(torch.arange(2048, device=dev), cam).to(torch.float32)
        depth = lut[seq.raw_depth.clamp(0, 2047)].reshape(B * T, 1, H, W)
        gray = preprocess_gray(flat_rgb, pcfg.vision.motion.median_ksize).to(torch.float32).reshape(B, T, 1, H, W)
        rays = _pixel_rays(cam, H, W, torch.float32, dev)  # (H,W,3)

        extras: dict = {}
        eec = self._end_effector(gray, flat_rgb.reshape(B, T, 3, H, W), depth.reshape(B, T, 1, H, W), rays, cam, extras)
        tgt = self._target(rgb[:, 0], depth.reshape(B, T, 1, H, W), rays, cam, T_bc, extras)

        # particle filter over the observed pixels of frames 1..T-2
        obs_uv, obs_valid, obs_cam = eec
        track = self.tracker(
            obs_uv,
            obs_valid,
            generator=generator if generator is not None else torch.Generator().manual_seed(pcfg.seed),
        )
        z = []
        last = torch.full((B,), math.nan, dtype=dt, device=dev)
        for t in range(obs_cam.shape[1]):
            last = torch.where(obs_valid[:, t], obs_cam[:, t, 2], last)
            z.append(last)
        zf = torch.stack(z, 1)  # (B,T-2)
        known = track.tracked & torch.isfinite(zf)
        zs = torch.where(known, zf, torch.ones_like(zf))
        center = track.center
        pc = torch.stack([(center[..., 0] - cam.cx) / cam.fx * zs, (center[..., 1] - cam.cy) / cam.fy * zs, zs], -1)
        eec_base_mid = transform_points(T_bc[:, None], pc)
        obs_base_mid = transform_points(T_bc[:, None], obs_cam)

        def pad(x: Tensor, fill: float = 0.0) -> Tensor:
            shape = (B, 1) + tuple(x.shape[2:])
            e = torch.full(shape, fill, dtype=x.dtype, device=x.device)
            return torch.cat([e, x, e], 1)

        fk = torch.zeros(B, T, 3, dtype=dt, device=dev)
        if q is not None:
            fk = self.arm.forward_kinematics(q.to(dt).reshape(B * T, -1))[:, :3, 3].reshape(B, T, 3)
        if keep_intermediates:
            extras.update(track=track)
        else:
            extras = {}
        return E2EOutput(
            eec_obs_cam=pad(obs_cam),
            eec_obs_base=pad(obs_base_mid),
            eec_obs_valid=pad(obs_valid, False),
            eec_px=pad(center),
            eec_base=pad(eec_base_mid),
            eec_valid=pad(known, False),
            tc_cam=tgt[0],
            tc_base=transform_points(T_bc if self.cfg.camera_from_tc else T_bc.detach(), tgt[0]),
            tc_valid=tgt[1],
            tc_surface_cam=tgt[2],
            class_logits=tgt[3],
            class_probs=torch.softmax(tgt[3], -1),
            fk_base=fk,
            T_base_cam=T_bc,
            extras=extras,
        )

    def _end_effector(self, gray: Tensor, rgb: Tensor, depth: Tensor, rays: Tensor, cam: KinectV1, extras: dict):
        """Soft motion -> colour pixels weighted by motion -> weighted sphere fit, for frames 1..T-2."""
        from dkpos.pipeline.perception import color_mask

        pcfg = self.pipeline_cfg
        mcfg, ecfg = pcfg.vision.motion, pcfg.end_effector
        B, T, _, H, W = gray.shape
        N = B * (T - 2)
        thr = self.motion_threshold.to(torch.float32)
        tau = self.motion_temperature.to(torch.float32)
        d = (gray[:, 1:] - gray[:, :-1]).abs()  # (B,T-1,1,H,W) grey levels
        s = soft_threshold(d, thr, tau)
        m = (s[:, :-1] * s[:, 1:]).reshape(N, 1, H, W)
        mt = self.cfg.morph_temperature
        for op in mcfg.morphology:
            m = _morph(m, op, mcfg.morph_ksize, mt)
        extras["motion"] = m.reshape(B, T - 2, 1, H, W)
        near = _dilate(m, 2 * ecfg.motion_reach_px + 1, mt) if ecfg.motion_reach_px > 0 else m
        mid_rgb = rgb[:, 1:-1].reshape(N, 3, H, W)
        mid_depth = depth[:, 1:-1].reshape(N, 1, H, W)
        marker = color_mask(mid_rgb, ecfg.hue_deg, ecfg.hue_tolerance_deg, ecfg.min_saturation, ecfg.min_value)
        marker = marker & torch.isfinite(mid_depth)
        index, pvalid, _ = _pack(marker, None)
        zf = torch.nan_to_num(mid_depth.reshape(N, -1), nan=0.0)
        z = zf.gather(1, index).to(torch.float64)
        r = rays.reshape(-1, 3).to(torch.float64)[index]  # (N,P,3)
        pts = r * z[..., None]
        w = near.reshape(N, -1).gather(1, index).to(torch.float64) * pvalid
        wsum = w.sum(1)
        # start: the weighted surface mean pushed back 2r/3 along its ray (pipeline.perception.end_effector_point)
        mean = (pts * w[..., None]).sum(1) / wsum.clamp_min(1e-6)[:, None]
        ray = mean / _norm(mean).clamp_min(1e-6)[:, None]
        init = mean + ray * (2.0 * ecfg.radius_m / 3.0)
        it = self.cfg.sphere_iterations
        c = weighted_sphere_fit(pts, w, ecfg.radius_m, init, it)
        resid = (_norm(pts - c[:, None]) - ecfg.radius_m).abs()
        inl = (resid < ecfg.fit_inlier_m).detach() & pvalid
        w_in = w * inl
        c = weighted_sphere_fit(pts, w_in, ecfg.radius_m, c, it)
        # validity, as the hard observation (detached): enough weight, not occluded, a good sphere
        with torch.no_grad():
            area = wsum
            zc = torch.where(c[:, 2] > 0, c[:, 2], torch.ones_like(c[:, 2]))
            expected = math.pi * (cam.fx * ecfg.radius_m / zc) * (cam.fy * ecfg.radius_m / zc)
            res2 = (_norm(pts - c[:, None]) - ecfg.radius_m) ** 2
            rms = ((res2 * w_in).sum(1) / w_in.sum(1).clamp_min(1e-6)).sqrt()
            share = w_in.sum(1) / wsum.clamp_min(1e-6)
            valid = (
                (area >= ecfg.min_blob_px)
                & (area >= ecfg.min_visible_fraction * expected)
                & (rms < ecfg.fit_max_rms_m)
                & (share >= ecfg.fit_min_inliers)
                & (c[:, 2] > 0.05)
                & torch.isfinite(c).all(-1)
            )
        c = torch.where(valid[:, None], c, torch.zeros_like(c))
        zc = torch.where(valid, c[:, 2], torch.ones_like(c[:, 2]))
        uv = torch.stack([cam.fx * c[:, 0] / zc + cam.cx, cam.fy * c[:, 1] / zc + cam.cy], -1)
        uv = torch.where(valid[:, None], uv, torch.zeros_like(uv))
        return uv.reshape(B, T - 2, 2), valid.reshape(B, T - 2), c.reshape(B, T - 2, 3)

    def _target(self, rgb0: Tensor, depth: Tensor, rays: Tensor, cam: KinectV1, T_bc: Tensor, extras: dict):
        """Soft segmentation -> soft largest component -> weighted surface centroid -> class-aware centre."""
        from dkpos.vision import (
            canny,
            connected_components,
            fuse_edges,
            median_blur,
            morphology,
            shape_features,
            to_gray,
        )

        pcfg = self.pipeline_cfg
        seg, tcfg = pcfg.vision.segment, pcfg.target
        B, T, _, H, W = depth.shape
        g = to_gray(rgb0)
        if seg.median_ksize > 1:
            g = median_blur(g, seg.median_ksize)
        for op in seg.morphology:
            g = morphology(g, op, seg.morph_ksize)
        edges = canny(g, seg.canny_low, seg.canny_high, seg.l2_gradient)
        fused = fuse_edges(g, edges, seg.fusion_alpha, seg.fusion_beta).to(torch.float32)
        thr = self.target_threshold.to(torch.float32)
        tau = self.target_temperature.to(torch.float32)
        soft = soft_threshold(fused, thr, tau, below=seg.invert)
        with torch.no_grad():
            margin = self.cfg.candidate_margin * tau
            cand = fused <= thr + margin if seg.invert else fused > thr - margin
            labels = connected_components(cand)
        sel = soft_component_weights(labels, soft, self.selection_temperature)
        K = min(tcfg.depth_frames, T)
        z = torch.nanmedian(depth[:, :K, 0], dim=1).values if K > 1 else depth[:, 0, 0]  # (B,H,W)
        okz = torch.isfinite(z)
        w = (soft[:, 0] * sel[:, 0]).to(torch.float64) * okz
        pts = rays.to(torch.float64) * torch.nan_to_num(z, nan=0.0).to(torch.float64)[..., None]  # (B,H,W,3)
        wsum = w.sum((1, 2))
        surf = (pts * w[..., None]).sum((1, 2)) / wsum.clamp_min(1e-6)[:, None]
        # the region's minor extent: sqrt of the smaller eigenvalue of the weighted pixel covariance
        v_, u_ = torch.meshgrid(
            torch.arange(H, dtype=torch.float64, device=w.device),
            torch.arange(W, dtype=torch.float64, device=w.device),
            indexing="ij",
        )
        mu_u = (w * u_).sum((1, 2)) / wsum.clamp_min(1e-6)
        mu_v = (w * v_).sum((1, 2)) / wsum.clamp_min(1e-6)
        du, dv = u_ - mu_u[:, None, None], v_ - mu_v[:, None, None]
        cuu = (w * du * du).sum((1, 2)) / wsum.clamp_min(1e-6)
        cvv = (w * dv * dv).sum((1, 2)) / wsum.clamp_min(1e-6)
        cuv = (w * du * dv).sum((1, 2)) / wsum.clamp_min(1e-6)
        half = 0.5 * (cuu + cvv)
        disc = ((0.5 * (cuu - cvv)) ** 2 + cuv**2 + 1e-12).sqrt()
        lam_min = (half - disc).clamp_min(1e-6)
        width = lam_min.sqrt() * surf[:, 2] / (0.5 * (cam.fx + cam.fy))
        # the classifier on the hard region's shape features (its weights are learned; features are data)
        with torch.no_grad():
            # the hard region: the candidate component with the largest soft area (the selection's mode)
            flat = labels.reshape(B, -1)
            area = torch.zeros(B, int(flat.max()) + 1, dtype=soft.dtype, device=soft.device)
            area = area.scatter_add(1, flat, soft.reshape(B, -1))
            area[:, 0] = 0
            best = area.argmax(1)
            region = (labels == best[:, None, None, None]) & (labels > 0) & (soft > 0.5)
            feats, feat_ok = shape_features(region)
            found = (region.flatten(1).sum(1) >= tcfg.min_area_px) & feat_ok
        f = torch.where(found[:, None], feats.to(torch.float64), torch.zeros_like(feats, dtype=torch.float64))
        outputs = self.classifier(f).to(torch.float64)
        d2 = self.classifier.coding.distances(outputs) ** 2
        logits = -d2 / self.cfg.class_temperature
        probs = torch.softmax(logits, -1)
        k = (probs * self.class_offsets.to(probs)).sum(-1)
        ray = surf / _norm(surf).clamp_min(1e-6)[:, None]
        tc = surf + ray * (k * width)[:, None]
        valid = found & (wsum > tcfg.min_area_px / 2) & (surf[:, 2] > 0.05)
        tc = torch.where(valid[:, None], tc, torch.zeros_like(tc))
        extras["target_weights"] = w[:, None]
        return tc, valid, surf, logits

    # ------------------------------------------------------------------ the loss
    def loss(self, out: E2EOutput, ground_truth: dict) -> dict[str, Tensor]:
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
