"""Shared by the writers and readers: sequence -> arrays, the dkpos manifest, folder checks.

The manifest is the JSON file in which dkpos keeps what an image folder cannot
hold: exact timestamps, camera model, frame rate, ground truth and meta. It is
the whole index of the native format (``sequence.json``) and a sidecar
(``dkpos.json``) of the libfreenect and TUM folders dkpos writes, which other
tools ignore. Its schema (version 1)::

    {"format": "dkpos", "version": 1, "layout": "native" | "freenect" | "tum",
     "num_frames": T, "height": H, "width": W, "fps": 30.0,
     "timestamps": [T floats] | null,          # null: arange(T) / fps
     "timestamps_dtype": "float64" | "float32",
     "camera": {fx, fy, cx, cy, width, height, rgb_offset, depth: {kind, H, K, O, L, a, b, min_depth, max_depth}},
                                               # max_depth "inf": no upper limit
     "depth": "raw" | "metric",                # what the sequence carried (absent: "raw")
     "frames": [[rgb file, depth file], ...],  # relative to the folder, in time order
     "ground_truth": {name: {"dtype", "shape" (without B), "data": [...] | "file": "ground_truth/<name>.npy",
                             "per_frame": bool}},
     "meta": {...}, "meta_dropped": [keys that could not be stored]}

A manifest is untrusted input: :func:`load_manifest` checks every field
(types, finite numbers, a frame size within
:data:`~dkpos.io.images.MAX_FRAME_PIXELS`, a camera of the frame size, finite
timestamps, entries that stay inside the folder, ground truth of the shapes
:class:`~dkpos.types.RGBDSequence` documents) and raises
:class:`~dkpos.io.errors.RecordingError` naming the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from dkpos.geometry.camera import KinectV1, check_metric_depth, raw_depth_table
from dkpos.io._files import check_entry
from dkpos.io._serialize import (
    PER_FRAME_KEYS,
    PER_SEQUENCE_KEYS,
    camera_from_dict,
    camera_to_dict,
    decode_tensor,
    encode_tensor,
    from_jsonable,
    is_per_frame,
    jsonable,
    read_json,
    write_json,
)
from dkpos.io.errors import RecordingError
from dkpos.io.frames import FrameRef
from dkpos.io.images import MAX_FRAME_PIXELS, RAW_DEPTH_MAX
from dkpos.io.recording import rescale_camera
from dkpos.types import BATCH_META_KEYS, RGBDSequence, check_ground_truth

__all__ = ["rescale_camera"]  # re-exported: the readers' camera rescaling lives beside the Recording

MANIFEST_VERSION = 1
GT_DIR = "ground_truth"


def check_folder(path) -> Path:
    """``path`` as a Path to an existing folder, else :class:`RecordingError`."""
    if not isinstance(path, (str, Path)):
        raise TypeError(f"path: expected a str or Path, got {type(path).__name__}")
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: recording folder does not exist")
    if not p.is_dir():
        raise RecordingError(f"{p}: expected a recording folder, got a file")
    return p


def check_reader_options(on_error: str, max_time_difference: float) -> None:
    """The options of the readers that pair two streams by time: ``on_error`` and ``max_time_difference`` (s)."""
    if on_error not in ("skip", "raise"):
        raise ValueError(f"on_error: expected 'skip' or 'raise', got {on_error!r}")
    if isinstance(max_time_difference, bool) or not isinstance(max_time_difference, (int, float)):
        raise TypeError(f"max_time_difference: expected seconds, got {type(max_time_difference).__name__}")
    if not max_time_difference > 0:
        raise ValueError(f"max_time_difference: expected a positive number of seconds, got {max_time_difference}")


def frame_folder_stems(folder: Path, limit: int = 16) -> list[str] | None:
    """The names (without ``.png``) of up to ``limit`` PNGs in ``folder/depth``, ``None`` unless ``folder``
    has both ``rgb/`` and ``depth/`` folders: numbers (``000000``) in a native recording, times in TUM's."""
    if not ((folder / "rgb").is_dir() and (folder / "depth").is_dir()):
        return None
    return [f.stem for f in (folder / "depth").iterdir() if f.suffix == ".png"][:limit]


