"""The lazy recording: a list of frame files opened on demand.

Every reader (native, libfreenect, TUM) scans its folder once (index files,
names, timestamps, association) into a :class:`Recording`; pixels are decoded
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
of another size are corrupt frames.
"""

from __future__ import annotations

import os
import warnings
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from dkpos.geometry.camera import KinectV1
from dkpos.io.errors import FrameError, RecordingError, RecordingWarning
from dkpos.types import RGBDSequence

__all__ = ["Frame", "FrameRef", "Recording", "default_workers"]

OnError = Literal["skip", "raise"]


def default_workers() -> int:
    """Decoding threads: the CPUs this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        n = os.cpu_count() or 1
    return max(1, min(4, n))


@dataclass(frozen=True)
class FrameRef:
    """Where one frame lives: its RGB and raw-depth files and its time.

    ``source_index`` is the frame's row in the recording's stored per-frame
    ground truth (``-1`` when it has none).
    """

    rgb: Path
    depth: Path
    timestamp: float
    source_index: int = -1


@dataclass
class Frame:
    """One decoded frame.

    Attributes:
        index: position in the recording (before any frame is skipped).
        rgb: ``(3,H,W)`` uint8.
        raw_depth: ``(1,H,W)`` int64 raw 11-bit readings, 2047 = none.
        timestamp: seconds.
        ground_truth: this frame's rows of the per-frame ground truth
            (``"q"`` ``(n,)``, ``"eec_px"`` ``(2,)``, ...).
        rgb_file, depth_file: the files it came from.
    """

    index: int
    rgb: Tensor
    raw_depth: Tensor
    timestamp: float
    ground_truth: dict[str, Tensor] = field(default_factory=dict)
    rgb_file: Path | None = None
    depth_file: Path | None = None


DecodeRGB = Callable[[Path], np.ndarray]  # -> (H,W,3) uint8
DecodeDepth = Callable[[Path], np.ndarray]  # -> (H,W) integer raw readings


class Recording:
    """A recording on disk, read lazily. Build one with :func:`dkpos.io.open_recording`.

    Attributes:
        path: the recording's folder.
        format: ``"native"``, ``"freenect"`` or ``"tum"``.
        camera: the depth camera model the frames go with.
        fps: frame rate (Hz).
        refs: one :class:`FrameRef` per frame, in time order.
        ground_truth: stored truth without the batch dimension; per-frame
            entries have one row per stored frame (see ``FrameRef.source_index``).
        per_frame: names of the per-frame ground-truth entries.
        meta: what the recording says about itself, plus what the scan found
            (``"unmatched"`` frames, ``"extra_files"``, notes).
        skipped: frames found corrupt so far (``{"frame", "file", "reason"}``).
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
    ):
        if on_error not in ("skip", "raise"):
            raise ValueError(f"on_error: expected 'skip' or 'raise', got {on_error!r}")
        if not fps > 0:
            raise RecordingError(f"{path}: frame rate must be positive, got {fps}")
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
        self.meta = dict(meta or {})
        self.on_error = on_error
        self.num_workers = default_workers() if num_workers is None else int(num_workers)
        if self.num_workers < 1:
            raise ValueError(f"num_workers: expected >= 1, got {num_workers}")
        self.skipped: list[dict] = []
        self._skipped_seen: set[int] = set()

    def __len__(self) -> int:
        return len(self.refs)

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, format={self.format!r}, frames={len(self)}, fps={self.fps})"

    # -- decoding ------------------------------------------------------------------------------------------

    def _decode(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        ref = self.refs[i]
        rgb = self._decode_rgb(ref.rgb)
        depth = self._decode_depth(ref.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise FrameError(ref.rgb, f"expected an 8-bit RGB image, got {rgb.dtype} {rgb.shape}")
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

    def _decoded(self, indices: range, window: int | None = None) -> Iterator[tuple[int, tuple | FrameError]]:
        """Decode ``indices`` in order, ``window`` frames ahead on the thread pool."""
        if self.num_workers == 1 or len(indices) <= 1:
            for i in indices:
                yield i, self._try(i)
            return
        window = window or 2 * self.num_workers
        with ThreadPoolExecutor(self.num_workers) as pool:
            pending: deque = deque()
            it = iter(indices)
            for i in it:
                pending.append((i, pool.submit(self._try, i)))
                if len(pending) >= window:
                    break
            while pending:
                i, fut = pending.popleft()
                nxt = next(it, None)
                if nxt is not None:
                    pending.append((nxt, pool.submit(self._try, nxt)))
                yield i, fut.result()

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
            self.size = tuple(result[0].shape[:2])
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
        return Frame(
            index=i,
            rgb=torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
            raw_depth=torch.from_numpy(depth.astype(np.int64, copy=False))[None],
            timestamp=ref.timestamp,
            ground_truth=self._frame_truth(i),
            rgb_file=ref.rgb,
            depth_file=ref.depth,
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
        recording positions kept, ``(T,)`` int64), ``"skipped_frames"`` and
        whatever the scan reported. Per-frame ground truth follows the kept
        frames; ground-truth tensors may share memory with the recording's
        (read once, at open), so clone them before writing into them.
        ``timestamps`` is ``None`` only when the recording stored none and the
        frames read are ``0..T-1`` with none skipped. Memory: about 3.4 MB per
        640x480 frame (uint8 RGB + int64 raw depth); stream long recordings
        with :meth:`frames` or :meth:`chunks` instead.
        """
        indices = self._indices(start, stop)
        if len(indices) == 0:
            raise RecordingError(f"{self.path}: no frames in [{start}:{stop}] of a recording of {len(self)} frames")
        before = len(self.skipped)
        n = len(indices)
        status: list[FrameError | None] = [None] * n
        first = None
        if self.size is None:  # the first readable frame fixes the size
            for k, i in enumerate(indices):
                res = self._try(i)
                if isinstance(res, FrameError):
                    status[k] = res
                    continue
                self.size = tuple(res[0].shape[:2])
                first = (k, res)
                break
        kept_k: list[int] = []
        if self.size is not None:
            H, W = self.size
            rgb = np.empty((n, 3, H, W), np.uint8)
            raw = np.empty((n, 1, H, W), np.int64)

            def put(k: int, res: tuple[np.ndarray, np.ndarray]) -> None:
                np.copyto(rgb[k], res[0].transpose(2, 0, 1))  # (H,W,3) -> (3,H,W), in the worker thread
                np.copyto(raw[k, 0], res[1])

            def work(k: int) -> None:
                res = self._try(indices[k])  # checks the size too
                if isinstance(res, FrameError):
                    status[k] = res
                else:
                    put(k, res)

            start_k = 0
            if first is not None:
                put(*first)
                start_k = first[0] + 1
            todo = range(start_k, n)
            if self.num_workers > 1 and len(todo) > 1:
                with ThreadPoolExecutor(self.num_workers) as pool:
                    list(pool.map(work, todo))
            else:
                for k in todo:
                    work(k)
            kept_k = [k for k in range(n) if status[k] is None]
        for k, err in enumerate(status):
            if err is not None:
                self._handle(indices[k], err)
        new = self.skipped[before:]
        if not kept_k:
            first_err = new[0] if new else {"file": self.path, "reason": "no frames"}
            raise RecordingError(
                f"{self.path}: no readable frame in [{start}:{stop}] ({len(new)} corrupt; first: "
                f"{first_err['file']}: {first_err['reason']})"
            )
        self._warn(new)
        if len(kept_k) < n:
            rgb, raw = rgb[kept_k], raw[kept_k]
        return self._assemble([indices[k] for k in kept_k], torch.from_numpy(rgb), torch.from_numpy(raw), new)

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
            skipped_frames=list(skipped),
        )
        if self.per_frame and not have_rows and self.ground_truth:
            meta["notes"] = [*meta.get("notes", []), "per-frame ground truth dropped: some frames have no stored row"]
        return RGBDSequence(rgb[None], raw[None], self.camera, self.fps, ts, gt, meta)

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
        raw = torch.stack([f.raw_depth for f in frames])[None]
        ts = torch.tensor([f.timestamp for f in frames], dtype=torch.float64)[None].to(self.timestamp_dtype)
        gt: dict[str, Tensor] = {}
        for name, value in self.ground_truth.items():
            if name in self.per_frame:
                if all(name in f.ground_truth for f in frames):
                    gt[name] = torch.stack([f.ground_truth[name] for f in frames])[None]
            else:
                gt[name] = value[None]
        meta = dict(self.meta)
        meta.update(
            source=str(self.path),
            format=self.format,
            frame_indices=torch.tensor([f.index for f in frames], dtype=torch.int64),
        )
        return RGBDSequence(rgb, raw, self.camera, self.fps, ts, gt, meta)
