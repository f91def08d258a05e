"""The classifier's training run, on feature tables its caller supplies (``dkpos train-classifier``
renders them with the simulator).

1. Split the feature table per class (the paper's 900/100).
2. Fit the min-max scaler on the training features; train the 7-20-3-3 net
   with traingdx or trainlm (Lightning, or the bare loop: the same numbers).
3. Print the confusion matrix and the recognition rate per class on the
   held-out test set; write the checkpoint, the figures (through the caller's
   ``plot``) and a JSON report; optionally ship the model as the package default.
4. Robustness: classify the caller's fresh scenes of another seed.

The RGB-D recognizer's run (:func:`run_rgbd_training`, :func:`rgbd_seed_study`) lives in
:mod:`dkpos.recognition.rgbd_training`; it is named here too, beside the paper mode's run.

Every run is deterministic for a given config (seeded generators,
``torch.use_deterministic_algorithms``, a fixed thread count), so the
shipped model is regenerated bit for bit from its seeds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.loggers import CSVLogger

from dkpos.config import to_dict
from dkpos.recognition.classifier import Classifier, default_classifier_path
from dkpos.recognition.config import ClassifierTrainConfig, OptimConfig
from dkpos.recognition.datamodule import ShapeFeatureDataModule, ShapeFeatures
from dkpos.recognition.evaluation import Evaluation, evaluate, format_evaluation
from dkpos.recognition.fingerprint import feature_fingerprint, source_digest
from dkpos.recognition.lightning import ClassifierModule, EpochProgressBar
from dkpos.recognition.rgbd_training import rgbd_seed_study, run_rgbd_training
from dkpos.recognition.traingdx import GDXHistory, StopRules, train_gdx
from dkpos.recognition.trainlm import LMRules, train_lm
from dkpos.vision.config import SegmentConfig

__all__ = [
    "TrainingRun",
    "train_classifier",
    "check_source",
    "FreshScenes",
    "FigureWriter",
    "fit",
    "save_classifier",
    "write_report",
    "run_training",
    "PAPER_RESULT",
    "run_rgbd_training",
    "rgbd_seed_study",
]

#: The paper's reported training result (section "Target recognition experiment").
PAPER_RESULT = {
    "epochs": 47,
    "wall_time_s": 5.0,
    "train_mse": 1.24e-8,
    "test_mse": 7.84e-5,
    "correct": {"cylinder": (59, 60), "box": (20, 20), "sphere": (20, 20)},
    "recognition_rate": 0.99,
}


@dataclass
class TrainingRun:
    """What :func:`train_classifier` returns."""

    classifier: Classifier
    history: GDXHistory
    stop_reason: str
    epochs: int
    best_epoch: int
    wall_time_s: float


@dataclass
class FreshScenes:
    """Scenes kept out of training, classified after it: the report's robustness check.

    ``data``: their features; ``seed``: reported with the result; ``title``: heads the printed
    table; ``segmented``: the same scenes' masks segmented from their RGB images (optional).
    """

    data: ShapeFeatures
    seed: int | None
    title: str
    segmented: ShapeFeatures | None = None


#: ``plot(run, dm, test_evaluation, cfg, out_dir) -> {name: path}``: draws a run's figures into ``out_dir``
#: (``dkpos train-classifier`` draws the paper's Figures 10 and 11).
FigureWriter = Callable[[TrainingRun, ShapeFeatureDataModule, Evaluation, ClassifierTrainConfig, Path], dict]


@contextlib.contextmanager
def _deterministic(num_threads: int):
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.set_num_threads(max(1, int(num_threads)))
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(prev_det, warn_only=prev_warn)
        torch.set_num_threads(prev_threads)


def _numerics_config(cfg: ClassifierTrainConfig) -> dict[str, Any]:
    """The settings that determine the trained numbers (not where files go or how progress is shown)."""
    d = to_dict(cfg)
    for k in ("out_dir", "progress", "figures", "engine", "steps_per_epoch", "log_every"):
        d.pop(k, None)
    for k in ("cache_dir", "use_cache"):
        d["data"].pop(k, None)
    return d


def _classifier_spec(cfg: ClassifierTrainConfig) -> dict[str, Any]:
    n = cfg.net
    return {
        "sizes": list(n.sizes),
        "transfer": list(n.transfer),
        "init": n.init,
        "coding": n.coding,
        "class_values": list(n.class_values),
        "min_score": n.min_score,
    }


def _gdx_settings(o: OptimConfig) -> tuple[dict[str, float], dict[str, Any]]:
    """traingdx's optimizer arguments and its stopping rules."""
    optim = {k: getattr(o, k) for k in ("lr", "lr_inc", "lr_dec", "momentum", "max_perf_inc")}
    rules = {k: getattr(o, k) for k in ("goal", "epochs", "min_grad", "max_fail")}
    return optim, rules


