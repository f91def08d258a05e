"""PCD files (PCL's ``pcd_io``, versions 0.5-0.7): the header, the three encodings, organized clouds in and out.

See :mod:`dkpos.io.pcd` for the format and the recording built on it; this
module reads and writes single files.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np
import torch
from torch import Tensor

from dkpos.io._lzf import lzf_compress, lzf_decompress
from dkpos.io.errors import FrameError
from dkpos.io.images import MAX_FRAME_PIXELS, _open_frame

__all__ = ["PCDHeader", "PCDCloud", "read_pcd", "read_pcd_header", "write_pcd"]

_HEADER_LIMIT = 1 << 16  # a header is a few hundred bytes; comments may add some
_MAX_DATA = 1 << 31  # bytes of point data a file may declare (a 640x480 XYZRGBA cloud: 4.9 MB)
_KEYS = ("VERSION", "FIELDS", "COLUMNS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"}
_TYPES.update({("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"})
_ALPHA = 255  # PCL's PointXYZRGB(A) default: opaque


@dataclass(frozen=True)
class PCDHeader:
    """A parsed PCD header.

    Attributes:
        version: the ``VERSION`` line ("0.7"; "" when absent, as in 0.5 files).
        fields, sizes, types, counts: per field: name, bytes per value, ``"F"``/``"I"``/``"U"``, values.
        width, height: the cloud's grid (``height = 1``: unorganized).
        viewpoint: ``(tx, ty, tz, qw, qx, qy, qz)`` sensor pose.
        data: ``"ascii"``, ``"binary"`` or ``"binary_compressed"``.
        data_offset: the byte where the data starts.
    """

    version: str
    fields: tuple[str, ...]
    sizes: tuple[int, ...]
    types: tuple[str, ...]
    counts: tuple[int, ...]
    width: int
    height: int
    viewpoint: tuple[float, ...]
    data: str
    data_offset: int

    @property
    def points(self) -> int:
        return self.width * self.height

    @property
    def point_size(self) -> int:
        """Bytes per point (the record size of ``binary``)."""
        return sum(s * c for s, c in zip(self.sizes, self.counts))

    def offset(self, name: str) -> int:
        """The byte offset of field ``name`` in a point record."""
        i = self.fields.index(name)
        return sum(s * c for s, c in zip(self.sizes[:i], self.counts[:i]))

    def colour_field(self) -> str | None:
        """``"rgb"`` or ``"rgba"`` (the first present), else ``None``."""
        return next((f for f in self.fields if f in ("rgb", "rgba")), None)


class PCDCloud(NamedTuple):
    """A cloud as :func:`read_pcd` gives it.

    Attributes:
        points: ``(H,W,3)`` camera-frame points (m), float32 for ``F 4`` coordinates (float64 for ``F 8``),
            NaN where the file has no reading; ``H = 1`` for an unorganized cloud.
        colour: ``(H,W,3)`` uint8 RGB, or ``None`` when the file has no ``rgb``/``rgba`` field.
        valid: ``(H,W)`` bool, the points with three finite coordinates.
        header: the :class:`PCDHeader`.
    """

    points: Tensor
    colour: Tensor | None
    valid: Tensor
    header: PCDHeader


# ---- the header -------------------------------------------------------------------------------------------


def _ints(path, key: str, values: list[str], n: int | None = None) -> tuple[int, ...]:
    try:
        out = tuple(int(v) for v in values)
    except ValueError:
        raise FrameError(path, f"bad PCD header: {key} {' '.join(values)!r:.80} (expected integers)") from None
    if n is not None and len(out) != n:
        raise FrameError(path, f"bad PCD header: {key} has {len(out)} values for {n} FIELDS")
    return out


def _parse_header(head: bytes, path) -> PCDHeader:
    """Parse the header in ``head`` (the file's first bytes, the whole header among them)."""
    fields: tuple[str, ...] = ()
    sizes = types = counts = None
    version, viewpoint = "", (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    grid: dict[str, int] = {}  # WIDTH, HEIGHT, POINTS as given
    pos = 0
    while True:
        end = head.find(b"\n", pos)
        if end < 0:
            what = "no DATA line" if len(head) < _HEADER_LIMIT else f"no DATA line in its first {_HEADER_LIMIT} bytes"
            raise FrameError(path, f"truncated or not a PCD file ({what})")
        line = head[pos:end].decode("latin-1").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        if key not in _KEYS:
            raise FrameError(path, f"bad PCD header: unknown line {line!r:.80}")
        if key == "VERSION":
            version = vals[0] if vals else ""
        elif key in ("FIELDS", "COLUMNS"):
            if not vals:
                raise FrameError(path, "bad PCD header: FIELDS names no field")
            fields = tuple(vals)
        elif key in ("SIZE", "COUNT"):
            if not fields:
                raise FrameError(path, f"bad PCD header: {key} before FIELDS")
            got = _ints(path, key, vals, len(fields))
            if key == "SIZE":
                sizes = got
            else:
                counts = got
        elif key == "TYPE":
            if not fields:
                raise FrameError(path, "bad PCD header: TYPE before FIELDS")
            if len(vals) != len(fields):
                raise FrameError(path, f"bad PCD header: TYPE has {len(vals)} values for {len(fields)} FIELDS")
            types = tuple(vals)
        elif key in ("WIDTH", "HEIGHT", "POINTS"):
            if len(vals) != 1 or not vals[0].isdigit():
                raise FrameError(path, f"bad PCD header: {line!r:.80} (expected one integer >= 0)")
            grid[key] = int(vals[0])
        elif key == "VIEWPOINT":
            try:
                viewpoint = tuple(float(v) for v in vals)
            except ValueError:
                viewpoint = ()
            if len(viewpoint) != 7 or not all(math.isfinite(v) for v in viewpoint):
                raise FrameError(path, f"bad PCD header: {line!r:.80} (expected 7 numbers tx ty tz qw qx qy qz)")
        else:  # DATA ends the header
            data = vals[0] if vals else ""
            if data not in ("ascii", "binary", "binary_compressed"):
                raise FrameError(
                    path, f"unsupported PCD DATA {data!r:.40} (expected ascii, binary or binary_compressed)"
                )
            break
    if not fields:
        raise FrameError(path, "bad PCD header: no FIELDS line")
    sizes = sizes or (4,) * len(fields)
    types = types or ("F",) * len(fields)
    counts = counts or (1,) * len(fields)
    for f, t, s, c in zip(fields, types, sizes, counts):
        if (t, s) not in _TYPES:
            raise FrameError(path, f"unsupported PCD field {f!r}: TYPE {t} SIZE {s}")
        if c < 1:
            raise FrameError(path, f"bad PCD header: field {f!r} has COUNT {c}")
    width, height, points = grid.get("WIDTH"), grid.get("HEIGHT"), grid.get("POINTS")
    if width is None and height is None:  # PCL reads old files so
        width, height = points, 1
    elif height is None:
        height = 1
    elif width is None:
        raise FrameError(path, f"bad PCD header: HEIGHT {height} but no WIDTH")
    if width is None:
        raise FrameError(path, "bad PCD header: no WIDTH, HEIGHT or POINTS")
    if points is not None and points != width * height:
        raise FrameError(path, f"bad PCD header: POINTS {points} is not WIDTH x HEIGHT = {width} x {height}")
    if width * height > MAX_FRAME_PIXELS:
        raise FrameError(path, f"too large: {width}x{height} points, above the {MAX_FRAME_PIXELS} of a frame")
    header = PCDHeader(version, fields, sizes, types, counts, width, height, viewpoint, data, pos)
    if header.points * header.point_size > _MAX_DATA:
        raise FrameError(path, f"too large: {header.points} points of {header.point_size} bytes")
    for name in ("x", "y", "z"):
        if name not in fields:
            raise FrameError(path, f"unsupported PCD fields {' '.join(fields)}: no {name!r} (need x y z)")
        i = fields.index(name)
        if types[i] != "F" or counts[i] != 1:
            raise FrameError(path, f"unsupported PCD field {name!r}: TYPE {types[i]} COUNT {counts[i]} (need F, 1)")
    colour = header.colour_field()
    if colour is not None:
        i = fields.index(colour)
        if sizes[i] != 4 or counts[i] != 1:
            raise FrameError(path, f"unsupported PCD field {colour!r}: SIZE {sizes[i]} COUNT {counts[i]} (need 4, 1)")
    return header


def read_pcd_header(path: str | os.PathLike, *, root=None) -> PCDHeader:
    """The header of a PCD file, reading only its first bytes (:class:`FrameError` for a bad one)."""
    return _read(path, root, header_only=True)[0]


# ---- reading ----------------------------------------------------------------------------------------------


def _dtype(header: PCDHeader, name: str) -> str:
    i = header.fields.index(name)
    return _TYPES[(header.types[i], header.sizes[i])]


def _columns_binary(buf, header: PCDHeader, names: list[str]) -> dict[str, np.ndarray]:
    """The columns ``names`` of ``binary`` data: point records one after another."""
    dt = np.dtype(
        {
            "names": names,
            "formats": [_dtype(header, n) for n in names],
            "offsets": [header.offset(n) for n in names],
            "itemsize": header.point_size,
        }
    )
    rec = np.frombuffer(buf, dtype=dt, count=header.points)
    return {n: rec[n] for n in names}


def _columns_compressed(buf, header: PCDHeader, names: list[str]) -> dict[str, np.ndarray]:
    """The columns ``names`` of decompressed ``binary_compressed`` data: each field's values in one block."""
    out, start = {}, 0
    for f, s, c in zip(header.fields, header.sizes, header.counts):
        if f in names:
            col = np.frombuffer(buf, dtype=_dtype(header, f), count=header.points * c, offset=start)
            out[f] = col[::c] if c > 1 else col
        start += s * c * header.points
    return out


def _columns_ascii(text: str, header: PCDHeader, names: list[str], path) -> dict[str, np.ndarray]:
    """The columns ``names`` of ``ascii`` data: one point per line, its values separated by blanks."""
    elems = sum(header.counts)
    tokens = text.split()
    if len(tokens) != header.points * elems:
        what = "truncated" if len(tokens) < header.points * elems else "extra values"
        raise FrameError(path, f"{what}: {len(tokens)} ASCII values for {header.points} points of {elems}")
    table = np.array(tokens, dtype=str).reshape(header.points, elems) if tokens else np.empty((0, elems), str)
    out = {}
    for n in names:
        i = header.fields.index(n)
        col = table[:, sum(header.counts[:i])]
        t = header.types[i]
        try:
            if n in ("rgb", "rgba") and t == "F":
                # PCL writes a packed rgb float as its uint32 (opaque colours are NaN as floats); a decimal
                # float (what Open3D writes) stands for its float32 bits
                integer = np.char.isdigit(col)
                bits = np.zeros(col.shape, np.uint32)
                bits[integer] = col[integer].astype(np.uint64).astype(np.uint32)
                bits[~integer] = col[~integer].astype(np.float64).astype(np.float32).view(np.uint32)
                out[n] = bits.view(np.float32)
            elif t == "F":
                out[n] = col.astype(np.float64).astype(_dtype(header, n))
            else:
                out[n] = col.astype(np.float64 if header.sizes[i] == 8 else np.int64).astype(_dtype(header, n))
        except (ValueError, OverflowError):
            raise FrameError(path, f"bad ASCII value in field {n!r}") from None
    return out


def _read(path, root, header_only: bool = False):
    """``(header, columns)`` of a PCD file (columns: x, y, z and the colour field, as stored)."""
    try:
        with _open_frame(path, root) as f:
            total = os.fstat(f.fileno()).st_size
            head = f.read(_HEADER_LIMIT)
            header = _parse_header(head, path)
            if header_only:
                return header, None
            f.seek(header.data_offset)
            names = ["x", "y", "z"] + ([header.colour_field()] if header.colour_field() else [])
            have = total - header.data_offset
            if header.data == "ascii":
                return header, _columns_ascii(f.read().decode("latin-1"), header, names, path)
            if header.data == "binary":
                need = header.points * header.point_size
                if have < need:
                    raise FrameError(path, f"truncated: {have} bytes of binary data, expected {need}")
                return header, _columns_binary(f.read(need), header, names)
            if have < 8:
                raise FrameError(path, f"truncated: {have} bytes of binary_compressed data, expected 8 or more")
            csize, usize = struct.unpack("<II", f.read(8))
            need = header.points * header.point_size
            if usize != need:
                raise FrameError(path, f"bad binary_compressed sizes: {usize} bytes uncompressed, {need} expected")
            if csize > have - 8:
                raise FrameError(path, f"truncated: {have - 8} bytes of LZF data, the file says {csize}")
            buf = lzf_decompress(f.read(csize), usize, path)
            return header, _columns_compressed(buf, header, names)
    except OSError as e:
        raise FrameError(path, f"cannot be read ({e.strerror or e})") from None


def _unpack_colour(packed: np.ndarray) -> np.ndarray:
    """``(N,3)`` uint8 RGB of packed ``0xAARRGGBB`` values (stored little-endian: B, G, R, A)."""
    b = np.ascontiguousarray(packed).view(np.uint8).reshape(-1, 4)
    return np.ascontiguousarray(b[:, 2::-1])


def read_pcd(path: str | os.PathLike, *, root=None) -> PCDCloud:
    """Read a PCD file (any version, any of the three encodings) as an organized cloud.

    Args:
        path: the file.
        root: if given, the file must lie inside this folder (a recording's).

    Returns:
        :class:`PCDCloud` ``(points (H,W,3), colour (H,W,3) uint8 | None, valid (H,W), header)``.

    Raises:
        FrameError: naming the file: missing, not a regular file, a wrong or unsupported header
            (no x y z, a field type PCL does not define), truncated data, a corrupt LZF stream.
    """
    header, cols = _read(path, root)
    H, W = header.height, header.width
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], -1).reshape(H, W, 3)
    points = torch.from_numpy(np.ascontiguousarray(xyz))
    valid = torch.isfinite(points).all(-1)
    colour = None
    c = header.colour_field()
    if c is not None:
        colour = torch.from_numpy(_unpack_colour(cols[c]).reshape(H, W, 3))
    return PCDCloud(points, colour, valid, header)


