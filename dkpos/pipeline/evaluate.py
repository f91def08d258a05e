"""Batched evaluation over many random scenes, through Lightning's ``Trainer.predict``.

Each dataset item is a whole *batch* of scene indices, so the batches (and the
sensor noise drawn for each, seeded by its first index) are the same whatever
the number of processes: a run on 2 DDP processes gives exactly the results of
a run on 1. Scene ``i`` of a run with seed ``s`` is ``sample_scenes(1,
seed=scene_seed(s, i))``, independent of everything else. Results are written
per rank by a prediction writer and merged by scene index, which also drops the
duplicates ``DistributedSampler`` pads the last round with.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import lightning.pytorch as pl
import torch
from torch import Tensor

from dkpos.config import Count, Range, Seed, check_fields
from dkpos.pipeline.positioning import PipelineConfig, Status
from dkpos.sim import Renderer, SceneBatch, sample_scenes
from dkpos.sim.scene import scene_seed
from dkpos.tracking import ParticleFilterConfig
from dkpos.types import TARGET_CLASSES

__all__ = [
    "EvaluationConfig",
    "scene_seed",
    "SceneBatches",
    "EvaluationModule",
    "evaluate_scenes",
    "merge_rank_files",
    "aggregate",
]


@dataclass
class EvaluationConfig:
    """``configs/evaluate.yaml``."""

    count: Count = 256  # scenes
    seed: Seed = 0
    batch_size: Count = 8  # scenes per closed-loop batch
    devices: Annotated[int, Range(ge=1, le=1024)] = 1  # processes (CPU, gloo) or GPUs
    accelerator: Literal["cpu", "gpu", "cuda", "mps", "tpu", "hpu", "auto"] = "cpu"  # Lightning's names
    sensor_seed: Seed = 12345
    # the filter this evaluation has always run (a constant-velocity state); `dkpos run` runs the paper's
    # position state
    pipeline: PipelineConfig = field(
        default_factory=lambda: PipelineConfig(tracking=ParticleFilterConfig(motion_model="position_velocity"))
    )

    def __post_init__(self) -> None:
        check_fields(self)


class SceneBatches(torch.utils.data.Dataset):
    """Item ``k``: the scene indices of batch ``k`` (``(b,)`` int64), the last batch possibly shorter."""

    def __init__(self, count: int, batch_size: int):
        if count < 1 or batch_size < 1:
            raise ValueError(f"count and batch_size: expected >= 1, got {count}, {batch_size}")
        self.count, self.batch_size = count, batch_size

    def __len__(self) -> int:
        return math.ceil(self.count / self.batch_size)

    def __getitem__(self, k: int) -> Tensor:
        start = k * self.batch_size
        return torch.arange(start, min(start + self.batch_size, self.count))


def _name(label: int) -> str | None:
    """A class index's name (:data:`~dkpos.types.TARGET_CLASSES`); None for -1 (no target, not recognised)."""
    return TARGET_CLASSES[label] if 0 <= label < len(TARGET_CLASSES) else None


def evaluate_batch(pipeline, renderer, indices: Tensor, cfg: EvaluationConfig) -> list[dict]:
    """Closed-loop positioning of the scenes ``indices``; one result dict per scene."""
    from dkpos.pipeline.loop import run_closed_loop

    scenes = [sample_scenes(1, seed=scene_seed(cfg.seed, int(i)))[0] for i in indices]
    batch = SceneBatch.from_scenes(scenes)
    gen = torch.Generator().manual_seed(cfg.sensor_seed + int(indices[0]))
    t0 = time.perf_counter()
    res = run_closed_loop(pipeline, renderer, batch, generator=gen)
    wall = time.perf_counter() - t0
    out = res.output
    rows = []
    for j, i in enumerate(indices.tolist()):
        rows.append(
            {
                "index": i,
                "success": bool(res.success[j]),
                "status": Status(int(out.status[j])).name.lower(),
                "true_class": _name(int(res.true_class[j])),
                "predicted_class": _name(int(out.target_label[j])),
                "frames": int(res.q.shape[1]),
                "positioned_frame": int(out.positioned_frame[j]),
                "final_true_error_m": res.final_true_error[j].tolist(),
                "final_estimated_error_m": res.final_estimated_error[j].tolist(),
                "tc_error_m": (out.tc_base[j] - res.true_tc_base[j]).tolist(),
                "batch_wall_s": wall,
                "batch_frames": int(res.q.shape[1]) * len(indices),
            }
        )
    return rows


class EvaluationModule(pl.LightningModule):
    """Wraps the pipeline and the simulator for ``Trainer.predict`` (built on each rank in ``setup``)."""

    def __init__(self, cfg: EvaluationConfig):
        super().__init__()
        self.cfg = cfg
        self.pipeline = None
        self.renderer = None

    def setup(self, stage: str) -> None:
        from dkpos.pipeline.positioning import PositioningPipeline

        self.pipeline = PositioningPipeline(self.cfg.pipeline)
        self.renderer = Renderer()

    def predict_step(self, batch: Tensor, batch_idx: int):
        return evaluate_batch(self.pipeline, self.renderer, batch.cpu(), self.cfg)

    def predict_dataloader(self):
        return torch.utils.data.DataLoader(SceneBatches(self.cfg.count, self.cfg.batch_size), batch_size=None)


