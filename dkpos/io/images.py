"""Image files of a recording, as NumPy arrays: binary netpbm (PPM/PGM), PNG, and float32 ``.npy`` depth.

The netpbm codec is written here (exact and small); PNG goes through Pillow,
which ships with matplotlib, so reading recordings needs no OpenCV. Every
reader raises :class:`~dkpos.io.errors.FrameError` naming the file for
anything it cannot decode exactly: a truncated or over-long file, a bad
header, an unexpected bit depth or channel count.

Arrays are ``(H,W,3)`` uint8 for colour and ``(H,W)`` uint16 for depth
(float32 metres for ``.npy`` depth), the layout the files hold; the recording
readers turn them into ``(3,H,W)`` / ``(1,H,W)`` tensors.

Files are untrusted: only regular files are opened (a FIFO or device is a
:class:`FrameError`, never waited on; see :mod:`dkpos.io._files`), and the
image size is read from the header before any pixel is: a file of another
size than the ``size`` asked for, or of more than :data:`MAX_FRAME_PIXELS`
pixels (a decompression bomb), is refused without being decoded.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np

from dkpos.io._files import NotRegularFile, open_regular
from dkpos.io.errors import FrameError

__all__ = [
    "read_netpbm",
    "read_netpbm_header",
    "write_netpbm",
    "read_ppm_rgb",
    "read_pgm_raw_depth",
    "read_png_rgb",
    "read_png_u16",
    "write_png_rgb",
    "write_png_u16",
    "RAW_DEPTH_MAX",
    "MAX_FRAME_PIXELS",
    "read_png_size",
    "read_npy_depth",
    "write_npy_depth",
]

#: Largest valid Kinect v1 raw reading (11 bits; 2047 itself means "no reading").
RAW_DEPTH_MAX = 2047

#: Largest frame read, in pixels (55 Kinect v1 frames of 640x480): a header claiming more is refused
#: before decoding. Pillow's own decompression-bomb limit (89 Mpx) is far above any depth camera's frame.
MAX_FRAME_PIXELS = 1 << 24

_WHITESPACE = b" \t\n\r\v\f"
_HEADER_BYTES = 4096  # a netpbm header is ~15 bytes; comments may add some
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

Size = tuple[int, int] | None  # (H, W)


def _open_frame(path: str | os.PathLike, root):
    """``open_regular`` with every failure but a traversal (``OutsideRecording``) as a :class:`FrameError`."""
    try:
        return open_regular(path, root)
    except FileNotFoundError:
        raise FrameError(path, "file is missing") from None
    except NotRegularFile as e:
        raise FrameError(path, e.strerror) from None
    except OSError as e:
        raise FrameError(path, f"cannot be read ({e.strerror or e})") from None


def _check_size(path, width: int, height: int, size: Size) -> None:
    """Refuse a ``width x height`` header before decoding: not ``size`` (H, W), or a decompression bomb."""
    if size is not None and (height, width) != tuple(size):
        raise FrameError(path, f"wrong size: {width}x{height}, expected {size[1]}x{size[0]}")
    if width * height > MAX_FRAME_PIXELS:
        raise FrameError(
            path, f"too large: {width}x{height} = {width * height} pixels, above the {MAX_FRAME_PIXELS} of a frame"
        )


def _parse_header(data: bytes, path) -> tuple[bytes, int, int, int, int]:
    """Parse a binary netpbm header: (magic, width, height, maxval, offset of the pixel data)."""
    if len(data) < 2 or data[:1] != b"P":
        raise FrameError(path, "not a netpbm file (no 'P5'/'P6' magic number)")
    magic = data[:2]
    if magic not in (b"P5", b"P6"):
        raise FrameError(path, f"unsupported netpbm type {magic.decode('latin-1')!r} (expected binary P5 or P6)")
    pos = 2
    fields: list[int] = []
    n = len(data)
    while len(fields) < 3:
        # whitespace and '#' comments (to the end of the line) may separate the header fields
        while pos < n and (data[pos] in _WHITESPACE or data[pos] == ord("#")):
            if data[pos] == ord("#"):
                end = data.find(b"\n", pos)
                pos = n if end < 0 else end + 1
            else:
                pos += 1
        start = pos
        while pos < n and 48 <= data[pos] <= 57:
            pos += 1
        if pos == start:
            what = ("width", "height", "maxval")[len(fields)]
            raise FrameError(path, f"truncated or malformed header (no {what})")
        if pos - start > 9:
            raise FrameError(path, "malformed header (number too long)")
        fields.append(int(data[start:pos]))
    if pos >= n or data[pos] not in _WHITESPACE:
        raise FrameError(path, "truncated or malformed header (no whitespace after maxval)")
    width, height, maxval = fields
    if width <= 0 or height <= 0:
        raise FrameError(path, f"bad image size {width}x{height}")
    if not 0 < maxval <= 65535:
        raise FrameError(path, f"bad maxval {maxval} (expected 1..65535)")
    return magic, width, height, maxval, pos + 1


def read_netpbm_header(path: str | os.PathLike, *, root=None) -> tuple[str, int, int, int]:
    """``(magic, width, height, maxval)`` of a binary netpbm file, reading only its first bytes."""
    try:
        with _open_frame(path, root) as f:
            head = f.read(_HEADER_BYTES)
    except OSError as e:
        raise FrameError(path, f"cannot be read ({e.strerror or e})") from None
    magic, w, h, maxval, _ = _parse_header(head, path)
    return magic.decode("ascii"), w, h, maxval


def _read_netpbm_file(
    path, size: Size, root, check: Callable[[bytes, int], None] | None = None
) -> tuple[bytes, tuple[bytes, int, int, int, int]]:
    """The bytes and parsed header of a binary netpbm file.

    The header is read first: ``check(magic, maxval)``, the size (``size``,
    :data:`MAX_FRAME_PIXELS`) and the file length are checked against it
    before the pixel data is read, so a header claiming a huge image costs
    nothing.
    """
    try:
        with _open_frame(path, root) as f:
            total = os.fstat(f.fileno()).st_size
            head = f.read(_HEADER_BYTES)
            header = _parse_header(head, path)
            magic, width, height, maxval, offset = header
            if check is not None:
                check(magic, maxval)
            _check_size(path, width, height, size)
            need = width * height * (3 if magic == b"P6" else 1) * (1 if maxval < 256 else 2)
            have = total - offset
            if have < need:
                raise FrameError(path, f"truncated: {have} bytes of pixel data, expected {need} for {width}x{height}")
            if have > need:
                raise FrameError(path, f"{have - need} unexpected bytes after the {width}x{height} pixel data")
            data = head + f.read(max(0, offset + need - len(head)) + 1)  # one byte more: a file that grew
    except OSError as e:
        raise FrameError(path, f"cannot be read ({e.strerror or e})") from None
    return data, header


def read_netpbm(
    path: str | os.PathLike, byteorder: Literal["big", "little"] = "big", *, size: Size = None, root=None
) -> np.ndarray:
    """Read a binary PGM (P5) or PPM (P6) file.

    Args:
        path: the file.
        byteorder: byte order of 16-bit samples (maxval > 255). The netpbm
            standard says ``"big"``; libfreenect's ``record`` writes the
            host's order (``"little"`` on x86 and ARM).
        size: the expected ``(H, W)``; another size in the header is refused
            before the pixels are read. ``None``: any size up to
            :data:`MAX_FRAME_PIXELS`.
        root: if given, the file must resolve (symlinks followed) inside this
            folder, else :class:`~dkpos.io._files.OutsideRecording`.

    Returns:
        ``(H,W)`` (P5) or ``(H,W,3)`` (P6) array, uint8 when maxval < 256,
        else uint16 in native byte order.

    Raises:
        FrameError: missing, not a regular file, unreadable, malformed,
            truncated, or with bytes after the pixel data, samples above
            maxval, the wrong size or too large.
    """
    if byteorder not in ("big", "little"):
        raise ValueError(f"byteorder: expected 'big' or 'little', got {byteorder!r}")
    data, _ = _read_netpbm_file(path, size, root)
    return _decode_netpbm(data, path, byteorder)


def _decode_netpbm(data: bytes, path, byteorder: str) -> np.ndarray:
    magic, width, height, maxval, offset = _parse_header(data, path)
    channels = 3 if magic == b"P6" else 1
    itemsize = 1 if maxval < 256 else 2
    need = width * height * channels * itemsize
    have = len(data) - offset
    if have < need:
        raise FrameError(path, f"truncated: {have} bytes of pixel data, expected {need} for {width}x{height}")
    if have > need:
        raise FrameError(path, f"{have - need} unexpected bytes after the {width}x{height} pixel data")
    dtype = np.dtype(np.uint8) if itemsize == 1 else np.dtype(">u2" if byteorder == "big" else "<u2")
    arr = np.frombuffer(data, dtype=dtype, count=width * height * channels, offset=offset)
    arr = arr.astype(np.uint8 if itemsize == 1 else np.uint16)  # a writeable native-order copy
    if maxval not in (255, 65535) and int(arr.max(initial=0)) > maxval:
        raise FrameError(path, f"sample values above the header's maxval {maxval}")
    shape = (height, width, 3) if channels == 3 else (height, width)
    return arr.reshape(shape)


def write_netpbm(
    path: str | os.PathLike, image: np.ndarray, maxval: int | None = None, byteorder: Literal["big", "little"] = "big"
) -> None:
    """Write ``(H,W)`` as binary PGM or ``(H,W,3)`` as binary PPM.

    Args:
        image: uint8 or uint16 array.
        maxval: header maxval (default 255 for uint8, 65535 for uint16).
        byteorder: byte order of 16-bit samples (see :func:`read_netpbm`).
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"image: expected (H,W) or (H,W,3), got {image.shape}")
    if image.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"image: expected uint8 or uint16, got {image.dtype}")
    if byteorder not in ("big", "little"):
        raise ValueError(f"byteorder: expected 'big' or 'little', got {byteorder!r}")
    if maxval is None:
        maxval = 255 if image.dtype == np.uint8 else 65535
    if (image.dtype == np.uint8) != (maxval < 256):
        raise ValueError(f"maxval: {maxval} does not fit {image.dtype} samples")
    magic = "P6" if image.ndim == 3 else "P5"
    h, w = image.shape[:2]
    if image.dtype == np.uint16:
        image = image.astype(">u2" if byteorder == "big" else "<u2", copy=False)
    with open(path, "wb") as f:
        f.write(f"{magic} {w} {h} {maxval}\n".encode("ascii"))
        f.write(np.ascontiguousarray(image).tobytes())


