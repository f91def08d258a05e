"""The realism report: the figures of :mod:`dkpos.sim.realism` on real Kinect captures and on the
simulator, side by side, against the targets of the issue "A simulator that looks like a Kinect".

- the real captures are read and measured by :func:`dkpos.sim.commands_realism.measure_real_captures`
  (reading them takes :mod:`dkpos.io`, which only the command modules of ``dkpos.sim`` may import);
  :data:`REAL_CAPTURES` names them and :data:`REAL_INTRINSICS` gives their cameras.
- :func:`measure_simulator`: frames of a comparable scene rendered by dkpos's own
  :class:`~dkpos.sim.renderer.Renderer` with the :class:`~dkpos.sim.sensor.SensorModel` given (default:
  whatever ``SensorModel()`` is at call time): the default table scene with a 22x16x14 cm box on the
  table seen from 0.8-3.2 m, frontal views of the wall at 0.8-3.3 m, and a view of the wall from 7 m.
- :func:`realism_table`: one row per artefact, with each capture's figure, the simulator's, the target
  and the verdict; the targets are :data:`TARGETS`, in one place.
- :func:`format_table`: the rows as a markdown table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from dkpos.geometry.camera import KinectV1, raw_to_depth
from dkpos.geometry.cameras import camera_preset
from dkpos.sim.realism import DISTANCE_BINS, Frame, pooled_figures
from dkpos.sim.renderer import Renderer, downscaled_camera
from dkpos.sim.scene import Scene, SceneBatch, default_scene, place_camera
from dkpos.sim.sensor import SensorModel

__all__ = [
    "REAL_CAPTURES",
    "REAL_INTRINSICS",
    "TARGETS",
    "Target",
    "default_real_folder",
    "format_table",
    "measure_simulator",
    "realism_table",
    "simulator_frames",
]

#: The real captures: name -> (column label, sub-folder of ``tests/data/real``).
REAL_CAPTURES: dict[str, tuple[str, str]] = {
    "tum": ("TUM", "open3d-tum"),
    "nyu": ("NYU raw", "open3d-nyu"),
    "pcl": ("PCL", "pcl-kinect"),
}


def _intrinsics(preset: str) -> tuple[float, float, float, float]:
    c = camera_preset(preset)
    return (c.fx, c.fy, c.cx, c.cy)


#: Their depth intrinsics ``(fx, fy, cx, cy)`` (README.md of tests/data/real): the PrimeSense default
#: 525/525/319.5/239.5 for the registered TUM and PCL frames, NYU v2's own depth-camera calibration
#: (582.6/582.7/313.0/238.4) for its raw frame.
REAL_INTRINSICS: dict[str, tuple[float, float, float, float]] = {
    "tum": _intrinsics("tum"),
    "nyu": _intrinsics("nyu_v2"),
    "pcl": _intrinsics("primesense"),
}


def default_real_folder() -> Path | None:
    """The repository's ``tests/data/real`` when this is a checkout that has it, else ``None``."""
    folder = Path(__file__).resolve().parents[2] / "tests" / "data" / "real"
    return folder if folder.is_dir() else None


# ----------------------------------------------------------------------------- the simulator

#: The box on the table (m): the note's 22x16x14 cm, mid-table (the cylinder's spot would overhang the
#: table's near edge).
_BOX_SIZE = (0.22, 0.16, 0.14)
_WALL_X, _WALL_H = 1.6, 1.3  # frontal wall views: camera beyond the table's far end, at head height
_FAR_WALL_M = 7.0


@dataclass(frozen=True)
class _View:
    kind: str  # "table", "wall" or "far"
    eye: tuple[float, float, float]
    point: tuple[float, float, float]
    pixel: tuple[float, float]  # where `point` appears, in 640x480 pixels


