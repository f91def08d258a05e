"""PCL's PCD point-cloud files: organized Kinect clouds read and written, and folders of them as recordings.

A PCD file (PCL's ``pcd_io``; versions 0.5, 0.6 and 0.7) is a text header::

    # .PCD v0.7 - Point Cloud Data file format
    VERSION 0.7
    FIELDS x y z rgba          (COLUMNS in old files)
    SIZE 4 4 4 4               bytes per value (default 4)
    TYPE F F F U               F float, I signed, U unsigned (default F)
    COUNT 1 1 1 1              values per field (default 1)
    WIDTH 640
    HEIGHT 480                 1 for an unorganized cloud (default; WIDTH = POINTS then)
    VIEWPOINT 0 0 0 1 0 0 0    sensor pose tx ty tz qw qx qy qz (0.7 only)
    POINTS 307200
    DATA binary_compressed     ascii | binary | binary_compressed

followed by the points: ``ascii`` one line per point; ``binary`` the packed
records, point after point; ``binary_compressed`` two little-endian uint32
(compressed and uncompressed size) and an LZF stream (Lehmann's liblzf, which
PCL ships) of the fields one after the other (all x, then all y, ...).
Colour is a packed ``rgb`` float or ``rgba`` uint32 whose bytes are B, G, R,
A (``0xAARRGGBB``); an ASCII ``rgb`` written by PCL is that uint32 as an
integer (PCL writes it so because opaque colours are NaN as floats), one
written as a decimal float is read as the float's bits (what Open3D writes).
Points with a NaN coordinate are "no reading" (PCL's organized clouds keep
them in place).

:func:`read_pcd` gives the cloud as it is stored: an organized ``(H,W,3)``
cloud (``H = 1`` for an unorganized one), its ``(H,W,3)`` uint8 colour and the
``(H,W)`` valid mask; :func:`pcd_sequence` gives one organized file as an
:class:`~dkpos.types.RGBDSequence` (metric ``depth`` = z, the colour image, and
the camera recovered from the points, :func:`~dkpos.geometry.cameras.fit_intrinsics`).
:func:`write_pcd` writes a cloud in any of the three encodings.

As a recording format (``"pcd"``), a folder of ``.pcd`` files is one sequence:
frames in name order, times from names that are a time (``<seconds>.pcd``, or
the ISO stamp ``YYYYMMDDTHHMMSS.ffffff`` of PCL's recorder), else
``frame / fps``; the camera is fitted to the first readable file unless a
``dkpos.json`` or the caller gives one. :func:`write_pcd_recording` writes a
sequence as such a folder (points back-projected from the metric depth with
``seq.camera``), with a ``dkpos.json`` that keeps the exact times, camera and
ground truth.

Files are untrusted: the header is parsed and checked (fields, sizes, counts,
a point count within :data:`~dkpos.io.images.MAX_FRAME_PIXELS` equal to
``WIDTH x HEIGHT``) before the data is read, and every malformation (a
truncated file, a wrong header, a field of an unsupported type, a corrupt
LZF stream) is a :class:`~dkpos.io.errors.FrameError` naming the file.
"""

from __future__ import annotations

import functools
import math
import os
import re
import threading
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dkpos.geometry.camera import METRIC_DEPTH_LIMIT, KinectV1
from dkpos.geometry.cameras import fit_intrinsics
from dkpos.io._common import (
    SIDECAR_NAME,
    build_manifest,
    check_folder,
    ensure_writable_folder,
    metric_frames,
    remove_listed,
    save_manifest,
    scan_result,
    sequence_arrays,
)
from dkpos.io._lzf import lzf_compress, lzf_decompress
from dkpos.io._pcd import PCDCloud, PCDHeader, read_pcd, read_pcd_header, write_pcd
from dkpos.io._threads import default_workers, run_parallel
from dkpos.io.errors import FrameError, RecordingError
from dkpos.io.formats import RecordingFormat, reader
from dkpos.io.recording import OnError, Recording
from dkpos.types import RGBDSequence

__all__ = [
    "PCDHeader",
    "PCDCloud",
    "read_pcd",
    "read_pcd_header",
    "write_pcd",
    "pcd_sequence",
    "open_pcd",
    "read_pcd_recording",
    "write_pcd_recording",
    "is_pcd",
    "lzf_compress",
    "lzf_decompress",
    "FORMAT",
]


def _frame_depth(cloud: PCDCloud, path) -> np.ndarray:
    """``(H,W)`` float32 metres (z; NaN where invalid or not in front of the camera) of an organized cloud."""
    z = cloud.points[..., 2].to(torch.float32)
    z = torch.where(cloud.valid & (z > 0), z, torch.full_like(z, math.nan))
    if bool((z > METRIC_DEPTH_LIMIT).any()):
        raise FrameError(path, f"z up to {float(z.nan_to_num(0).max()):.4g}: not metres (above {METRIC_DEPTH_LIMIT:g})")
    return z.numpy()


