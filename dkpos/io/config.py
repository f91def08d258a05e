"""Settings of the recording readers, as a dataclass mirrored by ``configs/io.yaml``.

The paper records with one Kinect v1 at 640x480 and 30 Hz ("Experimental
platform"); it says nothing about file formats, so the defaults below are
those of the formats themselves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from dkpos.config import ConfigError, NonNegative, Range, check_fields, check_rule
from dkpos.geometry.camera import KinectV1
from dkpos.geometry.cameras import resolve_camera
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
    # camera model (intrinsics + depth model); None: camera_name's, else the folder's, else the format's default
    camera: KinectV1 | None = None
    # the camera by name: a preset of dkpos.geometry.cameras (kinect_v1, primesense, tum, tum_fr1, tum_fr2,
    # tum_fr3, nyu_v2) or a camera file (YAML/JSON); None: none (camera, else the folder's)
    camera_name: str | None = None

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(
            self,
            self.camera is None or self.camera_name is None,
            ("camera", "camera_name"),
            "camera or camera_name, not both",
        )
        if self.camera_name is not None:
            self.resolved_camera()  # an unknown name or a bad file fails here, naming the key

    def resolved_camera(self) -> KinectV1 | None:
        """The camera these settings give: ``camera``, else the one ``camera_name`` names, else ``None``."""
        if self.camera is not None or self.camera_name is None:
            return self.camera
        try:
            return resolve_camera(self.camera_name)
        except ValueError as e:
            raise ConfigError(f"camera_name: {e}") from None

    def options(self) -> dict:
        """The reader keyword options (everything but ``format`` and the camera); a format's opener gets
        those it takes (``RecordingFormat.options``)."""
        return {
            "fps": self.fps,
            "max_time_difference": self.max_time_difference,
            "on_error": self.on_error,
            "byteorder": self.byteorder,
            "depth_scale": self.depth_scale,
            "num_workers": self.num_workers,
        }
