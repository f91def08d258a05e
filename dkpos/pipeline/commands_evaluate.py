"""``dkpos evaluate``: many random scenes, batched, closed loop (or recordings, open loop).

The settings are ``configs/evaluate.yaml`` (:class:`~dkpos.pipeline.evaluate.EvaluationConfig`, whose
``pipeline`` section holds any key of ``configs/pipeline.yaml``), or ``--config``, then the flags and the
``KEY=VALUE`` overrides. ``--print-config`` prints the resolved settings; a run writes them to
``config.yaml`` beside its results.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from dkpos.io.cli import add_input_arguments

#: The shipped settings of ``dkpos evaluate`` (:func:`dkpos.config.default_config_path`).
CONFIG_NAME = "evaluate.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="evaluation YAML (default configs/evaluate.yaml)")
    parser.add_argument("--count", type=int, default=None, help="number of random scenes")
    parser.add_argument("--seed", type=int, default=None, help="scene seed")
    parser.add_argument("--batch-size", type=int, default=None, help="scenes per closed-loop batch")
    parser.add_argument("--devices", type=int, default=None, help="processes (CPU, DDP over gloo) or GPUs")
    parser.add_argument("--output", type=Path, default=Path("outputs/evaluate"), help="report folder")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--print-config", action="store_true", help="print the resolved settings (YAML) and exit")
    add_input_arguments(parser, multiple=True)
    parser.add_argument(
        "--chunk", type=int, default=8, help="with --input: recordings read and evaluated at a time (bounds memory)"
    )
    parser.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. pipeline.control.gain=0.4"
    )


def main(args: argparse.Namespace) -> int:
    from dkpos.config import ConfigError, config_header, default_config_path, dump_config, load_config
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
    path = args.config if args.config is not None else default_config_path(CONFIG_NAME)
    try:
        cfg = load_config(EvaluationConfig, path, overrides)
    except ConfigError as e:
        print(f"dkpos evaluate: {e}", file=sys.stderr)
        return 2
    text = dump_config(cfg, config_header("dkpos evaluate"))
    if args.print_config:
        print(text, end="")
        return 0
    if args.input:
        try:
            return run_recordings(cfg.pipeline, args, args.output, quiet=args.quiet, config_text=text)
        except ConfigError as e:
            print(f"dkpos evaluate: {e}", file=sys.stderr)
            return 2
    return run_scenes(cfg, args.output, quiet=args.quiet, config_text=text)


def run_scenes(cfg, out_path: Path, quiet: bool = False, config_text: str | None = None) -> int:
    """Evaluate ``cfg`` (an :class:`~dkpos.pipeline.evaluate.EvaluationConfig`) into ``out_path``; ``config_text``
    is written there as ``config.yaml``."""
    from dkpos.outputs import OutputError, output_folder
    from dkpos.pipeline.evaluate import aggregate, evaluate_scenes

    try:
        with output_folder(out_path) as out_dir:
            rows = evaluate_scenes(cfg, out_dir, progress=not quiet)
            if rows is None:  # a non-zero DDP rank: rank 0 reports
                return 0
            agg = aggregate(rows, cfg.pipeline.permissible_mm)
            agg.update({"seed": cfg.seed, "devices": cfg.devices, "batch_size": cfg.batch_size})
            (out_dir / "results.json").write_text(json.dumps(rows, indent=1))
            (out_dir / "summary.json").write_text(json.dumps(agg, indent=2))
            if config_text is not None:
                (out_dir / "config.yaml").write_text(config_text)
    except OutputError as e:
        print(f"dkpos evaluate: {e}", file=sys.stderr)
        return 2
    print(format_aggregate(agg))
    print(f"\nwrote results.json, summary.json{', config.yaml' if config_text is not None else ''} to {out_path}/")
    return 0


def format_aggregate(agg: dict) -> str:
    lines = [
        f"scenes: {agg['scenes']}   success (true EEC vs true TC within {agg['permissible_mm']} mm): "
        f"{agg['successes']}/{agg['scenes']} = {100 * agg['success_rate']:.1f}%",
        f"statuses: {agg['statuses']}   recognition: {100 * agg['recognition_rate']:.1f}% ("
        + ", ".join(f"{c} {k}/{n}" for c, (k, n) in agg.get("recognition_by_class", {}).items() if n)
        + ")",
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


def unique_names(paths) -> list[str]:
    """A distinct, file-name-safe name per input path: its folder name, with as many parent folders as it
    takes to tell it from the others (``a/rec``, ``b/rec`` -> ``a-rec``, ``b-rec``), and ``-2``, ``-3``
    for the same path given twice."""
    parts = [Path(p).absolute().parts[1:] or ("recording",) for p in paths]
    depth = [1] * len(parts)
    while True:
        names = ["-".join(pp[-d:]) for pp, d in zip(parts, depth)]
        owners: dict[str, set] = {}
        for n, pp in zip(names, parts):
            owners.setdefault(n, set()).add(pp)
        grow = [i for i, n in enumerate(names) if len(owners[n]) > 1 and depth[i] < len(parts[i])]
        if not grow:
            break
        for i in grow:
            depth[i] += 1
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}-{seen[n]}")
    return [re.sub(r"[^\w.+-]", "_", n) for n in out]


def run_recordings(
    pipeline_cfg, args: argparse.Namespace, out_path: Path, quiet: bool = False, config_text: str | None = None
) -> int:
    """Open-loop positioning on recordings (``--input``): the arm's positions come from the recording.

    Recordings are read and evaluated ``--chunk`` at a time (memory is bounded by the chunk, not by the
    number of inputs); within a chunk, those of the same image size, camera, fps and length run as one
    batch. A recording that cannot be read, or is too short for three-frame differencing, gets its own
    status with the reason; the others are evaluated. Each gets a ``<name>_target.png`` figure of what the
    target stage saw in its first frame (the candidates and the chosen one; not with ``--no-figures``) and
    a ``<name>_frames.json`` frame table
    whose rows carry the recording's own frame numbers (skipped frames leave gaps, and the motion
    window restarts after each gap). Ground truth, where the recording carries it, is used for the errors.
    ``config_text`` (the command's resolved settings) is written as ``config.yaml``, and the reader
    settings as ``io.yaml``.

    Returns:
        The exit code: 0 when at least one recording was evaluated, 2 when none could be.
    """
    import itertools

    from dkpos.config import dump_config
    from dkpos.io.cli import input_config, iter_inputs
    from dkpos.outputs import OutputError, output_folder

    paths = args.input if isinstance(args.input, list) else [args.input]
    names = unique_names(paths)
    cmd = "dkpos evaluate" if hasattr(args, "chunk") else "dkpos run"
    chunk = getattr(args, "chunk", 8)
    figures = not getattr(args, "no_figures", False)
    try:
        length = _parse_length(args.length)
        if chunk < 1:
            raise ValueError(f"--chunk: expected >= 1, got {chunk}")
    except ValueError as e:
        print(f"{cmd}: {e}", file=sys.stderr)
        return 2
    results = enumerate(iter_inputs(args))  # lazily: one recording read at a time
    summaries: list[dict | None] = [None] * len(paths)
    try:
        with output_folder(out_path) as out_dir:
            pipeline = None
            while batch := list(itertools.islice(results, chunk)):
                seqs = {}
                for i, res in batch:
                    problem = _problem(res)
                    if problem is not None:
                        summaries[i] = {"recording": str(paths[i]), "name": names[i], **problem}
                        print(f"{cmd}: {paths[i]}: {problem['status']}: {problem['reason']}", file=sys.stderr)
                    else:
                        seqs[i] = res.sequence
                del batch, res
                if not seqs:
                    continue
                if pipeline is None:
                    from dkpos.pipeline.positioning import PositioningPipeline

                    pipeline = PositioningPipeline(pipeline_cfg)
                for group in _groups(seqs, length):
                    for i, s, view in _evaluate_group(pipeline, pipeline_cfg, [seqs[i] for i in group], length, group):
                        s = {"recording": str(paths[i]), "name": names[i], **s}
                        rows = s.pop("rows")
                        (out_dir / f"{names[i]}_frames.json").write_text(json.dumps(rows, indent=1))
                        if view is not None and figures:
                            s["target_figure"] = _target_figure(out_dir / f"{names[i]}_target.png", names[i], *view)
                        summaries[i] = s
                del seqs
            done = [s for s in summaries if s is not None]
            if not any("last_estimated_frame" in s for s in done):
                reasons = "; ".join(f"{s['recording']}: {s['reason']}" for s in done)
                raise _NothingEvaluated(f"no recording could be evaluated ({reasons})")
            (out_dir / "summary.json").write_text(json.dumps(done, indent=2))
            if config_text is not None:
                (out_dir / "config.yaml").write_text(config_text)
            (out_dir / "io.yaml").write_text(dump_config(input_config(args), f"The reader settings `{cmd}` used."))
    except OutputError as e:
        print(f"{cmd}: {e}", file=sys.stderr)
        return 2
    except _NothingEvaluated as e:
        print(f"{cmd}: {e}", file=sys.stderr)
        return 2
    for s in summaries:
        print(json.dumps(s, indent=2))
    saved = "config.yaml, io.yaml" if config_text is not None else "io.yaml"
    print(f"\nwrote summary.json, {saved} and per-recording frame tables to {out_path}/")
    return 0


class _NothingEvaluated(Exception):
    pass


#: Three-frame differencing needs three frames.
MIN_FRAMES = 3


def _parse_length(text):
    if text in (None, "equal", "min", "max"):
        return text or "equal"
    try:
        n = int(text)
    except (TypeError, ValueError):
        raise ValueError(f"--length: expected equal, min, max or a frame count, got {text!r}") from None
    if n < MIN_FRAMES:
        raise ValueError(f"--length: expected a frame count >= {MIN_FRAMES}, got {n}")
    return n


def _problem(res) -> dict | None:
    """``None`` for a recording that can be evaluated, else its ``{"status", "reason", ...}``."""
    if res.error is not None:
        return {"status": "unreadable", "reason": str(res.error)}
    seq = res.sequence
    if seq.num_frames < MIN_FRAMES:
        return {
            "status": "too_short",
            "reason": f"{seq.num_frames} readable frame(s), three-frame differencing needs {MIN_FRAMES}",
            "frames": seq.num_frames,
            "skipped_frames": seq.meta.get("skipped_frames", []),
        }
    return None


def _groups(seqs: dict, length) -> list[list[int]]:
    """Indices of the sequences that can share a batch (same image size, camera, fps, rgb dtype, length)."""
    groups: dict[tuple, list[int]] = {}
    for i, s in seqs.items():
        key = (s.image_size, repr(s.camera), s.fps, s.rgb.dtype, s.num_frames if length == "equal" else None)
        groups.setdefault(key, []).append(i)
    return list(groups.values())


def _evaluate_group(pipeline, pipeline_cfg, seqs, length, indices):
    """Run one batch of recordings; yields ``(index, summary with "rows", view)`` per recording, ``view`` the
    ``(first rgb frame (3,H,W), TargetEstimate, its index)`` the target figure draws (None without a run)."""
    import torch

    from dkpos.io.api import stack_sequences
    from dkpos.pipeline.positioning import Status

    seq = seqs[0] if len(seqs) == 1 else stack_sequences(seqs, length)
    gt = seq.ground_truth
    T_base_cam = gt.get("T_base_cam")
    metas = seq.meta.get("sequences", [seq.meta])
    if T_base_cam is None and pipeline_cfg.T_base_cam is None:
        for i in indices:
            yield (
                i,
                {
                    "status": "no_camera_pose",
                    "reason": "the recording has no camera pose; set T_base_cam",
                    "frames": seq.num_frames,
                    "rows": [],
                },
                None,
            )
        return
    out = pipeline(seq, T_base_cam=T_base_cam, q=gt.get("q"))
    frame_numbers = seq.frame_indices()  # (B,T), -1 on padding
    for b, i in enumerate(indices):
        meta = metas[b]
        numbers = [int(f) for f in frame_numbers[b] if f >= 0]
        T = len(numbers)
        est = out.error_base[b, :T]
        ok = torch.isfinite(est).all(-1)
        last = int(ok.nonzero().max()) if bool(ok.any()) else -1
        s = {
            "frames": T,
            "skipped_frames": meta.get("skipped_frames", []),
            "status": Status(int(out.status[b])).name.lower(),
            "target_class": _class_name(int(out.target_label[b])),
            "tc_px": [round(v, 2) for v in out.tc_px[b].tolist()],
            "tc_base_mm": _mm(out.tc_base[b]),
            "last_estimated_frame": numbers[last] if last >= 0 else -1,
            "estimated_error_mm": _mm(est[last]) if last >= 0 else None,
        }
        if "eec_base" in gt and "tc_base" in gt:
            true_err = gt["eec_base"][b, :T].double() - gt["tc_base"][b].double()
            s["true_error_mm"] = _mm(true_err[last]) if last >= 0 else None
            eec_err = (out.eec_base[b, :T] - gt["eec_base"][b, :T].double()).norm(dim=-1)
            fin = eec_err[torch.isfinite(eec_err)]
            s["eec_error_mm"] = {"mean": _scalar_mm(fin.mean()), "max": _scalar_mm(fin.max())} if fin.numel() else None
            s["tc_error_mm"] = _mm(out.tc_base[b] - gt["tc_base"][b].double())
        s["rows"] = [
            {
                "frame": numbers[t],
                "observed": bool(out.eec_observed[b, t]),
                **dict(zip(("eec_x_mm", "eec_y_mm", "eec_z_mm"), _mm(out.eec_base[b, t]))),
            }
            for t in range(T)
        ]
        yield i, s, (None if out.target is None else (seq.rgb[b, 0], out.target, b))


def _target_figure(path: Path, name: str, rgb, target, index: int) -> str:
    """Write the frame the target stage ran on with its candidates and choice (``<name>_target.png``)."""
    from dkpos.viz.pipeline import plot_target_candidates

    fig = plot_target_candidates(rgb, target, index, title=f"{name}: the target stage on frame 0")
    fig.savefig(path, dpi=100)
    return path.name


def _class_name(label: int) -> str | None:
    """The recognised class's name (``cylinder``, ``box``, ``sphere``), ``None`` when no target was found."""
    from dkpos.types import TARGET_CLASSES

    return TARGET_CLASSES[label] if 0 <= label < len(TARGET_CLASSES) else None


def _mm(x) -> list[float | None]:
    return [None if not math.isfinite(v) else round(1000 * v, 2) for v in x.tolist()]


def _scalar_mm(x) -> float:
    return round(1000 * float(x), 2)
