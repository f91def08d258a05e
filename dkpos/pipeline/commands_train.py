"""``dkpos train-end-to-end``: the miscalibration experiment (also ``train/train_end_to_end.py``).

Starts from a pipeline whose camera pose is off by 3 cm and 3 degrees and whose thresholds are off
by 50%, trains the soft chain (:mod:`dkpos.pipeline.end_to_end`) on simulated sequences with
Lightning, writes the learned values back into the hard pipeline and evaluates the well-calibrated,
the mis-calibrated and the trained pipeline on held-out scenes, open and closed loop.

The settings are ``configs/end_to_end.yaml`` (:class:`~dkpos.pipeline.e2e_training.ExperimentConfig`; its
``pipeline_config`` names the pipeline's YAML, ``null``: ``configs/pipeline.yaml``), or ``--config``, then
``--quick`` and the ``KEY=VALUE`` overrides. ``--print-config`` prints the resolved settings; a run writes
them to ``config.yaml`` beside its outputs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: The shipped settings of ``dkpos train-end-to-end`` (:func:`dkpos.config.default_config_path`).
CONFIG_NAME = "end_to_end.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="experiment YAML (default configs/end_to_end.yaml)")
    parser.add_argument("--output", type=Path, default=Path("outputs/end_to_end"), help="logs, checkpoints, summary")
    parser.add_argument("--quick", action="store_true", help="a tiny run (a few scenes, 2 epochs) to check the setup")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--no-figures", action="store_true", help="skip the loss-curve figure")
    parser.add_argument("--print-config", action="store_true", help="print the resolved settings (YAML) and exit")
    parser.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. training.max_epochs=20"
    )


def load_experiment_config(path: Path | None, overrides, quick: bool = False):
    from dkpos.config import default_config_path, load_config
    from dkpos.pipeline.e2e_training import ExperimentConfig

    if path is None:
        path = default_config_path(CONFIG_NAME)
    extra = []
    if quick:
        extra = [
            "data.train_scenes=4",
            "data.val_scenes=2",
            "training.max_epochs=2",
            "eval_scenes=3",
            "eval_batch=3",
            "eval_max_frames=40",
        ]
    return load_config(ExperimentConfig, path, extra + list(overrides))


def main(args: argparse.Namespace) -> int:
    import torch

    from dkpos.config import ConfigError, config_header, dump_config
    from dkpos.pipeline.e2e_training import run_experiment

    try:
        cfg = load_experiment_config(args.config, args.overrides, args.quick)
    except ConfigError as e:
        print(f"dkpos train-end-to-end: {e}", file=sys.stderr)
        return 2
    text = dump_config(cfg, config_header("dkpos train-end-to-end"))
    if args.print_config:
        print(text, end="")
        return 0
    from dkpos.outputs import OutputError, output_folder

    torch.set_num_threads(max(1, torch.get_num_threads()))
    try:
        with output_folder(args.output) as out:
            (out / "config.yaml").write_text(text)
            s = run_experiment(cfg, out_dir=out, progress=not args.quiet)
            print()
            print(format_report(s))
            if not args.no_figures:
                from dkpos.pipeline.e2e_training import plot_history

                fig = plot_history(s["history"])
                fig.savefig(out / "training.png", dpi=110)
    except OutputError as e:
        print(f"dkpos train-end-to-end: {e}", file=sys.stderr)
        return 2
    print(f"\nwrote summary.json, end_to_end.pt, config.yaml, logs/, checkpoints/ to {args.output}/")
    return 0


def format_report(s: dict) -> str:
    """The experiment's table: open-loop EEC/TC errors and the closed-loop final error, three pipelines."""
    rows = [
        ("well-calibrated", s["well_calibrated"]),
        ("mis-calibrated", s["miscalibrated"]),
        ("after training", s["trained"]),
    ]
    lines = [
        f"{'pipeline':<16} {'EEC open loop':>14} {'TC open loop':>13} {'final error':>12} {'success':>8}",
        f"{'':<16} {'(mm)':>14} {'(mm)':>13} {'(mm)':>12} {'':>8}",
    ]
    for name, r in rows:
        lines.append(
            f"{name:<16} {r['eec_open_loop_mm']:>14.1f} {r['tc_open_loop_mm']:>13.1f} "
            f"{r.get('final_error_mm', float('nan')):>12.1f} {100 * r.get('success_rate', float('nan')):>7.0f}%"
        )
    lv, tv = s["learned"], s["true_values"]
    lines.append(
        f"trained / well-calibrated final error: {s['ratio_final_error']:.2f}; "
        f"target threshold {lv['target_threshold']:.1f} (calibrated {tv['target_threshold']:.1f}), "
        f"motion threshold {lv['motion_threshold']:.4f} (calibrated {tv['motion_threshold']:.4f}); "
        f"camera pose error {s['camera_error_before']['translation_mm']:.0f} mm / "
        f"{s['camera_error_before']['rotation_deg']:.1f} deg -> {s['camera_error_after']['translation_mm']:.1f} mm / "
        f"{s['camera_error_after']['rotation_deg']:.2f} deg; {s['train_seconds']:.0f} s training"
    )
    return "\n".join(lines)
