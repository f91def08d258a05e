"""Errors a user causes and can fix: a bad setting, a bad file named on the command line.

Every one is a ``ValueError`` whose message names the setting or the file at fault and what was
expected. The ``dkpos`` command reports them in one line (``dkpos <cmd>: <message>``, exit status 2)
instead of a traceback; any other exception is a defect and keeps its traceback.

- :class:`UserError`: the base class.
- :class:`dkpos.config.ConfigError`: a configuration key is unknown, or its value has the wrong type
  or lies outside its range.
- :class:`CheckpointError`: a classifier checkpoint cannot be read or does not match its schema.
- :class:`dkpos.io.RecordingError`: a recording cannot be read.
- :class:`dkpos.outputs.OutputError`: an output destination cannot be used.

This module imports nothing, so ``dkpos --help`` and the command's error path stay cheap.
"""

from __future__ import annotations

__all__ = ["UserError", "CheckpointError", "CheckpointNotFoundError"]


class UserError(ValueError):
    """Bad input from the user (a setting or a file); the message names it and what was expected."""


class CheckpointError(UserError):
    """A checkpoint file cannot be read, holds code, or does not match the checkpoint schema.

    The message names the file and the field at fault (``spec.sizes``, ``state_dict.net.layers.0.weight``, ...).
    """


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """The checkpoint path does not exist or is not a file (also a ``FileNotFoundError``)."""
