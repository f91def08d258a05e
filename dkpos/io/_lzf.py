"""LZF (Marc Lehmann's liblzf format, which PCL and Open3D use for ``binary_compressed`` PCD data), in NumPy
and plain Python: no compiled helper.

A stream is a sequence of tokens: a control byte ``c < 32`` is a literal run
of the next ``c + 1`` bytes; otherwise ``c >> 5`` is the length - 2 of a
back-reference (7: a length byte follows) and ``(c & 31) << 8 | next byte``
its distance - 1 into the output produced so far, copied byte by byte (a
distance shorter than the length repeats a pattern).
"""

from __future__ import annotations

import numpy as np

from dkpos.io.errors import FrameError

__all__ = ["lzf_decompress", "lzf_compress"]


def lzf_decompress(src: bytes, size: int, path="<data>") -> bytearray:
    """Decompress an LZF stream into exactly ``size`` bytes.

    The stream is a sequence of tokens: a control byte ``c < 32`` copies the
    next ``c + 1`` bytes; otherwise ``c >> 5`` is the length - 2 (7: one more
    length byte follows) and the 13 bits ``(c & 31) << 8 | next byte`` are the
    distance - 1 back into the output, copied byte by byte (so a distance
    shorter than the length repeats a pattern). One Python step per token,
    each a bytearray slice copy.

    Raises:
        FrameError: naming ``path``: a back-reference before the start, a truncated stream, or an
            output of another size than ``size``.
    """
    out = bytearray()
    ip = op = 0
    n = len(src)
    mv = memoryview(src)
    try:
        while ip < n:
            ctrl = src[ip]
            if ctrl < 32:
                end = ip + ctrl + 2
                out += mv[ip + 1 : end]
                op += ctrl + 1
                ip = end
            else:
                ln = ctrl >> 5
                if ln == 7:
                    ln = 9 + src[ip + 1]
                    ip += 1
                else:
                    ln += 2
                s = op - ((ctrl & 31) << 8) - src[ip + 1] - 1
                ip += 2
                if s < 0:
                    raise FrameError(path, f"corrupt LZF data: a back-reference before the start at byte {ip}")
                if op - s >= ln:
                    out += out[s : s + ln]
                else:  # the copy overlaps what it writes: the pattern out[s:op] repeats
                    d = op - s
                    out += (out[s:op] * (ln // d + 1))[:ln]
                op += ln
                if op > size:
                    break
    except IndexError:
        raise FrameError(path, "corrupt LZF data: the stream ends inside a token") from None
    if len(out) != size or op != size:
        raise FrameError(path, f"corrupt LZF data: {len(out)} bytes decompressed, the header says {size}")
    return out


def _literal_tokens(seg: np.ndarray) -> bytes:
    """``seg`` (uint8) as LZF literal runs of up to 32 bytes, each behind its control byte."""
    full, rem = divmod(seg.size, 32)
    block = np.empty((full, 33), np.uint8)
    block[:, 0] = 31
    block[:, 1:] = seg[: full * 32].reshape(full, 32)
    tail = bytes([rem - 1]) + seg[full * 32 :].tobytes() if rem else b""
    return block.tobytes() + tail


def lzf_compress(data: bytes, distance: int = 4) -> bytes:
    """An LZF stream of ``data`` that any LZF decoder (liblzf, PCL, Open3D) decompresses.

    A simple encoder: runs where each byte repeats the one ``distance`` bytes
    before it (NaN points and constant fields repeat their 4-byte value) become
    back-references, everything else literal runs. It compresses the repeats of
    a Kinect cloud, not general data (the output may be 1/32 larger than the input).
    """
    a = np.frombuffer(bytes(data), np.uint8)
    if not 1 <= distance <= 8192:
        raise ValueError(f"distance: expected 1..8192, got {distance}")
    same = np.zeros(a.size + 2, np.int8)
    same[1 + distance : -1] = a[distance:] == a[:-distance]
    edges = np.diff(same)
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    long = ends - starts >= 3  # a back-reference spans 3..264 bytes
    parts, pos = [], 0
    off = distance - 1
    ref2 = bytes([off & 0xFF])
    for s, e in zip(starts[long].tolist(), ends[long].tolist()):
        if s > pos:
            parts.append(_literal_tokens(a[pos:s]))
        left = e - s
        while left >= 3:
            ln = min(left, 264)
            if left - ln in (1, 2):  # keep the last piece at least 3 bytes long
                ln -= 3
            code = ln - 2
            if code < 7:
                parts.append(bytes([(code << 5) | (off >> 8)]) + ref2)
            else:
                parts.append(bytes([(7 << 5) | (off >> 8), code - 7]) + ref2)
            left -= ln
        pos = e - left
    if pos < a.size:
        parts.append(_literal_tokens(a[pos:]))
    return b"".join(parts)