# ---- writing ----------------------------------------------------------------------------------------------


def _as_numpy(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)


def write_pcd(
    path: str | os.PathLike,
    points,
    colour=None,
    *,
    data: Literal["ascii", "binary", "binary_compressed"] = "binary_compressed",
    colour_field: Literal["rgb", "rgba"] = "rgb",
    viewpoint: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
) -> Path:
    """Write a cloud as a PCD v0.7 file, as PCL writes one.

    Args:
        path: the file (replaced if it exists).
        points: ``(H,W,3)`` organized or ``(N,3)`` unorganized (written ``HEIGHT 1``) points (m), float32
            or float64 (tensor or array); NaN points are "no reading".
        colour: ``(H,W,3)`` / ``(N,3)`` uint8 RGB, or ``None``.
        data: the encoding. ``ascii`` writes floats with 17 digits, which read back exactly as floats or
            doubles, and a packed ``rgb`` as its uint32 (as PCL does).
        colour_field: ``"rgb"`` (packed float, TYPE F) or ``"rgba"`` (packed uint32, TYPE U); alpha 255.
        viewpoint: ``(tx, ty, tz, qw, qx, qy, qz)``.

    Returns:
        the path.
    """
    p = _as_numpy(points)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"points: expected (H,W,3) or (N,3), got {p.shape}")
    if p.dtype not in (np.float32, np.float64):
        raise TypeError(f"points: expected float32 or float64, got {p.dtype}")
    if data not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"data: expected 'ascii', 'binary' or 'binary_compressed', got {data!r}")
    if colour_field not in ("rgb", "rgba"):
        raise ValueError(f"colour_field: expected 'rgb' or 'rgba', got {colour_field!r}")
    if len(viewpoint) != 7 or not all(math.isfinite(float(v)) for v in viewpoint):
        raise ValueError(f"viewpoint: expected 7 finite numbers (tx ty tz qw qx qy qz), got {viewpoint!r}")
    H, W, _ = p.shape
    size = p.dtype.itemsize
    cols = [np.ascontiguousarray(p[..., i].reshape(-1)) for i in range(3)]
    fields, sizes, types = ["x", "y", "z"], [size] * 3, ["F"] * 3
    if colour is not None:
        c = _as_numpy(colour)
        if c.dtype != np.uint8 or c.reshape(-1, 3).shape[0] != H * W or c.shape[-1] != 3:
            raise ValueError(f"colour: expected uint8 of the points' shape {p.shape}, got {c.dtype} {c.shape}")
        c = c.reshape(-1, 3).astype(np.uint32)
        packed = (np.uint32(_ALPHA) << 24) | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
        cols.append(packed.view(np.float32) if colour_field == "rgb" else packed)
        fields.append(colour_field)
        sizes.append(4)
        types.append("F" if colour_field == "rgb" else "U")
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join('1' for _ in fields)}\nWIDTH {W}\nHEIGHT {H}\n"
        f"VIEWPOINT {' '.join(repr(float(v)) for v in viewpoint)}\nPOINTS {H * W}\nDATA {data}\n"
    ).encode("ascii")
    if data == "ascii":
        body = _ascii_body(cols, fields)
    elif data == "binary":
        dt = np.dtype({"names": fields, "formats": [c.dtype.newbyteorder("<") for c in cols]})
        rec = np.empty(H * W, dt)
        for f, c in zip(fields, cols):
            rec[f] = c
        body = rec.tobytes()
    else:
        raw = b"".join(c.astype(c.dtype.newbyteorder("<"), copy=False).tobytes() for c in cols)
        comp = lzf_compress(raw)
        body = struct.pack("<II", len(comp), len(raw)) + comp
    path = Path(path)
    path.write_bytes(head + body)
    return path


def _ascii_body(cols: list[np.ndarray], fields: list[str]) -> bytes:
    # 17 digits name the exact double of each value (a float32 included), so a reader that parses floats
    # (PCL) or doubles (Open3D) gets the stored value itself
    fmt = "%.17g"
    text = []
    for f, c in zip(fields, cols):
        if f in ("rgb", "rgba"):
            text.append(c.view(np.uint32).astype(str))
        else:  # NaN prints as "nan", which PCL and Open3D read
            text.append(np.char.mod(fmt, c.astype(np.float64)))
    lines = text[0]
    for t in text[1:]:
        lines = np.char.add(np.char.add(lines, " "), t)
    return ("\n".join(lines.tolist()) + "\n").encode("ascii") if lines.size else b""
