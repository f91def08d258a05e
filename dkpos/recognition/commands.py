"""``dkpos train-classifier``: train the 7-20-3-3 BP shape classifier (same as ``train/train_classifier.py``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_arguments", "main", "default_config_path", "SHIP_OVERRIDES"]

#: What ``--ship`` trains (before any ``--set``): the model the pipeline loads sees the pipeline's own masks
#: (targets segmented from rendered scenes), trained by Levenberg-Marquardt (MATLAB newff's default), which
#: fits them where traingdx's 10,000 epochs do not.
SHIP_OVERRIDES = ("data.source=pipeline", "optim.method=trainlm")


def default_config_path() -> Path | None:
    """``configs/classifier.yaml`` of the source tree, when there is one."""
    p = Path(__file__).resolve().parents[2] / "configs" / "classifier.yaml"
    return p if p.is_file() else None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", type=Path, default=None, help="YAML config (default: configs/classifier.yaml, else built-in)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config key, e.g. --set optim.epochs=2000 (repeatable)",
    )
    parser.add_argument("--out", type=Path, default=None, help="output folder (config key out_dir)")
    parser.add_argument("--seed", type=int, default=None, help="initial-weight seed (config key seed)")
    parser.add_argument("--engine", choices=["lightning", "plain"], default=None, help="training loop")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--no-figures", action="store_true", help="do not write Figures 10 and 11")
    parser.add_argument(
        "--seeds",
        default=None,
        metavar="LIST",
        help="seed study instead of one run: train from each initial-weight seed (e.g. 0-4 or 0,3,7) on the same "
        "data and split, print per-seed epochs, MSE, time and recognition rates with their mean (seed_study.json)",
    )
    parser.add_argument(
        "--ship",
        action="store_true",
        help="train the shipped model (on the pipeline's own target masks, trainlm; --set still overrides) "
        "and write it as the package default (dkpos/recognition/data)",
    )


def main(args: argparse.Namespace) -> int:
    from dkpos.config import ConfigError, load_config
    from dkpos.outputs import OutputError, output_folder
    from dkpos.recognition.config import ClassifierTrainConfig
    from dkpos.recognition.training import run_training

    overrides = (list(SHIP_OVERRIDES) if args.ship else []) + list(args.overrides)
    if args.out is not None:
        overrides.append(f"out_dir={args.out}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.engine is not None:
        overrides.append(f"engine={args.engine}")
    if args.no_progress:
        overrides.append("progress=false")
    if args.no_figures:
        overrides.append("figures=false")
    path = args.config if args.config is not None else default_config_path()
    try:
        cfg = load_config(ClassifierTrainConfig, path, overrides)
    except ConfigError as e:
        print(f"dkpos train-classifier: {e}", file=sys.stderr)
        return 2
    seeds = None
    if getattr(args, "seeds", None) is not None:
        from dkpos.recognition.training import parse_seeds

        if args.ship:
            print(
                "dkpos train-classifier: --seeds and --ship do not go together (a study ships nothing)", file=sys.stderr
            )
            return 2
        try:
            seeds = parse_seeds(args.seeds)
        except ValueError as e:
            print(f"dkpos train-classifier: {e}", file=sys.stderr)
            return 2
    dest = Path(cfg.out_dir)
    try:
        with output_folder(dest, option="--out") as tmp:
            # Paths printed during the run name the destination, where the files are once it ends.
            def echo(text):
                print(str(text).replace(str(tmp), str(dest)))

            cfg.out_dir = str(tmp)
            if seeds is not None:
                from dkpos.recognition.training import seed_study

                study = seed_study(cfg, seeds, echo=echo)
                accuracy = study["summary"]["test_mean"]
            else:
                accuracy = run_training(cfg, ship=args.ship, echo=echo)["test"]["accuracy"]
    except OutputError as e:
        print(f"dkpos train-classifier: {e}", file=sys.stderr)
        return 2
    return 0 if accuracy == accuracy else 1