def read_ppm_rgb(path: str | os.PathLike, *, size: Size = None, root=None) -> np.ndarray:
    """An 8-bit binary PPM as ``(H,W,3)`` uint8 (libfreenect's ``r-*.ppm``).

    ``size`` and ``root`` as :func:`read_netpbm`.
    """

    def check(magic: bytes, maxval: int) -> None:
        if magic != b"P6":
            raise FrameError(path, "expected a colour PPM (P6), got a grey PGM (P5)")
        if maxval >= 256:
            raise FrameError(path, "wrong bit depth: 16-bit PPM, expected 8-bit RGB (maxval 255)")

    data, _ = _read_netpbm_file(path, size, root, check)
    return _decode_netpbm(data, path, "big")


def read_pgm_raw_depth(
    path: str | os.PathLike, byteorder: Literal["auto", "big", "little"] = "auto", *, size: Size = None, root=None
) -> tuple[np.ndarray, str]:
    """A 16-bit binary PGM of raw Kinect depth (libfreenect's ``d-*.pgm``).

    libfreenect's ``record`` writes the raw 11-bit readings in the host's byte
    order behind a ``P5 640 480 65535`` header, so the files are little-endian
    on x86 although netpbm says big-endian. With ``byteorder="auto"`` the order
    is the one under which every sample fits 11 bits (little when both do,
    which needs every byte below 8: a frame of readings 0..7 only).

    ``size`` and ``root`` as :func:`read_netpbm`.

    Returns:
        ``(H,W)`` uint16 raw readings (0..2047) and the byte order used.

    Raises:
        FrameError: as :func:`read_netpbm`; an 8-bit PGM; a PPM; samples above
            2047 (not 11-bit raw depth: for instance depth in millimetres).
    """
    if byteorder not in ("auto", "big", "little"):
        raise ValueError(f"byteorder: expected 'auto', 'big' or 'little', got {byteorder!r}")

    def check(magic: bytes, maxval: int) -> None:
        if magic != b"P5":
            raise FrameError(path, "expected a grey PGM (P5) of raw depth, got a colour PPM (P6)")
        if maxval < 256:
            raise FrameError(path, f"wrong bit depth: 8-bit PGM (maxval {maxval}), expected 16-bit raw depth")

    data, _ = _read_netpbm_file(path, size, root, check)
    orders = ("little", "big") if byteorder == "auto" else (byteorder,)
    arr = None
    for order in orders:
        arr = _decode_netpbm(data, path, order)
        if int(arr.max(initial=0)) <= RAW_DEPTH_MAX:
            return arr, order
    hint = "in either byte order " if byteorder == "auto" else f"({byteorder}-endian) "
    raise FrameError(
        path, f"wrong bit depth: samples up to {int(arr.max())} {hint}exceed 11-bit raw depth (max {RAW_DEPTH_MAX})"
    )