def _views(table_views: int, wall_views: int, far: bool, seed: int, box, wall_y: float) -> list[_View]:
    """The camera poses of :func:`simulator_frames`, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(table_views):
        # distance spread evenly over 0.8-3.2 m; azimuth on the open side of the room (the walls are at
        # y = wall_y behind the table and x = -1 behind the arm), looking down 15-45 degrees
        d = 0.8 + 2.4 * (k / (table_views - 1) if table_views > 1 else 0.5)
        az = math.radians(rng.uniform(-100.0, -30.0))
        el = math.radians(rng.uniform(15.0, 45.0))
        eye = (
            box[0] + d * math.cos(el) * math.cos(az),
            box[1] + d * math.cos(el) * math.sin(az),
            box[2] + d * math.sin(el),
        )
        pixel = (rng.uniform(200.0, 440.0), rng.uniform(160.0, 320.0))
        out.append(_View("table", eye, tuple(box), pixel))
    for k in range(wall_views):
        d = 0.8 + 2.5 * (k / (wall_views - 1) if wall_views > 1 else 0.5)
        out.append(_View("wall", (_WALL_X, wall_y - d, _WALL_H), (_WALL_X, wall_y, _WALL_H), (0.0, 0.0)))
    if far:
        out.append(_View("far", (_WALL_X, wall_y - _FAR_WALL_M, _WALL_H), (_WALL_X, wall_y, _WALL_H), (0.0, 0.0)))
    return out


def simulator_frames(
    sensor=None,
    table_views: int = 17,
    wall_views: int = 6,
    far: bool = True,
    seed: int = 0,
    image_scale: int = 1,
    chunk: int = 4,
) -> list[tuple[str, Frame]]:
    """Frames of the simulator's comparable scene, each with its kind (``"table"``, ``"wall"``, ``"far"``).

    The default table scene (:class:`~dkpos.sim.scene.Scene`) with a 22x16x14 cm box mid-table instead
    of the cylinder, the arm at the paper's start pose; ``table_views`` cameras 0.8-3.2 m from the box
    (random azimuth and elevation from ``seed``), ``wall_views`` cameras facing the wall behind the
    table squarely from 0.8-3.3 m, and with ``far`` one facing it from 7 m. Rendered by
    :class:`~dkpos.sim.renderer.Renderer` with ``sensor`` (default ``SensorModel()``, read at call time)
    at ``1/image_scale`` of 640x480; depth converted with the camera's depth model, its range limits
    lifted, so a reading the sensor delivers is never cut by the conversion.

    Returns:
        ``[(kind, Frame)]``: depth ``(H,W)`` m, colour ``(H,W,3)`` uint8, the render camera's
        intrinsics, registered unless ``sensor.rgb_offset``.
    """
    sensor = sensor if sensor is not None else SensorModel()
    camera = KinectV1()
    render_camera = downscaled_camera(camera, int(image_scale))
    base = Scene()
    x0, x1, y0, y1 = base.table_extent
    box = (0.5 * (x0 + x1) - 0.15, -0.05, base.table_top + _BOX_SIZE[2] / 2)
    q0 = default_scene(camera=camera, num_frames=2).trajectory[:1]
    views = _views(table_views, wall_views, far, seed, box, base.wall_y)
    if not views:
        return []
    eye = torch.tensor([v.eye for v in views], dtype=torch.float64)
    point = torch.tensor([v.point for v in views], dtype=torch.float64)
    pixel = torch.tensor([v.pixel if v.kind == "table" else (camera.cx, camera.cy) for v in views], dtype=torch.float64)
    T = place_camera(eye, point, pixel, camera)
    scenes = [
        replace(
            base,
            target_class="box",
            target_size=_BOX_SIZE,
            target_centroid=box,
            T_base_cam=T[i],
            trajectory=q0,
            texture_seed=seed * 1009 + i,
            name=f"realism-{v.kind}-{i}",
        )
        for i, v in enumerate(views)
    ]
    renderer = Renderer(camera=render_camera, sensor=sensor)
    lifted = replace(render_camera.depth, min_depth=0.0, max_depth=math.inf)
    intr = (render_camera.fx, render_camera.fy, render_camera.cx, render_camera.cy)
    registered = not sensor.rgb_offset
    gen = torch.Generator().manual_seed(int(seed))
    out: list[tuple[str, Frame]] = []
    # a few views per call: the renderer's buffers for a whole batch at 640x480 run to gigabytes
    for s in range(0, len(scenes), chunk):
        batch = SceneBatch.from_scenes(scenes[s : s + chunk])
        q = batch.trajectory[:, 0]
        fr = renderer.render(batch, q, generator=gen)
        depth = raw_to_depth(fr.raw_depth, lifted)
        for k in range(len(batch)):
            frame = Frame(
                depth[k, 0].double().numpy(), fr.rgb[k].permute(1, 2, 0).contiguous().numpy(), intr, registered
            )
            out.append((views[s + k].kind, frame))
    return out


def measure_simulator(
    sensor=None,
    views: int = 17,
    wall_views: int = 6,
    far: bool = True,
    seed: int = 0,
    image_scale: int = 1,
) -> dict[str, float]:
    """The simulator's figures: :func:`~dkpos.sim.realism.pooled_figures` over the frames of
    :func:`simulator_frames` (``views`` table views, ``wall_views`` wall views), all samples pooled; the
    range figures also pool the 7 m view (``far``), which only they use (its far wall would otherwise
    dominate the missing-data figures). ``frames`` counts the frames pooled."""
    frames = simulator_frames(sensor, views, wall_views, far, seed, image_scale)
    near = [f for kind, f in frames if kind != "far"]
    out = pooled_figures(near)
    ranged = pooled_figures([f for _, f in frames]) if far else out
    for key in ("range_min_m", "range_max_m", "range_q0001_m", "range_q9999_m"):
        out[key] = ranged[key]
    return out


# ----------------------------------------------------------------------------- targets and the table


@dataclass(frozen=True)
class Target:
    """One row of the report: a figure and the simulator's target for it.

    Attributes:
        artefact: the row's label.
        key: the figure (a key of :func:`~dkpos.sim.realism.pooled_figures`).
        lo, hi: the target range (``None``: open on that side; both ``None``: no target, a figure shown
            for reference).
        unit: how the figure prints: ``"%"`` (a share), ``"px"``, ``"mm"``, ``"m"``, ``"x"`` or ``""``.
        relative: ``lo`` and ``hi`` are factors of the real captures' mean figure.
        text: the target as the issue words it (printed in the table).
    """

    artefact: str
    key: str
    lo: float | None
    hi: float | None
    unit: str = ""
    relative: bool = False
    text: str = ""


def _noise_targets() -> list[Target]:
    rows = []
    for lo, hi in DISTANCE_BINS:
        k = f"{lo:g}_{hi:g}"
        rows.append(Target(f"noise std 9x9, {lo:g}-{hi:g} m", f"noise9_std_mm_{k}", 0.8, 1.2, "mm", True, "real ±20%"))
    return rows


#: The issue's target column, as data (ranges are inclusive). Where the issue says "~x" the range is ours:
#: ~5% at 60-70 deg -> 3-7%; 0.9 px raggedness -> 0.8-1.0; 0.5 m near -> 0.45-0.55; ~8 m far -> 7-9 m;
#: "darker exposure" -> the real captures' 64-118; "smooth per-channel noise" -> sigma 0.3-1.2 per
#: channel and a residual lag-1 correlation of at least 0.3 (white noise reads about -0.1).
TARGETS: tuple[Target, ...] = (
    Target("invalid, whole frame", "invalid_frac", 0.07, 0.20, "%", text="7-20%"),
    Target("invalid, not in a run reaching the border", "invalid_interior_frac", None, None, "%"),
    Target("invalid on flat surfaces, 0-60°", "invalid_inc_0_60", 0.03, 0.10, "%", text="3-10%"),
    Target("invalid on flat surfaces, 60-70°", "invalid_inc_60_70", 0.03, 0.07, "%", text="~5%"),
    Target("invalid on flat surfaces, 70-80°", "invalid_inc_70_80", 0.10, 0.15, "%", text="10-15%"),
    Target("same, border bands counted (note's way), 0-60°", "invalid_incb_0_60", None, None, "%"),
    Target("same, border bands counted (note's way), 70-80°", "invalid_incb_70_80", None, None, "%"),
    Target("shadow, bg left: jumps with a hole", "shadow_left_hole_share", 0.85, None, "%", text=">= 85%"),
    Target("shadow, bg left: hole / predicted width", "shadow_left_width_ratio", 1.0, 1.2, "x", text="1.0-1.2x"),
    Target("shadow, bg left: mean hole", "shadow_left_hole_px", None, None, "px"),
    Target("shadow, bg right: jumps with a hole", "shadow_right_hole_share", None, 0.30, "%", text="<= 30%"),
    Target("shadow, bg right: mean hole", "shadow_right_hole_px", None, 2.0, "px", text="<= 2 px"),
    Target("noise lag-1 correlation, 9x9", "noise9_rho", 0.5, 0.6, "", text="0.5-0.6"),
    Target("noise lag-1 correlation, 21x21", "noise21_rho", None, None, ""),
    *_noise_targets(),
    Target("silhouette raggedness (RMS 2nd diff.)", "sil_raggedness_px", 0.8, 1.0, "px", text="0.9 px"),
    Target("mixed-depth pixels at silhouettes", "sil_mixed_frac", 0.02, 0.04, "%", text="2-4%"),
    Target("foreground wider in depth than colour", "sil_widening_px", 1.0, 3.0, "px", text="1-3 px"),
    Target("same, at jumps with the background on the left", "sil_widening_bg_left_px", None, None, "px"),
    Target("same, at jumps with the background on the right", "sil_widening_bg_right_px", None, None, "px"),
    Target("nearest reading (0.01% quantile)", "range_q0001_m", 0.45, 0.55, "m", text="0.5 m"),
    Target("farthest reading (99.99% quantile)", "range_q9999_m", 7.0, 9.0, "m", text="~8 m"),
    Target("nearest / farthest reading", "range_min_m", None, None, "m"),
    Target("colour mean level", "col_mean", 64.0, 118.0, "", text="64-118 (darker)"),
    Target("colour noise sigma R", "col_noise_r", 0.3, 1.2, "", text="0.3-1.2"),
    Target("colour noise sigma G", "col_noise_g", 0.3, 1.2, "", text="0.3-1.2"),
    Target("colour noise sigma B", "col_noise_b", 0.3, 1.2, "", text="0.3-1.2"),
    Target("colour noise lag-1 correlation (G)", "col_noise_rho_g", 0.3, None, "", text=">= 0.3 (smooth)"),
    Target("gray world R/G, B/G", "col_rg", None, None, ""),
    Target("clipped colour pixels", "col_clipped_frac", None, None, "%"),
    Target("depth-colour shift (registered)", "reg_shift_px", -0.5, 0.5, "px", text="within 0.5 px"),
)

#: Rows that print two figures, ``a / b``.
_PAIRS = {"range_min_m": "range_max_m", "col_rg": "col_bg"}


def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _fmt(x, unit: str) -> str:
    if not _finite(x):
        return "-"
    if unit == "%":
        return f"{100 * x:.1f}%"
    if unit == "x":
        return f"{x:.2f}x"
    if unit == "px":
        return f"{x:.2f} px"
    if unit in ("mm", "m"):
        return f"{x:.2f} {unit}"
    return f"{x:.2f}"


def _cell(fig: Mapping[str, float] | None, t: Target) -> str:
    if fig is None:
        return "-"
    if t.key in _PAIRS:
        return f"{_fmt(fig.get(t.key), t.unit)} / {_fmt(fig.get(_PAIRS[t.key]), t.unit)}"
    return _fmt(fig.get(t.key), t.unit)


def _target_range(t: Target, real: Mapping[str, Mapping[str, float]]) -> tuple[float | None, float | None] | None:
    """The target's ``(lo, hi)`` in the figure's units (relative targets scaled by the real captures'
    mean), or ``None`` when it cannot be set (no target; a relative one with no real figure)."""
    if t.lo is None and t.hi is None:
        return None
    if not t.relative:
        return t.lo, t.hi
    vals = [f.get(t.key) for f in real.values() if _finite(f.get(t.key))]
    if not vals:
        return None
    m = float(np.mean(vals))
    return (None if t.lo is None else t.lo * m), (None if t.hi is None else t.hi * m)


def realism_table(
    real: Mapping[str, Mapping[str, float]], sim: Mapping[str, float], targets: Sequence[Target] = TARGETS
) -> list[dict]:
    """One row per target: ``artefact``, ``key``, ``real`` (capture name -> figure), ``sim`` (figure),
    ``target`` (text), ``lo``/``hi`` (the range in the figure's units, ``None`` if open), ``verdict``
    (``"within target"``, ``"not within"``, or ``"-"`` where there is no target or no figure) and
    ``cells`` (each column as printed: the captures in ``real``'s order, then ``sim``).

    Args:
        real: figures per real capture (:func:`dkpos.sim.commands_realism.measure_real_captures`).
        sim: the simulator's figures (:func:`measure_simulator`).
    """
    rows = []
    for t in targets:
        rng = _target_range(t, real)
        x = sim.get(t.key)
        if rng is None:
            verdict, text = "-", t.text or "-"
        else:
            lo, hi = rng
            if t.relative:
                text = f"{_fmt(lo, t.unit)} - {_fmt(hi, t.unit)} ({t.text})"
            else:
                text = t.text
            if not _finite(x):
                verdict = "-"
            else:
                ok = (lo is None or x >= lo - 1e-12) and (hi is None or x <= hi + 1e-12)
                verdict = "within target" if ok else "not within"
        rows.append(
            {
                "artefact": t.artefact,
                "key": t.key,
                "real": {name: f.get(t.key) for name, f in real.items()},
                "sim": x,
                "target": text,
                "lo": None if rng is None else rng[0],
                "hi": None if rng is None else rng[1],
                "verdict": verdict,
                "cells": [_cell(f, t) for f in real.values()] + [_cell(sim, t)],
            }
        )
    return rows


def format_table(rows: Sequence[dict], real_names: Sequence[str], sim_name: str = "dkpos sim") -> str:
    """``rows`` (:func:`realism_table`) as a markdown table: artefact, one column per real capture
    (labels from :data:`REAL_CAPTURES` where known), the simulator, the target and the verdict."""
    labels = [REAL_CAPTURES[n][0] if n in REAL_CAPTURES else n for n in real_names]
    head = ["artefact", *labels, sim_name, "target", "verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([r["artefact"], *r["cells"], r["target"], r["verdict"]]) + " |")
    return "\n".join(lines)
