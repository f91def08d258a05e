"""Training of the RGB-D recognizer (``dkpos train-classifier --rgbd``), on feature tables its caller supplies.

1. Split the training views' features per class (``rgbd.test_fraction`` held out).
2. Fit the min-max scaler on the training part; train the net (``rgbd.sizes``, one-hot coding) with
   Adam (full batch, MSE on the codes, cosine-annealed learning rate: :func:`train_adam`) or with the
   paper's traingdx (``optim.*``).
3. Evaluate on the held-out views and on fresh objects from another seed; write the checkpoint (its
   metadata: ``feature_set "rgbd"``, the RGB-D fingerprint, the provenance) and a JSON report; with
   ``ship``, the package's ``rgbd_classifier.pt``.

Deterministic for a given config (seeded initialisation, full-batch steps, one thread, deterministic
algorithms), so the shipped model is regenerated bit for bit.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from dkpos._checks import check_finite, check_floating, check_int, check_number, check_shape
from dkpos.config import to_dict
from dkpos.recognition.classifier import Classifier
from dkpos.recognition.config import ClassifierTrainConfig
from dkpos.recognition.datamodule import ShapeFeatureDataModule, ShapeFeatures
from dkpos.recognition.evaluation import Evaluation, evaluate, format_evaluation
from dkpos.recognition.fingerprint import feature_fingerprint, source_digest
from dkpos.recognition.rgbd import rgbd_classifier_path
from dkpos.recognition.traingdx import StopRules, train_gdx

__all__ = ["train_adam", "fit_rgbd", "run_rgbd_training", "rgbd_seed_study"]


@contextlib.contextmanager
def _deterministic(num_threads: int):
    """A fixed thread count and deterministic algorithms for the block (restored after it)."""
    prev_threads, prev_det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.set_num_threads(max(1, int(num_threads)))
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(prev_det, warn_only=prev_warn)
        torch.set_num_threads(prev_threads)


def train_adam(
    net: nn.Module, x: Tensor, target: Tensor, epochs: int = 3000, lr: float = 0.01, lr_final: float = 2e-4
) -> list[float]:
    """Full-batch Adam on the MSE between ``net(x)`` and ``target``, the learning rate cosine-annealed.

    Args:
        net: maps ``x (N,R)`` to outputs ``(N,S)`` (trained in place).
        x, target: ``(N,R)`` inputs and ``(N,S)`` targets, finite floats.
        epochs: full-batch steps (int >= 1).
        lr, lr_final: the learning rate at the first and at the last step (``0 < lr_final <= lr``).

    Returns:
        the training MSE before each step and after the last (``epochs + 1`` values).
    """
    check_shape("x", x, ("N", None), expected="(N,R)")
    check_shape("target", target, (x.shape[0], None), expected=f"({x.shape[0]},S)")
    for name, t in (("x", x), ("target", target)):
        check_floating(name, t)
        check_finite(name, t)
    epochs = check_int("epochs", epochs, low=1)
    lr = check_number("lr", lr, low=0.0, low_open=True)
    lr_final = check_number("lr_final", lr_final, low=0.0, high=lr, low_open=True)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs, eta_min=lr_final)
    history = []
    for _ in range(epochs):
        opt.zero_grad()
        loss = (net(x) - target).square().mean()
        loss.backward()
        history.append(float(loss.detach()))
        opt.step()
        sched.step()
    with torch.no_grad():
        history.append(float((net(x) - target).square().mean()))
    return history


def _build(cfg: ClassifierTrainConfig) -> Classifier:
    r = cfg.rgbd
    dtype = torch.float64 if cfg.dtype == "float64" else torch.float32
    return Classifier(
        sizes=r.sizes,
        transfer=r.transfer,
        coding="onehot",
        generator=torch.Generator().manual_seed(int(cfg.seed)),
        dtype=dtype,
        feature_set="rgbd",
    )


def fit_rgbd(cfg: ClassifierTrainConfig, data: ShapeFeatures) -> tuple[ShapeFeatureDataModule, Classifier, dict]:
    """Split ``data`` (``rgbd.test_fraction`` held out, ``data.split_seed``) and train the RGB-D net on it.

    Returns the split, the trained classifier and ``{"history": [...], "wall_time_s", "epochs",
    "stop_reason"}``.
    """
    r = cfg.rgbd
    dm = ShapeFeatureDataModule(data, r.test_fraction, 0.0, cfg.data.split_seed)
    dm.setup("fit")
    t0 = time.perf_counter()
    with _deterministic(cfg.num_threads):
        clf = _build(cfg)
        clf.fit_scaler(dm.train.features)
        dtype = clf.net.layers[0].weight.dtype
        xs = clf.scaler(dm.train.features.to(dtype))
        t = clf.coding.encode(dm.train.labels, dtype=dtype)
        if r.method == "adam":
            history = train_adam(clf.net, xs, t, r.epochs, r.lr, r.lr_final)
            stop, epochs = "epochs", r.epochs
        elif r.method == "traingdx":
            o = cfg.optim
            res = train_gdx(
                clf.net, xs, t, lr=o.lr, lr_inc=o.lr_inc, lr_dec=o.lr_dec, momentum=o.momentum,
                max_perf_inc=o.max_perf_inc, rules=StopRules(goal=o.goal, epochs=o.epochs, min_grad=o.min_grad),
            )  # fmt: skip
            history, stop, epochs = list(res.history.perf), res.stop_reason, len(res.history.perf) - 1
        else:
            raise ValueError(f"rgbd.method: expected 'adam' or 'traingdx', got {r.method!r}")
        clf.trained.fill_(True)
    info = {"history": history, "wall_time_s": time.perf_counter() - t0, "epochs": epochs, "stop_reason": stop}
    return dm, clf, info


def _numerics(cfg: ClassifierTrainConfig) -> dict[str, Any]:
    d = to_dict(cfg)
    return {"seed": d["seed"], "dtype": d["dtype"], "rgbd": d["rgbd"], "split_seed": d["data"]["split_seed"],
            "optim": d["optim"] if cfg.rgbd.method == "traingdx" else None}  # fmt: skip


def _save(clf: Classifier, cfg: ClassifierTrainConfig, ev: dict[str, Evaluation | None], info: dict, ship: bool):
    fresh = ev["fresh"]
    metadata = {
        "seed": cfg.seed,
        "method": cfg.rgbd.method,
        "epochs": info["epochs"],
        "stop_reason": info["stop_reason"],
        "train_mse": float(info["history"][-1]),
        "test_accuracy": ev["test"].accuracy,
        "fresh_accuracy": None if fresh is None else fresh.accuracy,
        "config": _numerics(cfg),
        "features_source": "rgbd",
        "features_digest": source_digest("rgbd"),
        "features_fingerprint": feature_fingerprint("rgbd").tolist(),
        "regenerate": "python train/train_classifier.py --rgbd --ship",
    }
    ckpt = clf.save(Path(cfg.out_dir) / "rgbd_classifier.pt", metadata=metadata)
    shipped = str(clf.save(rgbd_classifier_path(), metadata=metadata)) if ship else None
    return ckpt, shipped


def run_rgbd_training(
    cfg: ClassifierTrainConfig,
    data: ShapeFeatures,
    fresh: ShapeFeatures | None = None,
    ship: bool = False,
    echo: Any = print,
) -> dict[str, Any]:
    """One run: train, evaluate (held out and fresh), write ``out_dir/rgbd_classifier.pt`` and ``report.json``.

    Args:
        cfg: the settings (``rgbd.*`` and the top-level seed, dtype, threads, split seed, out_dir).
        data: the training views' features (``feature_set "rgbd"``, labels per view).
        fresh: fresh objects' features (another seed), or None.
        ship: also write the package's ``rgbd_classifier.pt``.
        echo: where the text report goes (None: nowhere).

    Returns:
        the report dict.
    """
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dm, clf, info = fit_rgbd(cfg, data)
    ev = {
        "test": evaluate(clf, dm.test),
        "train": evaluate(clf, dm.train),
        "fresh": evaluate(clf, fresh) if fresh is not None else None,
    }
    ckpt, shipped = _save(clf, cfg, ev, info, ship)
    report = {
        "feature_set": "rgbd",
        "method": cfg.rgbd.method,
        "epochs": info["epochs"],
        "stop_reason": info["stop_reason"],
        "final_train_mse": float(info["history"][-1]),
        "train_wall_time_s": info["wall_time_s"],
        "num_train": int(dm.train.labels.numel()),
        "num_test": int(dm.test.labels.numel()),
        "num_dropped_invalid": dm.num_dropped,
        "test": ev["test"].to_dict(),
        "train": ev["train"].to_dict(),
        "fresh": None if ev["fresh"] is None else {**ev["fresh"].to_dict(), "seed": cfg.rgbd.fresh_seed},
        "checkpoint": ckpt.name,
        "shipped": shipped,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    if echo is not None:
        names = clf.class_names
        echo(format_evaluation(ev["test"], names, f"Held-out RGB-D views ({report['num_test']} views):"))
        if ev["fresh"] is not None:
            title = f"Fresh objects (seed {cfg.rgbd.fresh_seed}, {int(fresh.labels.numel())} views):"
            echo(format_evaluation(ev["fresh"], names, title))
        echo(
            f"{cfg.rgbd.method}: {info['epochs']} epochs ({info['stop_reason']}), train MSE "
            f"{report['final_train_mse']:.3g}, {info['wall_time_s']:.1f} s; checkpoint: {ckpt}"
            + (f"; shipped: {shipped}" if shipped else "")
        )
    return report


def rgbd_seed_study(
    cfg: ClassifierTrainConfig,
    seeds: list[int],
    data: ShapeFeatures,
    fresh: ShapeFeatures | None = None,
    echo: Any = print,
) -> dict[str, Any]:
    """The RGB-D net trained from each initial-weight seed on the same data and split: held-out and fresh
    recognition per seed and their mean, minimum and maximum (``out_dir/seed_study.json``)."""
    if not seeds:
        raise ValueError("seeds: expected at least one seed")
    rows = []
    for seed in seeds:
        dm, clf, info = fit_rgbd(replace(cfg, seed=int(seed)), data)
        ev = evaluate(clf, dm.test)
        row = {
            "seed": int(seed),
            "epochs": info["epochs"],
            "final_train_mse": float(info["history"][-1]),
            "train_wall_time_s": info["wall_time_s"],
            "test_accuracy": ev.accuracy,
            "test_correct": {k: list(v) for k, v in ev.correct.items()},
            "fresh_accuracy": evaluate(clf, fresh).accuracy if fresh is not None else None,
        }
        rows.append(row)
        if echo is not None:
            fr = "" if row["fresh_accuracy"] is None else f", fresh {100 * row['fresh_accuracy']:.2f}%"
            echo(
                f"seed {seed}: held out {100 * ev.accuracy:.2f}%{fr} "
                f"({cfg.rgbd.method}, {info['epochs']} epochs, MSE {row['final_train_mse']:.3g}, "
                f"{info['wall_time_s']:.1f} s)"
            )
    test = torch.tensor([r["test_accuracy"] for r in rows], dtype=torch.float64)
    summary = {
        "seeds": [r["seed"] for r in rows],
        "method": cfg.rgbd.method,
        "test_mean": float(test.mean()),
        "test_min": float(test.min()),
        "test_max": float(test.max()),
    }
    if fresh is not None:
        fr = torch.tensor([r["fresh_accuracy"] for r in rows], dtype=torch.float64)
        summary.update(fresh_mean=float(fr.mean()), fresh_min=float(fr.min()), fresh_max=float(fr.max()))
    result = {"rows": rows, "summary": summary}
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "seed_study.json").write_text(json.dumps(result, indent=2))
    if echo is not None:
        line = f"held out: mean {100 * summary['test_mean']:.2f}% (min {100 * summary['test_min']:.2f}%)"
        if fresh is not None:
            line += f"; fresh: mean {100 * summary['fresh_mean']:.2f}% (min {100 * summary['fresh_min']:.2f}%)"
        echo(line)
    return result