def _lm_rules(o: OptimConfig) -> LMRules:
    return LMRules(
        mu=o.lm_mu,
        mu_dec=o.lm_mu_dec,
        mu_inc=o.lm_mu_inc,
        mu_max=o.lm_mu_max,
        goal=o.goal,
        epochs=o.lm_epochs,
        min_grad=o.lm_min_grad,
    )


def _fit_plain(module: ClassifierModule, dm: ShapeFeatureDataModule, cfg: ClassifierTrainConfig, progress: bool):
    """Train ``module``'s net with the bare loop (traingdx, or trainlm: Levenberg-Marquardt) and record the result."""
    clf, o = module.classifier, cfg.optim
    dtype = clf.net.layers[0].weight.dtype

    def prep(part: ShapeFeatures | None):
        if part is None or part.labels.numel() == 0:
            return None
        return clf.scaler(part.features.to(dtype)), clf.coding.encode(part.labels, dtype=dtype)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        total = (o.lm_epochs if o.method == "trainlm" else o.epochs) + 1
        bar = tqdm(total=total, desc=o.method, unit="epoch", dynamic_ncols=True)

    def cb(epoch: int, hist: GDXHistory) -> None:
        if bar is not None:
            bar.update(1)
            if epoch % 25 == 0:
                bar.set_postfix(mse=f"{hist.perf[-1]:.3g}", lr=f"{hist.lr[-1]:.3g}", refresh=False)

    xs, t = prep(dm.train)
    try:
        if o.method == "trainlm":
            res = train_lm(clf.net, xs, t, rules=_lm_rules(o), test=prep(dm.test), callback=cb)
        else:
            optim, rules = _gdx_settings(o)
            res = train_gdx(
                clf.net, xs, t, **optim, rules=StopRules(**rules), val=prep(dm.val), test=prep(dm.test), callback=cb
            )
    finally:
        if bar is not None:
            bar.close()
    module.history = res.history
    module.stop_reason = res.stop_reason
    module.tracker.best_epoch = res.best_epoch
    module.tracker.best_perf = res.history.perf[res.best_epoch] if res.best_epoch >= 0 else math.nan


def _fit_lightning(
    module: ClassifierModule, dm: ShapeFeatureDataModule, cfg: ClassifierTrainConfig, logger: Any, progress: bool
) -> None:
    """Train ``module`` with a Lightning ``Trainer`` (traingdx, ``cfg.steps_per_epoch`` epochs per Lightning epoch)."""
    o = cfg.optim
    callbacks = [EpochProgressBar(o.epochs + 1)] if progress else []
    max_epochs = math.ceil((o.epochs + 1) / cfg.steps_per_epoch) + 1
    dm.steps_per_epoch = cfg.steps_per_epoch
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*val_dataloader.*")
        warnings.filterwarnings("ignore", message=".*LeafSpec.*")
        lvl = logging.getLogger("lightning.pytorch").level
        logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
        try:
            trainer = L.Trainer(
                max_epochs=max_epochs,
                accelerator="cpu",
                devices=1,
                logger=logger,
                log_every_n_steps=1,
                enable_checkpointing=False,
                enable_progress_bar=False,
                enable_model_summary=False,
                num_sanity_val_steps=0,
                limit_val_batches=0,
                callbacks=callbacks,
                default_root_dir=cfg.out_dir,
            )
            trainer.fit(module, datamodule=dm)
        finally:
            logging.getLogger("lightning.pytorch").setLevel(lvl)


