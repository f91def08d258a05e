"""The format-independent entry points: detect, open (lazy), read, stream, batch, write."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from dkpos.geometry.camera import KinectV1
from dkpos.io._common import check_folder
from dkpos.io._serialize import is_per_frame
from dkpos.io.errors import RecordingError
from dkpos.io.formats import RecordingFormat, format_names, registry
from dkpos.io.recording import Frame, Recording
from dkpos.types import RGBDSequence, select_meta

__all__ = [
    "FORMATS",
    "detect_format",
    "open_recording",
    "read_recording",
    "iter_frames",
    "write_recording",
    "read_batch",
    "iter_recordings",
    "RecordingResult",
    "stack_sequences",
]

#: The registered format names, in detection order (:mod:`dkpos.io.formats`).
FORMATS = format_names()


def detect_format(path: str | Path) -> str:
    """The format of the recording folder ``path``: the first registered format whose ``detect`` accepts it.

    With the formats of dkpos: ``sequence.json`` means native, ``INDEX.txt``
    libfreenect, ``rgb.txt`` / ``depth.txt`` or ``rgb/`` + ``depth/`` folders
    of ``<time>.png`` files TUM.

    Raises:
        RecordingError: missing folder; a folder that is almost a recording of a
            format (each format's ``diagnose``: libfreenect frames without
            ``INDEX.txt``, native frames ``rgb/000000.png`` ... without
            ``sequence.json``); nothing recognisable.
    """
    p = check_folder(path)
    formats = registry().values()
    for fmt in formats:
        if fmt.detect(p):
            return fmt.name
    for fmt in formats:
        problem = fmt.diagnose(p) if fmt.diagnose is not None else None
        if problem:
            raise RecordingError(problem)
    markers = ", ".join(f.marker for f in formats if f.marker)
    raise RecordingError(f"{p}: cannot tell the recording format (no {markers})")


def _format(name: object) -> RecordingFormat:
    """The registered format ``name``, else ``ValueError`` listing the choices."""
    fmt = registry().get(name) if isinstance(name, str) else None
    if fmt is None:
        raise ValueError(f"format: expected one of 'auto', {', '.join(map(repr, format_names()))}, got {name!r}")
    return fmt


def _check_config(config):
    if config is None:
        return None
    from dkpos.io.config import RecordingConfig

    if not isinstance(config, RecordingConfig):
        raise TypeError(f"config: expected a RecordingConfig, got {type(config).__name__}")
    return config


def open_recording(
    path: str | Path,
    format: str = "auto",
    camera: KinectV1 | None = None,
    *,
    config=None,
    **options,
) -> Recording:
    """Open a recording folder lazily: its index is scanned when it is opened, frames are decoded when read.

    Args:
        path: the recording folder.
        format: ``"auto"`` (:func:`detect_format`) or a registered format's name
            (:data:`FORMATS`).
        camera: camera model (intrinsics, depth model) overriding what the
            folder says (or the format's default when it says nothing).
        config: a :class:`~dkpos.io.config.RecordingConfig`; its format, camera
            (``camera``, or the one ``camera_name`` names) and the settings that apply to
            the format are the defaults of ``format``, ``camera`` and ``options``.
        **options: passed to the format's opener (``RecordingFormat.open``); those
            of dkpos's formats: ``on_error`` ("skip" or "raise"), ``num_workers``,
            ``fps`` (Hz; freenect/tum), ``max_time_difference`` (s; freenect/tum),
            ``byteorder`` (freenect), ``depth_scale`` (PNG units per metre; tum).

    Raises:
        RecordingError: see each format's opener.
    """
    config = _check_config(config)
    if format == "auto" and config is not None:
        format = config.format
    fmt = _format(detect_format(path) if format == "auto" else format)
    opts = {}
    if config is not None:
        # the config's settings that apply to this format; explicit options override them
        opts = {k: v for k, v in config.options().items() if k in fmt.options}
        if camera is None:
            camera = config.resolved_camera()
    opts.update(options)
    return fmt.open(path, camera, **opts)


def read_recording(
    path: str | Path,
    format: str = "auto",
    start: int = 0,
    stop: int | None = None,
    camera: KinectV1 | None = None,
    **options,
) -> RGBDSequence:
    """Read frames ``start:stop`` of a recording into an :class:`~dkpos.types.RGBDSequence` with ``B = 1``.

    See :func:`open_recording` for the arguments and
    :meth:`Recording.read <dkpos.io.recording.Recording.read>` for ``meta``.
    """
    return open_recording(path, format, camera, **options).read(start, stop)


def iter_frames(
    path: str | Path,
    format: str = "auto",
    start: int = 0,
    stop: int | None = None,
    camera: KinectV1 | None = None,
    **options,
) -> Iterator[Frame]:
    """Stream the frames of a recording one by one (:class:`~dkpos.io.recording.Frame`), decoding ahead
    on a few threads and never holding more than a handful in memory."""
    return open_recording(path, format, camera, **options).frames(start, stop)


def write_recording(
    seq: RGBDSequence,
    folder: str | Path,
    format: str = "native",
    index: int = 0,
    **options,
) -> Path:
    """Write sequence ``index`` of ``seq`` as a recording folder in ``format`` (a registered format with a writer).

    ``options`` go to the format's writer (``RecordingFormat.write``:
    :func:`~dkpos.io.native.write_sequence`, :func:`~dkpos.io.freenect.write_freenect`,
    :func:`~dkpos.io.tum.write_tum`: ``overwrite``, ``compress_level``, ...). Returns the folder.
    """
    fmt = registry().get(format) if isinstance(format, str) else None
    if fmt is None or fmt.write is None:
        writable = ", ".join(repr(f.name) for f in registry().values() if f.write is not None)
        if fmt is not None:
            raise ValueError(f"format: {format!r} is read only (it has no writer); expected one of {writable}")
        raise ValueError(f"format: expected one of {writable}, got {format!r}")
    return fmt.write(seq, folder, index, **options)


Length = Literal["equal", "min", "max"] | int


def _fit_time(x: Tensor, T_out: int) -> Tensor:
    """Trim or pad (repeating the last frame) dimension 1 of ``x`` to ``T_out``."""
    T = x.shape[1]
    if T >= T_out:
        return x[:, :T_out]
    return torch.cat([x, x[:, -1:].expand(-1, T_out - T, *x.shape[2:])], dim=1)


def stack_sequences(seqs: Sequence[RGBDSequence], length: Length = "equal") -> RGBDSequence:
    """Concatenate sequences along the batch into one ``(B,T,...)`` :class:`~dkpos.types.RGBDSequence`.

    Args:
        seqs: sequences with the same image size, camera and fps (any batch size each).
        length: the common ``T``:

            - ``"equal"``: all must already have the same ``T`` (else ``ValueError``);
            - ``"min"``: trim to the shortest;
            - ``"max"``: pad to the longest;
            - an int: trim or pad each to it.

            Padding repeats a sequence's last frame (so frame differencing sees
            no motion there) and its last per-frame ground-truth row; padded
            timestamps continue at ``1/fps`` steps.

    Returns:
        The batch, of raw depth when every input carries raw readings, else of metric depth (float32 m,
        :meth:`~dkpos.types.RGBDSequence.metric_depth` of each). ``meta["frame_valid"]`` ``(B,T)`` bool
        is ``False`` on padded frames; ``meta["frame_indices"]`` ``(B,T)`` int64 holds each frame's
        number in its recording (``-1`` on padding) and
        ``meta["follows_previous"]`` ``(B,T)`` bool whether it directly follows
        the frame before it (see :class:`~dkpos.types.RGBDSequence`);
        ``meta["sequences"]`` holds each input's meta (one entry per
        input sequence, repeated for inputs with ``B > 1``); ground-truth keys
        missing from some input are dropped and named in
        ``meta["dropped_ground_truth"]``. ``timestamps`` is ``None`` when every
        input's is and nothing was padded.
    """
    seqs = list(seqs)
    if not seqs:
        raise ValueError("seqs: expected at least one sequence, got none")
    for i, s in enumerate(seqs):
        if not isinstance(s, RGBDSequence):
            raise TypeError(f"seqs[{i}]: expected an RGBDSequence, got {type(s).__name__}")
    first = seqs[0]
    for i, s in enumerate(seqs[1:], 1):
        where = s.meta.get("source", f"seqs[{i}]")
        if s.image_size != first.image_size:
            raise ValueError(f"seqs[{i}] ({where}): image size {s.image_size} differs from {first.image_size}")
        if s.camera != first.camera:
            raise ValueError(f"seqs[{i}] ({where}): camera differs from seqs[0]'s ({s.camera} vs {first.camera})")
        if s.fps != first.fps:
            raise ValueError(f"seqs[{i}] ({where}): fps {s.fps} differs from seqs[0]'s {first.fps}")
        if s.rgb.dtype != first.rgb.dtype:
            raise ValueError(f"seqs[{i}] ({where}): rgb dtype {s.rgb.dtype} differs from {first.rgb.dtype}")
    lengths = [s.num_frames for s in seqs]
    if length == "equal":
        if len(set(lengths)) > 1:
            raise ValueError(f"seqs: expected equal lengths (length='equal'), got T = {lengths}; use 'min' or 'max'")
        T = lengths[0]
    elif length == "min":
        T = min(lengths)
    elif length == "max":
        T = max(lengths)
    elif isinstance(length, int) and not isinstance(length, bool):
        if length < 1:
            raise ValueError(f"length: expected >= 1, got {length}")
        T = length
    else:
        raise ValueError(f"length: expected 'equal', 'min', 'max' or an int, got {length!r}")

    rgb = torch.cat([_fit_time(s.rgb, T) for s in seqs])
    if all(s.raw_depth is not None for s in seqs):
        raw, depth = torch.cat([_fit_time(s.raw_depth, T) for s in seqs]), None
    else:  # one of them carries metres: all do (raw readings converted with the common camera's model)
        raw, depth = None, torch.cat([_fit_time(s.metric_depth(), T) for s in seqs])
    valid = torch.cat([(torch.arange(T) < s.num_frames).expand(s.batch_size, T) for s in seqs])
    frame_indices = torch.full((len(valid), T), -1, dtype=torch.int64)
    follows = torch.zeros((len(valid), T), dtype=torch.bool)
    row = 0
    for s in seqs:
        n = min(T, s.num_frames)
        frame_indices[row : row + s.batch_size, :n] = s.frame_indices()[:, :n]
        follows[row : row + s.batch_size, :n] = s.follows_previous()[:, :n]
        row += s.batch_size
    padded = bool((~valid).any())
    if all(s.timestamps is None for s in seqs) and not padded:
        ts = None
    else:
        parts = []
        for s in seqs:
            t = s.times().to(torch.float64)
            if s.num_frames < T:
                extra = t[:, -1:] + torch.arange(1, T - s.num_frames + 1, dtype=torch.float64) / s.fps
                t = torch.cat([t, extra], dim=1)
            parts.append(t[:, :T])
        ts = torch.cat(parts)
    common = set(first.ground_truth)
    for s in seqs[1:]:
        common &= set(s.ground_truth)
    dropped = sorted(set().union(*(set(s.ground_truth) for s in seqs)) - common)
    gt: dict[str, Tensor] = {}
    for name in first.ground_truth:
        if name not in common:
            continue
        parts = []
        for s in seqs:
            v = s.ground_truth[name]
            parts.append(_fit_time(v, T) if is_per_frame(name, v, s.num_frames) else v)
        tail = {tuple(p.shape[1:]) for p in parts}
        if len(tail) > 1:
            raise ValueError(f"seqs: ground_truth[{name!r}] shapes differ between sequences: {sorted(tail)}")
        dtypes = {p.dtype for p in parts}
        if len(dtypes) > 1:
            raise ValueError(
                f"seqs: ground_truth[{name!r}] dtypes differ between sequences: {sorted(map(str, dtypes))}"
            )
        gt[name] = torch.cat(parts)
    meta = {
        "frame_valid": valid,
        "frame_indices": frame_indices,
        "follows_previous": follows,
        "sequences": [_row_meta(s, b) for s in seqs for b in range(s.batch_size)],
    }
    if dropped:
        meta["dropped_ground_truth"] = dropped
    return RGBDSequence(rgb, raw, first.camera, first.fps, ts, gt, meta, depth)


def _row_meta(seq: RGBDSequence, b: int) -> dict:
    """The meta of sequence ``b`` of ``seq`` on its own (its rows of the per-sequence keys)."""
    if seq.batch_size == 1:
        return dict(seq.meta)
    return select_meta(seq.meta, seq.batch_size, [b])


def read_batch(
    paths: Sequence[str | Path],
    format: str = "auto",
    length: Length = "equal",
    start: int = 0,
    stop: int | None = None,
    camera: KinectV1 | None = None,
    **options,
) -> RGBDSequence:
    """Read several recordings into one ``(B,T,...)`` batch, ``B = len(paths)``.

    Each recording is read with :func:`read_recording` (``start:stop``, the
    same ``camera`` and ``options``), then stacked with
    :func:`stack_sequences` (``length`` says how unequal lengths are handled,
    ``meta["frame_valid"]`` marks padded frames).

    Raises:
        RecordingError: a recording cannot be read (the message names it).
        ValueError: recordings of different image size, camera or fps, or of
            unequal length with ``length="equal"``.
    """
    if isinstance(paths, (str, Path)):
        raise TypeError("paths: expected a sequence of paths, got a single path (wrap it in a list)")
    paths = list(paths)
    if not paths:
        raise ValueError("paths: expected at least one recording, got none")
    seqs = [read_recording(p, format, start, stop, camera, **options) for p in paths]
    return stack_sequences(seqs, length)


class RecordingResult(NamedTuple):
    """One recording of :func:`iter_recordings`: its sequence, or the error that kept it from being read."""

    path: Path
    sequence: RGBDSequence | None
    error: RecordingError | None


def iter_recordings(
    paths: Sequence[str | Path],
    format: str = "auto",
    start: int = 0,
    stop: int | None = None,
    camera: KinectV1 | None = None,
    **options,
) -> Iterator[RecordingResult]:
    """Read recordings one at a time, so that N recordings cost the memory of one, and one that cannot
    be read does not stop the others.

    Each is read with :func:`read_recording` (``start:stop``, ``camera``,
    ``options``) when the iteration reaches it; a recording that cannot be
    read gives ``RecordingResult(path, None, error)`` (a
    :class:`RecordingError`, which names it) instead of raising. Bad
    arguments still raise (``TypeError``/``ValueError`` other than a
    ``RecordingError``). For recordings too long to hold at once, open them
    with :func:`open_recording` and read ``start:stop`` pieces or
    :meth:`~dkpos.io.recording.Recording.chunks`.

    Yields:
        :class:`RecordingResult` ``(path, sequence, error)``, in the order of ``paths``.
    """
    if isinstance(paths, (str, Path)):
        raise TypeError("paths: expected a sequence of paths, got a single path (wrap it in a list)")
    for p in list(paths):
        try:
            seq = read_recording(p, format, start, stop, camera, **options)
        except RecordingError as e:
            yield RecordingResult(Path(p), None, e)
        else:
            result = RecordingResult(Path(p), seq, None)
            del seq  # the consumer decides how long the recording lives, not this suspended frame
            yield result
            del result