def _png_ihdr(head: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG's IHDR chunk (always first, at byte 8), or ``None`` if ``head`` has none."""
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", head[16:24])


def read_png_size(path: str | os.PathLike, *, root=None) -> tuple[int, int] | None:
    """``(H, W)`` of a PNG from its header alone (no pixel decoded), or ``None`` if it is not a readable PNG."""
    try:
        with _open_frame(path, root) as f:
            wh = _png_ihdr(f.read(24))
    except (FrameError, OSError):
        return None
    return None if wh is None else (wh[1], wh[0])


def _read_png(path, size: Size, root, accept: Callable[[str], None], convert: Callable) -> np.ndarray:
    """Decode a PNG: its size (from the IHDR, before Pillow sees it) and mode (``accept``) are checked
    before the pixels are decoded; ``convert(image)`` gives the array."""
    from PIL import Image, UnidentifiedImageError

    try:
        with _open_frame(path, root) as f:
            wh = _png_ihdr(f.read(24))
            if wh is not None:
                _check_size(path, *wh, size)
            f.seek(0)
            try:
                img = Image.open(f)
            except UnidentifiedImageError:
                raise FrameError(path, "not an image file Pillow can identify") from None
            except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
                raise FrameError(path, f"too large ({e})") from None
            except (OSError, SyntaxError, ValueError) as e:  # corrupt header
                raise FrameError(path, f"unreadable image ({e})") from None
            with img:
                if img.format != "PNG":
                    raise FrameError(path, f"expected a PNG file, got {img.format}")
                _check_size(path, *img.size, size)
                accept(img.mode)
                try:
                    img.load()
                except (OSError, SyntaxError, ValueError) as e:  # truncated / corrupt data
                    raise FrameError(path, f"unreadable image ({e})") from None
                return convert(img)
    except OSError as e:
        raise FrameError(path, f"cannot be read ({e.strerror or e})") from None


def read_png_rgb(path: str | os.PathLike, *, size: Size = None, root=None) -> np.ndarray:
    """An 8-bit RGB PNG as ``(H,W,3)`` uint8.

    Args:
        size, root: as :func:`read_netpbm` (the expected ``(H, W)``, checked
            from the header before decoding; the folder the file must lie in).

    Raises:
        FrameError: missing/unreadable/truncated file, not a regular file, not
            8-bit RGB (grey, palette, alpha and 16-bit PNGs are rejected, not
            converted), the wrong size or too large.
    """

    def accept(mode: str) -> None:
        if mode != "RGB":
            raise FrameError(path, f"wrong image type: PNG mode {mode!r}, expected 8-bit RGB")

    return _read_png(path, size, root, accept, np.array)  # np.array: a writeable copy


def read_png_u16(path: str | os.PathLike, *, size: Size = None, root=None) -> np.ndarray:
    """A 16-bit grey PNG as ``(H,W)`` uint16; ``size``, ``root`` as :func:`read_png_rgb`.

    Raises:
        FrameError: missing/unreadable/truncated file, not a regular file, not
            a 16-bit grey PNG (an 8-bit PNG is "wrong bit depth"), the wrong
            size or too large.
    """

    def accept(mode: str) -> None:
        if mode in ("I;16", "I;16B", "I;16L", "I"):
            return
        if mode in ("L", "P", "1", "LA"):
            raise FrameError(path, f"wrong bit depth: 8-bit PNG (mode {mode!r}), expected 16-bit grey")
        raise FrameError(path, f"wrong image type: PNG mode {mode!r}, expected 16-bit grey")

    def convert(img) -> np.ndarray:
        if img.mode != "I":
            return np.array(img, dtype=np.uint16)
        arr = np.asarray(img)  # older Pillow opens 16-bit grey PNGs as 32-bit ints
        if arr.size and (int(arr.min()) < 0 or int(arr.max()) > 65535):
            raise FrameError(path, "wrong bit depth: values outside 16 bits")
        return arr.astype(np.uint16)

    return _read_png(path, size, root, accept, convert)


def write_png_rgb(
    path: str | os.PathLike, image: np.ndarray, compress_level: int = 1, strategy: int = zlib.Z_HUFFMAN_ONLY
) -> None:
    """Write ``(H,W,3)`` uint8 as an 8-bit RGB PNG (``compress_level`` 0-9 and ``strategy``: zlib's).

    Huffman-only coding is the default: on camera images, whose sensor noise
    defeats LZ77 matching, it gives files about 20% smaller than zlib's default
    strategy at level 1, a third faster to write and no slower to read.
    """
    from PIL import Image

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image: expected (H,W,3), got {image.shape}")
    if image.dtype != np.uint8:
        raise TypeError(f"image: expected uint8, got {image.dtype}")
    Image.fromarray(np.ascontiguousarray(image)).save(
        Path(path), format="PNG", compress_level=compress_level, compress_type=strategy
    )


def write_png_u16(path: str | os.PathLike, image: np.ndarray, compress_level: int = 1) -> None:
    """Write ``(H,W)`` uint16 as a 16-bit grey PNG (``compress_level`` 0-9, zlib)."""
    from PIL import Image

    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"image: expected (H,W), got {image.shape}")
    if image.dtype != np.uint16:
        raise TypeError(f"image: expected uint16, got {image.dtype}")
    Image.fromarray(np.ascontiguousarray(image)).save(Path(path), format="PNG", compress_level=compress_level)


