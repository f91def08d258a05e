"""libfreenect's ``record`` format (what ``fakenect`` replays).

A folder holds, as the ``record`` tool (libfreenect ``fakenect/record.c``) writes them:

- ``INDEX.txt``: one file name per line, in arrival order;
- ``r-<time>-<timestamp>.ppm``: RGB frames, binary PPM ``P6 640 480 255``;
- ``d-<time>-<timestamp>.pgm``: raw 11-bit depth, ``P5 640 480 65535`` followed by
  the frame buffer as the host wrote it (little-endian on x86/ARM, although
  netpbm specifies big-endian: the reader detects the order, see
  :func:`~dkpos.io.images.read_pgm_raw_depth`);
- ``a-<time>-<timestamp>.dump``: accelerometer state (ignored here);
- optionally ``device.json`` (registration tables, newer ``record``; ignored).

``<time>`` is the host clock in seconds (``%f``: microseconds), ``<timestamp>``
the device's frame counter. The colour and depth streams are not synchronised:
each depth frame is paired with the RGB frame nearest in host time (within
``max_time_difference``, greedily, :func:`~dkpos.io.associate.associate`);
unpaired frames are listed in ``meta["unmatched"]``. The sequence's
timestamps are the depth frames' host times.

dkpos's writer adds ``dkpos.json`` (the manifest, see ``dkpos/io/_common.py``)
with the exact timestamps, camera, fps and ground truth; fakenect ignores it,
and the reader uses it when present. Its device-timestamp field holds the
frame number (dkpos knows no device clock).
"""

from __future__ import annotations

import functools
import re
import warnings
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dkpos.geometry.camera import KinectV1, depth_to_raw
from dkpos.io._common import (
    GT_DIR,
    SIDECAR_NAME,
    build_manifest,
    check_folder,
    check_reader_options,
    ensure_writable_folder,
    frame_times,
    remove_listed,
    save_manifest,
    scan_result,
    sequence_arrays,
)
from dkpos.io._files import read_text
from dkpos.io.associate import pair_frames
from dkpos.io.errors import FrameError, RecordingError, RecordingWarning
from dkpos.io.formats import RecordingFormat, reader
from dkpos.io.images import read_netpbm_header, read_pgm_raw_depth, read_ppm_rgb, write_netpbm
from dkpos.io.recording import OnError, Recording
from dkpos.types import RGBDSequence

__all__ = ["write_freenect", "open_freenect", "read_freenect", "parse_index", "is_freenect", "INDEX_NAME", "FORMAT"]

INDEX_NAME = "INDEX.txt"
_NAME_RE = re.compile(r"^([a-z])-(\d+(?:\.\d*)?)-(\d+)\.([A-Za-z0-9]+)$")
_EXT = {"r": "ppm", "d": "pgm", "a": "dump"}