def train_classifier(
    dm: ShapeFeatureDataModule,
    cfg: ClassifierTrainConfig,
    logger: Any = False,
    progress: bool | None = None,
) -> TrainingRun:
    """Train a classifier on ``dm``'s split with ``cfg`` (engine ``"lightning"`` or ``"plain"``, same numbers;
    ``optim.method="trainlm"`` always runs the plain loop)."""
    dm.setup("fit")
    progress = cfg.progress if progress is None else progress
    o = cfg.optim
    optim, rules = _gdx_settings(o)
    t0 = time.perf_counter()
    with _deterministic(cfg.num_threads):
        module = ClassifierModule(
            spec=_classifier_spec(cfg),
            optim={**optim, **rules},
            seed=cfg.seed,
            dtype=cfg.dtype,
            log_every=cfg.log_every,
        )
        module.classifier.fit_scaler(dm.train.features)
        if o.method not in ("traingdx", "trainlm"):
            raise ValueError(f"optim.method: expected 'traingdx' or 'trainlm', got {o.method!r}")
        if o.method == "trainlm" or cfg.engine == "plain":
            _fit_plain(module, dm, cfg, progress)
        elif cfg.engine == "lightning":
            _fit_lightning(module, dm, cfg, logger, progress)
        else:
            raise ValueError(f"engine: expected 'lightning' or 'plain', got {cfg.engine!r}")
        module.finalize()
    return TrainingRun(
        classifier=module.classifier,
        history=module.history,
        stop_reason=module.stop_reason or "epochs",
        epochs=len(module.history.perf) - 1,
        best_epoch=module.tracker.best_epoch,
        wall_time_s=time.perf_counter() - t0,
    )


def check_source(cfg: ClassifierTrainConfig) -> str:
    """``cfg.data.source``, which must be ``"protocol"`` or ``"pipeline"``."""
    source = cfg.data.source
    if source not in ("protocol", "pipeline"):
        raise ValueError(f"data.source: expected 'protocol' or 'pipeline', got {source!r}")
    return source


def _check_segment(cfg: ClassifierTrainConfig, segment: SegmentConfig | None) -> bool:
    """Whether ``cfg`` trains on the pipeline's masks, whose segmentation ``segment`` must then be given."""
    pipeline = check_source(cfg) == "pipeline"
    if pipeline and segment is None:
        raise ValueError(
            "segment: a model of data.source 'pipeline' records the segmentation its features were cut with; "
            "pass it (PipelineConfig().vision.segment)"
        )
    return pipeline


def fit(cfg: ClassifierTrainConfig, data: ShapeFeatures) -> tuple[ShapeFeatureDataModule, TrainingRun]:
    """Split ``data`` per ``cfg.data`` and train on it (metrics logged as CSV under ``out_dir/logs`` with Lightning)."""
    dm = ShapeFeatureDataModule(data, cfg.data.test_fraction, cfg.data.val_fraction, cfg.data.split_seed)
    dm.setup("fit")
    logger = CSVLogger(str(cfg.out_dir), name="logs", version="") if cfg.engine == "lightning" else False
    return dm, train_classifier(dm, cfg, logger=logger)


