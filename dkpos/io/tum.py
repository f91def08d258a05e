"""TUM RGB-D benchmark folders (Sturm et al., IROS 2012; the freiburg Kinect v1 sequences).

A folder holds::

    rgb/<time>.png        8-bit RGB, 640x480
    depth/<time>.png      16-bit grey: depth in metres x 5000 (0 = no reading)
    rgb.txt, depth.txt    "timestamp filename" per line, '#' comments
    groundtruth.txt       optional: "timestamp tx ty tz qx qy qz qw", the colour
                          camera's optical centre in the world (motion capture)

Colour and depth are associated like the benchmark's ``associate.py``
(:func:`~dkpos.io.associate.associate`, ``max_time_difference`` 0.02 s by
default); the sequence's timestamps are the depth frames'.

TUM depth is metric and stays metric: the reader gives sequences of metric
``depth`` (float32 metres, ``png / depth_scale``, NaN where the PNG holds 0),
through a 65536-entry table (exact and fast). Nothing is rounded to a Kinect
raw step and no range is cut: every TUM reading (the benchmark's reach 9-10 m)
is kept. Without a ``dkpos.json`` the camera is the ``"tum"`` preset
(:mod:`dkpos.geometry.cameras`: the intrinsics TUM documents for its registered
depth, 525/525/319.5/239.5, rescaled if the frames are not 640x480, and the
metric depth model of ``depth_scale``); the freiburg calibrations are the
presets ``tum_fr1`` .. ``tum_fr3``.

The writer writes metric PNGs (``round(depth x depth_scale)``, 0 for no
reading) from either kind of sequence: metric depth as it is, raw readings
converted with ``seq.camera``'s depth model. A dkpos-written TUM folder reads
back to within half the PNG's unit (0.1 mm at 5000 units per metre); depth
beyond ``65535 / depth_scale`` (13.1 m) cannot be written and is refused.

dkpos's writer also writes ``dkpos.json`` (manifest: exact times, camera,
fps, ground truth) and, when the ground truth has ``"T_base_cam"``, a
``groundtruth.txt`` with that pose at every frame. Without a ``dkpos.json``,
``groundtruth.txt`` is read into ``ground_truth["T_world_cam"]`` ``(1,T,4,4)``:
the pose nearest in time to each depth frame (within ``max_time_difference``),
NaN where there is none.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from dkpos.geometry import transforms
from dkpos.geometry.camera import DepthModel, KinectV1, raw_depth_table
from dkpos.geometry.cameras import camera_preset
from dkpos.io._common import (
    GT_DIR,
    SIDECAR_NAME,
    build_manifest,
    check_folder,
    check_reader_options,
    ensure_writable_folder,
    frame_folder_stems,
    frame_times,
    remove_listed,
    save_manifest,
    scan_result,
    sequence_arrays,
)
from dkpos.io._files import check_entry, read_text
from dkpos.io._threads import default_workers, run_parallel
from dkpos.io.associate import pair_frames
from dkpos.io.errors import RecordingError, RecordingWarning
from dkpos.io.formats import RecordingFormat, reader
from dkpos.io.frames import FrameRef
from dkpos.io.images import read_png_rgb, read_png_size, read_png_u16, write_png_rgb, write_png_u16
from dkpos.io.recording import OnError, Recording
from dkpos.types import RGBDSequence

__all__ = [
    "write_tum",
    "open_tum",
    "read_tum",
    "is_tum",
    "parse_list",
    "depth_to_tum_lut",
    "tum_to_metric_lut",
    "metric_to_tum",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "TUM_DEPTH_SCALE",
    "FORMAT",
]

#: TUM's depth PNG scale: a value of 5000 is one metre.
TUM_DEPTH_SCALE = 5000.0
_LISTS = ("rgb.txt", "depth.txt")


# ---- depth conversion -------------------------------------------------------------------------------------


def depth_to_tum_lut(camera: KinectV1, depth_scale: float = TUM_DEPTH_SCALE) -> np.ndarray:
    """``(2048,)`` uint16: TUM PNG value of each raw reading (0 where the model gives no depth)."""
    d = raw_depth_table(camera).numpy()
    v = np.round(np.where(np.isfinite(d), d, 0.0) * depth_scale)
    if v.max() > 65535:
        raise ValueError(f"depth_scale: {depth_scale} puts depth up to {d[np.isfinite(d)].max():.3f} m past 16 bits")
    return v.astype(np.uint16)


def metric_to_tum(depth: np.ndarray, depth_scale: float = TUM_DEPTH_SCALE) -> np.ndarray:
    """TUM PNG values (uint16, same shape) of metric depth (m): ``round(depth x depth_scale)``, 0 for NaN.

    Raises:
        ValueError: depth past the 16-bit range (``65535 / depth_scale`` m).
    """
    d = np.asarray(depth, dtype=np.float64)
    v = np.round(np.where(np.isnan(d), 0.0, d) * depth_scale)
    if v.size and v.max() > 65535:
        raise ValueError(
            f"depth_scale: {depth_scale} puts depth up to {np.nanmax(d):.3f} m past 16 bits "
            f"(at most {65535 / depth_scale:.3f} m)"
        )
    return v.astype(np.uint16)


def tum_to_metric_lut(depth_scale: float = TUM_DEPTH_SCALE) -> np.ndarray:
    """``(65536,)`` float32: metres of each TUM PNG value (``value / depth_scale`` rounded once to float32),
    NaN for 0 (no reading). Cached per scale (the array is read-only; copy it to modify)."""
    return _tum_to_metric_lut(float(depth_scale))


@functools.lru_cache(maxsize=16)
def _tum_to_metric_lut(depth_scale: float) -> np.ndarray:
    lut = (np.arange(65536, dtype=np.float64) / depth_scale).astype(np.float32)
    lut[0] = np.nan
    lut.setflags(write=False)
    return lut


# ---- quaternions (TUM order: qx qy qz qw) ------------------------------------------------------------------


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """``(...,3,3)`` rotation matrices -> ``(...,4)`` unit quaternions ``(x, y, z, w)``, ``w >= 0`` (float64).

    :func:`dkpos.geometry.matrix_to_quaternion` on NumPy arrays; a matrix with
    a NaN or infinite entry (a pose that is not known) gives a NaN quaternion,
    so it stays unknown in a written ``groundtruth.txt``.
    """
    R = torch.from_numpy(np.array(R, dtype=np.float64))  # a copy: the caller keeps its array
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R: expected (...,3,3), got {tuple(R.shape)}")
    known = torch.isfinite(R).flatten(-2).all(-1)
    q = torch.full((*R.shape[:-2], 4), math.nan, dtype=torch.float64)
    if bool(known.any()):
        q[known] = transforms.matrix_to_quaternion(R[known])
    return q.numpy()


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """``(...,4)`` quaternions ``(x, y, z, w)`` (normalised here) -> ``(...,3,3)`` rotation matrices (float64).

    :func:`dkpos.geometry.quaternion_to_matrix` on NumPy arrays; a quaternion
    that is zero or has a NaN or infinite entry gives a NaN matrix.
    """
    q = torch.from_numpy(np.array(q, dtype=np.float64))
    if q.shape[-1:] != (4,):
        raise ValueError(f"q: expected (...,4), got {tuple(q.shape)}")
    known = torch.isfinite(q).all(-1) & (q != 0).any(-1)
    R = torch.full((*q.shape[:-1], 3, 3), math.nan, dtype=torch.float64)
    if bool(known.any()):
        R[known] = transforms.quaternion_to_matrix(q[known])
    return R.numpy()


# ---- writing ----------------------------------------------------------------------------------------------


def _list_text(kind: str, entries: list[str]) -> str:
    head = f"# {kind}\n# file: 'written by dkpos'\n# timestamp filename\n"
    return head + "".join(f"{e}\n" for e in entries)


def write_tum(
    seq: RGBDSequence,
    folder: str | Path,
    index: int = 0,
    *,
    overwrite: bool = False,
    depth_scale: float = TUM_DEPTH_SCALE,
    compress_level: int = 1,
    sidecar: bool = True,
    num_workers: int | None = None,
) -> Path:
    """Write sequence ``index`` of ``seq`` as a TUM RGB-D folder.

    Frame ``t`` becomes ``rgb/<time>.png`` and ``depth/<time>.png`` (``%.6f``
    of its timestamp, as TUM names files): metric depth (``seq.depth``, or raw
    readings converted with ``seq.camera``'s depth model) times ``depth_scale``,
    rounded (0 for no reading).

    Args:
        depth_scale: PNG units per metre (TUM: 5000).
        compress_level: PNG zlib level 0-9.
        sidecar: also write ``dkpos.json`` (exact times, camera, ground truth).
        overwrite: replace a TUM recording in ``folder`` (the files its lists
            name are deleted first); otherwise an existing ``rgb.txt`` /
            ``depth.txt`` is an error.
        num_workers: encoding threads.

    Raises:
        RecordingError: the folder holds a recording already.
        ValueError: two frames closer than 1 us (same file name), depth past the PNG's 16 bits, bad ``seq``.
    """
    rgb, depth, _ = sequence_arrays(seq, index)
    if not isinstance(depth_scale, (int, float)) or not depth_scale > 0:
        raise ValueError(f"depth_scale: expected a positive number, got {depth_scale!r}")
    if not isinstance(compress_level, int) or not 0 <= compress_level <= 9:
        raise ValueError(f"compress_level: expected an int in 0..9, got {compress_level!r}")
    times = frame_times(seq, index)
    stamps = [f"{t:.6f}" for t in times]
    if len(set(stamps)) != len(stamps):
        raise ValueError("seq.timestamps: two frames print the same %.6f time (TUM names files by time)")
    if depth.dtype.kind == "f":
        pngs = metric_to_tum(depth, depth_scale)
    else:
        pngs = depth_to_tum_lut(seq.camera, depth_scale)[depth]
    out = ensure_writable_folder(folder, _LISTS, overwrite)
    if overwrite:
        for name in _LISTS:
            if (out / name).is_file():
                try:
                    entries, _ = parse_list(out / name, "skip")
                except RecordingError:  # a list naming files outside the folder: delete none of them
                    entries = []
                remove_listed(out, [e for _, e in entries])
                (out / name).unlink()
        if (out / GT_DIR).is_dir():
            remove_listed(out, [f"{GT_DIR}/{f.name}" for f in (out / GT_DIR).glob("*.npy")])
    for stale in (SIDECAR_NAME, "groundtruth.txt"):
        if (out / stale).exists():
            (out / stale).unlink()
    (out / "rgb").mkdir(exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    names = [(f"rgb/{s}.png", f"depth/{s}.png") for s in stamps]

    def write(t: int) -> None:
        write_png_rgb(out / names[t][0], rgb[t], compress_level)
        write_png_u16(out / names[t][1], pngs[t], compress_level)

    run_parallel(write, range(len(names)), default_workers() if num_workers is None else num_workers)
    pose = seq.ground_truth.get("T_base_cam")
    if isinstance(pose, Tensor) and pose.shape[1:] == (4, 4):
        T = pose[index % seq.batch_size].detach().cpu().to(torch.float64).numpy()
        q = matrix_to_quaternion(T[:3, :3])
        row = " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q))
        (out / "groundtruth.txt").write_text(
            "# ground truth trajectory\n# file: 'written by dkpos' (T_base_cam, static)\n"
            "# timestamp tx ty tz qx qy qz qw\n" + "".join(f"{s} {row}\n" for s in stamps)
        )
    if sidecar:
        save_manifest(out / SIDECAR_NAME, build_manifest(seq, index, out, "tum", names))
    (out / "depth.txt").write_text(_list_text("depth maps", [f"{s} {d}" for s, (_, d) in zip(stamps, names)]))
    (out / "rgb.txt").write_text(_list_text("color images", [f"{s} {r}" for s, (r, _) in zip(stamps, names)]))
    return out


# ---- reading ----------------------------------------------------------------------------------------------


def parse_list(path: Path, on_error: OnError = "skip", columns: int = 2) -> tuple[list[tuple[float, str]], list[str]]:
    """Parse a TUM list file (``rgb.txt``, ``depth.txt``): ``(time, file)`` per line, and bad-line messages.

    ``'#'`` lines and blank lines are skipped. With ``on_error="raise"`` a bad
    line raises :class:`RecordingError` naming ``path:line``. A file name that
    does not stay inside the folder (absolute, or ``..`` climbing out of it)
    is a :class:`RecordingError` naming the line whatever ``on_error`` says:
    the list is refused, not one frame. Only a regular file inside its folder
    is read.
    """
    text = read_text(path, path.parent)
    entries, bad = [], []
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            if len(parts) != columns:
                raise ValueError
            t = float(parts[0])
            if not np.isfinite(t):
                raise ValueError
        except ValueError:
            msg = f"{path}:{lineno}: cannot parse {s!r:.80} (expected 'timestamp filename')"
            if on_error == "raise":
                raise RecordingError(msg) from None
            bad.append(msg)
            continue
        why = check_entry(parts[1])
        if why is not None:
            raise RecordingError(f"{path}:{lineno}: entry {parts[1]!r:.200} {why}; refused")
        entries.append((t, parts[1]))
    return entries, bad


def _list_folder(path: Path, sub: str) -> tuple[list[tuple[float, str]], list[str]]:
    """Entries of a folder without its list file: files named ``<time>.png``."""
    entries, bad = [], []
    for f in sorted((path / sub).iterdir()):
        try:
            t = float(f.stem)
        except ValueError:
            t = math.nan
        if math.isfinite(t):
            entries.append((t, f"{sub}/{f.name}"))
        else:  # "nan.png" and "inf.png" parse as floats but are no time
            bad.append(f"{f}: not named <timestamp>.png")
    return entries, bad


def _parse_groundtruth(path: Path, on_error: OnError) -> tuple[np.ndarray, np.ndarray, list[str]]:
    times, poses, bad = [], [], []
    for lineno, line in enumerate(read_text(path, path.parent).splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            v = [float(x) for x in s.split()]
            if len(v) != 8 or not np.isfinite(v).all() or not np.linalg.norm(v[4:]) > 1e-9:
                raise ValueError  # a zero quaternion is no rotation
        except ValueError:
            msg = f"{path}:{lineno}: cannot parse {s!r:.80} (expected 'timestamp tx ty tz qx qy qz qw')"
            if on_error == "raise":
                raise RecordingError(msg) from None
            bad.append(msg)
            continue
        times.append(v[0])
        poses.append(v[1:])
    return np.asarray(times), np.asarray(poses).reshape(-1, 7), bad


def _read_streams(path: Path, on_error: OnError) -> tuple[dict[str, list[tuple[float, str]]], list[str], list[str]]:
    """The ``"rgb"`` and ``"depth"`` entries ``(time, file)`` of ``path`` in time order, the bad-line
    messages and the notes: from ``rgb.txt``/``depth.txt``, or the ``<time>.png`` names of a stream's
    folder when its list is missing."""
    streams, bad, notes = {}, [], []
    for sub in ("rgb", "depth"):
        lst = path / f"{sub}.txt"
        if lst.is_file():
            entries, b = parse_list(lst, on_error)
        elif (path / sub).is_dir():
            entries, b = _list_folder(path, sub)
            notes.append(f"no {lst.name}: frames taken from {sub}/ file names")
        else:
            raise RecordingError(f"{lst}: missing, and no {sub}/ folder either (not a TUM RGB-D recording)")
        streams[sub] = sorted(entries)
        bad += b
    return streams, bad, notes


def _unlisted(path: Path, listed: set[str]) -> list[str]:
    """The files of ``rgb/`` and ``depth/`` that no list names, sorted."""
    return sorted(
        str(f)
        for sub in ("rgb", "depth")
        if (path / sub).is_dir()
        for f in (path / sub).iterdir()
        if f"{sub}/{f.name}" not in listed
    )


def _scan_meta(path: Path, unmatched: list[str], extra: list[str], bad: list[str], notes: list[str]) -> dict:
    """What the scan of ``path`` found besides the frames, for ``meta``; a warning names what is ignored."""
    meta: dict = {}
    for key, value in (("unmatched", unmatched), ("extra_files", extra), ("bad_list_lines", bad), ("notes", notes)):
        if value:
            meta[key] = value
    if unmatched or extra or bad:
        first = (unmatched or extra or bad)[0]
        warnings.warn(
            f"{path}: ignoring {len(unmatched)} unpaired frame(s), {len(extra)} unlisted file(s), "
            f"{len(bad)} bad line(s); first: {first}",
            RecordingWarning,
            stacklevel=3,
        )
    return meta


def _frame_poses(gt_file: Path, frame_t: np.ndarray, on_error: OnError, max_time_difference: float):
    """``T_world_cam`` ``(T,4,4)`` float64 at the frame times ``frame_t`` ``(T,)`` (s) from ``groundtruth.txt``:
    the pose nearest in time within ``max_time_difference``, NaN where there is none; and the bad-line messages."""
    times, poses, bad = _parse_groundtruth(gt_file, on_error)
    T_world_cam = np.full((len(frame_t), 4, 4), np.nan)
    if len(times):
        order = np.argsort(times, kind="stable")
        st = times[order]
        hi = np.clip(np.searchsorted(st, frame_t), 0, len(st) - 1)
        lo = np.clip(hi - 1, 0, len(st) - 1)
        pick = np.where(np.abs(st[lo] - frame_t) <= np.abs(st[hi] - frame_t), lo, hi)
        near = np.abs(st[pick] - frame_t) < max_time_difference
        j = order[pick[near]]
        T = np.zeros((len(j), 4, 4))
        T[:, :3, :3] = quaternion_to_matrix(poses[j, 3:])
        T[:, :3, 3] = poses[j, :3]
        T[:, 3, 3] = 1.0
        T_world_cam[near] = T
    return T_world_cam, bad


def open_tum(
    folder: str | Path,
    camera: KinectV1 | None = None,
    *,
    fps: float | None = None,
    max_time_difference: float = 0.02,
    depth_scale: float = TUM_DEPTH_SCALE,
    on_error: OnError = "skip",
    num_workers: int | None = None,
) -> Recording:
    """Open a TUM RGB-D folder lazily (the lists are parsed and the streams associated when it is opened).

    Args:
        folder: the recording folder.
        camera: overrides the camera (else ``dkpos.json``'s, else the ``"tum"``
            preset: 525/525/319.5/239.5, which TUM documents for its registered
            depth, rescaled if the frames are not 640x480, with the metric
            depth model of ``depth_scale``). The depth stays metric whatever
            its depth model.
        fps: overrides the frame rate (Hz; else ``dkpos.json``'s, else ``1 / median``
            depth interval).
        max_time_difference: largest RGB-depth time gap paired (s); also for
            matching ``groundtruth.txt`` poses.
        depth_scale: PNG units per metre.
        on_error: ``"skip"`` (corrupt frames and bad list lines reported in
            meta) or ``"raise"``; with ``"raise"``, files in ``rgb/``/``depth/``
            the lists do not name are an error too.
        num_workers: decoding threads.

    Raises:
        RecordingError: missing folder, no list file and no ``rgb/``+``depth/``
            folders, no RGB-depth pair, malformed ``dkpos.json``.
    """
    check_reader_options(on_error, max_time_difference)
    if not isinstance(depth_scale, (int, float)) or not depth_scale > 0:
        raise ValueError(f"depth_scale: expected a positive number, got {depth_scale!r}")
    path = check_folder(folder)
    streams, bad, notes = _read_streams(path, on_error)
    rgb, depth = streams["rgb"], streams["depth"]
    extra = _unlisted(path, {name for _, name in rgb + depth})
    if extra and on_error == "raise":
        raise RecordingError(f"{extra[0]}: not listed in rgb.txt/depth.txt ({len(extra)} extra file(s))")
    if not rgb or not depth:
        raise RecordingError(f"{path}: {len(rgb)} RGB and {len(depth)} depth frames listed; need both")
    matched, unmatched = pair_frames(depth, rgb, max_time_difference)
    if not matched:
        raise RecordingError(f"{path}: no RGB frame within {max_time_difference} s of any depth frame")
    meta = _scan_meta(path, unmatched, extra, bad, notes)
    peek = functools.partial(read_png_size, root=path)
    times_file = path / "depth.txt" if (path / "depth.txt").is_file() else path / "depth"
    default = dataclasses.replace(camera_preset("tum"), depth=DepthModel.metric(depth_scale))
    scan = scan_result(path, matched, camera, fps, default, peek, meta, times_file)
    gt_file = path / "groundtruth.txt"
    if not (path / SIDECAR_NAME).is_file() and gt_file.is_file():  # the sidecar's ground truth comes first
        frame_t = np.array([t for *_, t in matched])
        T_world_cam, bad_gt = _frame_poses(gt_file, frame_t, on_error, max_time_difference)
        if bad_gt:
            scan["meta"].setdefault("bad_list_lines", []).extend(bad_gt)
        scan["ground_truth"] = {"T_world_cam": torch.from_numpy(T_world_cam)}
        scan["per_frame"] = {"T_world_cam"}
        scan["refs"] = [FrameRef(r.rgb, r.depth, r.timestamp, i) for i, r in enumerate(scan["refs"])]
    lut = tum_to_metric_lut(depth_scale)

    def read_depth(p: Path, *, size=None) -> np.ndarray:
        return lut[read_png_u16(p, size=size, root=path)]  # PNG units -> float32 metres, by table

    read_rgb = functools.partial(read_png_rgb, root=path)
    return Recording(
        path,
        "tum",
        decode_rgb=read_rgb,
        decode_depth=read_depth,
        on_error=on_error,
        num_workers=num_workers,
        files=True,
        metric=True,
        **scan,
    )


# ---- the format ---------------------------------------------------------------------------------------------


def is_tum(folder: Path) -> bool:
    """``folder`` holds a TUM RGB-D recording: it has ``rgb.txt`` or ``depth.txt``, or ``rgb/`` and
    ``depth/`` folders whose depth PNGs are not all named by frame number (native frames are)."""
    if any((folder / name).is_file() for name in _LISTS):
        return True
    stems = frame_folder_stems(folder)
    return stems is not None and not (stems and all(s.isdigit() for s in stems))


FORMAT = RecordingFormat("tum", is_tum, open_tum, write_tum, marker="rgb.txt/depth.txt or rgb/+depth/")

#: ``read_tum(folder, camera=None, *, start=0, stop=None, **options)``: :func:`dkpos.io.read_recording` of
#: a TUM RGB-D folder (frames ``start:stop`` after association; ``options`` as :func:`open_tum`).
read_tum = reader("tum")
