"""``dkpos sim-realism``: how much the simulator looks like a Kinect v1, beside real captures.

Measures the artefacts of :mod:`dkpos.sim.realism` (missing data by incidence, projector shadow,
noise structure, silhouettes, range, colour, registration) on the real captures of ``--real`` (default:
the repository's ``tests/data/real``) and on frames the simulator renders of a comparable scene with
today's ``SensorModel()`` (:func:`dkpos.sim.realism_report.measure_simulator`), and prints them side by
side with the targets of the issue "A simulator that looks like a Kinect" as a markdown table.
``--json`` writes every figure; ``--quick`` renders few, downscaled views (a smoke test, not a
measurement: shadows and patches shrink with the image).

The real captures are read here (:func:`read_real_captures`), with :mod:`dkpos.io`: of ``dkpos.sim``,
only its command modules may import it. Importing this module loads torch anyway (``dkpos.sim``'s
``__init__`` does), so the readers are imported at the top.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from dkpos.io.images import read_pgm_raw_depth, read_png_rgb, read_png_u16, read_ppm_rgb
from dkpos.io.pcd import read_pcd
from dkpos.sim.realism import Frame, pooled_figures
from dkpos.sim.realism_report import REAL_CAPTURES, REAL_INTRINSICS


def read_real_captures(folder: str | os.PathLike) -> dict[str, Frame]:
    """The captures found in ``folder`` (laid out as ``tests/data/real``), as :class:`~dkpos.sim.realism.Frame` s.

    - ``open3d-tum/TUM_depth.png`` (uint16, 5000 units per metre, 0 = none) with ``TUM_color.png``;
      registered, 525/525/319.5/239.5.
    - ``open3d-nyu/NYU_depth.pgm`` (raw 11-bit disparity, little-endian behind a P5 header, 2047 = none;
      ``z = 351.3 / (1092.5 - raw)`` m) with ``NYU_color.ppm``; unregistered, NYU's depth intrinsics.
    - ``pcl-kinect/milk_cartoon_all_small_clorox.pcd`` (organized cloud, z in m, NaN = none, with
      colour); registered, 525/525/319.5/239.5.

    A capture whose files are missing is left out.
    """
    root = Path(folder)
    out: dict[str, Frame] = {}
    tum = root / REAL_CAPTURES["tum"][1]
    if (tum / "TUM_depth.png").is_file() and (tum / "TUM_color.png").is_file():
        d = read_png_u16(tum / "TUM_depth.png").astype(np.float64)
        depth = np.where(d > 0, d / 5000.0, np.nan)
        out["tum"] = Frame(depth, read_png_rgb(tum / "TUM_color.png"), REAL_INTRINSICS["tum"], True)
    nyu = root / REAL_CAPTURES["nyu"][1]
    if (nyu / "NYU_depth.pgm").is_file() and (nyu / "NYU_color.ppm").is_file():
        raw, _ = read_pgm_raw_depth(nyu / "NYU_depth.pgm")
        raw = raw.astype(np.float64)
        ok = (raw < 2047) & (raw < 1092.5)
        depth = np.where(ok, 351.3 / np.where(ok, 1092.5 - raw, 1.0), np.nan)
        out["nyu"] = Frame(depth, read_ppm_rgb(nyu / "NYU_color.ppm"), REAL_INTRINSICS["nyu"], False)
    pcl = root / REAL_CAPTURES["pcl"][1] / "milk_cartoon_all_small_clorox.pcd"
    if pcl.is_file():
        cloud = read_pcd(pcl)
        z = cloud.points[..., 2].numpy().astype(np.float64)
        depth = np.where(cloud.valid.numpy() & (z > 0), z, np.nan)
        rgb = cloud.colour.numpy() if cloud.colour is not None else None
        out["pcl"] = Frame(depth, rgb, REAL_INTRINSICS["pcl"], True)
    return out


def measure_real_captures(folder: str | os.PathLike) -> dict[str, dict[str, float]]:
    """Every figure (:func:`~dkpos.sim.realism.pooled_figures`) of each capture in ``folder``
    (:func:`read_real_captures`), by capture name (``"tum"``, ``"nyu"``, ``"pcl"``)."""
    return {name: pooled_figures([frame]) for name, frame in read_real_captures(folder).items()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--real", type=Path, default=None, help="folder laid out as tests/data/real (default: the repository's)"
    )
    parser.add_argument("--no-real", action="store_true", help="measure the simulator only")
    parser.add_argument("--views", type=int, default=None, help="table views to render (default 17; --quick 3)")
    parser.add_argument("--seed", type=int, default=0, help="view placement, textures and sensor noise seed")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write every figure to FILE")
    parser.add_argument("--quick", action="store_true", help="few views at 1/4 resolution (for tests)")


def _clean(x):
    """JSON-safe copy: NaN and inf become ``None``, numpy scalars plain numbers."""
    import math

    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def main(args: argparse.Namespace) -> int:
    import json
    import time
    from dataclasses import asdict

    from dkpos.sim.realism_report import default_real_folder, format_table, measure_simulator, realism_table
    from dkpos.sim.sensor import SensorModel

    views = args.views if args.views is not None else (3 if args.quick else 17)
    if views < 0:
        print("dkpos sim-realism: --views must be >= 0", file=sys.stderr)
        return 2
    real = {}
    if not args.no_real:
        folder = args.real if args.real is not None else default_real_folder()
        if folder is None:
            print("dkpos sim-realism: no tests/data/real here; pass --real DIR or --no-real", file=sys.stderr)
            return 2
        if not Path(folder).is_dir():
            print(f"dkpos sim-realism: --real {folder}: not a folder", file=sys.stderr)
            return 2
        real = measure_real_captures(folder)
        if not real:
            print(f"dkpos sim-realism: --real {folder}: none of the TUM, NYU or PCL captures found", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    sensor = SensorModel()
    sim = measure_simulator(
        sensor,
        views=views,
        wall_views=2 if args.quick else 6,
        far=True,
        seed=args.seed,
        image_scale=4 if args.quick else 1,
    )
    elapsed = time.perf_counter() - t0
    rows = realism_table(real, sim)
    scale = "1/4 resolution, " if args.quick else ""
    print(
        f"dkpos sim-realism: {len(real)} real capture(s); simulator: {int(sim['frames'])} frames "
        f"({scale}seed {args.seed}, {elapsed:.1f} s) with SensorModel() as it is now\n"
    )
    print(format_table(rows, list(real)))
    if args.json is not None:
        payload = {
            "real": real,
            "simulator": sim,
            "sensor": asdict(sensor),
            "settings": {"views": views, "seed": args.seed, "quick": bool(args.quick)},
            "rows": [{k: v for k, v in r.items() if k != "cells"} for r in rows],
        }
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(_clean(payload), indent=1, allow_nan=False) + "\n")
        except OSError as e:
            print(f"dkpos sim-realism: --json {args.json}: {e.strerror or e}", file=sys.stderr)
            return 2
    return 0
