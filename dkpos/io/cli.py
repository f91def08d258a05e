"""Command-line plumbing for commands that read recordings (``dkpos run --input``, ``dkpos evaluate --input``).

A command calls :func:`add_input_arguments` on its parser and
:func:`read_inputs` on the parsed arguments; the settings come from
``configs/io.yaml``-style files (``--io-config``), overridden by single keys
(``--io-set fps=15``) and by the dedicated flags.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

from dkpos.io.config import RecordingConfig
from dkpos.io.formats import format_names
from dkpos.types import RGBDSequence

__all__ = ["add_input_arguments", "input_config", "read_inputs", "iter_inputs"]


def add_input_arguments(parser: argparse.ArgumentParser, multiple: bool = False) -> None:
    """Add ``--input`` (one folder, or several with ``multiple``) and the reader settings to ``parser``."""
    g = parser.add_argument_group("recordings")
    g.add_argument(
        "--input",
        nargs="+" if multiple else None,
        type=Path,
        metavar="PATH",
        help="recording folder(s), of any --format" if multiple else "recording folder",
    )
    g.add_argument("--format", choices=["auto", *format_names()], default=None, help="recording format")
    g.add_argument("--io-config", type=Path, default=None, metavar="YAML", help="reader settings (configs/io.yaml)")
    g.add_argument("--io-set", action="append", default=[], metavar="KEY=VALUE", help="override one reader setting")
    g.add_argument("--start", type=int, default=0, help="first frame to read")
    g.add_argument("--stop", type=int, default=None, help="frame to stop before")
    g.add_argument(
        "--length",
        default="equal",
        help="several inputs of unequal length: equal (error), min (trim), max (pad), or a frame count",
    )


def input_config(args: argparse.Namespace) -> RecordingConfig:
    """The :class:`RecordingConfig` the parsed arguments describe."""
    from dkpos import config

    path = args.io_config if args.io_config is not None else config.default_config_path("io.yaml")
    cfg = config.load_config(RecordingConfig, path, args.io_set)
    if args.format is not None:
        cfg.format = args.format
    return cfg


def read_inputs(args: argparse.Namespace) -> RGBDSequence:
    """Read ``args.input`` (one folder: ``B = 1``; several: a ``(B,T,...)`` batch, see
    :func:`~dkpos.io.read_batch`) with the settings of :func:`input_config`.

    Raises:
        ValueError: no ``--input``; a bad ``--length``.
        RecordingError: a recording cannot be read.
        ConfigError: a bad ``--io-config`` / ``--io-set``.
    """
    from dkpos.io.api import read_batch, read_recording

    if not args.input:
        raise ValueError("--input: expected a recording folder")
    cfg = input_config(args)
    paths = args.input if isinstance(args.input, list) else [args.input]
    if len(paths) == 1:
        return read_recording(paths[0], start=args.start, stop=args.stop, config=cfg)
    length = args.length
    if length not in ("equal", "min", "max"):
        try:
            length = int(length)
        except ValueError:
            raise ValueError(f"--length: expected equal, min, max or a frame count, got {args.length!r}") from None
    return read_batch(paths, length=length, start=args.start, stop=args.stop, config=cfg)


def iter_inputs(args: argparse.Namespace) -> Iterator:
    """Read ``args.input`` one recording at a time (:func:`~dkpos.io.iter_recordings`), with the settings
    of :func:`input_config`: memory for one recording at a time, and a recording that cannot be read
    comes back as its error instead of stopping the others.

    Yields:
        :class:`~dkpos.io.RecordingResult` ``(path, sequence, error)`` per ``--input`` folder, in order.

    Raises:
        ValueError: no ``--input``.
        ConfigError: a bad ``--io-config`` / ``--io-set``.
    """
    from dkpos.io.api import iter_recordings

    if not args.input:
        raise ValueError("--input: expected a recording folder")
    cfg = input_config(args)
    paths = args.input if isinstance(args.input, list) else [args.input]
    return iter_recordings(paths, start=args.start, stop=args.stop, config=cfg)
