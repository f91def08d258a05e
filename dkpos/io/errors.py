"""Errors and warnings raised by the recording readers and writers."""

from __future__ import annotations

from dkpos.errors import UserError

__all__ = ["RecordingError", "FrameError", "RecordingWarning"]


class RecordingError(UserError):
    """A recording cannot be read or written: missing folder, missing or malformed index,
    no readable frame, unreadable metadata, or (with ``on_error="raise"``) a bad frame.

    The message always names the offending file or folder.
    """


class FrameError(RecordingError):
    """One frame file is unreadable, truncated, of the wrong bit depth or size.

    Readers skip such frames by default (``on_error="skip"``), listing them in
    ``meta["skipped_frames"]``; with ``on_error="raise"`` this error propagates.

    Attributes:
        path: the offending file (str).
        reason: what is wrong with it.
    """

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class RecordingWarning(UserWarning):
    """Frames were skipped, left unmatched, or files were ignored while reading a recording."""