def save_classifier(
    run: TrainingRun, cfg: ClassifierTrainConfig, ev_test: Evaluation, segment: SegmentConfig | None, ship: bool
) -> tuple[Path, str | None]:
    """Write ``out_dir/classifier.pt`` (and, with ``ship``, the package default) with the run's provenance.

    The metadata records what the model's inputs depend on: the feature source, the digest of its code,
    the behavioural fingerprint and, for the ``"pipeline"`` source, the segmentation ``segment`` it was
    measured under. Returns the checkpoint's path and the shipped path (or None).
    """
    pipeline = _check_segment(cfg, segment)
    source = "pipeline" if pipeline else "mask"
    h = run.history
    best = run.best_epoch if run.best_epoch >= 0 else run.epochs
    metadata = {
        "seed": cfg.seed,
        "data_seed": cfg.data.seed,
        "split_seed": cfg.data.split_seed,
        "dtype": cfg.dtype,
        "epochs": run.epochs,
        "best_epoch": best,
        "stop_reason": run.stop_reason,
        "train_mse": float(h.perf[best]),
        "test_mse": float(h.tperf[best]) if h.tperf else math.nan,
        "test_accuracy": ev_test.accuracy,
        "config": _numerics_config(cfg),
        "features_source": source,
        "features_digest": source_digest(source),
        "features_fingerprint": feature_fingerprint(source, segment).tolist(),
    }
    if pipeline:
        metadata["features_segment"] = to_dict(segment)
    metadata["regenerate"] = "python train/train_classifier.py --ship"
    ckpt = run.classifier.save(Path(cfg.out_dir) / "classifier.pt", metadata=metadata)
    shipped = str(run.classifier.save(default_classifier_path(), metadata=metadata)) if ship else None
    return ckpt, shipped


def _fresh_scenes(
    cfg: ClassifierTrainConfig, robustness_data: ShapeFeatures | FreshScenes | Callable[[], FreshScenes | None] | None
) -> FreshScenes | None:
    if robustness_data is None or isinstance(robustness_data, FreshScenes):
        return robustness_data
    if isinstance(robustness_data, ShapeFeatures):
        seed = cfg.data.robustness_seed
        return FreshScenes(robustness_data, seed, f"Robustness: fresh scenes (seed {seed}):")
    return robustness_data()


def run_training(
    cfg: ClassifierTrainConfig,
    data: ShapeFeatures | Callable[[], ShapeFeatures],
    robustness_data: ShapeFeatures | FreshScenes | Callable[[], FreshScenes | None] | None = None,
    *,
    segment: SegmentConfig | None = None,
    ship: bool = False,
    echo: Any = print,
    plot: FigureWriter | None = None,
) -> dict[str, Any]:
    """The full run: training, evaluation, checkpoint, figures, report (returned and written as JSON).

    Args:
        cfg: the settings.
        data: the feature table to split and train on, or a function that makes it (timed as the
            report's ``data_wall_time_s``).
        robustness_data: fresh scenes to classify after training (a bare table is reported as those of
            ``cfg.data.robustness_seed``), or a function that makes them, called after training and timed
            with their classification as ``robustness_wall_time_s``; None: no robustness check.
        segment: the segmentation the features were cut with; required for ``data.source="pipeline"``
            (recorded in the checkpoint, see :func:`save_classifier`).
        ship: also write the model as the package default (``dkpos/recognition/data/default_classifier.pt``).
        echo: where the text report goes (None: nowhere).
        plot: draws the figures when ``cfg.figures`` (None: none are drawn).

    Returns:
        the report dict (also written to ``out_dir/report.json``).
    """
    _check_segment(cfg, segment)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    table = data() if callable(data) else data
    t_data = time.perf_counter() - t_start
    dm, run = fit(cfg, table)
    ev_test = evaluate(run.classifier, dm.test)
    ckpt, shipped = save_classifier(run, cfg, ev_test, segment, ship)
    figures = plot(run, dm, ev_test, cfg, out) if cfg.figures and plot is not None else {}
    t0 = time.perf_counter()
    fresh = _fresh_scenes(cfg, robustness_data)
    robustness = evaluate(run.classifier, fresh.data) if fresh is not None else None
    has_seg = fresh is not None and fresh.segmented is not None
    segmented = evaluate(run.classifier, fresh.segmented) if has_seg else None
    t_rob = time.perf_counter() - t0
    report = write_report(
        cfg,
        run,
        dm,
        {"test": ev_test, "train": evaluate(run.classifier, dm.train), "robustness": robustness, "seg": segmented},
        fresh,
        {"data": t_data, "total": time.perf_counter() - t_start - t_rob, "robustness": t_rob},
        {"checkpoint": ckpt.name, "shipped": shipped, "figures": figures},
    )
    if echo is not None:
        _echo_report(echo, report, run, ev_test, robustness, segmented, fresh, ckpt)
    return report