def pcd_sequence(path: str | os.PathLike, camera: KinectV1 | None = None, max_rms_px: float = 0.5) -> RGBDSequence:
    """One organized PCD file as a ``(1,1,...)`` :class:`~dkpos.types.RGBDSequence`.

    ``depth`` is the points' z (m, NaN where there is no reading), ``rgb`` the
    colour; ``camera`` defaults to the pinhole intrinsics fitted to the points
    (:func:`~dkpos.geometry.cameras.fit_intrinsics`; depth model: metric, 1000
    units per metre, the 1 mm steps of OpenNI clouds).

    Raises:
        FrameError: a bad file; an unorganized cloud, one without colour, or one the pinhole model does
            not explain (fit residual above ``max_rms_px`` pixels).
    """
    cloud = read_pcd(path)
    cam = camera if camera is not None else _fitted_camera(cloud, path, max_rms_px)
    rgb, depth = _frame_arrays(cloud, path)
    meta = {"source": str(path), "format": "pcd", "viewpoint": list(cloud.header.viewpoint)}
    rgb_t = torch.from_numpy(rgb).permute(2, 0, 1)[None, None].contiguous()
    return RGBDSequence(rgb_t, None, cam, meta=meta, depth=torch.from_numpy(depth)[None, None, None])


def _frame_arrays(cloud: PCDCloud, path) -> tuple[np.ndarray, np.ndarray]:
    if cloud.header.height < 2:
        raise FrameError(
            path, f"an unorganized cloud (HEIGHT {cloud.header.height}) is no image (read it with read_pcd)"
        )
    if cloud.colour is None:
        raise FrameError(
            path, f"no rgb or rgba field (FIELDS {' '.join(cloud.header.fields)}): an RGB-D frame needs colour"
        )
    return cloud.colour.numpy(), _frame_depth(cloud, path)


def _fitted_camera(cloud: PCDCloud, path, max_rms_px: float) -> KinectV1:
    if cloud.header.height < 2:
        raise FrameError(path, f"an unorganized cloud (HEIGHT {cloud.header.height}) has no camera to recover")
    fit = fit_intrinsics(cloud.points, cloud.valid)
    if not (math.isfinite(fit.fx) and math.isfinite(fit.fy) and fit.fx > 0 and fit.fy > 0):
        raise FrameError(path, f"cannot recover the camera: {fit.points} valid points give no focal length")
    if max(fit.rms_px) > max_rms_px:
        raise FrameError(
            path,
            f"not a pinhole camera's organized cloud: the intrinsics fit leaves {max(fit.rms_px):.3g} px rms "
            f"(above {max_rms_px} px); give the camera",
        )
    return fit.camera(cloud.header.width, cloud.header.height)


# ---- the recording format -----------------------------------------------------------------------------------

_ISO = re.compile(r"(\d{8}T\d{6}(?:\.\d+)?)")
_local = threading.local()  # the cloud the RGB decoder of this thread read last, for its depth decoder


def _stem_time(stem: str) -> float | None:
    """Seconds a file name says: ``<seconds>`` or an ISO stamp ``YYYYMMDDTHHMMSS[.ffffff]`` (PCL's recorder)."""
    try:
        t = float(stem)
        return t if math.isfinite(t) and "." in stem else None
    except ValueError:
        pass
    m = _ISO.search(stem)
    if m is None:
        return None
    fmt = "%Y%m%dT%H%M%S.%f" if "." in m.group(1) else "%Y%m%dT%H%M%S"
    try:
        return datetime.strptime(m.group(1), fmt).replace(tzinfo=timezone.utc).timestamp()
    except ValueError:
        return None


def _pcd_files(folder: Path) -> list[Path]:
    return sorted(e for e in folder.iterdir() if e.suffix.lower() == ".pcd")


def _cloud(path, size, root) -> PCDCloud:
    cloud = read_pcd(path, root=root)
    if size is not None and (cloud.header.height, cloud.header.width) != tuple(size):
        h, w = cloud.header.height, cloud.header.width
        raise FrameError(path, f"wrong size: {w}x{h}, expected {size[1]}x{size[0]}")
    return cloud


def _decode_rgb(path: Path, *, size=None, root=None) -> np.ndarray:
    cloud = _cloud(path, size, root)
    rgb, depth = _frame_arrays(cloud, path)
    _local.last = (path, depth)
    return rgb


def _decode_depth(path: Path, *, size=None, root=None) -> np.ndarray:
    last = getattr(_local, "last", None)
    _local.last = None
    if last is not None and last[0] == path:  # the RGB decoder just read this file
        return last[1]
    return _frame_arrays(_cloud(path, size, root), path)[1]


def _peek_size(path: Path, root: Path) -> tuple[int, int] | None:
    try:
        h = read_pcd_header(path, root=root)
    except FrameError:
        return None
    return (h.height, h.width) if h.height > 1 else None