def write_freenect(
    seq: RGBDSequence,
    folder: str | Path,
    index: int = 0,
    *,
    overwrite: bool = False,
    byteorder: Literal["little", "big"] = "little",
    sidecar: bool = True,
) -> Path:
    """Write sequence ``index`` of ``seq`` as a libfreenect ``record`` folder.

    Frame ``t`` becomes ``d-<time>-<t>.pgm`` then ``r-<time>-<t>.ppm`` with
    ``<time>`` its timestamp (``seq.times()``, printed ``%f`` like ``record``).
    libfreenect records raw readings: a sequence of metric depth is converted
    with ``seq.camera``'s depth model (:func:`~dkpos.geometry.camera.depth_to_raw`:
    the nearest raw step, 2047 where the model cannot express the depth), which
    needs a raw (tan or inverse) model.

    Args:
        byteorder: of the 16-bit depth samples. ``"little"`` is what ``record``
            writes on x86/ARM and what fakenect replays; ``"big"`` is standard
            netpbm (what OpenCV/Pillow/netpbm tools expect).
        sidecar: also write ``dkpos.json`` (exact times, camera, ground truth).
            Without it, reading back gives times rounded to microseconds, the
            default camera, and no ground truth.
        overwrite: replace the recording in ``folder`` (the files its index
            lists are deleted first); otherwise an existing ``INDEX.txt`` is an error.

    Returns:
        the folder.

    Raises:
        RecordingError: the folder holds a recording already.
        ValueError: negative times (they cannot be printed in a file name), bad ``seq``, metric depth
            with a camera that has no raw depth model.
    """
    rgb, raw, _ = sequence_arrays(seq, index)
    if raw.dtype.kind == "f":
        if not seq.camera.depth.is_raw:
            raise ValueError(
                f"seq.camera: libfreenect records raw readings, and the depth model {seq.camera.depth.kind!r} "
                "converts none; give the sequence a raw (tan/inverse) depth model, or write 'tum' or 'native'"
            )
        raw = depth_to_raw(torch.from_numpy(raw), seq.camera).numpy().astype(np.uint16)
    if byteorder not in ("little", "big"):
        raise ValueError(f"byteorder: expected 'little' or 'big', got {byteorder!r}")
    times = frame_times(seq, index)
    if (times < 0).any():
        raise ValueError("seq.timestamps: libfreenect file names need non-negative times")
    out = ensure_writable_folder(folder, (INDEX_NAME,), overwrite)
    if overwrite and (out / INDEX_NAME).is_file():
        remove_listed(out, [ln.strip() for ln in (out / INDEX_NAME).read_text(errors="replace").splitlines()])
        (out / INDEX_NAME).unlink()
        if (out / GT_DIR).is_dir():
            remove_listed(out, [f"{GT_DIR}/{f.name}" for f in (out / GT_DIR).glob("*.npy")])
    if (out / SIDECAR_NAME).exists():
        (out / SIDECAR_NAME).unlink()
    lines, pairs = [], []
    for t in range(rgb.shape[0]):
        d_name = f"d-{times[t]:f}-{t}.pgm"
        r_name = f"r-{times[t]:f}-{t}.ppm"
        write_netpbm(out / d_name, raw[t], maxval=65535, byteorder=byteorder)
        write_netpbm(out / r_name, rgb[t])
        lines += [d_name, r_name]
        pairs.append((r_name, d_name))
    if sidecar:
        save_manifest(out / SIDECAR_NAME, build_manifest(seq, index, out, "freenect", pairs))
    tmp = out / (INDEX_NAME + ".tmp")
    tmp.write_text("".join(f"{n}\n" for n in lines))
    tmp.replace(out / INDEX_NAME)  # written last: an interrupted write leaves no index
    return out


def parse_index(path: Path, on_error: OnError = "skip") -> tuple[list[tuple[str, float, int, str]], list[str]]:
    """Parse ``INDEX.txt``: ``(type, host time, device timestamp, file name)`` per valid line.

    Only a regular file inside its folder is read (a FIFO or a symlink
    leaving the folder is a :class:`RecordingError`). File names are
    ``<r|d|a>-<time>-<timestamp>.<ext>``, so no entry can leave the folder.

    Returns:
        the entries and the messages for lines that could not be parsed
        (``on_error="raise"``: the first such line raises :class:`RecordingError`).
    """
    text = read_text(path, path.parent, missing="missing (not a libfreenect recording, or an incomplete one)")
    entries, bad = [], []
    for lineno, line in enumerate(text.splitlines(), 1):
        name = line.strip()
        if not name:
            continue
        m = _NAME_RE.match(name)
        problem = None
        if m is None:
            problem = f"cannot parse {name!r} (expected <r|d|a>-<time>-<timestamp>.<ext>)"
        elif m.group(1) in _EXT and m.group(4) != _EXT[m.group(1)]:
            problem = f"{name!r}: a '{m.group(1)}' file should end in .{_EXT[m.group(1)]}"
        if problem:
            msg = f"{path}:{lineno}: {problem}"
            if on_error == "raise":
                raise RecordingError(msg)
            bad.append(msg)
            continue
        entries.append((m.group(1), float(m.group(2)), int(m.group(3)), name))
    return entries, bad


def _peek_size(path: Path, root: Path) -> tuple[int, int] | None:
    try:
        _, w, h, _ = read_netpbm_header(path, root=root)
        return h, w
    except FrameError:  # reading the frame will report it
        return None


