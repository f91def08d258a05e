"""``dkpos evaluate``: many random scenes, batched, closed loop (or recordings, open loop)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "evaluate.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from dkpos.io.cli import add_input_arguments

    parser.add_argument("--config", type=Path, default=None, help="evaluation YAML (default configs/evaluate.yaml)")
    parser.add_argument("--count", type=int, default=None, help="number of random scenes")
    parser.add_argument("--seed", type=int, default=None, help="scene seed")
    parser.add_argument("--batch-size", type=int, default=None, help="scenes per closed-loop batch")
    parser.add_argument("--devices", type=int, default=None, help="processes (CPU, DDP over gloo) or GPUs")
    parser.add_argument("--output", type=Path, default=Path("outputs/evaluate"), help="report folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_input_arguments(parser, multiple=True)
    parser.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. pipeline.control.gain=0.4"
    )


def main(args: argparse.Namespace) -> int:
    from dkpos.config import ConfigError, load_config
    from dkpos.pipeline.evaluate import EvaluationConfig

    overrides = list(args.overrides)
    for key, value in (
        ("count", args.count),
        ("seed", args.seed),
        ("batch_size", args.batch_size),
        ("devices", args.devices),
    ):
        if value is not None:
            overrides.append(f"{key}={value}")
    path = args.config if args.config is not None else (DEFAULT_CONFIG if DEFAULT_CONFIG.is_file() else None)
    try:
        cfg = load_config(EvaluationConfig, path, overrides)
    except ConfigError as e:
        print(f"dkpos evaluate: {e}", file=sys.stderr)
        return 2
    if args.input:
        return run_recording(cfg.pipeline, args, args.output)
    return run_scenes(cfg, args.output, quiet=args.quiet)


def run_scenes(cfg, out_dir: Path, quiet: bool = False) -> int:
    from dkpos.pipeline.evaluate import aggregate, evaluate_scenes

    out_dir.mkdir(parents=True, exist_ok=True)
    rows = evaluate_scenes(cfg, out_dir, progress=not quiet)
    if rows is None:  # a non-zero DDP rank: rank 0 reports
        return 0
    agg = aggregate(rows, cfg.pipeline.permissible_mm)
    agg.update({"seed": cfg.seed, "devices": cfg.devices, "batch_size": cfg.batch_size})
    (out_dir / "results.json").write_text(json.dumps(rows, indent=1))
    (out_dir / "summary.json").write_text(json.dumps(agg, indent=2))
    print(format_aggregate(agg))
    print(f"\nwrote results.json, summary.json to {out_dir}/")
    return 0


def format_aggregate(agg: dict) -> str:
    lines = [
        f"scenes: {agg['scenes']}   success (true EEC vs true TC within {agg['permissible_mm']} mm): "
        f"{agg['successes']}/{agg['scenes']} = {100 * agg['success_rate']:.1f}%",
        f"statuses: {agg['statuses']}   recognition: {100 * agg['recognition_rate']:.1f}%",
    ]
    for key, name in (
        ("final_true_error_mm", "final |error|, true"),
        ("final_estimated_error_mm", "final |error|, estimated"),
        ("tc_error_mm", "TC error"),
    ):
        s = agg.get(key)
        if s:
            lines.append(f"{name:26s} mean {s['mean']}  p95 {s['p95']}  max {s['max']}  (x, y, z mm)")
    if agg.get("frames_per_second"):
        lines.append(f"throughput: {agg['frames_per_second']} frames/s (render + perception + control)")
    return "\n".join(lines)


def run_recording(pipeline_cfg, args: argparse.Namespace, out_dir: Path) -> int:
    """Open-loop positioning on recordings (``--input``): the arm's positions come from the recording.

    Several recordings run as one batch (see ``--length`` for unequal lengths).
    Ground truth, where the recording carries it, is used for the errors.
    """
    import torch

    from dkpos.io import RecordingError
    from dkpos.io.cli import read_inputs
    from dkpos.pipeline.positioning import PositioningPipeline, Status

    try:
        seq = read_inputs(args)
    except (RecordingError, ValueError) as e:
        print(f"dkpos: {e}", file=sys.stderr)
        return 2
    gt = seq.ground_truth
    T_base_cam = gt.get("T_base_cam")
    if T_base_cam is None and pipeline_cfg.T_base_cam is None:
        print("dkpos: the recording has no camera pose; set T_base_cam in the config", file=sys.stderr)
        return 2
    out_dir.mkdir(parents=True, exist_ok=True)
    pipeline = PositioningPipeline(pipeline_cfg)
    out = pipeline(seq, T_base_cam=T_base_cam, q=gt.get("q"))
    paths = args.input if isinstance(args.input, list) else [args.input]
    summaries = []
    for b, path in enumerate(paths):
        est = out.error_base[b]
        ok = torch.isfinite(est).all(-1)
        last = int(ok.nonzero().max()) if bool(ok.any()) else -1
        s = {
            "recording": str(path),
            "frames": seq.num_frames,
            "skipped_frames": seq.meta.get("skipped_frames", []),
            "status": Status(int(out.status[b])).name.lower(),
            "target_class": int(out.target_label[b]),
            "tc_px": [round(v, 2) for v in out.tc_px[b].tolist()],
            "tc_base_mm": _mm(out.tc_base[b]),
            "last_estimated_frame": last,
            "estimated_error_mm": _mm(est[last]) if last >= 0 else None,
        }
        if "eec_base" in gt and "tc_base" in gt:
            true_err = gt["eec_base"][b].double() - gt["tc_base"][b].double()
            s["true_error_mm"] = _mm(true_err[last]) if last >= 0 else None
            eec_err = (out.eec_base[b] - gt["eec_base"][b].double()).norm(dim=-1)
            fin = eec_err[torch.isfinite(eec_err)]
            s["eec_error_mm"] = {"mean": _scalar_mm(fin.mean()), "max": _scalar_mm(fin.max())} if fin.numel() else None
            s["tc_error_mm"] = _mm(out.tc_base[b] - gt["tc_base"][b].double())
        rows = [
            {
                "frame": t,
                "observed": bool(out.eec_observed[b, t]),
                **dict(zip(("eec_x_mm", "eec_y_mm", "eec_z_mm"), _mm(out.eec_base[b, t]))),
            }
            for t in range(seq.num_frames)
        ]
        (out_dir / f"{Path(path).name or 'recording'}_frames.json").write_text(json.dumps(rows, indent=1))
        summaries.append(s)
        print(json.dumps(s, indent=2))
    (out_dir / "summary.json").write_text(json.dumps(summaries, indent=2))
    print(f"\nwrote summary.json and per-recording frame tables to {out_dir}/")
    return 0


def _mm(x) -> list[float | None]:
    return [None if not math.isfinite(v) else round(1000 * v, 2) for v in x.tolist()]


def _scalar_mm(x) -> float:
    return round(1000 * float(x), 2)