class RankWriter(pl.callbacks.BasePredictionWriter):
    """Writes each rank's rows to ``folder/rank<k>.json`` at the end of prediction."""

    def __init__(self, folder: Path):
        super().__init__(write_interval="epoch")
        self.folder = Path(folder)

    def write_on_epoch_end(self, trainer, pl_module, predictions, batch_indices):
        rows = [r for batch in predictions for r in batch]
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / f"rank{trainer.global_rank}.json").write_text(json.dumps(rows))


def evaluate_scenes(cfg: EvaluationConfig, work_dir: Path, progress: bool = True) -> list[dict] | None:
    """Run the evaluation; returns the merged per-scene rows on rank 0 (``None`` on other ranks)."""
    import logging
    import warnings

    # Lightning's banners and two warnings that do not apply here (no batch indices are needed).
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=".*LeafSpec.*")
    warnings.filterwarnings("ignore", message=".*infer the batch indices.*")
    warnings.filterwarnings("ignore", message=".*litlogger.*")
    torch.set_num_threads(max(1, torch.get_num_threads() // max(1, cfg.devices)))
    parts = Path(work_dir) / "parts"
    if parts.exists():
        for f in parts.glob("rank*.json"):
            f.unlink()
    strategy = "ddp" if cfg.devices > 1 else "auto"
    trainer = pl.Trainer(
        accelerator=cfg.accelerator,
        devices=cfg.devices,
        strategy=strategy,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=progress,
        enable_model_summary=False,
        inference_mode=False,  # plain no_grad: the kinematics caches need version counters
        callbacks=[RankWriter(parts)],
    )
    module = EvaluationModule(cfg)
    trainer.predict(module, return_predictions=False)
    trainer.strategy.barrier()  # every rank's file is on disk before rank 0 merges
    if trainer.global_rank != 0:
        return None
    return merge_rank_files(parts)


def merge_rank_files(folder: Path) -> list[dict]:
    """The rows of every ``rank*.json`` in ``folder``, one per scene index, in index order.

    ``DistributedSampler`` pads the last round with repeated items; their
    duplicate rows collapse here.
    """
    rows: dict[int, dict] = {}
    for f in sorted(Path(folder).glob("rank*.json")):
        for r in json.loads(f.read_text()):
            rows.setdefault(r["index"], r)
    return [rows[i] for i in sorted(rows)]


def aggregate(rows: list[dict], permissible_mm) -> dict:
    """Success rate, statuses, recognition (overall and ``recognition_by_class``: class name -> [scenes whose
    target was recognised as that class, scenes of it]), error distribution (mean, 95th percentile, max per
    axis, mm), throughput."""
    import numpy as np

    n = len(rows)
    success = np.array([r["success"] for r in rows])
    err = np.abs(np.array([r["final_true_error_m"] for r in rows], dtype=float)) * 1000
    est = np.abs(np.array([r["final_estimated_error_m"] for r in rows], dtype=float)) * 1000
    tc = np.abs(np.array([r["tc_error_m"] for r in rows], dtype=float)) * 1000
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    cls_ok = np.array([r["true_class"] == r["predicted_class"] for r in rows])
    by_class = {c: [0, 0] for c in TARGET_CLASSES}  # class -> [recognised as it, scenes]
    for r, ok in zip(rows, cls_ok):
        by_class[r["true_class"]][0] += int(ok)
        by_class[r["true_class"]][1] += 1
    walls = {}
    for r in rows:
        walls[r["batch_wall_s"], r["batch_frames"]] = None
    total_wall = sum(w for w, _ in walls)
    total_frames = sum(f for _, f in walls)

    def stats(a):
        a = a[np.isfinite(a).all(1)] if a.size else a
        if not len(a):
            return None
        return {
            "mean": np.round(a.mean(0), 2).tolist(),
            "p95": np.round(np.percentile(a, 95, axis=0), 2).tolist(),
            "max": np.round(a.max(0), 2).tolist(),
        }

    return {
        "scenes": n,
        "success_rate": float(success.mean()) if n else 0.0,
        "successes": int(success.sum()),
        "statuses": statuses,
        "recognition_rate": float(cls_ok.mean()) if n else 0.0,
        "recognition_by_class": by_class,
        "permissible_mm": list(permissible_mm),
        "final_true_error_mm": stats(err),
        "final_estimated_error_mm": stats(est),
        "tc_error_mm": stats(tc),
        "frames_per_second": round(total_frames / total_wall, 2) if total_wall else None,
    }
