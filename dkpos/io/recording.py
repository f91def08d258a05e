"""The lazy recording: a list of frame files opened on demand.

Every format's opener (:mod:`dkpos.io.formats`) scans its folder once (index
files, names, timestamps, association) into a :class:`Recording`; pixels are decoded
only when frames are asked for, by a small thread pool (Pillow and NumPy
release the GIL while decoding). So a long recording can be streamed frame by
frame (:meth:`Recording.frames`) or window by window (:meth:`Recording.chunks`)
without holding it in memory, or read whole (:meth:`Recording.read`).

Corrupt frames: a frame whose file is missing, unreadable, truncated, of the
wrong bit depth or size raises :class:`~dkpos.io.errors.FrameError` inside the
reader. With ``on_error="skip"`` (default) the frame is left out, listed in
:attr:`Recording.skipped` and in the returned sequence's
``meta["skipped_frames"]`` (``{"frame", "file", "reason"}`` dicts), and a
:class:`~dkpos.io.errors.RecordingWarning` names the files; with
``on_error="raise"`` the error propagates. A read in which no frame survives
raises :class:`~dkpos.io.errors.RecordingError`.

Frame size: the size given by the recording's own metadata or the ``camera``
argument when there is one; otherwise the first readable frame's size. Frames
of another size are corrupt frames; decoders that take a ``size`` keyword get
the expected ``(H, W)`` and refuse such a file from its header, before
decoding it.

Frame numbers: a frame keeps its position in the recording (``Frame.index``,
``meta["frame_indices"]``) whatever was skipped before it, and
``meta["follows_previous"]`` says which kept frames directly follow the kept
frame before them (``False`` at the first frame and after every gap), so a
consumer can restart anything that needs consecutive frames there.

Timestamps: non-finite times are a :class:`~dkpos.io.errors.RecordingError`;
times that do not increase (reversed, repeated, all equal) are kept but
reported: a :class:`~dkpos.io.errors.RecordingWarning` naming the file they
came from and the frames, and ``meta["non_increasing_times"]`` (the frames
whose time is not after the previous frame's).

Memory: a claimed frame count never sizes an allocation by itself. A whole
read allocates for the frames whose files exist (found with one ``lstat``
each, before any decoding), so a manifest listing 200000 absent frames costs
next to nothing; :meth:`Recording.frames`, :meth:`Recording.chunks` and
``read(start, stop)`` read a long recording piece by piece.

Threads: decoding runs a few frames ahead on a small pool; when the consumer
stops (an exception, ``KeyboardInterrupt``, an abandoned stream) the frames
still queued are cancelled and the pool is not waited for. Decoders open
only regular files (:mod:`dkpos.io._files`), so no worker can block on a
FIFO.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
import warnings
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from dkpos.geometry.camera import KinectV1
from dkpos.io._files import OutsideRecording, inside
from dkpos.io._threads import default_workers, run_parallel, thread_pool
from dkpos.io.errors import FrameError, RecordingError, RecordingWarning
from dkpos.io.frames import DecodeDepth, DecodeRGB, Frame, FrameRef
from dkpos.types import BATCH_META_KEYS, RGBDSequence

# Frame, FrameRef (dkpos.io.frames) and the thread-pool helpers (dkpos.io._threads) are importable from here too.
__all__ = ["Frame", "FrameRef", "Recording", "default_workers", "run_parallel", "rescale_camera"]

OnError = Literal["skip", "raise"]


def rescale_camera(camera: KinectV1, height: int, width: int) -> KinectV1:
    """``camera`` rescaled to an image of ``height x width`` (a resized Kinect image: focal lengths scale,
    and the principal point keeps its place relative to pixel centres)."""
    sx, sy = width / camera.width, height / camera.height
    return dataclasses.replace(
        camera,
        fx=camera.fx * sx,
        fy=camera.fy * sy,
        cx=(camera.cx + 0.5) * sx - 0.5,
        cy=(camera.cy + 0.5) * sy - 0.5,
        width=width,
        height=height,
    )


def _takes_size(fn: Callable) -> bool:
    """Whether the decoder ``fn`` accepts a ``size`` keyword (the expected ``(H, W)``)."""
    try:
        return "size" in inspect.signature(fn).parameters
    except (TypeError, ValueError):  # builtins without a signature
        return False


def _short(frames: list[int], n: int = 10) -> str:
    return ", ".join(map(str, frames[:n])) + (f", ... ({len(frames)} in all)" if len(frames) > n else "")


class Recording:
    """A recording on disk, read lazily. Build one with :func:`dkpos.io.open_recording`.

    Args (besides the attributes): ``decode_rgb(path)`` / ``decode_depth(path)``
    give a frame's ``(H,W,3)`` uint8 / ``(H,W)`` integer raw readings (float32
    metres, NaN = no reading, with ``metric``) and raise
    :class:`~dkpos.io.errors.FrameError` for a bad file; a decoder that
    accepts a ``size`` keyword is passed the expected ``(H, W)`` (``None``
    while unknown). ``camera_follows_size``: ``camera`` is a default to be
    rescaled to the frame size the first readable frame fixes.
    ``timestamps_file``: the file the times came from, named in reports.
    ``files``: the refs name files inside ``path`` that the decoders open, so
    a frame whose file is absent is skipped without calling them.

    Attributes:
        path: the recording's folder.
        format: the name of the recording's format (``"native"``, ``"freenect"``,
            ``"tum"``: :func:`dkpos.io.formats.format_names`).
        camera: the depth camera model the frames go with.
        fps: frame rate (Hz).
        refs: one :class:`FrameRef` per frame, in time order.
        ground_truth: stored truth without the batch dimension; per-frame
            entries have one row per stored frame (see ``FrameRef.source_index``).
        per_frame: names of the per-frame ground-truth entries.
        meta: what the recording says about itself, plus what the scan found
            (``"unmatched"`` frames, ``"extra_files"``, ``"non_increasing_times"``,
            notes).
        skipped: frames found corrupt so far (``{"frame", "file", "reason"}``).
        metric: the frames' depth is metric (the sequences carry ``depth``, the frames ``Frame.depth``),
            not raw readings.
    """

    def __init__(
        self,
        path: Path,
        format: str,
        refs: list[FrameRef],
        decode_rgb: DecodeRGB,
        decode_depth: DecodeDepth,
        camera: KinectV1,
        fps: float,
        *,
        size: tuple[int, int] | None = None,
        implicit_timestamps: bool = False,
        timestamp_dtype: torch.dtype = torch.float64,
        ground_truth: dict[str, Tensor] | None = None,
        per_frame: frozenset[str] | set[str] = frozenset(),
        meta: dict | None = None,
        on_error: OnError = "skip",
        num_workers: int | None = None,
        camera_follows_size: bool = False,
        timestamps_file: Path | None = None,
        files: bool = False,
        metric: bool = False,
    ):
        if on_error not in ("skip", "raise"):
            raise ValueError(f"on_error: expected 'skip' or 'raise', got {on_error!r}")
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
            raise RecordingError(f"{path}: frame rate must be a positive finite number, got {fps!r}")
        if not isinstance(camera, KinectV1):
            raise TypeError(f"camera: expected a KinectV1, got {type(camera).__name__}")
        if not metric and not camera.depth.is_raw:
            raise RecordingError(f"camera: a {camera.depth.kind!r} depth model for the raw readings of {path}")
        self.path = Path(path)
        self.format = format
        self.refs = list(refs)
        self._decode_rgb = decode_rgb
        self._decode_depth = decode_depth
        self.camera = camera
        self.fps = float(fps)
        self.size = size
        self.implicit_timestamps = implicit_timestamps
        self.timestamp_dtype = timestamp_dtype
        self.ground_truth = dict(ground_truth or {})
        self.per_frame = frozenset(per_frame)
        self.meta = {k: v for k, v in (meta or {}).items() if k not in BATCH_META_KEYS}  # another batch's rows
        if "notes" in self.meta and not isinstance(self.meta["notes"], list):  # a stored meta's, appended to
            self.meta["notes"] = [str(self.meta["notes"])]
        self.on_error = on_error
        self.num_workers = default_workers() if num_workers is None else int(num_workers)
        if self.num_workers < 1:
            raise ValueError(f"num_workers: expected >= 1, got {num_workers}")
        self.skipped: list[dict] = []
        self._skipped_seen: set[int] = set()
        self._camera_follows_size = camera_follows_size
        self._files = bool(files)
        self.metric = bool(metric)
        self._parents: dict[str, bool] = {}
        self._rgb_size = _takes_size(decode_rgb)
        self._depth_size = _takes_size(decode_depth)
        if size is not None:
            self.size = None
            self._fix_size(tuple(size))
        self._check_times(timestamps_file or self.path)

    def _fix_size(self, size: tuple[int, int]) -> None:
        """Set the frame size; a default camera follows it, any other camera must already have it."""
        self.size = size
        cam = (self.camera.height, self.camera.width)
        if cam == size:
            return
        if self._camera_follows_size:
            self.meta["notes"] = [
                *self.meta.get("notes", []),
                f"no camera given: default intrinsics rescaled from {cam[1]}x{cam[0]} to {size[1]}x{size[0]}",
            ]
            self.camera = rescale_camera(self.camera, *size)
        else:  # a RecordingError (a ValueError): this camera cannot read this recording
            raise RecordingError(
                f"camera: a {cam[1]}x{cam[0]} camera for the {size[1]}x{size[0]} frames of {self.path}; "
                "give a camera of the frame size"
            )

    def _check_times(self, source) -> None:
        times = np.array([r.timestamp for r in self.refs], dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(times)).tolist()
        if bad:
            raise RecordingError(
                f"{source}: timestamps: expected finite times, got NaN or inf at frame(s) {_short(bad)}"
            )
        if times.size < 2:
            return
        dt = np.diff(times)
        late = (np.flatnonzero(dt <= 0) + 1).tolist()
        if not late:
            return
        what = "all equal" if not dt.any() else "reversed" if (dt < 0).all() else "not increasing"
        msg = (
            f"{source}: timestamps {what}: frame(s) {_short(late)} of {times.size} are not later than the frame "
            "before them (kept in file order)"
        )
        self.meta["non_increasing_times"] = late
        self.meta["notes"] = [*self.meta.get("notes", []), msg]
        warnings.warn(msg, RecordingWarning, stacklevel=4)

    def __len__(self) -> int:
        return len(self.refs)

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, format={self.format!r}, frames={len(self)}, fps={self.fps})"

    # -- decoding ------------------------------------------------------------------------------------------

    def _decode(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        ref = self.refs[i]
        size = self.size
        rgb = self._decode_rgb(ref.rgb, size=size) if self._rgb_size else self._decode_rgb(ref.rgb)
        if self._depth_size:
            depth = self._decode_depth(ref.depth, size=size if size is not None else tuple(rgb.shape[:2]))
        else:
            depth = self._decode_depth(ref.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise FrameError(ref.rgb, f"expected an 8-bit RGB image, got {rgb.dtype} {rgb.shape}")
        if (depth.dtype.kind == "f") != self.metric:  # the format's decoder, not the file, is wrong
            want = "float metres" if self.metric else "integer raw readings"
            raise TypeError(f"decode_depth: expected {want} for {ref.depth}, got {depth.dtype}")
        if self.size is not None:
            for file, shape in ((ref.rgb, rgb.shape[:2]), (ref.depth, depth.shape[:2])):
                if shape != tuple(self.size):
                    raise FrameError(file, f"wrong size: {shape[1]}x{shape[0]}, expected {self.size[1]}x{self.size[0]}")
        if depth.shape != rgb.shape[:2]:
            h, w = depth.shape[:2]
            raise FrameError(ref.depth, f"wrong size: depth is {w}x{h}, its RGB frame {rgb.shape[1]}x{rgb.shape[0]}")
        return rgb, depth

    def _try(self, i: int) -> tuple[np.ndarray, np.ndarray] | FrameError:
        try:
            return self._decode(i)
        except FrameError as e:
            return e

    def _indices(self, start: int, stop: int | None) -> range:
        n = len(self)
        if not isinstance(start, int) or isinstance(start, bool):
            raise TypeError(f"start: expected an int, got {type(start).__name__}")
        if stop is not None and (not isinstance(stop, int) or isinstance(stop, bool)):
            raise TypeError(f"stop: expected an int or None, got {type(stop).__name__}")
        return range(*slice(start, stop).indices(n))

    def _missing(self, i: int) -> FrameError | None:
        """The error of frame ``i`` if one of its files is plainly absent, found with an ``lstat`` instead of
        the decoders (so an index naming 200000 absent files costs little); ``None``: let the decoders
        look. Only with ``files``, and only where the file's folder lies inside the recording, so an
        absent file behind a folder symlink leaving it is still refused as a traversal by the decoders."""
        if not self._files:
            return None
        for p in (self.refs[i].rgb, self.refs[i].depth):
            parent = os.path.normpath(p.parent)
            ok = self._parents.get(parent)
            if ok is None:
                try:
                    inside(parent, self.path)
                    ok = True
                except OutsideRecording:
                    ok = False
                self._parents[parent] = ok
            if not ok:
                return None
            try:
                os.lstat(p)
            except FileNotFoundError:
                return FrameError(p, "file is missing")
            except (OSError, ValueError):
                return None
        return None

    def _decoded(
        self, indices: range, missing: dict[int, FrameError] | None = None, job: Callable | None = None
    ) -> Iterator[tuple[int, object]]:
        """``(i, job(i))`` for ``indices`` in order, ``2 * num_workers`` frames ahead on the thread pool.

        ``job`` defaults to decoding (:meth:`_try`); ``missing``: frames already known absent
        (:meth:`_missing`, their error is yielded without calling ``job``), else found here.
        """
        job = job or self._try

        def known(i: int) -> FrameError | None:
            return missing.get(i) if missing is not None else self._missing(i)

        if self.num_workers == 1 or len(indices) <= 1:
            for i in indices:
                err = known(i)
                yield i, err if err is not None else job(i)
            return
        window = 2 * self.num_workers
        with thread_pool(self.num_workers) as pool:
            pending: deque = deque()  # (frame, future or its known error), in frame order
            it = iter(indices)

            def submit(i: int) -> None:
                err = known(i)
                pending.append((i, err if err is not None else pool.submit(job, i)))

            for i in it:
                submit(i)
                if len(pending) >= window:
                    break
            while pending:
                i, task = pending.popleft()
                nxt = next(it, None)
                if nxt is not None:
                    submit(nxt)
                yield i, task if isinstance(task, FrameError) else task.result()

    def _handle(self, i: int, err: FrameError) -> None:
        if self.on_error == "raise":
            raise err
        if i not in self._skipped_seen:
            self._skipped_seen.add(i)
            self.skipped.append({"frame": i, "file": err.path, "reason": err.reason})

    def _accept(self, i: int, result) -> tuple[np.ndarray, np.ndarray] | None:
        if isinstance(result, FrameError):
            self._handle(i, result)
            return None
        if self.size is None:  # the first readable frame fixes the size
            self._fix_size(tuple(result[0].shape[:2]))
        elif result[0].shape[:2] != tuple(self.size):
            h, w = result[0].shape[:2]
            self._handle(
                i, FrameError(self.refs[i].rgb, f"wrong size: {w}x{h}, expected {self.size[1]}x{self.size[0]}")
            )
            return None
        return result

    def _frame_truth(self, i: int) -> dict[str, Tensor]:
        k = self.refs[i].source_index
        if k < 0:
            return {}
        return {name: v[k] for name, v in self.ground_truth.items() if name in self.per_frame}

    # -- public reading API ----------------------------------------------------------------------------------

    def __getitem__(self, i: int) -> Frame:
        """Frame ``i`` (negative counts from the end); a corrupt frame raises :class:`FrameError`."""
        if not isinstance(i, int) or isinstance(i, bool):
            raise TypeError(f"index: expected an int, got {type(i).__name__}")
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"index: {i} out of range for a recording of {n} frames")
        i %= n
        rgb, depth = self._decode(i)
        return self._make_frame(i, rgb, depth)

    def _make_frame(self, i: int, rgb: np.ndarray, depth: np.ndarray) -> Frame:
        ref = self.refs[i]
        d = torch.from_numpy(depth.astype(np.float32 if self.metric else np.int64, copy=False))[None]
        return Frame(
            index=i,
            rgb=torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
            raw_depth=None if self.metric else d,
            timestamp=ref.timestamp,
            ground_truth=self._frame_truth(i),
            rgb_file=ref.rgb,
            depth_file=ref.depth,
            depth=d if self.metric else None,
        )

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Stream frames ``start:stop`` one at a time (corrupt ones skipped or raised, see the module doc).

        At most ``2 * num_workers`` frames are decoded ahead, so memory stays
        bounded whatever the recording's length.
        """
        indices = self._indices(start, stop)
        before = len(self.skipped)
        for i, result in self._decoded(indices):
            ok = self._accept(i, result)
            if ok is not None:
                yield self._make_frame(i, *ok)
        self._warn(self.skipped[before:])

    def _warn(self, new: list[dict]) -> None:
        if new:
            files = ", ".join(str(s["file"]) for s in new[:3]) + (", ..." if len(new) > 3 else "")
            warnings.warn(
                f"{self.path}: skipped {len(new)} corrupt frame(s): {files} (see meta['skipped_frames'])",
                RecordingWarning,
                stacklevel=3,
            )

    def read(self, start: int = 0, stop: int | None = None) -> RGBDSequence:
        """Frames ``start:stop`` as one :class:`~dkpos.types.RGBDSequence` with ``B = 1``.

        ``meta`` carries ``"source"``, ``"format"``, ``"frame_indices"`` (the
        recording positions kept, ``(T,)`` int64: a skipped frame leaves a gap,
        never a renumbering), ``"follows_previous"`` (``(T,)`` bool: the kept
        frame directly follows the previous kept one; ``False`` for the first
        and after a gap), ``"skipped_frames"`` and whatever the scan reported.
        Per-frame ground truth follows the kept frames; ground-truth tensors
        may share memory with the recording's (read once, at open), so clone
        them before writing into them. ``timestamps`` is ``None`` only when the
        recording stored none and the frames read are ``0..T-1`` with none
        skipped. Memory: about 3.4 MB per 640x480 frame (uint8 RGB + int64 raw
        depth; 2.2 MB with float32 metres), allocated for the frames whose files
        exist, not for the count an index claims; stream long recordings with
        :meth:`frames` or :meth:`chunks`, or read them ``start:stop`` piece by piece.
        """
        indices = self._indices(start, stop)
        if len(indices) == 0:
            raise RecordingError(f"{self.path}: no frames in [{start}:{stop}] of a recording of {len(self)} frames")
        before = len(self.skipped)
        missing = {}
        for i in indices:
            err = self._missing(i)
            if err is not None:
                missing[i] = err
        first = None
        if self.size is None:  # the first readable frame fixes the size (and the buffers')
            for i in indices:
                if i not in missing:
                    res = self._try(i)
                    if not isinstance(res, FrameError):
                        self._fix_size(tuple(res[0].shape[:2]))
                        first = (i, res)
                        break
                    missing[i] = res
        # One slot per frame whose files exist: never more than the folder holds, whatever an index claims.
        todo = [i for i in indices if i not in missing]
        slot = {i: k for k, i in enumerate(todo)}
        rgb = raw = None
        if todo:
            H, W = self.size
            depth_dtype = np.float32 if self.metric else np.int64
            rgb, raw = np.empty((len(todo), 3, H, W), np.uint8), np.empty((len(todo), 1, H, W), depth_dtype)

        def job(i: int) -> FrameError | None:
            res = first[1] if first is not None and i == first[0] else self._try(i)  # checks the size too
            if isinstance(res, FrameError):
                return res
            k = slot[i]
            np.copyto(rgb[k], res[0].transpose(2, 0, 1))  # (H,W,3) -> (3,H,W), on the worker thread
            np.copyto(raw[k, 0], res[1])
            return None

        kept: list[int] = []
        for i, err in self._decoded(indices, missing, job):
            if err is None:
                kept.append(i)
            else:
                self._handle(i, err)
        new = self.skipped[before:]
        if not kept:
            first_err = new[0] if new else {"file": self.path, "reason": "no frames"}
            raise RecordingError(
                f"{self.path}: no readable frame in [{start}:{stop}] ({len(new)} corrupt; first: "
                f"{first_err['file']}: {first_err['reason']})"
            )
        self._warn(new)
        for pos, i in enumerate(kept):  # close the slots of frames found corrupt (slots only move down)
            if slot[i] != pos:
                rgb[pos], raw[pos] = rgb[slot[i]], raw[slot[i]]
        T = len(kept)
        return self._assemble(kept, torch.from_numpy(rgb[:T]), torch.from_numpy(raw[:T]), new)

    def _sequence(self, rgb: Tensor, depth: Tensor, ts, gt: dict, meta: dict) -> RGBDSequence:
        """The ``(1,T,...)`` sequence of these frames: ``depth`` ``(1,T,1,H,W)`` raw or metric as the recording."""
        raw, metric = (None, depth) if self.metric else (depth, None)
        return RGBDSequence(rgb, raw, self.camera, self.fps, ts, gt, meta, metric)

    def _assemble(self, kept: list[int], rgb: Tensor, raw: Tensor, skipped: list[dict]) -> RGBDSequence:
        T = len(kept)
        idx = torch.tensor(kept, dtype=torch.int64)
        contiguous_from_zero = kept == list(range(T))
        if self.implicit_timestamps and contiguous_from_zero:
            ts = None
        else:
            ts = torch.tensor([self.refs[i].timestamp for i in kept], dtype=torch.float64)[None]
            ts = ts.to(self.timestamp_dtype)
        gt: dict[str, Tensor] = {}
        src = [self.refs[i].source_index for i in kept]
        have_rows = all(k >= 0 for k in src)
        all_rows = have_rows and src == list(range(len(src)))
        for name, value in self.ground_truth.items():
            if name in self.per_frame:
                if not have_rows:
                    continue
                if all_rows and value.shape[0] == len(src):
                    gt[name] = value[None]  # every stored row, in order: no copy
                else:
                    gt[name] = value[torch.tensor(src, dtype=torch.int64)][None]
            else:
                gt[name] = value[None]
        meta = dict(self.meta)
        meta.update(
            source=str(self.path),
            format=self.format,
            frame_indices=idx,
            follows_previous=_follows(kept),
            skipped_frames=list(skipped),
        )
        if self.per_frame and not have_rows and self.ground_truth:
            meta["notes"] = [*meta.get("notes", []), "per-frame ground truth dropped: some frames have no stored row"]
        return self._sequence(rgb[None], raw[None], ts, gt, meta)

    def chunks(self, length: int, step: int | None = None, start: int = 0, stop: int | None = None):
        """Stream windows of ``length`` consecutive readable frames as ``(1,length,...)`` sequences.

        Args:
            length: frames per window (>= 1).
            step: frames between window starts (default ``length``: no overlap;
                ``length - 2`` keeps the context a three-frame difference needs).
            start, stop: the part of the recording to stream.

        Yields:
            :class:`~dkpos.types.RGBDSequence` windows; a last window shorter
            than ``length`` is yielded too. Corrupt frames are skipped (so a
            window spans the readable frames), or raise with ``on_error="raise"``.
        """
        if not isinstance(length, int) or length < 1:
            raise ValueError(f"length: expected an int >= 1, got {length!r}")
        step = length if step is None else step
        if not isinstance(step, int) or not 1 <= step:
            raise ValueError(f"step: expected an int >= 1, got {step!r}")
        buf: deque[Frame] = deque()  # frames at stream positions >= next_start
        pos = next_start = fresh = 0
        for frame in self.frames(start, stop):
            if pos >= next_start:
                buf.append(frame)
                fresh += 1
            pos += 1
            if len(buf) == length:
                yield self._window(list(buf))
                fresh = 0
                next_start += step
                for _ in range(min(step, len(buf))):
                    buf.popleft()
        if buf and fresh:
            yield self._window(list(buf))

    def _window(self, frames: list[Frame]) -> RGBDSequence:
        rgb = torch.stack([f.rgb for f in frames])[None]
        raw = torch.stack([f.depth if self.metric else f.raw_depth for f in frames])[None]
        ts = torch.tensor([f.timestamp for f in frames], dtype=torch.float64)[None].to(self.timestamp_dtype)
        gt: dict[str, Tensor] = {}
        for name, value in self.ground_truth.items():
            if name in self.per_frame:
                if all(name in f.ground_truth for f in frames):
                    gt[name] = torch.stack([f.ground_truth[name] for f in frames])[None]
            else:
                gt[name] = value[None]
        meta = dict(self.meta)
        kept = [f.index for f in frames]
        meta.update(
            source=str(self.path),
            format=self.format,
            frame_indices=torch.tensor(kept, dtype=torch.int64),
            follows_previous=_follows(kept),
        )
        return self._sequence(rgb, raw, ts, gt, meta)


def _follows(kept: list[int]) -> Tensor:
    """``(T,)`` bool: frame ``k`` directly follows frame ``k - 1`` in the recording (never the first)."""
    return torch.tensor([k > 0 and kept[k] == kept[k - 1] + 1 for k in range(len(kept))], dtype=torch.bool)
