"""dkpos.io: Kinect v1 recordings in and out.

Four folder formats, each a module with a lazy reader and a writer, registered
in :mod:`dkpos.io.formats`:

- ``"native"``: dkpos's own (what ``dkpos render`` writes), :mod:`dkpos.io.native`.
- ``"freenect"``: libfreenect's ``record`` tool (``INDEX.txt``, ``r-*.ppm``,
  ``d-*.pgm``), :mod:`dkpos.io.freenect`.
- ``"tum"``: TUM RGB-D benchmark folders (``rgb/``, ``depth/`` in metres x 5000,
  ``rgb.txt``/``depth.txt``), :mod:`dkpos.io.tum`.
- ``"pcd"``: folders of PCL's organized ``.pcd`` clouds, :mod:`dkpos.io.pcd`
  (which also reads and writes single PCD files: :func:`read_pcd`, :func:`write_pcd`).

Raw Kinect readings stay raw (``RGBDSequence.raw_depth``: native, freenect);
metric depth stays metric (``RGBDSequence.depth``: TUM, PCD), so nothing is
rounded to a raw step; ``RGBDSequence.metric_depth()`` gives metres either way.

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

Adding a format
---------------

1. Write one module, say ``dkpos/io/bag.py``, with

   - ``open_bag(folder, camera=None, *, on_error="skip", num_workers=None, ...)``
     returning a :class:`Recording` (its :class:`~dkpos.io.frames.FrameRef` list and
     two decoders; :func:`dkpos.io._common.scan_result` does the camera, fps and
     ``dkpos.json`` sidecar part for folders of frame files). Its keyword-only
     parameters are the options :func:`open_recording` passes on from a
     :class:`RecordingConfig` (those named like a config key get its value);
   - ``is_bag(folder) -> bool``, recognising the folder from its file names;
   - optionally ``write_bag(seq, folder, index=0, **options) -> Path``;
   - at its end, the one declaration
     ``FORMAT = RecordingFormat("bag", is_bag, open_bag, write_bag, marker="<file it looks for>")``
     (``write=None`` for a format that is only read; ``diagnose=`` for a helpful
     error on a folder that is almost a recording of it), and, if wanted,
     ``read_bag = reader("bag")``.

2. Add ``"dkpos.io.bag"`` to :data:`dkpos.io.formats.FORMAT_MODULES` (its place
   there is its turn in :func:`detect_format`).

Nothing else changes: :func:`detect_format`, :func:`open_recording`,
:func:`read_recording`, :func:`write_recording`, :data:`FORMATS`,
``RecordingConfig.format``, the commands' ``--format`` and ``tests/io/test_api.py``
(parametrised over the registry) pick the format up. The module must not
import :mod:`dkpos.io.api` or :mod:`dkpos.io.config` at module level.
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
from dkpos.io.formats import RecordingFormat, format_names, registry
from dkpos.io.freenect import open_freenect, read_freenect, write_freenect
from dkpos.io.native import open_native, read_sequence, write_sequence
from dkpos.io.pcd import PCDCloud, open_pcd, pcd_sequence, read_pcd, read_pcd_recording, write_pcd, write_pcd_recording
from dkpos.io.recording import Frame, Recording
from dkpos.io.tum import open_tum, read_tum, write_tum

__all__ = [
    "FORMATS",
    "Frame",
    "FrameError",
    "PCDCloud",
    "Recording",
    "RecordingConfig",
    "RecordingError",
    "RecordingFormat",
    "RecordingResult",
    "RecordingWarning",
    "associate",
    "detect_format",
    "format_names",
    "iter_frames",
    "iter_recordings",
    "open_freenect",
    "open_native",
    "open_pcd",
    "open_recording",
    "pcd_sequence",
    "open_tum",
    "read_batch",
    "read_freenect",
    "read_pcd",
    "read_pcd_recording",
    "read_recording",
    "read_sequence",
    "read_tum",
    "registry",
    "stack_sequences",
    "write_freenect",
    "write_pcd",
    "write_pcd_recording",
    "write_recording",
    "write_sequence",
    "write_tum",
]
