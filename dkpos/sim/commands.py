"""``dkpos render``: render a simulated Kinect sequence to disk.

Writes the sequence in dkpos's native format (:func:`dkpos.io.native.write_sequence`: PNG RGB
frames, 16-bit PNG raw depth, ground truth JSON/.npy), plus ``contact_sheet.png`` (frames over
their depth) and ``animation.gif``. The settings are ``configs/sim.yaml``
(:class:`~dkpos.sim.config.SimConfig`), or ``--config``, then the ``--set`` overrides, ``--frames``
and ``--ideal``; ``--print-config`` prints the resolved settings, and a render writes them to
``config.yaml`` in ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: The shipped settings of ``dkpos render`` (:func:`dkpos.config.default_config_path`).
CONFIG_NAME = "sim.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, help="output folder (required unless --print-config)")
    parser.add_argument(
        "--scene", choices=("paper", "random"), default="paper", help="the paper's experiment or random scenes"
    )
    parser.add_argument("--num-scenes", type=int, default=1, help="with --scene random: how many (one folder each)")
    parser.add_argument("--seed", type=int, default=0, help="scene sampling and sensor noise seed")
    parser.add_argument("--config", type=Path, default=None, help="YAML config (default configs/sim.yaml)")
    parser.add_argument("--frames", type=int, default=None, help="frames per sequence (default: the config's 73)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    parser.add_argument("--ideal", action="store_true", help="switch every sensor effect off")
    parser.add_argument("--no-preview", action="store_true", help="skip the contact sheet and the animation")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier render in --out")
    parser.add_argument("--print-config", action="store_true", help="print the resolved settings (YAML) and exit")


def main(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import torch

    from dkpos.config import ConfigError, config_header, default_config_path, dump_config, load_config
    from dkpos.geometry.camera import KinectV1
    from dkpos.io.native import write_sequence
    from dkpos.outputs import OutputError, output_folder
    from dkpos.sim.config import SimConfig
    from dkpos.sim.preview import write_animation, write_contact_sheet
    from dkpos.sim.renderer import Renderer, downscaled_camera
    from dkpos.sim.scene import SceneBatch, default_scene, sample_scenes
    from dkpos.sim.sensor import SensorModel

    if args.num_scenes < 1 or (args.frames is not None and args.frames < 1):
        print("dkpos render: --num-scenes and --frames must be >= 1", file=sys.stderr)
        return 2
    overrides = list(args.set) + ([] if args.frames is None else [f"scene.num_frames={args.frames}"])
    try:
        cfg = load_config(
            SimConfig, args.config if args.config is not None else default_config_path(CONFIG_NAME), overrides
        )
    except ConfigError as e:
        print(f"dkpos render: {e}", file=sys.stderr)
        return 2
    if args.ideal:
        cfg = replace(cfg, sensor=SensorModel.ideal())
    text = dump_config(cfg, config_header("dkpos render", "file, --set, --frames, then --ideal"))
    if args.print_config:
        print(text, end="")
        return 0
    if args.out is None:
        print("dkpos render: --out is required (the output folder)", file=sys.stderr)
        return 2
    camera = KinectV1().with_depth_model(cfg.depth_model)
    sensor = cfg.sensor
    try:
        render_camera = downscaled_camera(camera, cfg.image_scale)
    except ValueError as e:
        print(f"dkpos render: image_scale: {e}", file=sys.stderr)
        return 2
    renderer = Renderer(camera=render_camera, sensor=sensor)
    sc = cfg.scene
    if args.scene == "paper":
        scenes = [
            default_scene(
                camera=camera,
                eye=tuple(sc.camera_eye_m),
                num_frames=sc.num_frames,
                eec_start=tuple(sc.eec_start_m),
                tc_pixel=tuple(sc.tc_pixel),
            )
        ]
    else:
        scenes = sample_scenes(args.num_scenes, args.seed, camera=camera, num_frames=sc.num_frames)
    batch = SceneBatch.from_scenes(scenes)
    lines = []
    try:
        with output_folder(args.out, overwrite=args.overwrite, option="--out") as out:
            (out / "config.yaml").write_text(text)
            seq = renderer.render_sequence(batch, generator=torch.Generator().manual_seed(args.seed), fps=cfg.fps)
            for i in range(len(scenes)):
                name = "" if len(scenes) == 1 else f"scene_{i:03d}"
                folder = out / name if name else out
                write_sequence(seq, folder, index=i)
                if not args.no_preview:
                    write_contact_sheet(seq, folder / "contact_sheet.png", index=i)
                    write_animation(seq, folder / "animation.gif", index=i)
                u, v = (float(x) for x in seq.ground_truth["tc_px"][i])
                H, W = seq.image_size
                lines.append(
                    f"{args.out / name if name else args.out}: {seq.num_frames} frames {W}x{H}, "
                    f"target {scenes[i].target_class}, TC pixel ({u:.1f}, {v:.1f})"
                )
    except OutputError as e:
        print(f"dkpos render: {e}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0