def read_npy_depth(path: str | os.PathLike, *, size: Size = None, root=None) -> np.ndarray:
    """A metric depth frame stored as a ``.npy`` file: ``(H,W)`` float32 metres, NaN = no reading.

    The header is read first: the dtype must be little-endian float32, the
    array 2-D in C order, its size ``size`` (and within :data:`MAX_FRAME_PIXELS`),
    and the file exactly as long as the data it declares, before any data is read.

    Raises:
        FrameError: missing/unreadable file, not a regular file, not a ``.npy`` of float32 ``(H,W)``,
            truncated or over-long, the wrong size or too large.
    """
    try:
        with _open_frame(path, root) as f:
            total = os.fstat(f.fileno()).st_size
            try:
                version = np.lib.format.read_magic(f)
                read_header = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
                if version not in read_header:
                    raise ValueError(f"unsupported .npy version {version}")
                shape, fortran, dtype = read_header[version](f)
            except ValueError as e:
                raise FrameError(path, f"not a .npy depth frame ({e})") from None
            if dtype != np.dtype("<f4") or fortran or len(shape) != 2:
                raise FrameError(path, f"expected a (H,W) float32 .npy depth frame, got {dtype} {shape}")
            height, width = shape
            _check_size(path, width, height, size)
            need, have = width * height * 4, total - f.tell()
            if have != need:
                raise FrameError(path, f"{'truncated' if have < need else 'over-long'}: {have} bytes, expected {need}")
            data = f.read(need)
    except OSError as e:
        raise FrameError(path, f"cannot be read ({e.strerror or e})") from None
    return np.frombuffer(data, dtype="<f4").reshape(height, width).copy()


def write_npy_depth(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write ``(H,W)`` float32 metres as a ``.npy`` depth frame (exact: no quantisation)."""
    image = np.asarray(image)
    if image.ndim != 2:
        raise ValueError(f"image: expected (H,W), got {image.shape}")
    if image.dtype != np.float32:
        raise TypeError(f"image: expected float32, got {image.dtype}")
    np.save(Path(path), np.ascontiguousarray(image, dtype="<f4"), allow_pickle=False)