def check_index(seq: RGBDSequence, index: int) -> int:
    if not isinstance(seq, RGBDSequence):
        raise TypeError(f"seq: expected an RGBDSequence, got {type(seq).__name__}")
    if not isinstance(index, int) or isinstance(index, bool):
        raise TypeError(f"index: expected an int, got {type(index).__name__}")
    B = seq.batch_size
    if not -B <= index < B:
        raise ValueError(f"index: {index} out of range for a batch of {B}")
    return index % B


def sequence_arrays(seq: RGBDSequence, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Sequence ``index`` of ``seq`` as ``(T,H,W,3)`` uint8 RGB, ``(T,H,W)`` depth and ``(T,)`` times.

    The depth is uint16 raw readings for a sequence of raw depth, float32
    metres (NaN = no reading) for one of metric depth. Float RGB in [0,1] is
    quantised to uint8 (``round(255 x)``); raw depth must be 11-bit
    (0..2047). Times are ``None`` when ``seq.timestamps`` is.
    """
    b = check_index(seq, index)
    rgb = seq.rgb[b].detach().cpu()
    if rgb.is_floating_point():
        if not bool(torch.isfinite(rgb).all()):
            raise ValueError("seq.rgb: expected finite float values in [0,1], got NaN or inf")
        rgb = (rgb.clamp(0, 1) * 255).round().to(torch.uint8)
    elif rgb.dtype != torch.uint8:
        raise TypeError(f"seq.rgb: expected uint8 or float in [0,1], got {rgb.dtype}")
    rgb_np = rgb.permute(0, 2, 3, 1).contiguous().numpy()
    if seq.raw_depth is None:
        depth = seq.depth[b, :, 0].detach().cpu().to(torch.float32)
        check_metric_depth("seq.depth", depth)
        depth_np = depth.numpy()
    else:
        raw = seq.raw_depth[b, :, 0].detach().cpu()
        if raw.numel() and (int(raw.min()) < 0 or int(raw.max()) > RAW_DEPTH_MAX):
            raise ValueError(
                f"seq.raw_depth: expected 11-bit raw readings in [0, {RAW_DEPTH_MAX}], "
                f"got values in [{int(raw.min())}, {int(raw.max())}]"
            )
        depth_np = raw.to(torch.int32).numpy().astype(np.uint16)
    if seq.timestamps is not None and seq.timestamps.dtype not in (torch.float16, torch.float32, torch.float64):
        raise TypeError(f"seq.timestamps: expected float16/32/64 seconds, got {seq.timestamps.dtype}")
    ts = None if seq.timestamps is None else seq.timestamps[b].detach().cpu().to(torch.float64).numpy()
    if ts is not None and not np.isfinite(ts).all():
        raise ValueError("seq.timestamps: expected finite times")
    return rgb_np, depth_np, ts


def metric_frames(seq: RGBDSequence, depth: np.ndarray) -> np.ndarray:
    """``(T,H,W)`` float64 metres (NaN = no reading) of :func:`sequence_arrays`' depth: metric depth as it
    is, raw readings through ``seq.camera``'s depth model (a 2048-entry table computed in float64)."""
    if depth.dtype.kind == "f":
        return depth.astype(np.float64)
    return raw_depth_table(seq.camera).numpy()[depth]


def frame_times(seq: RGBDSequence, index: int) -> np.ndarray:
    """``(T,)`` float64 seconds of sequence ``index`` (from fps when none were recorded)."""
    b = check_index(seq, index)
    return seq.times()[b].detach().cpu().to(torch.float64).numpy()


def build_manifest(seq: RGBDSequence, index: int, folder: Path, layout: str, frames: list[tuple[str, str]]) -> dict:
    """The manifest dict for sequence ``index`` (ground-truth arrays too large to inline are saved by this call)."""
    b = check_index(seq, index)
    T = seq.num_frames
    H, W = seq.image_size
    gt = {}
    for name, value in seq.ground_truth.items():
        if not isinstance(value, Tensor):
            raise TypeError(f"seq.ground_truth[{name!r}]: expected a tensor, got {type(value).__name__}")
        if value.dim() == 0 or value.shape[0] != seq.batch_size:
            raise ValueError(
                f"seq.ground_truth[{name!r}]: expected a leading batch dimension {seq.batch_size}, "
                f"got {tuple(value.shape)}"
            )
        if not name or "/" in name or "\\" in name or name.startswith("."):
            raise ValueError(f"seq.ground_truth: key {name!r} cannot name a file")
        entry = encode_tensor(value[b], folder, f"{GT_DIR}/{name}.npy")
        entry["per_frame"] = is_per_frame(name, value, T)
        gt[name] = entry
    meta, dropped = {}, []
    for key, value in seq.meta.items():
        if key in BATCH_META_KEYS:  # rows of this batch: the reader rebuilds them for the recording it reads
            continue
        if not isinstance(key, str) or "/" in key:
            dropped.append(str(key))
            continue
        j, ok = jsonable(value, folder, f"{GT_DIR}/meta.{key}")
        if ok:
            meta[key] = j
        else:
            dropped.append(key)
    ts = None if seq.timestamps is None else [float(t) for t in seq.timestamps[b].detach().cpu().to(torch.float64)]
    return {
        "format": "dkpos",
        "version": MANIFEST_VERSION,
        "layout": layout,
        "num_frames": T,
        "height": H,
        "width": W,
        "fps": float(seq.fps),
        "timestamps": ts,
        "timestamps_dtype": "float64" if seq.timestamps is None else str(seq.timestamps.dtype).removeprefix("torch."),
        "camera": camera_to_dict(seq.camera),
        "depth": "metric" if seq.is_metric else "raw",
        "frames": [list(f) for f in frames],
        "ground_truth": gt,
        "meta": meta,
        "meta_dropped": dropped,
    }


@dataclass
class Manifest:
    """A parsed manifest (see the module doc); tensors without the batch dimension."""

    path: Path
    layout: str
    num_frames: int
    height: int
    width: int
    fps: float
    timestamps: list[float] | None
    timestamps_dtype: torch.dtype
    camera: KinectV1
    frames: list[tuple[str, str]]
    ground_truth: dict[str, Tensor] = field(default_factory=dict)
    per_frame: set[str] = field(default_factory=set)
    meta: dict = field(default_factory=dict)
    depth: str = "raw"  # "raw" readings or "metric" depth, as the written sequence carried it


def _need(d: dict, key: str, types, where: Path):
    if key not in d:
        raise RecordingError(f"{where}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, types):
        raise RecordingError(f"{where}: key {key!r} has the wrong type ({type(v).__name__})")
    return v


def load_manifest(path: Path) -> Manifest:
    """Read and validate a manifest; every problem is a :class:`RecordingError` naming ``path``.

    Frame entries are checked to stay inside the folder (absolute paths and
    ``..`` leaving it refuse the manifest); files they name are not opened here.
    """
    folder = path.parent
    d = read_json(path, folder)
    if not isinstance(d, dict):
        raise RecordingError(f"{path}: expected a JSON object")
    if d.get("format") != "dkpos":
        raise RecordingError(f"{path}: not a dkpos manifest (format {d.get('format')!r:.80})")
    version = d.get("version")
    if version != MANIFEST_VERSION:
        raise RecordingError(
            f"{path}: unsupported manifest version {version!r:.80} (this dkpos reads {MANIFEST_VERSION})"
        )
    T = _need(d, "num_frames", int, path)
    H = _need(d, "height", int, path)
    W = _need(d, "width", int, path)
    fps = float(_need(d, "fps", (int, float), path))
    if T < 1 or H < 1 or W < 1 or not (math.isfinite(fps) and fps > 0):
        raise RecordingError(f"{path}: bad num_frames/height/width/fps {T}/{H}/{W}/{fps}")
    if H * W > MAX_FRAME_PIXELS:
        raise RecordingError(f"{path}: height x width {H}x{W} is above the {MAX_FRAME_PIXELS} pixels of a frame")
    ts = d.get("timestamps")
    if ts is not None:
        if (
            not isinstance(ts, list)
            or len(ts) != T
            or not all(isinstance(t, (int, float)) and not isinstance(t, bool) for t in ts)
        ):
            raise RecordingError(f"{path}: 'timestamps' must be null or {T} numbers")
        ts = [float(t) for t in ts]
        bad = [i for i, t in enumerate(ts) if not math.isfinite(t)]
        if bad:
            raise RecordingError(f"{path}: 'timestamps' must be finite, got NaN or inf at frame(s) {bad[:10]}")
    ts_name = d.get("timestamps_dtype", "float64")
    ts_dtype = {"float64": torch.float64, "float32": torch.float32, "float16": torch.float16}.get(
        ts_name if isinstance(ts_name, str) else ""
    )
    if ts_dtype is None:
        raise RecordingError(f"{path}: bad timestamps_dtype {d.get('timestamps_dtype')!r:.80}")
    camera = camera_from_dict(_need(d, "camera", dict, path), f"{path} (camera)")
    if (camera.height, camera.width) != (H, W):
        raise RecordingError(f"{path}: camera is {camera.width}x{camera.height}, the frames (width x height) {W}x{H}")
    frames = _need(d, "frames", list, path)
    if len(frames) != T:
        raise RecordingError(f"{path}: {len(frames)} frames listed, num_frames says {T}")
    pairs = []
    for i, f in enumerate(frames):
        if not (isinstance(f, list) and len(f) == 2 and all(isinstance(s, str) and s for s in f)):
            raise RecordingError(f"{path}: frames[{i}] must be [rgb file, depth file], got {f!r:.80}")
        for name in f:
            why = check_entry(name)
            if why is not None:
                raise RecordingError(f"{path}: frames[{i}] entry {name!r:.200} {why}; refused")
        pairs.append((f[0], f[1]))
    gt, per_frame = {}, set()
    for name, entry in _need(d, "ground_truth", dict, path).items():
        t = decode_tensor(entry, folder, f"{path} (ground_truth[{name!r}])")
        flag = entry.get("per_frame", False)
        if not isinstance(flag, bool):
            raise RecordingError(f"{path}: ground_truth[{name!r}].per_frame must be a boolean, got {flag!r:.80}")
        if name in PER_FRAME_KEYS | PER_SEQUENCE_KEYS and flag != is_per_frame(name, t[None], T):
            stored, known = ("per frame", "per sequence") if flag else ("per sequence", "per frame")
            raise RecordingError(f"{path}: ground_truth[{name!r}] is stored {stored}, but {name!r} is {known}")
        if flag:
            if t.dim() == 0 or t.shape[0] != T:
                raise RecordingError(
                    f"{path}: per-frame ground_truth[{name!r}] has {tuple(t.shape)}, expected T={T} rows"
                )
            per_frame.add(name)
        gt[name] = t
    try:
        check_ground_truth({k: v[None] for k, v in gt.items()}, 1, T, H, W)
    except (TypeError, ValueError) as e:
        raise RecordingError(f"{path}: {e}") from None
    meta = from_jsonable(d.get("meta", {}), folder, f"{path} (meta)")
    if not isinstance(meta, dict):
        raise RecordingError(f"{path}: 'meta' must be an object")
    for key in BATCH_META_KEYS:  # rows of the batch it was written from, not of this recording
        meta.pop(key, None)
    layout = d.get("layout", "")
    depth = d.get("depth", "raw")
    if depth not in ("raw", "metric"):
        raise RecordingError(f"{path}: 'depth' must be 'raw' or 'metric', got {depth!r:.80}")
    if depth == "raw" and not camera.depth.is_raw:
        raise RecordingError(f"{path}: raw depth with a camera whose depth model is {camera.depth.kind!r}")
    return Manifest(path, str(layout), T, H, W, fps, ts, ts_dtype, camera, pairs, gt, per_frame, meta, depth)


def save_manifest(path: Path, manifest: dict) -> None:
    write_json(path, manifest)


def remove_listed(folder: Path, names) -> None:
    """Delete the files ``names`` (relative to ``folder``), only inside ``folder``; missing ones are fine."""
    root = folder.resolve()
    for name in names:
        p = (folder / name).resolve()
        if root in p.parents and p.is_file():
            p.unlink()


def ensure_writable_folder(folder, manifest_names: tuple[str, ...], overwrite: bool) -> Path:
    """Create ``folder``; refuse (unless ``overwrite``) when it already holds a recording."""
    if not isinstance(folder, (str, Path)):
        raise TypeError(f"folder: expected a str or Path, got {type(folder).__name__}")
    p = Path(folder)
    if p.exists() and not p.is_dir():
        raise RecordingError(f"{p}: exists and is not a folder")
    existing = [n for n in manifest_names if (p / n).exists()]
    if existing and not overwrite:
        raise RecordingError(f"{p / existing[0]}: a recording is already there (pass overwrite=True to replace it)")
    p.mkdir(parents=True, exist_ok=True)
    return p


SIDECAR_NAME = "dkpos.json"


def estimate_fps(times: list[float], default: float = 30.0) -> float:
    """``1 / median(frame interval)``, or ``default`` with fewer than two distinct times."""
    if len(times) < 2:
        return default
    dt = np.diff(np.asarray(times, dtype=np.float64))
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if dt.size else default


def scan_result(
    path: Path,
    matched: list[tuple[str, str, float]],
    camera: KinectV1 | None,
    fps: float | None,
    default_camera: KinectV1,
    peek_size,
    meta: dict,
    times_file: Path | None = None,
) -> dict:
    """Keyword arguments for :class:`~dkpos.io.recording.Recording` from a scanned folder.

    Args:
        matched: ``(rgb file, depth file, time)`` per frame, relative to ``path``, in time order.
        camera, fps: the caller's overrides (``None``: from the sidecar, else the defaults).
        default_camera: the format's camera when neither the caller nor a sidecar gives one;
            rescaled (:func:`rescale_camera`) to the frame size: the first of the first few frames
            whose header gives a plausible size, else the first frame read.
        peek_size: ``(rgb file) -> (H, W) | None``, reading only a header.
        meta: what the scan found (copied into the recording's meta).
        times_file: the file the frame times came from when there is no sidecar (named in reports).
    """
    if camera is not None and not isinstance(camera, KinectV1):
        raise TypeError(f"camera: expected a KinectV1 or None, got {type(camera).__name__}")
    if fps is not None and (
        isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0)
    ):
        raise ValueError(f"fps: expected a positive finite number or None, got {fps!r}")
    meta = dict(meta)
    sidecar = path / SIDECAR_NAME
    m = load_manifest(sidecar) if sidecar.is_file() else None
    refs, gt, per_frame = [], {}, set()
    follows = False
    if m is not None:
        rows = {d: k for k, (_, d) in enumerate(m.frames)}
        for rgb, depth, t in matched:
            k = rows.get(depth, -1)
            exact = t if k < 0 else (m.timestamps[k] if m.timestamps is not None else k / m.fps)
            refs.append(FrameRef(path / rgb, path / depth, float(exact), k))
        gt, per_frame = m.ground_truth, m.per_frame
        meta = {**m.meta, **meta}
        implicit = m.timestamps is None and all(r.source_index == i for i, r in enumerate(refs))
        ts_dtype = m.timestamps_dtype
        size = (m.height, m.width)
        cam = camera or m.camera
        rate = fps or m.fps
        times_file = sidecar
    else:
        refs = [FrameRef(path / rgb, path / depth, float(t), -1) for rgb, depth, t in matched]
        implicit = False
        ts_dtype = torch.float64
        rate = fps or estimate_fps([r.timestamp for r in refs])
        if fps is None:
            meta.setdefault("notes", []).append(f"fps {rate:.4g} estimated from the frame times")
        if camera is not None:
            cam, size = camera, (camera.height, camera.width)
        else:
            cam, follows, size = default_camera, True, None
            for ref in refs[:8]:  # a header claiming a huge image is no frame size
                hw = peek_size(ref.rgb)
                if hw is not None and 0 < hw[0] * hw[1] <= MAX_FRAME_PIXELS:
                    size = hw
                    break
    return dict(
        refs=refs,
        camera=cam,
        fps=rate,
        size=size,
        implicit_timestamps=implicit,
        timestamp_dtype=ts_dtype,
        ground_truth=gt,
        per_frame=per_frame,
        meta=meta,
        camera_follows_size=follows,
        timestamps_file=times_file,
    )
