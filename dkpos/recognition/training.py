"""The classifier's training run (what ``train/train_classifier.py`` and ``dkpos train-classifier`` do).

1. Render the simulator's paper-protocol sample set and extract the 7 shape
   features (cached), split it 900/100 per class.
2. Fit the min-max scaler on the training features; train the 7-20-3-3 net
   with traingdx (Lightning, or the bare loop: the same numbers).
3. Print the confusion matrix and the recognition rate per class on the
   held-out test set; write Figures 10 and 11, the checkpoint and a JSON
   report; optionally ship the model as the package default.
4. Robustness: classify all samples of fresh scenes from another seed.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from dkpos._checks import check_shape
from dkpos.config import to_dict
from dkpos.recognition.classifier import Classifier, default_classifier_path
from dkpos.recognition.config import ClassifierTrainConfig
from dkpos.recognition.datamodule import (
    ShapeFeatureDataModule,
    ShapeFeatures,
    concat_features,
    pipeline_view_features,
    simulated_shape_features,
    source_digest,
)
from dkpos.recognition.fingerprint import feature_fingerprint
from dkpos.recognition.traingdx import GDXHistory, StopRules, train_gdx

__all__ = [
    "confusion_matrix",
    "Evaluation",
    "evaluate",
    "TrainingRun",
    "train_classifier",
    "run_training",
    "seed_study",
    "parse_seeds",
    "format_evaluation",
    "PAPER_RESULT",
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


def confusion_matrix(actual: Tensor, predicted: Tensor, num_classes: int) -> Tensor:
    """``(K,K)`` int64 counts, row = actual class, column = predicted class.

    Predictions outside ``[0,K)`` (e.g. -1 for invalid samples) are not
    counted in any column.
    """
    check_shape("actual", actual, ("N",), expected="(N,)")
    check_shape("predicted", predicted, (actual.shape[0],), expected=f"({actual.shape[0]},)")
    ok = (predicted >= 0) & (predicted < num_classes) & (actual >= 0) & (actual < num_classes)
    flat = actual[ok].long() * num_classes + predicted[ok].long()
    return torch.bincount(flat, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


@dataclass
class Evaluation:
    """Recognition on a labelled set: ``confusion (K,K)``, per-class correct/total, overall rate,
    how many samples were flagged not recognised, and the per-sample values for Figure 11."""

    confusion: Tensor
    correct: dict[str, tuple[int, int]]
    accuracy: float
    not_recognised: int
    predicted_value: Tensor
    actual_value: Tensor
    label: Tensor
    actual: Tensor

    def to_dict(self) -> dict[str, Any]:
        return {
            "confusion": self.confusion.tolist(),
            "correct": {k: list(v) for k, v in self.correct.items()},
            "accuracy": self.accuracy,
            "not_recognised": self.not_recognised,
        }


@torch.no_grad()
def evaluate(classifier: Classifier, data: ShapeFeatures) -> Evaluation:
    """Classify ``data`` (invalid rows count as wrong) and tabulate the result."""
    K = classifier.coding.num_classes
    valid = data.valid & torch.isfinite(data.features).all(dim=1)
    d = classifier.classify(data.features, valid)
    cm = confusion_matrix(data.labels, d.label, K)
    correct = {}
    for k, name in enumerate(classifier.class_names):
        total = int((data.labels == k).sum())
        correct[name] = (int(cm[k, k]), total)
    n = int(data.labels.numel())
    acc = float(cm.diagonal().sum()) / n if n else math.nan
    safe = torch.where(valid[:, None], data.features, torch.zeros_like(data.features))
    value = classifier.class_value(safe).to(torch.float64)
    value = torch.where(valid, value, torch.full_like(value, math.nan))
    actual_value = classifier.coding.class_values.to(torch.float64)[data.labels]
    return Evaluation(cm, correct, acc, int((~d.recognised).sum()), value, actual_value, d.label, data.labels)


def format_evaluation(ev: Evaluation, class_names: tuple[str, ...], title: str) -> str:
    """The confusion matrix and per-class recognition rates as a text table."""
    w = max(9, *(len(n) for n in class_names)) + 1
    lines = [title, "actual \\ predicted".ljust(w + 10) + "".join(n.rjust(w) for n in class_names)]
    for k, name in enumerate(class_names):
        lines.append(name.ljust(w + 10) + "".join(str(int(v)).rjust(w) for v in ev.confusion[k]))
    for name in class_names:
        c, t = ev.correct[name]
        rate = 100.0 * c / t if t else math.nan
        lines.append(f"  {name}: {c}/{t} recognised correctly ({rate:.1f}%)")
    lines.append(f"  recognition rate: {100 * ev.accuracy:.1f}%   (flagged not recognised: {ev.not_recognised})")
    return "\n".join(lines)


@dataclass
class TrainingRun:
    """What :func:`train_classifier` returns."""

    classifier: Classifier
    history: GDXHistory
    stop_reason: str
    epochs: int
    best_epoch: int
    wall_time_s: float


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


def _protocol(cfg: ClassifierTrainConfig) -> dict[str, Any]:
    """``ShapeSampleDataset`` arguments for a non-default protocol (fewer kinds or views)."""
    d = cfg.data
    if d.kinds_per_class is None and d.views is None:
        return {}
    from dataclasses import replace

    from dkpos.sim.datasets import ShapeSampleConfig

    base = ShapeSampleConfig()
    kw: dict[str, Any] = {}
    if d.kinds_per_class is not None:
        if len(d.kinds_per_class) != 3:
            raise ValueError(f"data.kinds_per_class: expected 3 counts, got {d.kinds_per_class!r}")
        kw["kinds_per_class"] = tuple(int(c) for c in d.kinds_per_class)
    if d.views is not None:
        kw["views"] = int(d.views)
    return {"config": replace(base, **kw)}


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


def train_classifier(
    dm: ShapeFeatureDataModule,
    cfg: ClassifierTrainConfig,
    logger: Any = False,
    progress: bool | None = None,
) -> TrainingRun:
    """Train a classifier on ``dm``'s split with ``cfg`` (engine ``"lightning"`` or ``"plain"``, same numbers)."""
    from dkpos.recognition.lightning import ClassifierModule, EpochProgressBar

    dm.setup("fit")
    progress = cfg.progress if progress is None else progress
    o = cfg.optim
    optim = {k: getattr(o, k) for k in ("lr", "lr_inc", "lr_dec", "momentum", "max_perf_inc")}
    rules = {k: getattr(o, k) for k in ("goal", "epochs", "min_grad", "max_fail")}
    t0 = time.perf_counter()
    with _deterministic(cfg.num_threads):
        module = ClassifierModule(
            spec=_classifier_spec(cfg),
            optim={**optim, **rules},
            seed=cfg.seed,
            dtype=cfg.dtype,
            log_every=cfg.log_every,
        )
        clf = module.classifier
        clf.fit_scaler(dm.train.features)
        if o.method not in ("traingdx", "trainlm"):
            raise ValueError(f"optim.method: expected 'traingdx' or 'trainlm', got {o.method!r}")
        if o.method == "trainlm" or cfg.engine == "plain":
            dtype = clf.net.layers[0].weight.dtype

            def prep(part: ShapeFeatures | None):
                if part is None or part.labels.numel() == 0:
                    return None
                return clf.scaler(part.features.to(dtype)), clf.coding.encode(part.labels, dtype=dtype)

            bar = None
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=o.epochs + 1, desc=o.method, unit="epoch", dynamic_ncols=True)

            def cb(epoch: int, hist: GDXHistory) -> None:
                if bar is not None:
                    bar.update(1)
                    if epoch % 25 == 0:
                        bar.set_postfix(mse=f"{hist.perf[-1]:.3g}", lr=f"{hist.lr[-1]:.3g}", refresh=False)

            xs, t = prep(dm.train)
            if o.method == "trainlm":  # Levenberg-Marquardt: the plain loop whatever the engine
                from dkpos.recognition.trainlm import LMRules, train_lm

                lm = LMRules(
                    mu=o.lm_mu,
                    mu_dec=o.lm_mu_dec,
                    mu_inc=o.lm_mu_inc,
                    mu_max=o.lm_mu_max,
                    goal=o.goal,
                    epochs=o.lm_epochs,
                    min_grad=o.lm_min_grad,
                )
                if bar is not None:
                    bar.reset(total=o.lm_epochs + 1)
                res = train_lm(clf.net, xs, t, rules=lm, test=prep(dm.test), callback=cb)
            else:
                res = train_gdx(
                    clf.net, xs, t, **optim, rules=StopRules(**rules), val=prep(dm.val), test=prep(dm.test), callback=cb
                )
            if bar is not None:
                bar.close()
            module.history = res.history
            module.stop_reason = res.stop_reason
            module.tracker.best_epoch = res.best_epoch
            module.tracker.best_perf = res.history.perf[res.best_epoch] if res.best_epoch >= 0 else math.nan
            module.finalize()
        elif cfg.engine == "lightning":
            import lightning as L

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
            module.finalize()
        else:
            raise ValueError(f"engine: expected 'lightning' or 'plain', got {cfg.engine!r}")
    wall = time.perf_counter() - t0
    return TrainingRun(
        classifier=clf,
        history=module.history,
        stop_reason=module.stop_reason or "epochs",
        epochs=len(module.history.perf) - 1,
        best_epoch=module.tracker.best_epoch,
        wall_time_s=wall,
    )


