"""Seed studies: the same training run from several initial-weight seeds (``dkpos train-classifier --seeds``)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from dkpos.recognition.config import ClassifierTrainConfig
from dkpos.recognition.datamodule import ShapeFeatureDataModule, ShapeFeatures
from dkpos.recognition.evaluation import evaluate
from dkpos.recognition.training import check_source, train_classifier

__all__ = ["parse_seeds", "seed_study"]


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
    data: ShapeFeatures,
    fresh: ShapeFeatures | None = None,
    echo: Any = print,
) -> dict[str, Any]:
    """Train ``cfg`` from several initial-weight seeds on the same data and split: is a result a lucky seed?

    Each seed is one :func:`train_classifier` run (the plain loop: the same numbers as Lightning) of
    ``cfg`` with ``seed`` replaced; the data, the split and every other setting stay fixed. Printed
    and returned per seed: epochs, stop reason, final training MSE, training wall time, held-out
    and training recognition (overall and per class) and, with ``fresh`` scenes, their recognition
    rate; then the mean, minimum and maximum of the rates.

    Args:
        cfg: the settings (its ``seed`` is ignored).
        seeds: the initial-weight seeds (see :func:`parse_seeds`).
        data: the feature table to split and train on.
        fresh: features of fresh scenes to classify (None: none).
        echo: where the table goes (None: nowhere).

    Returns:
        ``{"rows": [...], "summary": {...}}`` (also written to ``out_dir/seed_study.json``).
    """
    if not seeds:
        raise ValueError("seeds: expected at least one seed")
    check_source(cfg)
    d = cfg.data
    rows = []
    for seed in seeds:
        c = replace(cfg, seed=int(seed), engine="plain", progress=False, figures=False)
        dm = ShapeFeatureDataModule(data, d.test_fraction, d.val_fraction, d.split_seed)
        run = train_classifier(dm, c, progress=False)
        ev, ev_train = evaluate(run.classifier, dm.test), evaluate(run.classifier, dm.train)
        rows.append(
            {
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
        )
    result = {"rows": rows, "summary": _study_summary(cfg, rows, fresh is not None)}
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "seed_study.json").write_text(json.dumps(result, indent=2))
    if echo is not None:
        _echo_study(echo, cfg, rows, result["summary"])
    return result


def _study_summary(cfg: ClassifierTrainConfig, rows: list[dict[str, Any]], fresh: bool) -> dict[str, Any]:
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
    if fresh:
        fr = torch.tensor([r["fresh_accuracy"] for r in rows], dtype=torch.float64)
        summary.update(fresh_mean=float(fr.mean()), fresh_min=float(fr.min()), fresh_max=float(fr.max()))
    return summary


def _echo_study(echo: Any, cfg: ClassifierTrainConfig, rows: list[dict[str, Any]], summary: dict[str, Any]) -> None:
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
    if "fresh_mean" in summary:
        line += f"; fresh scenes: mean {100 * summary['fresh_mean']:.1f}%"
    echo(line)
