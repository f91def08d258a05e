"""dkpos.io: Kinect v1 recordings in and out.

Three folder formats, each with a lazy reader and a writer:

- ``"native"``: dkpos's own (what ``dkpos render`` writes), :mod:`dkpos.io.native`.
- ``"freenect"``: libfreenect's ``record`` tool (``INDEX.txt``, ``r-*.ppm``,
  ``d-*.pgm``), :mod:`dkpos.io.freenect`.
- ``"tum"``: TUM RGB-D benchmark folders (``rgb/``, ``depth/`` in metres x 5000,
  ``rgb.txt``/``depth.txt``), :mod:`dkpos.io.tum`.

Entry points: :func:`read_recording` (one folder -> ``RGBDSequence`` with
``B = 1``), :func:`open_recording` (lazy :class:`Recording`: random access,
:meth:`~Recording.frames` streaming, :meth:`~Recording.chunks` windows),
:func:`iter_frames`, :func:`read_batch` / :func:`stack_sequences` (several
recordings -> ``(B,T,...)``, trimmed or padded with ``meta["frame_valid"]``),
:func:`iter_recordings` (several recordings one at a time, each read or its
error), :func:`write_recording`. Readers return :class:`~dkpos.types.RGBDSequence`
(the simulator's container, so the pipeline runs on both), skip corrupt frames
(listed in ``meta["skipped_frames"]``, with a :class:`RecordingWarning`;
the other frames keep their numbers in ``meta["frame_indices"]``) or raise
:class:`RecordingError` (a ``ValueError``) naming the file. Recordings are
untrusted input: files are opened only when they are regular files inside the
recording's folder, sizes are checked from headers before decoding, and no
count a file claims sizes an allocation (see :mod:`dkpos.io.recording`).
"""

from dkpos.io.api import (
    FORMATS,
    RecordingResult,
    detect_format,
    iter_frames,
    iter_recordings,
    open_recording,
    read_batch,
    read_recording,
    stack_sequences,
    write_recording,
)
from dkpos.io.associate import associate
from dkpos.io.config import RecordingConfig
from dkpos.io.errors import FrameError, RecordingError, RecordingWarning
from dkpos.io.freenect import open_freenect, read_freenect, write_freenect
from dkpos.io.native import open_native, read_sequence, write_sequence
from dkpos.io.recording import Frame, Recording
from dkpos.io.tum import open_tum, read_tum, write_tum

__all__ = [
    "FORMATS",
    "Frame",
    "FrameError",
    "Recording",
    "RecordingConfig",
    "RecordingError",
    "RecordingResult",
    "RecordingWarning",
    "associate",
    "detect_format",
    "iter_frames",
    "iter_recordings",
    "open_freenect",
    "open_native",
    "open_recording",
    "open_tum",
    "read_batch",
    "read_freenect",
    "read_recording",
    "read_sequence",
    "read_tum",
    "stack_sequences",
    "write_freenect",
    "write_recording",
    "write_sequence",
    "write_tum",
]