def open_freenect(
    folder: str | Path,
    camera: KinectV1 | None = None,
    *,
    fps: float | None = None,
    max_time_difference: float = 0.02,
    byteorder: Literal["auto", "little", "big"] = "auto",
    on_error: OnError = "skip",
    num_workers: int | None = None,
) -> Recording:
    """Open a libfreenect recording lazily (the index is parsed and the streams paired when it is opened).

    Args:
        folder: the recording folder.
        camera: overrides the camera model (else ``dkpos.json``'s, else
            :class:`~dkpos.geometry.camera.KinectV1` defaults, rescaled if the
            frames are not 640x480).
        fps: overrides the frame rate (else ``dkpos.json``'s, else
            ``1 / median`` depth frame interval).
        max_time_difference: largest RGB-depth host-time gap paired (s).
        byteorder: of the depth PGMs; ``"auto"`` detects it per frame.
        on_error: ``"skip"`` corrupt frames and unparsable index lines
            (listed in ``meta["skipped_frames"]`` / ``meta["bad_index_lines"]``)
            or ``"raise"``; with ``"raise"``, frame files in the folder that the
            index does not list are an error too (else ``meta["extra_files"]``).
        num_workers: decoding threads.

    Raises:
        RecordingError: missing folder, missing or unreadable ``INDEX.txt``, no
            RGB-depth pair, malformed ``dkpos.json``.
    """
    if byteorder not in ("auto", "little", "big"):
        raise ValueError(f"byteorder: expected 'auto', 'little' or 'big', got {byteorder!r}")
    check_reader_options(on_error, max_time_difference)
    path = check_folder(folder)
    index = path / INDEX_NAME
    entries, bad = parse_index(index, on_error)
    listed = {e[3] for e in entries}
    extra = sorted(
        str(path / f.name) for f in path.iterdir() if f.is_file() and _NAME_RE.match(f.name) and f.name not in listed
    )
    if extra and on_error == "raise":
        raise RecordingError(f"{extra[0]}: not listed in {index} ({len(extra)} extra file(s))")
    depth = [(t, name) for kind, t, _, name in entries if kind == "d"]
    rgb = [(t, name) for kind, t, _, name in entries if kind == "r"]
    if not depth or not rgb:
        raise RecordingError(f"{index}: lists {len(depth)} depth and {len(rgb)} RGB frames; need both")
    matched, unmatched = pair_frames(depth, rgb, max_time_difference)
    if not matched:
        raise RecordingError(
            f"{index}: no RGB frame within {max_time_difference} s of any depth frame (raise max_time_difference?)"
        )
    meta = _scan_meta(path, unmatched, extra, bad)

    def read_depth(p: Path, *, size=None) -> np.ndarray:
        return read_pgm_raw_depth(p, byteorder, size=size, root=path)[0]

    peek = functools.partial(_peek_size, root=path)
    scan = scan_result(path, matched, camera, fps, KinectV1(), peek, meta, times_file=index)
    read_rgb = functools.partial(read_ppm_rgb, root=path)
    return Recording(
        path,
        "freenect",
        decode_rgb=read_rgb,
        decode_depth=read_depth,
        on_error=on_error,
        num_workers=num_workers,
        files=True,
        **scan,
    )


def _scan_meta(path: Path, unmatched: list[str], extra: list[str], bad: list[str]) -> dict:
    """What the scan of ``path`` found besides the frames, for ``meta``; a warning names what is ignored."""
    meta: dict = {}
    if unmatched:
        meta["unmatched"] = unmatched
    if extra:
        meta["extra_files"] = extra
    if bad:
        meta["bad_index_lines"] = bad
    if unmatched or extra or bad:
        what = [
            f"{len(x)} {label}"
            for x, label in (
                (unmatched, "unpaired frame(s)"),
                (extra, "file(s) not in the index"),
                (bad, "bad index line(s)"),
            )
            if x
        ]
        first = (unmatched or extra or bad)[0]
        warnings.warn(f"{path}: ignoring {', '.join(what)}; first: {first}", RecordingWarning, stacklevel=3)
    return meta


def is_freenect(folder: Path) -> bool:
    """``folder`` holds a libfreenect recording: it has an ``INDEX.txt``."""
    return (folder / INDEX_NAME).is_file()


def _index_missing(folder: Path) -> str | None:
    """The error for a folder of libfreenect frames (``r-*.ppm``, ``d-*.pgm``) without their index."""
    names = [f.name for f in folder.iterdir()]
    if any(n.startswith(("r-", "d-")) and n.endswith((".ppm", ".pgm")) for n in names):
        return f"{folder / INDEX_NAME}: missing (the folder holds libfreenect frames but no index)"
    return None


FORMAT = RecordingFormat(
    "freenect", is_freenect, open_freenect, write_freenect, marker=INDEX_NAME, diagnose=_index_missing
)

#: ``read_freenect(folder, camera=None, *, start=0, stop=None, **options)``: :func:`dkpos.io.read_recording`
#: of a libfreenect recording (frames ``start:stop`` after pairing; ``options`` as :func:`open_freenect`).
read_freenect = reader("freenect")
