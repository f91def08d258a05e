"""Output folders that are never half-written, and commands that stop promptly on a signal.

Every command writes its results through :func:`output_folder`: the files go into a temporary
folder beside the destination (``.NAME.partial-TOKEN``), which replaces the destination in one
step when the command's work is done. An interrupted or failed run removes its temporary folder
and leaves the destination as it was, so a folder never mixes the files of two runs.

The replacement is one ``renameat2(RENAME_EXCHANGE)`` on Linux (the old and the new folder swap
names atomically, then the old one is deleted); elsewhere, or on a file system without it, two
renames, between which the destination is briefly absent but never mixed.

A destination that exists must be a dkpos output folder (it holds the marker file
:data:`MARKER`) or empty: a command never replaces a folder it did not write.

Processes that share one output (the ranks of a DDP evaluation, which Lightning starts by running
the same command line again) share one temporary folder through the environment variable
:data:`TOKEN_ENV`; only the first process (rank 0) creates and commits it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import sys
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

from dkpos.errors import UserError

__all__ = ["OutputError", "MARKER", "TOKEN_ENV", "output_folder", "stop_on_signals"]

#: The file that marks a folder as written by a dkpos command (and so replaceable by the next run).
MARKER = ".dkpos-output"
#: The environment variable carrying the temporary folder's token to the other ranks of one run.
TOKEN_ENV = "DKPOS_OUTPUT_TOKEN"

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


class OutputError(UserError):
    """The output destination cannot be used (exists as a file, is a foreign folder, is not writable)."""


def _rank() -> int:
    for key in ("RANK", "GLOBAL_RANK", "LOCAL_RANK"):
        value = os.environ.get(key)
        if value is not None and value.lstrip("-").isdigit():
            return int(value)
    return 0


def _check_destination(path: Path, overwrite: bool, option: str) -> None:
    if path.is_symlink() and not path.exists():
        raise OutputError(f"{option}: {str(path)!r} is a dangling symbolic link")
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option}: {str(path)!r} exists and is not a folder")
    if path.is_dir():
        entries = list(path.iterdir())
        if not entries:
            return
        if not (path / MARKER).is_file():
            raise OutputError(
                f"{option}: {str(path)!r} is a folder that dkpos did not write ({len(entries)} entries, no {MARKER}); "
                "choose a new or empty folder"
            )
        if not overwrite:
            raise OutputError(f"{option}: {str(path)!r} already holds an output (pass --overwrite to replace it)")


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap the names ``a`` and ``b`` (Linux ``renameat2``); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def _commit(tmp: Path, dest: Path) -> None:
    if not dest.exists():
        os.rename(tmp, dest)
        return
    if _exchange(tmp, dest):
        shutil.rmtree(tmp, ignore_errors=True)  # tmp holds the previous output now
        return
    old = dest.with_name(f".{dest.name}.old-{uuid.uuid4().hex[:8]}")
    os.rename(dest, old)
    os.rename(tmp, dest)
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def output_folder(path: str | Path, *, overwrite: bool = True, option: str = "--output") -> Iterator[Path]:
    """Write a command's outputs into a temporary folder that replaces ``path`` on success.

    Args:
        path: the destination folder.
        overwrite: whether an existing dkpos output at ``path`` may be replaced.
        option: the command-line option named in errors.

    Yields:
        The temporary folder to write into (its files appear at ``path`` when the block ends
        without an exception).

    Raises:
        OutputError: before any work, when ``path`` is a file, a foreign non-empty folder, an
            existing output with ``overwrite=False``, or its parent cannot be created or written.
    """
    dest = Path(path).absolute()
    rank = _rank()
    token = os.environ.get(TOKEN_ENV)
    if rank != 0 and token:  # another process of this run owns the folder
        yield dest.with_name(f".{dest.name}.partial-{token}")
        return
    _check_destination(dest, overwrite, option)
    token = uuid.uuid4().hex[:12]
    tmp = dest.with_name(f".{dest.name}.partial-{token}")
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()
        (tmp / MARKER).write_text("written by dkpos; the next run may replace this folder\n")
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"{option}: cannot write {str(dest)!r}: {e.strerror or e}") from None
    previous = os.environ.get(TOKEN_ENV)
    os.environ[TOKEN_ENV] = token
    try:
        yield tmp
    except BaseException:
        acknowledge_stop()  # the stop (if this is one) is being handled: no re-delivery into the cleanup
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    else:
        _commit(tmp, dest)
    finally:
        if previous is None:
            os.environ.pop(TOKEN_ENV, None)
        else:
            os.environ[TOKEN_ENV] = previous


class _StopState:
    """Whether a stop was requested during :func:`stop_on_signals`, and whether a handler has taken it."""

    requested = False
    acknowledged = False


_STOP = _StopState()
#: Seconds after a stop request at which it is raised again if nothing has handled it yet.
_REDELIVER_S = 0.25


def _raise_interrupt(signum, frame):  # noqa: ARG001 - the signal module's signature
    _STOP.requested = True
    if not _STOP.acknowledged and hasattr(signal, "setitimer"):
        # A KeyboardInterrupt raised inside a garbage-collection callback (a weakref's) or a C extension's
        # callback is swallowed ("Exception ignored in ...") or turned into another error, and the command
        # would run on: raise it again shortly unless a handler acknowledges it first.
        signal.setitimer(signal.ITIMER_REAL, _REDELIVER_S)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _redeliver(signum, frame):  # noqa: ARG001
    if _STOP.requested and not _STOP.acknowledged:
        signal.setitimer(signal.ITIMER_REAL, _REDELIVER_S)
        raise KeyboardInterrupt("stop request")


def acknowledge_stop() -> None:
    """A handler has taken the stop request (it cleans up and ends): stop re-delivering it."""
    _STOP.acknowledged = True
    if _STOP.requested and hasattr(signal, "setitimer"):
        with contextlib.suppress(ValueError):  # outside the main thread: no timer was set there
            signal.setitimer(signal.ITIMER_REAL, 0)


def stop_requested() -> bool:
    """Whether a stop was requested (SIGINT, SIGTERM, SIGHUP) during :func:`stop_on_signals`."""
    return _STOP.requested


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Turn SIGINT, SIGTERM and SIGHUP into ``KeyboardInterrupt`` in the main thread, delivered for sure.

    Cleanup code then runs the same way for every stop request: ``finally`` blocks and
    :func:`output_folder` remove temporary files before the process ends. A stop request that the
    interpreter swallowed (raised inside a garbage-collection callback) is raised again every
    0.25 s until a handler calls :func:`acknowledge_stop` (:func:`output_folder` and the ``dkpos``
    command do). Outside the main thread (where Python cannot install handlers) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handlers = {"SIGINT": _raise_interrupt, "SIGTERM": _raise_interrupt, "SIGHUP": _raise_interrupt}
    handlers["SIGALRM"] = _redeliver
    previous = {}
    _STOP.requested = _STOP.acknowledged = False
    unraisable = sys.unraisablehook

    def quiet_swallowed_stop(u):  # a stop request lost in a callback is raised again: no report of it
        if not (isinstance(u.exc_value, KeyboardInterrupt) and _STOP.requested):
            unraisable(u)

    sys.unraisablehook = quiet_swallowed_stop
    for name, handler in handlers.items():
        sig = getattr(signal, name, None)
        if sig is None:
            continue
        with contextlib.suppress(ValueError, OSError):
            previous[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        acknowledge_stop()
        sys.unraisablehook = unraisable
        for sig, handler in previous.items():
            with contextlib.suppress(ValueError, OSError):
                signal.signal(sig, handler)