def open_pcd(
    folder: str | os.PathLike,
    camera: KinectV1 | None = None,
    *,
    fps: float | None = None,
    on_error: OnError = "skip",
    num_workers: int | None = None,
) -> Recording:
    """Open a folder of organized PCD files as one recording (frames in name order; see the module doc).

    Args:
        folder: the folder.
        camera: overrides the camera (else ``dkpos.json``'s, else fitted to the first readable file).
        fps: overrides the frame rate (Hz; else ``dkpos.json``'s, else from the times in the names,
            else 30).
        on_error: ``"skip"`` corrupt frames or ``"raise"``.
        num_workers: decoding threads.

    Raises:
        RecordingError: no ``.pcd`` file; no file from which a camera can be recovered (when none is given).
    """
    path = check_folder(folder)
    if on_error not in ("skip", "raise"):
        raise ValueError(f"on_error: expected 'skip' or 'raise', got {on_error!r}")
    files = _pcd_files(path)
    if not files:
        raise RecordingError(f"{path}: no .pcd files")
    times = [_stem_time(f.stem) for f in files]
    timed = all(t is not None for t in times)
    if timed:
        order = sorted(range(len(files)), key=lambda i: times[i])
        files, times = [files[i] for i in order], [times[i] for i in order]
    else:
        times = [i / (fps or 30.0) for i in range(len(files))]
    matched = [(f.name, f.name, t) for f, t in zip(files, times)]
    meta: dict = {} if timed else {"notes": ["frame times from the frame order (the file names hold none)"]}
    default = None
    if camera is None and not (path / SIDECAR_NAME).is_file():
        errors = []
        for f in files[:8]:
            try:
                default = _fitted_camera(read_pcd(f, root=path), f, 0.5)
                break
            except FrameError as e:
                errors.append(e)
        if default is None:
            raise RecordingError(f"{path}: cannot recover the camera from the first files ({errors[0]})")
        fitted = f"fx {default.fx:.3f} fy {default.fy:.3f} cx {default.cx:.3f} cy {default.cy:.3f}"
        meta.setdefault("notes", []).append(f"camera fitted to the points of {f.name}: {fitted}")
    peek = functools.partial(_peek_size, root=path)
    scan = scan_result(path, matched, camera, fps, default or KinectV1(), peek, meta)
    return Recording(
        path,
        "pcd",
        decode_rgb=functools.partial(_decode_rgb, root=path),
        decode_depth=functools.partial(_decode_depth, root=path),
        on_error=on_error,
        num_workers=num_workers,
        files=True,
        metric=True,
        **scan,
    )


def write_pcd_recording(
    seq: RGBDSequence,
    folder: str | os.PathLike,
    index: int = 0,
    *,
    overwrite: bool = False,
    data: Literal["ascii", "binary", "binary_compressed"] = "binary_compressed",
    sidecar: bool = True,
    num_workers: int | None = None,
) -> Path:
    """Write sequence ``index`` of ``seq`` as a folder of organized PCD files ``000000.pcd`` ...

    Each frame's points are its metric depth (``seq.metric_depth``'s metres) back-projected with
    ``seq.camera``, in float32, coloured with its RGB (packed ``rgb``); NaN where there is no reading.
    ``dkpos.json`` (``sidecar``) keeps the exact times, camera and ground truth.

    Raises:
        RecordingError: the folder holds PCD files already (``overwrite`` replaces them).
    """
    rgb, depth, _ = sequence_arrays(seq, index)
    z = metric_frames(seq, depth)  # (T,H,W) float64 m
    p = Path(folder)
    if p.is_dir() and _pcd_files(p) and not overwrite:
        raise RecordingError(f"{p}: PCD files are already there (pass overwrite=True to replace them)")
    out = ensure_writable_folder(folder, (SIDECAR_NAME,), overwrite)
    if overwrite:
        remove_listed(out, [f.name for f in _pcd_files(out)])
    if (out / SIDECAR_NAME).exists():
        (out / SIDECAR_NAME).unlink()
    T, H, W = z.shape
    cam = seq.camera
    v, u = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    width = max(6, len(str(T - 1)))
    names = [f"{t:0{width}d}.pcd" for t in range(T)]

    def write(t: int) -> None:
        pts = np.stack([(u - cam.cx) / cam.fx * z[t], (v - cam.cy) / cam.fy * z[t], z[t]], -1).astype(np.float32)
        write_pcd(out / names[t], pts, rgb[t], data=data)

    run_parallel(write, range(T), default_workers() if num_workers is None else num_workers)
    if sidecar:
        save_manifest(out / SIDECAR_NAME, build_manifest(seq, index, out, "pcd", [(n, n) for n in names]))
    return out


def is_pcd(folder: Path) -> bool:
    """``folder`` holds ``.pcd`` files."""
    try:
        with os.scandir(folder) as it:
            return any(e.name.lower().endswith(".pcd") and e.is_file() for e in it)
    except OSError:
        return False


FORMAT = RecordingFormat("pcd", is_pcd, open_pcd, write_pcd_recording, marker="*.pcd files")

#: ``read_pcd_recording(folder, camera=None, *, start=0, stop=None, **options)``: :func:`dkpos.io.read_recording`
#: of a folder of PCD files (``options`` as :func:`open_pcd`).
read_pcd_recording = reader("pcd")