def write_report(
    cfg: ClassifierTrainConfig,
    run: TrainingRun,
    dm: ShapeFeatureDataModule,
    evals: dict[str, Evaluation | None],
    fresh: FreshScenes | None,
    times: dict[str, float],
    files: dict[str, Any],
) -> dict[str, Any]:
    """The run's report (``evals``: ``test``, ``train``, ``robustness``, ``seg``; ``times``: ``data``,
    ``total``, ``robustness`` in seconds; ``files``: ``checkpoint``, ``shipped``, ``figures``), written to
    ``out_dir/report.json`` and returned."""
    h = run.history
    best = run.best_epoch if run.best_epoch >= 0 else run.epochs
    rob, seg = evals["robustness"], evals["seg"]
    report = {
        "epochs": run.epochs,
        "stop_reason": run.stop_reason,
        "best_epoch": best,
        "final_train_mse": float(h.perf[-1]),
        "best_train_mse": float(h.perf[best]),
        "test_mse_at_best": float(h.tperf[best]),
        "train_wall_time_s": run.wall_time_s,
        "data_wall_time_s": times["data"],
        "wall_time_s": times["total"],
        "num_train": int(dm.train.labels.numel()),
        "num_test": int(dm.test.labels.numel()),
        "num_dropped_invalid": dm.num_dropped,
        "test": evals["test"].to_dict(),
        "train": evals["train"].to_dict(),
        "data_source": cfg.data.source,
        "robustness": None if rob is None else {**rob.to_dict(), "seed": fresh.seed},
        "robustness_segmented": None if seg is None else {**seg.to_dict(), "seed": fresh.seed},
        "robustness_wall_time_s": times["robustness"],
        "paper": {**PAPER_RESULT, "correct": {k: list(v) for k, v in PAPER_RESULT["correct"].items()}},
        "checkpoint": files["checkpoint"],  # beside report.json
        "shipped": files["shipped"],
        "figures": files["figures"],
    }
    (Path(cfg.out_dir) / "report.json").write_text(json.dumps(report, indent=2))
    return report


def _echo_report(
    echo: Any,
    report: dict[str, Any],
    run: TrainingRun,
    ev_test: Evaluation,
    robustness: Evaluation | None,
    segmented: Evaluation | None,
    fresh: FreshScenes | None,
    ckpt: Path,
) -> None:
    names = run.classifier.class_names
    echo(format_evaluation(ev_test, names, f"Held-out test set ({report['num_test']} samples):"))
    echo(
        f"epochs {run.epochs} (stop: {run.stop_reason}, best epoch {report['best_epoch']}), "
        f"train MSE {report['best_train_mse']:.3g}, "
        f"test MSE {report['test_mse_at_best']:.3g}, training {run.wall_time_s:.1f} s, "
        f"features {report['data_wall_time_s']:.1f} s, total {report['wall_time_s']:.1f} s"
    )
    p = PAPER_RESULT
    echo(
        f"paper: epochs {p['epochs']}, {p['wall_time_s']:.0f} s, train MSE {p['train_mse']:.3g}, "
        f"test MSE {p['test_mse']:.3g}, cylinder 59/60, box 20/20, sphere 20/20 (99%)"
    )
    if robustness is not None:
        echo(format_evaluation(robustness, names, fresh.title))
    if segmented is not None:
        title = f"Robustness: fresh scenes (seed {fresh.seed}), masks segmented from RGB:"
        echo(format_evaluation(segmented, names, title))
    shipped = report["shipped"]
    echo(f"checkpoint: {ckpt}" + (f"; shipped: {shipped}" if shipped else ""))
