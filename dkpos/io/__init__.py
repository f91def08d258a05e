"""dkpos.io: Kinect v1 recordings in and out.

Three folder formats, each with a lazy reader and a writer:

- ``"native"``: dkpos's own (what ``dkpos render`` writes), :mod:`dkpos.io.native`.
- ``"freenect"``: libfreenect's ``record`` tool (``INDEX.txt``, ``r-*.ppm``,
  ``d-*.pgm``), :mod:`dkpos.io.freenect`.
- ``"tum"``: TUM RGB-D benchmark folders (``rgb/``, ``depth/`` in metres x 5000,
  ``rgb.txt``/``depth.txt``), :mod:`dkpos.io.tum`.

All readers return :class:`~dkpos.types.RGBDSequence` (the simulator's
container, so the pipeline runs on both), skip corrupt frames (listed in
``meta["skipped_frames"]``) or raise :class:`RecordingError` naming the file.
"""

from dkpos.io.api import (
    FORMATS,
    detect_format,
    iter_frames,
    open_recording,
    read_batch,
    read_recording,
    stack_sequences,
    write_recording,
)
from dkpos.io.errors import FrameError, RecordingError, RecordingWarning
from dkpos.io.native import read_sequence, write_sequence
from dkpos.io.recording import Frame, Recording

__all__ = [
    "FORMATS",
    "Frame",
    "FrameError",
    "Recording",
    "RecordingError",
    "RecordingWarning",
    "detect_format",
    "iter_frames",
    "open_recording",
    "read_batch",
    "read_recording",
    "read_sequence",
    "stack_sequences",
    "write_recording",
    "write_sequence",
]
