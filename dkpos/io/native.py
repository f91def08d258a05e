"""dkpos's own recording format: what ``dkpos render`` writes.

One sequence per folder::

    folder/
      sequence.json          manifest: camera, fps, timestamps, frame list, ground truth, meta
                             (schema in dkpos/io/_common.py)
      rgb/000000.png ...     8-bit RGB PNG, one per frame
      depth/000000.png ...   16-bit grey PNG holding the raw 11-bit Kinect readings (2047 = none)
      depth/000000.npy ...   or, for a sequence of metric depth, float32 metres (NaN = none), exact
      ground_truth/*.npy     ground-truth arrays too big (or non-finite) for the JSON, e.g. "depth", "instance"

Everything round-trips exactly: ``read_sequence(write_sequence(seq, f, i))``
gives sequence ``i`` of ``seq`` with identical ``rgb`` (uint8; float RGB is
quantised to uint8 on writing), ``raw_depth`` or metric ``depth`` (float32), ``timestamps`` (``None`` stays
``None``), camera, fps and ground-truth tensors (dtype and values); meta
values that are JSON-able or tensors come back, others are listed in the
manifest's ``meta_dropped``. The manifest is written last, so an interrupted
write leaves no readable recording rather than a partial one.
"""

from __future__ import annotations

import functools
import os
import re
import warnings
from pathlib import Path

import numpy as np
import torch

from dkpos.geometry.camera import KinectV1, check_metric_depth
from dkpos.io._common import (
    GT_DIR,
    build_manifest,
    check_folder,
    ensure_writable_folder,
    frame_folder_stems,
    load_manifest,
    save_manifest,
    sequence_arrays,
)
from dkpos.io._files import OutsideRecording, inside
from dkpos.io._threads import default_workers, run_parallel
from dkpos.io.errors import FrameError, RecordingError, RecordingWarning
from dkpos.io.formats import RecordingFormat, reader
from dkpos.io.frames import FrameRef
from dkpos.io.images import (
    RAW_DEPTH_MAX,
    read_npy_depth,
    read_png_rgb,
    read_png_u16,
    write_npy_depth,
    write_png_rgb,
    write_png_u16,
)
from dkpos.io.recording import OnError, Recording
from dkpos.types import RGBDSequence

__all__ = ["write_sequence", "read_sequence", "open_native", "is_native", "MANIFEST_NAME", "FORMAT"]

MANIFEST_NAME = "sequence.json"
_FRAME_RE = re.compile(r"^\d{6,}\.(png|npy)$")


def write_sequence(
    seq: RGBDSequence,
    folder: str | Path,
    index: int = 0,
    *,
    overwrite: bool = False,
    compress_level: int = 1,
    num_workers: int | None = None,
) -> Path:
    """Write sequence ``index`` of the batch ``seq`` to ``folder`` in the native format.

    Args:
        seq: the batch ``(B,T,...)``; rgb uint8 (or float in [0,1], quantised),
            raw depth 11-bit (16-bit PNGs) or metric depth (float32 ``.npy``).
        folder: created if missing (parents too).
        index: which sequence of the batch.
        overwrite: replace a native recording already in ``folder`` (its frame
            and ground-truth files are deleted first); otherwise that is an error.
        compress_level: PNG zlib level 0-9. 1 (default) writes fast and reads
            as fast as any; 0 stores uncompressed (about 2x the size, about 3x
            faster to decode); 6-9 save a few percent more at 3-5x the writing time.
        num_workers: encoding threads (default: up to 4).

    Returns:
        the folder.

    Raises:
        RecordingError: ``folder`` is a file, or already holds a recording.
        TypeError, ValueError: bad ``seq`` / ``index`` / raw depth outside 11 bits.
    """
    rgb, depth, _ = sequence_arrays(seq, index)
    metric = depth.dtype.kind == "f"
    if not isinstance(compress_level, int) or not 0 <= compress_level <= 9:
        raise ValueError(f"compress_level: expected an int in 0..9, got {compress_level!r}")
    out = ensure_writable_folder(folder, (MANIFEST_NAME,), overwrite)
    if (out / MANIFEST_NAME).exists():
        (out / MANIFEST_NAME).unlink()
    for sub in ("rgb", "depth"):
        d = out / sub
        d.mkdir(exist_ok=True)
        if overwrite:
            for f in d.iterdir():
                if _FRAME_RE.match(f.name):
                    f.unlink()
    if overwrite and (out / GT_DIR).is_dir():
        for f in (out / GT_DIR).glob("*.npy"):
            f.unlink()
    T = rgb.shape[0]
    width = max(6, len(str(T - 1)))
    ext = "npy" if metric else "png"
    names = [(f"rgb/{t:0{width}d}.png", f"depth/{t:0{width}d}.{ext}") for t in range(T)]

    def write(t: int) -> None:
        write_png_rgb(out / names[t][0], rgb[t], compress_level)
        if metric:
            write_npy_depth(out / names[t][1], depth[t])
        else:
            write_png_u16(out / names[t][1], depth[t], compress_level)

    run_parallel(write, range(T), default_workers() if num_workers is None else num_workers)
    save_manifest(out / MANIFEST_NAME, build_manifest(seq, index, out, "native", names))
    return out


