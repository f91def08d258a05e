"""Settings of the recording readers, as a dataclass mirrored by ``configs/io.yaml``.

The paper records with one Kinect v1 at 640x480 and 30 Hz ("Experimental
platform"); it says nothing about file formats, so the defaults below are
those of the formats themselves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from dkpos.config import NonNegative, Range, check_fields
from dkpos.geometry.camera import KinectV1
from dkpos.io.formats import format_names

__all__ = ["RecordingConfig", "FormatChoice"]

#: ``"auto"`` or the name of a registered format (:mod:`dkpos.io.formats`), as a ``Literal`` of the choices.
FormatChoice = Literal[("auto", *format_names())]


@dataclass
class RecordingConfig:
    """How to read a recording folder (``dkpos run --input``, ``dkpos evaluate --input``)."""

    # "auto" detects the format from the folder's files (sequence.json / INDEX.txt / rgb.txt),
    # else a registered format's name (dkpos.io.formats)
    format: FormatChoice = "auto"
    # frame rate (Hz); None: from the folder (dkpos.json, else 1 / median frame interval).
    # The Kinect v1 streams at 30 Hz (paper, experimental platform).
    fps: Annotated[float, Range(gt=0, le=1000)] | None = None
    # largest RGB-depth time gap paired (s); 0.02 is the TUM benchmark's associate.py default,
    # above half the 33 ms frame interval of two unsynchronised 30 Hz streams
    max_time_difference: NonNegative = 0.02
    # "skip" corrupt frames (reported in meta["skipped_frames"]) or "raise" on the first one
    on_error: Literal["skip", "raise"] = "skip"
    # byte order of libfreenect depth PGMs: "auto" detects it (record.c writes host order, little-endian on x86)
    byteorder: Literal["auto", "little", "big"] = "auto"
    # TUM depth PNG units per metre (TUM RGB-D: 5000)
    depth_scale: Annotated[float, Range(gt=0, le=1e6)] = 5000.0
    # decoding threads; None: the usable CPUs, at most 4
    num_workers: Annotated[int, Range(ge=1, le=256)] | None = None
    # camera model (intrinsics + raw-depth model); None: the folder's, else the format's default
    camera: KinectV1 | None = None

    def __post_init__(self) -> None:
        check_fields(self)

    def options(self) -> dict:
        """The reader keyword options (everything but ``format`` and ``camera``); a format's opener gets
        those it takes (``RecordingFormat.options``)."""
        return {
            "fps": self.fps,
            "max_time_difference": self.max_time_difference,
            "on_error": self.on_error,
            "byteorder": self.byteorder,
            "depth_scale": self.depth_scale,
            "num_workers": self.num_workers,
        }
