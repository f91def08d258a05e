"""The registry of recording formats: one module per format, each declaring one :class:`RecordingFormat`.

Each format lives in a module of its own that scans a folder of its layout
into the same lazy :class:`~dkpos.io.recording.Recording` and, when it can,
writes an :class:`~dkpos.types.RGBDSequence` as such a folder (one parser file
per format, all returning the same record, as pytorch-kinematics builds one
``Chain`` from URDF, SDF or MJCF). The module ends with its declaration::

    FORMAT = RecordingFormat("bag", detect=is_bag, open=open_bag, write=write_bag, marker="INDEX.bag")

and :data:`FORMAT_MODULES` names the modules, in the order
:func:`~dkpos.io.detect_format` tries them. Everything format-independent
loops over :func:`registry`: :func:`~dkpos.io.detect_format`,
:func:`~dkpos.io.open_recording` (and the :class:`~dkpos.io.config.RecordingConfig`
settings it passes on), :func:`~dkpos.io.read_recording`,
:func:`~dkpos.io.write_recording`, ``RecordingConfig.format`` and the
``--format`` choices of the commands.

A format module may import anything of :mod:`dkpos.io` but :mod:`dkpos.io.api`
and :mod:`dkpos.io.config` at module level: those two read the registry when
they are imported, which imports the format modules.
"""

from __future__ import annotations

import functools
import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dkpos.io.recording import Recording

__all__ = ["FORMAT_MODULES", "RecordingFormat", "registry", "format_names", "reader"]

#: The format modules, in detection order (a folder is the first format whose ``detect`` accepts it).
#: Each defines ``FORMAT``, its :class:`RecordingFormat`. Read once, by the first :func:`registry` call
#: (importing :mod:`dkpos.io` makes it), so :data:`dkpos.io.FORMATS`, ``RecordingConfig.format`` and
#: the ``--format`` choices hold the formats listed here.
FORMAT_MODULES = ("dkpos.io.native", "dkpos.io.freenect", "dkpos.io.tum", "dkpos.io.pcd")


@dataclass(frozen=True)
class RecordingFormat:
    """One recording format: how to recognise, open and write a folder of it.

    Attributes:
        name: what ``format=`` says and ``Recording.format`` holds (``"tum"``).
        detect: ``(folder: Path) -> bool``: the existing folder holds a recording
            of this format; looks at file names only (called on every folder
            :func:`~dkpos.io.detect_format` is given, before any reading).
        open: ``(folder, camera=None, **options) -> Recording``: the lazy reader;
            raises :class:`~dkpos.io.errors.RecordingError` for a folder it cannot read.
        write: ``(seq, folder, index=0, **options) -> Path`` writing sequence
            ``index`` of ``seq`` and returning the folder; ``None`` for a format
            that is only read.
        marker: what ``detect`` looks for, in words (``"INDEX.txt"``): named in the
            error for a folder no format recognises.
        diagnose: ``(folder: Path) -> str | None``, asked when no format
            recognises ``folder``: the error message for a folder that is
            almost a recording of this format (its frames without their index),
            else ``None``.
        options: the keyword options ``open`` takes, which
            :func:`~dkpos.io.open_recording` passes on from a
            :class:`~dkpos.io.config.RecordingConfig`; ``None`` (default): the
            keyword-only parameters of ``open``.
    """

    name: str
    detect: Callable[[Path], bool]
    open: Callable[..., Recording]
    write: Callable[..., Path] | None = None
    marker: str = ""
    diagnose: Callable[[Path], str | None] | None = None
    options: frozenset[str] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or self.name == "auto":
            raise ValueError(f"name: expected a non-empty name other than 'auto', got {self.name!r}")
        if self.options is None:
            params = inspect.signature(self.open).parameters.values()
            keywords = frozenset(p.name for p in params if p.kind is inspect.Parameter.KEYWORD_ONLY)
            object.__setattr__(self, "options", keywords)
        else:
            object.__setattr__(self, "options", frozenset(self.options))


@functools.cache
def registry() -> Mapping[str, RecordingFormat]:
    """``name -> RecordingFormat`` of every format of :data:`FORMAT_MODULES`, in detection order (read-only).

    Raises:
        TypeError: a module's ``FORMAT`` is no :class:`RecordingFormat`.
        ValueError: two modules declare the same name.
    """
    formats: dict[str, RecordingFormat] = {}
    for module_name in FORMAT_MODULES:
        fmt = getattr(importlib.import_module(module_name), "FORMAT", None)
        if not isinstance(fmt, RecordingFormat):
            raise TypeError(f"{module_name}.FORMAT: expected a RecordingFormat, got {type(fmt).__name__}")
        if fmt.name in formats:
            raise ValueError(f"{module_name}.FORMAT: the name {fmt.name!r} is taken by another format module")
        formats[fmt.name] = fmt
    return MappingProxyType(formats)


def format_names() -> tuple[str, ...]:
    """The registered format names, in detection order (``("native", "freenect", "tum", "pcd")``)."""
    return tuple(registry())


def reader(name: str) -> Callable:
    """``read(folder, camera=None, *, start=0, stop=None, **options)``: what :func:`~dkpos.io.read_recording`
    does with ``format=name`` (open with the format's opener, read ``start:stop``), the shape of the
    per-format ``read_*`` functions (``dkpos.io.tum.read_tum``)."""

    def read(folder, camera=None, *, start: int = 0, stop: int | None = None, **options):
        return registry()[name].open(folder, camera, **options).read(start, stop)

    read.__name__ = read.__qualname__ = f"read_{name}"
    read.__doc__ = (
        f"Read frames ``start:stop`` of a {name!r} recording as an ``RGBDSequence`` with ``B = 1``: "
        f":func:`dkpos.io.read_recording` with ``format={name!r}`` (``options`` as the format's opener)."
    )
    return read