def _read_raw_png(path: Path, *, size=None, root=None) -> np.ndarray:
    arr = read_png_u16(path, size=size, root=root)
    if arr.size and int(arr.max()) > RAW_DEPTH_MAX:
        raise FrameError(path, f"wrong bit depth: values up to {int(arr.max())} exceed 11-bit raw depth")
    return arr


def _read_metric_npy(path: Path, *, size=None, root=None) -> np.ndarray:
    arr = read_npy_depth(path, size=size, root=root)
    try:
        check_metric_depth("depth", torch.from_numpy(arr))
    except ValueError as e:
        raise FrameError(path, str(e)) from None
    return arr


def open_native(
    folder: str | Path,
    camera: KinectV1 | None = None,
    *,
    on_error: OnError = "skip",
    num_workers: int | None = None,
) -> Recording:
    """Open a native recording lazily (nothing but the manifest is read when it is opened).

    Args:
        folder: a folder written by :func:`write_sequence`.
        camera: overrides the stored camera model (the frame size stays the stored one).
        on_error: ``"skip"`` corrupt frames (listed in meta) or ``"raise"``;
            with ``"raise"`` files in ``rgb/``/``depth/`` that the manifest does
            not list are an error too (otherwise they are listed in
            ``meta["extra_files"]`` and ignored).
        num_workers: decoding threads.

    Frame files must lie inside ``folder``: a manifest entry that is absolute
    or climbs out with ``..`` refuses the recording when it is opened, a frame file that is
    a symlink leaving the folder refuses it when that frame is read
    (:class:`~dkpos.io._files.OutsideRecording`, a ``RecordingError``).

    Raises:
        RecordingError: missing folder or manifest, malformed manifest,
            missing/corrupt ground-truth file; extra files with ``on_error="raise"``;
            a ``camera`` of another size than the frames.
    """
    path = check_folder(folder)
    mpath = path / MANIFEST_NAME
    if not os.path.lexists(mpath):
        raise RecordingError(f"{mpath}: missing (not a dkpos native recording)")
    m = load_manifest(mpath)
    if camera is not None and not isinstance(camera, KinectV1):
        raise TypeError(f"camera: expected a KinectV1 or None, got {type(camera).__name__}")
    root = os.fspath(path)
    listed = {os.path.normpath(os.path.join(root, f)) for pair in m.frames for f in pair}
    extra = sorted(
        str(f)
        for sub in ("rgb", "depth")
        if _inside_dir(path / sub, path)
        for f in (path / sub).iterdir()
        if os.path.normpath(f) not in listed
    )
    meta = dict(m.meta)
    if extra:
        if on_error == "raise":
            raise RecordingError(f"{extra[0]}: not listed in {mpath} ({len(extra)} extra file(s))")
        meta["extra_files"] = extra
        warnings.warn(
            f"{path}: ignoring {len(extra)} file(s) not in the manifest: {extra[0]}, ...",
            RecordingWarning,
            stacklevel=2,
        )
    refs_ts = m.timestamps if m.timestamps is not None else [i / m.fps for i in range(m.num_frames)]
    refs = [FrameRef(path / r, path / d, float(t), i) for i, ((r, d), t) in enumerate(zip(m.frames, refs_ts))]
    return Recording(
        path,
        "native",
        refs,
        functools.partial(read_png_rgb, root=path),
        functools.partial(_read_metric_npy if m.depth == "metric" else _read_raw_png, root=path),
        camera if camera is not None else m.camera,
        m.fps,
        size=(m.height, m.width),
        implicit_timestamps=m.timestamps is None,
        timestamp_dtype=m.timestamps_dtype,
        ground_truth=m.ground_truth,
        per_frame=m.per_frame,
        meta=meta,
        on_error=on_error,
        num_workers=num_workers,
        timestamps_file=mpath,
        files=True,
        metric=m.depth == "metric",
    )


def _inside_dir(sub: Path, root: Path) -> bool:
    """``sub`` is a folder inside ``root`` (a frame folder that is a symlink elsewhere is not listed)."""
    if not sub.is_dir():
        return False
    try:
        inside(sub, root)
    except OutsideRecording:
        return False
    return True


def is_native(folder: Path) -> bool:
    """``folder`` holds a native recording: it has a ``sequence.json`` manifest."""
    return (folder / MANIFEST_NAME).is_file()


def _manifest_missing(folder: Path) -> str | None:
    """The error for ``rgb/`` and ``depth/`` folders of numbered frames (``000000.png``) without their manifest."""
    stems = frame_folder_stems(folder)
    if stems and all(s.isdigit() for s in stems):  # frame numbers, not TUM's times
        return (
            f"{folder / MANIFEST_NAME}: missing (the folder is laid out like a dkpos native recording "
            "whose manifest is gone; its frames cannot be read without it)"
        )
    return None


FORMAT = RecordingFormat(
    "native", is_native, open_native, write_sequence, marker=MANIFEST_NAME, diagnose=_manifest_missing
)

#: ``read_sequence(folder, camera=None, *, start=0, stop=None, on_error=..., num_workers=...)``:
#: :func:`dkpos.io.read_recording` of a native recording.
read_sequence = reader("native")
