"""End-to-end training on Lightning, and the miscalibration experiment.

- :class:`SimulatedSequences`: simulated sequences with ground truth, rendered once (a short, strided
  piece of each scene's approach), each carrying the camera pose the pipeline *believes*;
- :class:`E2EDataModule` (train / held-out validation), :class:`E2ELightningModule` (Adam with
  per-group learning rates, the soft loss, logging of every term and of the learned values);
- :func:`evaluate_hard`: the *hard* pipeline on held-out scenes, open loop (base-frame EEC and TC
  estimation errors) and closed loop (:func:`~dkpos.pipeline.loop.run_closed_loop`, the final true
  error ``|true EEC - true TC|``);
- :func:`run_experiment`: well-calibrated vs mis-calibrated (camera off by 3 cm and 3 degrees,
  thresholds off by 50%) vs after training; ``train/train_end_to_end.py`` and
  ``dkpos train-end-to-end`` run it.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated

import lightning.pytorch as pl
import torch
from torch import Tensor

from dkpos.config import NON_EMPTY, Count, Fraction, NonNegative, Positive, Range, Seed, check_fields, check_rule
from dkpos.geometry.camera import KinectV1
from dkpos.geometry.transforms import pose_error, se3_exp
from dkpos.pipeline.end_to_end import EndToEndConfig, EndToEndPositioning
from dkpos.pipeline.positioning import PipelineConfig, PositioningPipeline
from dkpos.sim import Renderer, SceneBatch, downscaled_camera, sample_scenes
from dkpos.types import RGBDSequence

__all__ = [
    "DataConfig",
    "MiscalibrationConfig",
    "TrainingConfig",
    "ExperimentConfig",
    "miscalibration",
    "miscalibrated_pipeline_config",
    "SimulatedSequences",
    "E2EDataModule",
    "E2ELightningModule",
    "evaluate_hard",
    "train_end_to_end",
    "run_experiment",
    "plot_history",
    "plot_comparison",
]


@dataclass
class DataConfig:
    """Simulated training and held-out data (ours; small enough for a CPU)."""

    # render at 640x480 / downscale (intrinsics scaled consistently); at most 160 (a 4x3 image)
    downscale: Annotated[int, Range(ge=1, le=160)] = 2
    train_scenes: Count = 16
    val_scenes: Annotated[int, Range(ge=0)] = 8  # held-out soft-path validation (seed apart); 0: none
    train_seed: Seed = 1001
    val_seed: Seed = 2002
    # frames per training sequence: three-frame differencing needs 3; (num_frames - 1) * stride < 73
    num_frames: Annotated[int, Range(ge=3, le=73)] = 12
    stride: Count = 5  # every stride-th frame of the 73-frame approach (the arm moves ~1-3 cm a frame)
    batch_size: Count = 4
    sensor_seed: Seed = 7

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(
            self,
            (self.num_frames - 1) * self.stride < 73,
            ("num_frames", "stride"),
            "(num_frames - 1) * stride < 73, within the 73-frame approach",
        )


@dataclass
class MiscalibrationConfig:
    """How the starting pipeline is wrong (the experiment: 3 cm and 3 degrees, thresholds off by 50%)."""

    translation_m: Annotated[float, Range(ge=0, le=1)] = 0.03  # camera position error (m)
    rotation_deg: Annotated[float, Range(ge=0, le=180)] = 3.0  # camera rotation error (degrees)
    threshold_factor: Positive = 1.5  # motion and segmentation thresholds multiplied by this
    seed: Seed = 3  # directions of the camera error

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class TrainingConfig:
    """Optimisation (Lightning)."""

    max_epochs: Count = 30
    final_lr_fraction: Fraction = 0.1  # cosine decay of every group's learning rate to this share
    gradient_clip: NonNegative = 10.0  # gradient norm clip (Lightning's gradient_clip_val; 0: none)
    seed: Seed = 0
    log_every_n_steps: Count = 1

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class ExperimentConfig:
    """``configs/end_to_end.yaml``: the soft path, the data, the mis-calibration, training, evaluation."""

    e2e: EndToEndConfig = field(default_factory=EndToEndConfig)
    data: DataConfig = field(default_factory=DataConfig)
    miscalibration: MiscalibrationConfig = field(default_factory=MiscalibrationConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    eval_scenes: Count = 12  # held-out scenes of the hard open- and closed-loop evaluation
    eval_seed: Seed = 3003
    eval_batch: Count = 6
    eval_max_frames: Count = 80  # closed-loop frame budget of the evaluation (a calibrated run needs ~25)
    # a pipeline YAML; None: configs/pipeline.yaml defaults as in dkpos run
    pipeline_config: Annotated[str | None, NON_EMPTY] = None

    def __post_init__(self) -> None:
        check_fields(self)


def camera_for(downscale: int) -> KinectV1:
    """The Kinect v1 at ``640x480 / downscale`` (see :func:`dkpos.sim.downscaled_camera`)."""
    return downscaled_camera(KinectV1(), int(downscale))


def miscalibration(cfg: MiscalibrationConfig, dtype: torch.dtype = torch.float64) -> Tensor:
    """``(4,4)`` camera-frame error ``D``: the believed pose is ``T_true @ D`` (|t| and angle as configured)."""
    g = torch.Generator().manual_seed(int(cfg.seed))
    t = torch.randn(3, generator=g, dtype=torch.float64)
    w = torch.randn(3, generator=g, dtype=torch.float64)
    xi = torch.cat([t / t.norm() * cfg.translation_m, w / w.norm() * math.radians(cfg.rotation_deg)])
    return se3_exp(xi).to(dtype)


def miscalibrated_pipeline_config(base: PipelineConfig, cfg: MiscalibrationConfig) -> PipelineConfig:
    """A copy of ``base`` with the motion and segmentation thresholds multiplied by ``threshold_factor``."""
    out = copy.deepcopy(base)
    out.vision.motion.threshold = base.vision.motion.threshold * cfg.threshold_factor
    out.vision.segment.fixed_threshold = base.vision.segment.fixed_threshold * cfg.threshold_factor
    return out


class SimulatedSequences(torch.utils.data.Dataset):
    """``n`` simulated sequences rendered once; item ``i`` is a dict of tensors of sequence ``i``.

    Keys: ``rgb (T,3,H,W)`` uint8, ``raw_depth (T,1,H,W)`` int16 (11-bit), ``q (T,n)``, ``eec_base (T,3)``,
    ``eec_px (T,2)``, ``tc_base (3,)``, ``tc_px (2,)``, ``target_class ()``, ``T_base_cam (4,4)`` (true),
    ``T_believed (4,4)`` (``T_base_cam @ error``).

    Args:
        n, seed: scenes ``sample_scenes(n, seed)`` (73-frame approaches).
        camera: the rendering camera.
        num_frames, stride: frames ``0, stride, ..`` of each approach, ``num_frames`` of them.
        camera_error: ``(4,4)`` the believed pose's error (identity: calibrated).
        sensor_seed: the noise seed.
    """

    def __init__(
        self,
        n: int,
        seed: int,
        camera: KinectV1,
        num_frames: int = 12,
        stride: int = 5,
        camera_error: Tensor | None = None,
        sensor_seed: int = 0,
    ):
        if n < 1 or num_frames < 3 or stride < 1:
            raise ValueError(f"n, num_frames, stride: expected >= 1, >= 3, >= 1, got {n}, {num_frames}, {stride}")
        if (num_frames - 1) * stride >= 73:
            raise ValueError(f"num_frames * stride: expected within the 73-frame approach, got {num_frames}x{stride}")
        self.camera = camera
        self.scenes = sample_scenes(n, seed=seed, camera=camera, num_frames=73)
        batch = SceneBatch.from_scenes(self.scenes)
        renderer = Renderer(camera=camera)
        q = batch.trajectory[:, ::stride][:, :num_frames]
        gen = torch.Generator().manual_seed(int(sensor_seed))
        seq = renderer.render_sequence(batch, q=q, generator=gen, chunk=4)
        D = torch.eye(4, dtype=torch.float64) if camera_error is None else camera_error.to(torch.float64)
        gt = seq.ground_truth
        self.data = {
            "rgb": seq.rgb,
            "raw_depth": seq.raw_depth.to(torch.int16),
            "q": gt["q"].to(torch.float64),
            "eec_base": gt["eec_base"].to(torch.float64),
            "eec_px": gt["eec_px"].to(torch.float64),
            "tc_base": gt["tc_base"].to(torch.float64),
            "tc_px": gt["tc_px"].to(torch.float64),
            "target_class": gt["target_class"],
            "T_base_cam": gt["T_base_cam"].to(torch.float64),
        }
        self.data["T_believed"] = self.data["T_base_cam"] @ D

    def __len__(self) -> int:
        return int(self.data["rgb"].shape[0])

    def __getitem__(self, i: int) -> dict:
        return {k: v[i] for k, v in self.data.items()}


def batch_to_sequence(batch: dict, camera: KinectV1) -> tuple[RGBDSequence, Tensor]:
    """A collated batch of :class:`SimulatedSequences` items -> ``(RGBDSequence, T_believed (B,4,4))``."""
    gt = {k: batch[k] for k in ("q", "eec_base", "eec_px", "tc_base", "tc_px", "target_class", "T_base_cam")}
    seq = RGBDSequence(rgb=batch["rgb"], raw_depth=batch["raw_depth"].to(torch.int64), camera=camera, ground_truth=gt)
    return seq, batch["T_believed"]


class E2EDataModule(pl.LightningDataModule):
    """Training and held-out sequences (:class:`SimulatedSequences`), seen through the believed camera."""

    def __init__(self, cfg: DataConfig, camera_error: Tensor | None = None):
        super().__init__()
        self.cfg = cfg
        self.camera = camera_for(cfg.downscale)
        self.camera_error = camera_error
        self.train_set: SimulatedSequences | None = None
        self.val_set: SimulatedSequences | None = None

    def setup(self, stage: str | None = None) -> None:
        c = self.cfg
        if self.train_set is None:
            self.train_set = SimulatedSequences(
                c.train_scenes, c.train_seed, self.camera, c.num_frames, c.stride, self.camera_error, c.sensor_seed
            )
        if self.val_set is None and c.val_scenes > 0:
            self.val_set = SimulatedSequences(
                c.val_scenes, c.val_seed, self.camera, c.num_frames, c.stride, self.camera_error, c.sensor_seed + 1
            )

    def train_dataloader(self):
        g = torch.Generator().manual_seed(self.cfg.sensor_seed)
        return torch.utils.data.DataLoader(self.train_set, batch_size=self.cfg.batch_size, shuffle=True, generator=g)

    def val_dataloader(self):
        if self.val_set is None:
            return []
        return torch.utils.data.DataLoader(self.val_set, batch_size=self.cfg.batch_size, shuffle=False)


class E2ELightningModule(pl.LightningModule):
    """Trains an :class:`~dkpos.pipeline.end_to_end.EndToEndPositioning` on simulated sequences.

    Logs every loss term (``train/..``, ``val/..``), the mean errors in mm, and the learned thresholds
    and camera error (when the true pose is known). ``history`` keeps the per-step training loss.
    """

    def __init__(self, model: EndToEndPositioning, camera: KinectV1, final_lr_fraction: float = 0.1):
        super().__init__()
        self.model = model
        self.camera = camera
        self.final_lr_fraction = float(final_lr_fraction)
        self.history: list[dict] = []

    def forward(self, batch: dict):
        seq, T_believed = batch_to_sequence(batch, self.camera)
        out = self.model(seq, T_base_cam=T_believed)
        return out, self.model.loss(out, seq.ground_truth)

    def _log_terms(self, prefix: str, terms: dict, batch: dict, on_step: bool) -> None:
        bs = int(batch["rgb"].shape[0])
        for k, v in terms.items():
            self.log(
                f"{prefix}/{k}", v.detach(), on_step=on_step, on_epoch=not on_step, batch_size=bs, prog_bar=k == "total"
            )
        dt, dr = pose_error(self.model.corrected_camera(batch["T_believed"]), batch["T_base_cam"])
        self.log(f"{prefix}/camera_error_mm", dt.mean() * 1000, on_step=on_step, on_epoch=not on_step, batch_size=bs)
        self.log(
            f"{prefix}/camera_error_deg", torch.rad2deg(dr.mean()), on_step=on_step, on_epoch=not on_step, batch_size=bs
        )

    def on_train_batch_start(self, batch, batch_idx: int) -> None:
        total = max(1, int(self.trainer.estimated_stepping_batches) - 1)
        self.model.set_progress(self.global_step / total)

    def on_train_end(self) -> None:
        self.model.set_progress(1.0)

    def training_step(self, batch: dict, batch_idx: int):
        _, terms = self(batch)
        self._log_terms("train", terms, batch, on_step=True)
        lv = self.model.learned_values()
        self.log("learned/motion_threshold", lv["motion_threshold"], on_step=True, batch_size=1)
        self.log("learned/target_threshold", lv["target_threshold"], on_step=True, batch_size=1)
        dt, dr = pose_error(self.model.corrected_camera(batch["T_believed"]), batch["T_base_cam"])
        self.history.append(
            {
                "step": int(self.global_step),
                "loss": float(terms["total"].detach()),
                "eec_mm": float(terms.get("eec_mm", torch.tensor(math.nan))),
                "observation_mm": float(terms.get("observation_mm", torch.tensor(math.nan))),
                "tc_mm": float(terms.get("tc_mm", torch.tensor(math.nan))),
                "camera_error_mm": float(dt.mean() * 1000),
                "camera_error_deg": float(torch.rad2deg(dr.mean())),
                **{k: lv[k] for k in ("motion_threshold", "target_threshold")},
            }
        )
        return terms["total"]

    def validation_step(self, batch: dict, batch_idx: int):
        _, terms = self(batch)
        self._log_terms("val", terms, batch, on_step=False)
        return terms["total"]

    def configure_optimizers(self):
        opt = torch.optim.Adam(self.model.parameter_groups())
        total = max(1, int(self.trainer.estimated_stepping_batches)) if self._trainer is not None else 1
        floor = self.final_lr_fraction

        def factor(step: int) -> float:  # cosine from 1 to `floor` over the run
            return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(step, total) / total))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


def _seq_of(ds: SimulatedSequences) -> tuple[RGBDSequence, Tensor]:
    batch = {k: v for k, v in ds.data.items()}
    return batch_to_sequence(batch, ds.camera)


def evaluate_hard(
    pipeline: PositioningPipeline,
    sequences: SimulatedSequences,
    closed_loop: bool = True,
    batch: int = 6,
    sensor_seed: int = 12345,
) -> dict:
    """The hard pipeline on held-out data: open-loop estimation errors and closed-loop positioning.

    Args:
        pipeline: the pipeline (run in hard mode; its own camera correction applies).
        sequences: held-out :class:`SimulatedSequences` (their ``T_believed`` is the pose given).
        closed_loop: also run :func:`~dkpos.pipeline.loop.run_closed_loop` on the same scenes.
        batch: scenes per closed-loop batch.
        sensor_seed: closed-loop sensor noise.

    Returns:
        A dict (mm): ``eec_open_loop_mm`` (mean |EEC - true| over observed frames), ``tc_open_loop_mm``
        (mean over found targets), ``final_error_mm`` (mean final |true EEC - true TC|; a scene whose
        target is not found counts with its final error too), ``success_rate``, per-scene lists.
    """
    from dkpos.pipeline.loop import run_closed_loop

    pipeline.set_soft(False)
    seq, T_use = _seq_of(sequences)
    out = pipeline(seq, T_base_cam=T_use)
    gt = seq.ground_truth
    e_eec = (out.eec_base - gt["eec_base"]).norm(dim=-1)
    ok = torch.isfinite(e_eec)
    e_tc = (out.tc_base - gt["tc_base"]).norm(dim=-1)
    tc_ok = torch.isfinite(e_tc)
    res = {
        "eec_open_loop_mm": float(e_eec[ok].mean() * 1000) if bool(ok.any()) else math.nan,
        "eec_observed_share": float(ok.float().mean()),
        "tc_open_loop_mm": float(e_tc[tc_ok].mean() * 1000) if bool(tc_ok.any()) else math.nan,
        "tc_found_share": float(tc_ok.float().mean()),
        "tc_open_loop_per_scene_mm": [round(float(v) * 1000, 1) for v in e_tc],
    }
    if closed_loop:
        renderer = Renderer(camera=sequences.camera)
        finals, success, status = [], [], []
        n = len(sequences)
        for s in range(0, n, batch):
            idx = list(range(s, min(n, s + batch)))
            scenes = SceneBatch.from_scenes([sequences.scenes[i] for i in idx])
            gen = torch.Generator().manual_seed(sensor_seed + s)
            r = run_closed_loop(pipeline, renderer, scenes, generator=gen, T_base_cam=T_use[idx])
            finals.append(r.final_true_error.norm(dim=-1))
            success.append(r.success)
            status.append(r.output.status)
        fin = torch.cat(finals)
        res.update(
            final_error_mm=float(fin.mean() * 1000),
            final_error_median_mm=float(fin.median() * 1000),
            success_rate=float(torch.cat(success).float().mean()),
            final_error_per_scene_mm=[round(float(v) * 1000, 1) for v in fin],
            status_per_scene=[int(v) for v in torch.cat(status)],
        )
    return res


def _pipeline_config(path: str | None) -> PipelineConfig:
    from dkpos.pipeline.commands_run import load_pipeline_config

    return load_pipeline_config(None if path is None else Path(path), [])


def train_end_to_end(
    model: EndToEndPositioning,
    datamodule: E2EDataModule,
    cfg: TrainingConfig,
    out_dir: Path | None = None,
    progress: bool = True,
    validate: bool = True,
) -> E2ELightningModule:
    """Fit ``model`` with Lightning (CSV logs and checkpoints under ``out_dir``); returns the LightningModule."""
    pl.seed_everything(cfg.seed, workers=True, verbose=False)
    validate = validate and datamodule.cfg.val_scenes > 0
    module = E2ELightningModule(model, datamodule.camera, cfg.final_lr_fraction)
    logger = False
    callbacks = []
    if out_dir is not None:
        from lightning.pytorch.callbacks import ModelCheckpoint
        from lightning.pytorch.loggers import CSVLogger

        logger = CSVLogger(str(out_dir), name="logs", version="")
        callbacks.append(ModelCheckpoint(dirpath=str(Path(out_dir) / "checkpoints"), save_last=True, save_top_k=0))
    trainer = pl.Trainer(
        max_epochs=cfg.max_epochs,
        accelerator="cpu",
        devices=1,
        logger=logger,
        callbacks=callbacks,
        enable_checkpointing=out_dir is not None,
        enable_progress_bar=progress,
        enable_model_summary=False,
        gradient_clip_val=cfg.gradient_clip,
        log_every_n_steps=cfg.log_every_n_steps,
        num_sanity_val_steps=0,
        limit_val_batches=1.0 if validate else 0,
        inference_mode=False,  # FK of learnable DH tensors cannot run under inference mode
        default_root_dir=None if out_dir is None else str(out_dir),
    )
    trainer.fit(module, datamodule=datamodule)
    return module


def run_experiment(cfg: ExperimentConfig, out_dir: Path | None = None, progress: bool = True, log=print) -> dict:
    """The miscalibration experiment: well-calibrated vs mis-calibrated vs after end-to-end training.

    The mis-calibrated pipeline believes every camera at ``T_true @ D`` (``D``: ``miscalibration``)
    and has its thresholds scaled by ``threshold_factor``; the end-to-end model starts from it, is
    trained on ``data.train_scenes`` sequences in soft mode, and the same pipeline, back in hard mode, is
    evaluated on ``eval_scenes`` held-out scenes (open and closed loop).

    Returns:
        ``{"well_calibrated": {...}, "miscalibrated": {...}, "trained": {...}, "learned": {...},
        "history": [...], "ratio_final_error": trained / well-calibrated, ...}`` (also ``summary.json``).
    """
    t0 = time.perf_counter()
    base = _pipeline_config(cfg.pipeline_config)
    base.control = replace(base.control, max_frames=int(cfg.eval_max_frames))
    D = miscalibration(cfg.miscalibration)
    camera = camera_for(cfg.data.downscale)
    heldout_true = SimulatedSequences(
        cfg.eval_scenes, cfg.eval_seed, camera, cfg.data.num_frames, cfg.data.stride, None, cfg.data.sensor_seed + 2
    )
    heldout_bad = copy.copy(heldout_true)
    heldout_bad.data = dict(heldout_true.data, T_believed=heldout_true.data["T_base_cam"] @ D)
    log(f"rendered {len(heldout_true)} held-out scenes ({time.perf_counter() - t0:.1f} s)")

    good = PositioningPipeline(copy.deepcopy(base))
    res_good = evaluate_hard(good, heldout_true, batch=cfg.eval_batch)
    log(f"well-calibrated: {_fmt(res_good)}")
    bad_cfg = miscalibrated_pipeline_config(base, cfg.miscalibration)
    bad = PositioningPipeline(copy.deepcopy(bad_cfg))
    res_bad = evaluate_hard(bad, heldout_bad, batch=cfg.eval_batch)
    log(f"mis-calibrated:  {_fmt(res_bad)}")

    model = EndToEndPositioning(bad, cfg.e2e)
    dm = E2EDataModule(cfg.data, camera_error=D)
    t1 = time.perf_counter()
    module = train_end_to_end(model, dm, cfg.training, out_dir=out_dir, progress=progress)
    train_s = time.perf_counter() - t1
    res_trained = evaluate_hard(model.pipeline, heldout_bad, batch=cfg.eval_batch)  # the same modules, hard
    log(f"after training:  {_fmt(res_trained)}  ({train_s:.0f} s of training)")
    corr = model.camera_correction().detach()
    dt, dr = pose_error(heldout_bad.data["T_believed"] @ corr, heldout_true.data["T_base_cam"])
    summary = {
        "well_calibrated": res_good,
        "miscalibrated": res_bad,
        "trained": res_trained,
        "learned": model.learned_values(),
        "true_values": {
            "motion_threshold": base.vision.motion.threshold,
            "target_threshold": base.vision.segment.fixed_threshold,
        },
        "camera_error_after": {
            "translation_mm": float(dt.mean() * 1000),
            "rotation_deg": float(torch.rad2deg(dr.mean())),
        },
        "camera_error_before": {
            "translation_mm": cfg.miscalibration.translation_m * 1000,
            "rotation_deg": cfg.miscalibration.rotation_deg,
        },
        "ratio_final_error": res_trained["final_error_mm"] / max(res_good["final_error_mm"], 1e-9),
        "ratio_eec_open_loop": res_trained["eec_open_loop_mm"] / max(res_good["eec_open_loop_mm"], 1e-9),
        "ratio_tc_open_loop": res_trained["tc_open_loop_mm"] / max(res_good["tc_open_loop_mm"], 1e-9),
        "train_seconds": train_s,
        "total_seconds": time.perf_counter() - t0,
        "history": module.history,
    }
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        torch.save({"state_dict": model.state_dict(), "learned": summary["learned"]}, out_dir / "end_to_end.pt")
    return summary


def _fmt(r: dict) -> str:
    s = f"EEC {r['eec_open_loop_mm']:.1f} mm, TC {r['tc_open_loop_mm']:.1f} mm (open loop)"
    if "final_error_mm" in r:
        s += f"; final {r['final_error_mm']:.1f} mm, success {100 * r['success_rate']:.0f}% (closed loop)"
    return s


def plot_history(history: list[dict], figsize=(14.0, 3.6)):
    """Training curves of :func:`run_experiment`'s ``history``: the loss, the soft-path errors (mm), the
    camera pose error (mm and degrees) and the target threshold per step. Returns a matplotlib ``Figure``."""
    from matplotlib.figure import Figure

    if not history:
        raise ValueError("history: expected at least one training step, got none")
    step = [h["step"] for h in history]
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.subplots(1, 4)
    ax[0].semilogy(step, [h["loss"] for h in history], color="k")
    ax[0].set(title="training loss", xlabel="step")
    for key, label in (("observation_mm", "EEC (gripper fit)"), ("eec_mm", "EEC (filtered)"), ("tc_mm", "TC")):
        ax[1].plot(step, [h[key] for h in history], label=label)
    ax[1].set(title="soft-path base-frame error", xlabel="step", ylabel="mm")
    ax[1].legend(fontsize=8)
    ax[2].plot(step, [h["camera_error_mm"] for h in history], color="tab:blue")
    ax[2].set(title="camera pose error", xlabel="step", ylabel="translation (mm)")
    deg = ax[2].twinx()
    deg.plot(step, [h["camera_error_deg"] for h in history], color="tab:orange")
    deg.set_ylabel("rotation (deg)", color="tab:orange")
    ax[3].plot(step, [h["target_threshold"] for h in history], color="tab:purple")
    ax[3].set(title="segmentation threshold", xlabel="step", ylabel="grey level")
    return fig


def plot_comparison(summary: dict, figsize=(9.0, 3.6)):
    """Bars of the held-out errors of the well-calibrated, mis-calibrated and trained pipelines (mm, log scale)."""
    import numpy as np
    from matplotlib.figure import Figure

    names = ("well_calibrated", "miscalibrated", "trained")
    labels = ("well-calibrated", "mis-calibrated", "after training")
    keys = (
        ("eec_open_loop_mm", "EEC open loop"),
        ("tc_open_loop_mm", "TC open loop"),
        ("final_error_mm", "closed-loop final"),
    )
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(keys))
    for i, (n, lab) in enumerate(zip(names, labels)):
        ax.bar(x + (i - 1) * 0.27, [summary[n].get(k, np.nan) for k, _ in keys], width=0.27, label=lab)
    ax.set_xticks(x, [k[1] for k in keys])
    ax.set_yscale("log")
    ax.set_ylabel("mean error on held-out scenes (mm)")
    ax.legend(fontsize=8)
    return fig
