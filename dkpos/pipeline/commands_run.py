"""``dkpos run``: the paper's positioning experiment, end to end, with its report.

By default it renders the embedded default scene (the paper's cylinder, its
camera, 5-DOF arm) and closes the loop with the simulator; ``--input PATH``
runs the same chain open loop on a recording instead. The settings are
``configs/pipeline.yaml`` (:class:`~dkpos.pipeline.config.PipelineConfig`), or
``--config``, then the ``KEY=VALUE`` overrides; the camera and the arm the scene
is rendered with are the config's ``camera`` and ``arm``. ``--print-config``
prints the resolved settings; a run writes them to ``config.yaml`` beside its
report.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dkpos.io.cli import add_input_arguments

#: The shipped settings of ``dkpos run`` (:func:`dkpos.config.default_config_path`).
CONFIG_NAME = "pipeline.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="pipeline YAML (default configs/pipeline.yaml)")
    parser.add_argument("--output", type=Path, default=Path("outputs/run"), help="report folder")
    parser.add_argument("--seed", type=int, default=None, help="sensor-noise seed of the simulation (default 0)")
    parser.add_argument("--scene-seed", type=int, default=None, help="a random scene instead of the paper's")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures and the mesh")
    parser.add_argument("--every", type=int, default=4, help="print every N-th frame of the table")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--print-config", action="store_true", help="print the resolved settings (YAML) and exit")
    add_input_arguments(parser)
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. control.gain=0.4")


def load_pipeline_config(path: Path | None, overrides):
    """The :class:`~dkpos.pipeline.config.PipelineConfig` of ``path`` (default ``configs/pipeline.yaml``) and
    the ``KEY=VALUE`` overrides."""
    from dkpos.config import default_config_path, load_config
    from dkpos.pipeline.config import PipelineConfig

    return load_config(PipelineConfig, path if path is not None else default_config_path(CONFIG_NAME), overrides)


def main(args: argparse.Namespace) -> int:
    import torch

    from dkpos.config import ConfigError, config_header, dump_config
    from dkpos.outputs import OutputError, output_folder

    try:
        cfg = load_pipeline_config(args.config, args.overrides)
    except ConfigError as e:
        print(f"dkpos run: {e}", file=sys.stderr)
        return 2
    header = config_header("dkpos run")
    scene = [f"{flag} {v}" for flag, v in (("--seed", args.seed), ("--scene-seed", args.scene_seed)) if v is not None]
    if scene and args.input is None:  # the simulated scene's flags are not config keys: record them too
        header += f"\nThe simulated scene: {' '.join(scene)}."
    if args.print_config:
        print(dump_config(cfg, header), end="")
        return 0
    if args.input is not None:
        given = {"--scene-seed": args.scene_seed, "--seed": args.seed}
        unused = [flag for flag, value in given.items() if value is not None]
        if unused:
            print(
                f"dkpos run: {' and '.join(unused)} select a simulated scene and do nothing with --input",
                file=sys.stderr,
            )
            return 2
        from dkpos.pipeline.commands_evaluate import run_recordings

        return run_recordings(cfg, args, args.output, quiet=args.quiet, config_text=dump_config(cfg, header))

    from dkpos.kinematics import paper_arm, paper_robot
    from dkpos.pipeline.loop import run_closed_loop
    from dkpos.pipeline.positioning import PositioningPipeline
    from dkpos.pipeline.report import format_summary, format_table, frame_table, summary, write_summary, write_table
    from dkpos.sim import Renderer, SceneBatch, default_scene, sample_scenes

    torch.set_num_threads(max(1, torch.get_num_threads()))
    try:
        with output_folder(args.output) as out_dir:
            (out_dir / "config.yaml").write_text(dump_config(cfg, header))
            # The simulated Kinect and robot are the config's camera and arm, and the pipeline believes the same
            # (each gets an arm of its own: the pipeline's may be trained in place).
            robot = paper_robot(cfg.arm)
            if args.scene_seed is None:
                scene = default_scene(camera=cfg.camera, chain=robot)
            else:
                scene = sample_scenes(1, seed=args.scene_seed, camera=cfg.camera, chain=robot)[0]
            batch = SceneBatch.from_scenes([scene])
            renderer = Renderer(camera=cfg.camera, arm=robot)
            pipeline = PositioningPipeline(cfg, arm=paper_arm(cfg.arm))
            gen = torch.Generator().manual_seed(args.seed or 0)
            t0 = time.perf_counter()
            keep = (0, 20, 40, -1)
            result = run_closed_loop(
                pipeline,
                renderer,
                batch,
                generator=gen,
                keep_frames=keep,
                keep_intermediates=True,
                progress=not args.quiet,
            )
            wall = time.perf_counter() - t0
            rows = frame_table(result)
            s = summary(result, cfg.permissible_mm, extra={"wall_time_s": round(wall, 2), "scene": scene.name})
            print(format_table(rows, every=max(1, args.every)))
            print()
            print(format_summary(s))
            written = []
            if not args.no_figures:
                written += write_figures(result, cfg, out_dir)
            write_table(rows, out_dir / "table.csv")
            write_summary(s, out_dir / "summary.json")
            written += ["table.csv", "summary.json", "config.yaml"]
    except OutputError as e:
        print(f"dkpos run: {e}", file=sys.stderr)
        return 2
    print(f"\nwrote {', '.join(written)} to {args.output}/ ({wall:.1f} s)")
    return 0 if s["success"] else 1


def write_figures(result, cfg, out_dir: Path) -> list[str]:
    """Figures of a closed-loop run and the target mesh; returns the file names written."""
    from types import SimpleNamespace

    from dkpos.viz.pipeline import plot_approach, plot_errors, plot_frames
    from dkpos.viz.tracking import plot_tracking

    names = []
    out = result.output
    ex = out.extras
    if "particles" in ex:
        T = out.eec_px.shape[1]
        parts = ex["particles"]  # (B,T-2,M,2) for frames 1..T-2
        B, n, M, _ = parts.shape
        full = torch_full_particles(parts, T)
        track = SimpleNamespace(
            center=out.eec_px,
            particles=full,
            tracked=torch_isfinite_rows(out.eec_px),
            observations=out.eec_px,
        )
        first = result.frames.get(0)
        fig = plot_tracking(track, truth=result.true_eec_px, image=None if first is None else first[0])
        fig.suptitle("State estimation of the end-effector (paper, Figure 9)")
        fig.savefig(out_dir / "tracking.png", dpi=110)
        names.append("tracking.png")
    fig = plot_approach(result)
    fig.savefig(out_dir / "approach_3d.png", dpi=110)
    fig = plot_errors(result, cfg.permissible_mm)
    fig.savefig(out_dir / "errors.png", dpi=110)
    names += ["approach_3d.png", "errors.png"]
    if result.frames:
        fig = plot_frames({k: v[0] for k, v in result.frames.items()}, title="Closed-loop positioning, rendered frames")
        fig.savefig(out_dir / "frames.png", dpi=100)
        names.append("frames.png")
    names += write_cloud_outputs(result, out_dir)
    return names


def torch_full_particles(parts, T):
    import torch

    B, n, M, D = parts.shape
    full = torch.full((B, T, M, D), float("nan"), dtype=parts.dtype)
    full[:, 1 : 1 + n] = parts
    return full


def torch_isfinite_rows(x):
    import torch

    return torch.isfinite(x).all(-1)


def write_cloud_outputs(result, out_dir: Path) -> list[str]:
    """The target cloud before/after simplification and its mesh (paper, Figure 12), as PNG and PLY (base frame)."""
    from dkpos.geometry import mesh_cloud, transform_points, write_ply
    from dkpos.viz.clouds import figure_tpc

    tgt = result.output.target
    if tgt is None or not bool(tgt.ok[0]):
        return []
    T = result.output.extras["T_base_cam"][0].to(tgt.points.dtype)
    pts, valid, kept = tgt.points[0], tgt.valid[0], tgt.kept[0]
    verts, faces = mesh_cloud(pts[None], kept[None])[0]
    verts_base = transform_points(T, verts)
    write_ply(out_dir / "target_mesh.ply", verts_base, faces)
    write_ply(out_dir / "target_cloud.ply", transform_points(T, pts[kept]))
    figure_tpc(
        transform_points(T, pts), valid=valid, keep=kept, mesh=(verts_base, faces), path=out_dir / "target_cloud.png"
    )
    return ["target_cloud.png", "target_mesh.ply", "target_cloud.ply"]