def run_training(
    cfg: ClassifierTrainConfig,
    ship: bool = False,
    data: ShapeFeatures | None = None,
    robustness_data: ShapeFeatures | None = None,
    echo: Any = print,
) -> dict[str, Any]:
    """The full run: data, training, evaluation, figures, checkpoint, report (returned and written as JSON).

    Args:
        cfg: the settings.
        ship: also write the model as the package default
            (``dkpos/recognition/data/default_classifier.pt``).
        data: a feature table to use instead of the simulator's (tests).
        robustness_data: fresh-scene features instead of rendering
            ``cfg.data.robustness_seed`` (tests).
        echo: where the text report goes.

    Returns:
        the report dict (also written to ``out_dir/report.json``).
    """
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    t0 = time.perf_counter()
    source = cfg.data.source
    if source not in ("protocol", "pipeline"):
        raise ValueError(f"data.source: expected 'protocol' or 'pipeline', got {source!r}")
    if data is None and source == "pipeline":
        data = concat_features(
            [
                pipeline_view_features(
                    cfg.data.pipeline_scenes,
                    s,
                    cfg.data.cache_dir,
                    use_cache=cfg.data.use_cache,
                    progress=cfg.progress,
                )
                for s in cfg.data.pipeline_seeds
            ]
        )
    elif data is None:
        data = simulated_shape_features(
            cfg.data.seed, cfg.data.cache_dir, use_cache=cfg.data.use_cache, progress=cfg.progress, **_protocol(cfg)
        )
    t_data = time.perf_counter() - t0
    dm = ShapeFeatureDataModule(data, cfg.data.test_fraction, cfg.data.val_fraction, cfg.data.split_seed)
    dm.setup("fit")
    logger: Any = False
    try:
        from lightning.pytorch.loggers import CSVLogger

        logger = CSVLogger(str(out), name="logs", version="") if cfg.engine == "lightning" else False
    except ImportError:  # pragma: no cover - lightning is a dependency
        logger = False
    run = train_classifier(dm, cfg, logger=logger)
    clf = run.classifier
    names = clf.class_names
    ev_test = evaluate(clf, dm.test)
    ev_train = evaluate(clf, dm.train)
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
        "features_source": "pipeline" if source == "pipeline" else "mask",
        "features_digest": source_digest("pipeline" if source == "pipeline" else "mask"),
        "features_fingerprint": feature_fingerprint("pipeline" if source == "pipeline" else "mask").tolist(),
        "regenerate": "python train/train_classifier.py --ship",
    }
    ckpt = clf.save(out / "classifier.pt", metadata=metadata)
    shipped = None
    if ship:
        shipped = str(clf.save(default_classifier_path(), metadata=metadata))
    figures = {}
    if cfg.figures:
        from dkpos.viz.recognition import plot_test_predictions, plot_training_mse

        goal = cfg.optim.goal
        plot_training_mse(
            h.perf, h.tperf, goal, h.vperf if dm.val.labels.numel() else None, best, out / "fig10_mse.png"
        )
        # Figure 11 groups the test samples by class, as the paper's plot does
        order = torch.argsort(dm.test.labels, stable=True)
        plot_test_predictions(
            ev_test.predicted_value[order],
            ev_test.actual_value[order],
            clf.coding.class_values.tolist(),
            names,
            out / "fig11_test_predictions.png",
        )
        figures = {"fig10": str(out / "fig10_mse.png"), "fig11": str(out / "fig11_test_predictions.png")}
    robustness = robustness_seg = None
    t_rob = 0.0
    t0 = time.perf_counter()
    robustness_title = f"Robustness: fresh scenes (seed {cfg.data.robustness_seed}):"
    robustness_seed = cfg.data.robustness_seed
    if robustness_data is None and source == "pipeline" and cfg.data.pipeline_eval_seed is not None:
        robustness_seed = cfg.data.pipeline_eval_seed
        robustness_data = pipeline_view_features(
            cfg.data.pipeline_eval_scenes,
            robustness_seed,
            cfg.data.cache_dir,
            use_cache=cfg.data.use_cache,
            progress=cfg.progress,
            style="evaluate",
        )
        robustness_title = (
            f"Held-out pipeline views: the {cfg.data.pipeline_eval_scenes} scenes of `dkpos evaluate` "
            f"seed {robustness_seed}, masks from the pipeline's segmentation:"
        )
    elif robustness_data is None and source == "protocol" and cfg.data.robustness_seed is not None:
        robustness_data = simulated_shape_features(
            cfg.data.robustness_seed,
            cfg.data.cache_dir,
            use_cache=cfg.data.use_cache,
            progress=cfg.progress,
            **_protocol(cfg),
        )
        if cfg.data.robustness_segmented:
            robustness_seg = evaluate(
                clf,
                simulated_shape_features(
                    cfg.data.robustness_seed,
                    cfg.data.cache_dir,
                    use_cache=cfg.data.use_cache,
                    progress=cfg.progress,
                    source="segmented",
                    **_protocol(cfg),
                ),
            )
    if robustness_data is not None:
        robustness = evaluate(clf, robustness_data)
    t_rob = time.perf_counter() - t0
    wall_total = time.perf_counter() - t_start - t_rob
    report = {
        "epochs": run.epochs,
        "stop_reason": run.stop_reason,
        "best_epoch": best,
        "final_train_mse": float(h.perf[-1]),
        "best_train_mse": float(h.perf[best]),
        "test_mse_at_best": float(h.tperf[best]),
        "train_wall_time_s": run.wall_time_s,
        "data_wall_time_s": t_data,
        "wall_time_s": wall_total,
        "num_train": int(dm.train.labels.numel()),
        "num_test": int(dm.test.labels.numel()),
        "num_dropped_invalid": dm.num_dropped,
        "test": ev_test.to_dict(),
        "train": ev_train.to_dict(),
        "data_source": source,
        "robustness": None if robustness is None else {**robustness.to_dict(), "seed": robustness_seed},
        "robustness_segmented": None
        if robustness_seg is None
        else {**robustness_seg.to_dict(), "seed": cfg.data.robustness_seed},
        "robustness_wall_time_s": t_rob,
        "paper": {**PAPER_RESULT, "correct": {k: list(v) for k, v in PAPER_RESULT["correct"].items()}},
        "checkpoint": ckpt.name,  # beside report.json
        "shipped": shipped,
        "figures": figures,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    if echo is not None:
        echo(format_evaluation(ev_test, names, f"Held-out test set ({report['num_test']} samples):"))
        echo(
            f"epochs {run.epochs} (stop: {run.stop_reason}, best epoch {best}), "
            f"train MSE {report['best_train_mse']:.3g}, "
            f"test MSE {report['test_mse_at_best']:.3g}, training {run.wall_time_s:.1f} s, "
            f"features {t_data:.1f} s, total {wall_total:.1f} s"
        )
        p = PAPER_RESULT
        echo(
            f"paper: epochs {p['epochs']}, {p['wall_time_s']:.0f} s, train MSE {p['train_mse']:.3g}, "
            f"test MSE {p['test_mse']:.3g}, cylinder 59/60, box 20/20, sphere 20/20 (99%)"
        )
        if robustness is not None:
            echo(format_evaluation(robustness, names, robustness_title))
        if robustness_seg is not None:
            title = f"Robustness: fresh scenes (seed {cfg.data.robustness_seed}), masks segmented from RGB:"
            echo(format_evaluation(robustness_seg, names, title))
        echo(f"checkpoint: {ckpt}" + (f"; shipped: {shipped}" if shipped else ""))
    return report


def parse_seeds(text: str) -> list[int]:
    """Non-negative seeds from ``"0,1,2"``, ``"0-4"`` or a mix (``"0-2,7"``), in the order given, without repeats."""
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a, b = (int(lo), int(hi)) if sep else (int(part), int(part))
        except ValueError:
            raise ValueError(f"seeds: expected non-negative ints or ranges like '0-4', got {part!r}") from None
        if a < 0 or b < a:
            raise ValueError(f"seeds: expected non-negative ints or ranges like '0-4', got {part!r}")
        out.extend(x for x in range(a, b + 1) if x not in out)
    if not out:
        raise ValueError(f"seeds: expected at least one seed, got {text!r}")
    return out


def seed_study(
    cfg: ClassifierTrainConfig,
    seeds: list[int],
    data: ShapeFeatures | None = None,
    fresh: ShapeFeatures | None = None,
    echo: Any = print,
) -> dict[str, Any]:
    """Train ``cfg`` from several initial-weight seeds on the same data and split: is a result a lucky seed?

    Each seed is one :func:`train_classifier` run (the plain loop: the same numbers as Lightning) of
    ``cfg`` with ``seed`` replaced; the data, the split and every other setting stay fixed. Printed
    and returned per seed: epochs, stop reason, final training MSE, training wall time, held-out
    and training recognition (overall and per class) and, when there are fresh scenes (``fresh``,
    else ``cfg.data.robustness_seed`` for the protocol source or the evaluation scenes for the
    pipeline source), their recognition rate; then the mean, minimum and maximum of the rates.

    Args:
        cfg: the settings (its ``seed`` is ignored).
        seeds: the initial-weight seeds (see :func:`parse_seeds`).
        data: a feature table instead of the simulator's (tests).
        fresh: fresh-scene features instead of rendering them (tests).
        echo: where the table goes (None: nowhere).

    Returns:
        ``{"rows": [...], "summary": {...}}`` (also written to ``out_dir/seed_study.json``).
    """
    from dataclasses import replace

    if not seeds:
        raise ValueError("seeds: expected at least one seed")
    src = cfg.data.source
    if src not in ("protocol", "pipeline"):
        raise ValueError(f"data.source: expected 'protocol' or 'pipeline', got {src!r}")
    d = cfg.data
    if data is None and src == "pipeline":
        data = concat_features(
            [pipeline_view_features(d.pipeline_scenes, s, d.cache_dir, use_cache=d.use_cache) for s in d.pipeline_seeds]
        )
    elif data is None:
        data = simulated_shape_features(d.seed, d.cache_dir, use_cache=d.use_cache, **_protocol(cfg))
    if fresh is None and src == "pipeline" and d.pipeline_eval_seed is not None:
        fresh = pipeline_view_features(
            d.pipeline_eval_scenes, d.pipeline_eval_seed, d.cache_dir, use_cache=d.use_cache, style="evaluate"
        )
    elif fresh is None and src == "protocol" and d.robustness_seed is not None:
        fresh = simulated_shape_features(d.robustness_seed, d.cache_dir, use_cache=d.use_cache, **_protocol(cfg))
    rows = []
    for seed in seeds:
        c = replace(cfg, seed=int(seed), engine="plain", progress=False, figures=False)
        dm = ShapeFeatureDataModule(data, d.test_fraction, d.val_fraction, d.split_seed)
        run = train_classifier(dm, c, progress=False)
        ev, ev_train = evaluate(run.classifier, dm.test), evaluate(run.classifier, dm.train)
        row = {
            "seed": int(seed),
            "epochs": run.epochs,
            "stop_reason": run.stop_reason,
            "final_train_mse": float(run.history.perf[-1]),
            "train_wall_time_s": run.wall_time_s,
            "test_accuracy": ev.accuracy,
            "test_correct": {k: list(v) for k, v in ev.correct.items()},
            "train_accuracy": ev_train.accuracy,
            "train_correct": {k: list(v) for k, v in ev_train.correct.items()},
            "fresh_accuracy": evaluate(run.classifier, fresh).accuracy if fresh is not None else None,
        }
        rows.append(row)
    test = torch.tensor([r["test_accuracy"] for r in rows], dtype=torch.float64)
    summary = {
        "seeds": [r["seed"] for r in rows],
        "method": cfg.optim.method,
        "coding": cfg.net.coding,
        "test_mean": float(test.mean()),
        "test_min": float(test.min()),
        "test_max": float(test.max()),
        "seeds_reaching_99": int((test >= 0.99 - 1e-12).sum()),
        "train_mean": float(torch.tensor([r["train_accuracy"] for r in rows], dtype=torch.float64).mean()),
    }
    if fresh is not None:
        fr = torch.tensor([r["fresh_accuracy"] for r in rows], dtype=torch.float64)
        summary.update(fresh_mean=float(fr.mean()), fresh_min=float(fr.min()), fresh_max=float(fr.max()))
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = {"rows": rows, "summary": summary}
    (out / "seed_study.json").write_text(json.dumps(result, indent=2))
    if echo is not None:
        names = list(rows[0]["test_correct"])
        head = f"{'seed':>5} {'epochs':>6} {'stop':>8} {'train MSE':>10} {'time s':>7} {'test':>6} "
        head += " ".join(f"{n[:8]:>8}" for n in names) + f" {'train':>6} {'fresh':>6}"
        echo(f"Seed study ({cfg.optim.method}, {cfg.net.coding} coding, {len(rows)} seeds; data and split fixed):")
        echo(head)
        for r in rows:
            per = " ".join(f"{f'{a}/{b}':>8}" for a, b in r["test_correct"].values())
            fr = "" if r["fresh_accuracy"] is None else f"{100 * r['fresh_accuracy']:5.1f}%"
            echo(
                f"{r['seed']:>5} {r['epochs']:>6} {r['stop_reason'][:8]:>8} {r['final_train_mse']:>10.3g} "
                f"{r['train_wall_time_s']:>7.1f} {100 * r['test_accuracy']:5.1f}% {per} "
                f"{100 * r['train_accuracy']:5.1f}% {fr:>6}"
            )
        line = (
            f"test: mean {100 * summary['test_mean']:.1f}%, min {100 * summary['test_min']:.1f}%, "
            f"max {100 * summary['test_max']:.1f}%, {summary['seeds_reaching_99']}/{len(rows)} seeds >= 99%; "
            f"train: mean {100 * summary['train_mean']:.1f}%"
        )
        if fresh is not None:
            line += f"; fresh scenes: mean {100 * summary['fresh_mean']:.1f}%"
        echo(line)
    return result
