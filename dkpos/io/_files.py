"""Opening the files a recording names, as untrusted input.

A recording folder may come from anyone, so every file a reader opens goes
through here:

- an index entry (a manifest's ``frames``, a TUM list line, a ground-truth
  ``file``) is a relative path that stays inside the folder
  (:func:`check_entry`): no absolute path, no ``..`` climbing out of it;
- a file is opened only if it is a regular file (:func:`open_regular`): a
  FIFO, device, socket or folder is refused from ``os.stat`` before
  ``open``, and the open itself is non-blocking, so a FIFO swapped in
  between cannot make the reader wait for a writer that never comes;
- with ``root`` given, the file must resolve (symlinks followed) inside
  ``root``; a symlink leaving the folder raises :class:`OutsideRecording`,
  which refuses the whole recording rather than skipping one frame: it is a
  traversal attempt, not a damaged frame.
"""

from __future__ import annotations

import functools
import os
import stat
from pathlib import Path
from typing import BinaryIO

from dkpos.io.errors import RecordingError

__all__ = ["OutsideRecording", "NotRegularFile", "check_entry", "entry_path", "open_regular", "read_text", "inside"]

#: Largest index or manifest file read (bytes): a 200000-frame manifest is about 10 MB.
MAX_INDEX_BYTES = 256 << 20

_KIND = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
    stat.S_IFDIR: "a folder",
    stat.S_IFLNK: "a symlink",
}


class OutsideRecording(RecordingError):
    """A file named by a recording resolves outside the recording's folder."""


class NotRegularFile(OSError):
    """A path names a FIFO, device, socket or folder where a regular file was expected."""


def check_entry(name: object) -> str | None:
    """Why the index entry ``name`` cannot name a file inside the recording folder, or ``None`` if it can.

    Refused: non-strings, empty names, NUL bytes, absolute paths, and paths
    whose ``..`` components climb above the folder (``rgb/../rgb/x.png``
    stays inside and is accepted).
    """
    if not isinstance(name, str):
        return f"is a {type(name).__name__}, not a file name"
    if not name:
        return "is empty"
    if "\x00" in name:
        return "contains a NUL byte"
    if os.path.isabs(name):
        return "is an absolute path (entries are relative to the recording folder)"
    depth = 0
    for part in name.replace("\\", "/").split("/"):
        if part == "..":
            depth -= 1
            if depth < 0:
                return "climbs out of the recording folder with '..'"
        elif part not in ("", "."):
            depth += 1
    if depth == 0:
        return "names the recording folder itself, not a file"
    return None


def entry_path(folder: Path, name: object, where: str) -> Path:
    """``folder / name`` for an index entry, else :class:`RecordingError` naming ``where`` and the entry."""
    why = check_entry(name)
    if why is not None:
        raise RecordingError(f"{where}: entry {name!r:.200} {why}; refused")
    return folder / name


@functools.lru_cache(maxsize=64)
def _real_root(root: str) -> str:
    return os.path.realpath(root)  # once per folder, not once per frame file


def inside(path: str | os.PathLike, root: str | os.PathLike) -> str:
    """The real path of ``path`` (symlinks resolved), or :class:`OutsideRecording` when it is not inside ``root``."""
    real = os.path.realpath(path)
    base = _real_root(os.fspath(root))
    if real != base and not real.startswith(base.rstrip(os.sep) + os.sep):
        raise OutsideRecording(f"{path}: resolves to {real}, outside the recording folder {base}; refused")
    return real


def _kind(mode: int) -> str:
    return _KIND.get(stat.S_IFMT(mode), "an unknown kind of file")


def open_regular(path: str | os.PathLike, root: str | os.PathLike | None = None) -> BinaryIO:
    """Open ``path`` for binary reading, only if it is a regular file (inside ``root`` when given).

    Raises:
        FileNotFoundError: nothing there.
        NotRegularFile: a FIFO, device, socket or folder (never opened in a
            way that could block).
        OutsideRecording: ``root`` given and the path resolves outside it.
        OSError: any other failure (permissions, a symlink loop, ...).
    """
    target = os.fspath(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0)
    if root is not None:
        target = inside(path, root)
        # the resolved path holds no symlink; O_NOFOLLOW refuses one swapped in since
        flags |= getattr(os, "O_NOFOLLOW", 0)
    st = os.stat(target)
    if not stat.S_ISREG(st.st_mode):
        raise NotRegularFile(0, f"not a regular file: {_kind(st.st_mode)}", os.fspath(path))
    fd = os.open(target, flags)
    try:
        st = os.fstat(fd)  # what was opened, not what was looked at
        if not stat.S_ISREG(st.st_mode):
            raise NotRegularFile(0, f"not a regular file: {_kind(st.st_mode)}", os.fspath(path))
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_text(path: Path, root: str | os.PathLike | None = None, missing: str = "missing") -> str:
    """The text of an index or manifest file, every failure a :class:`RecordingError` naming ``path``.

    ``missing`` is the message for a file that does not exist.
    """
    try:
        with open_regular(path, root) as f:
            size = os.fstat(f.fileno()).st_size
            if size > MAX_INDEX_BYTES:
                raise RecordingError(f"{path}: {size} bytes, larger than an index file can be ({MAX_INDEX_BYTES})")
            data = f.read(size + 1)  # read(n) allocates n bytes up front: ask for what fstat says is there
    except FileNotFoundError:
        raise RecordingError(f"{path}: {missing}") from None
    except OSError as e:
        raise RecordingError(f"{path}: unreadable ({e.strerror or e})") from None
    if len(data) > MAX_INDEX_BYTES:
        raise RecordingError(f"{path}: larger than an index file can be ({MAX_INDEX_BYTES} bytes)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise RecordingError(f"{path}: unreadable ({e})") from None
