"""Probes of the recording readers (``dkpos.io``) and of the data container ``RGBDSequence``.

Probe section 2 (recordings) row by row, the section 3 rows about ``RGBDSequence``, and the other
members of each fault class: entries leaving the folder, files that are not regular files, sizes
claimed by a header or a manifest, manifest fields, timestamps, container fields.

Every probe builds its own small recording (8x6 px, a few frames, written with dkpos's writers) in a
temporary folder. A probe that could block (a FIFO) runs its read on a watchdog thread, so a reader
that waits on it fails the probe instead of hanging the suite.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import struct
import tempfile
import threading
import time
import tracemalloc
import warnings
import zlib
from pathlib import Path

import numpy as np
import torch

from tests.reliability._probe import register

A = "recordings"
H, W = 6, 8


# ---- helpers ------------------------------------------------------------------------------------------------


def _seq(T: int = 4, timestamps=None, seed: int = 0, gt: bool = False):
    from dkpos.geometry.camera import KinectV1
    from dkpos.types import RGBDSequence

    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (1, T, 3, H, W), generator=g, dtype=torch.uint8)
    raw = torch.randint(400, 1000, (1, T, 1, H, W), generator=g)
    raw[0, torch.arange(T), 0, 0, 0] = torch.arange(T) + 500  # frame t is recognisable by raw[0, 0] = 500 + t
    ts = None if timestamps is None else torch.tensor([timestamps], dtype=torch.float64)
    truth = {}
    if gt:
        truth = {"q": torch.randn(1, T, 5, generator=g), "target_class": torch.tensor([1])}
    return RGBDSequence(rgb, raw, KinectV1(width=W, height=H), 30.0, ts, truth)


def _write(root: Path, fmt: str = "native", T: int = 4, name: str = "rec", **kw) -> Path:
    from dkpos.io import write_recording

    return write_recording(_seq(T, kw.pop("timestamps", None), gt=kw.pop("gt", False)), root / name, fmt, **kw)


def _read(path, **kw):
    """``(sequence, [RecordingWarning messages])``."""
    from dkpos.io import RecordingWarning, read_recording

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        seq = read_recording(path, **kw)
    return seq, [str(w.message) for w in caught if issubclass(w.category, RecordingWarning)]


def _manifest(path: Path, edit) -> None:
    m = json.loads((path / "sequence.json").read_text())
    edit(m)
    (path / "sequence.json").write_text(json.dumps(m))


def _kept(seq) -> list[int]:
    return seq.meta["frame_indices"].tolist()


def _frame_ids(seq) -> list[int]:
    """The recording frame each kept frame holds (see ``_seq``)."""
    return (seq.raw_depth[0, :, 0, 0, 0] - 500).tolist()


def _skipped_ok(kept: list[int], *reason: str):
    """An ``ok`` check: the frames ``kept`` survive, in place, and every other one is reported with ``reason``."""

    def ok(out) -> bool:
        seq, warned = out
        skipped = seq.meta["skipped_frames"]
        return (
            _kept(seq) == kept
            and _frame_ids(seq) == kept
            and len(skipped) == 4 - len(kept)
            and all(any(r in s["reason"] for r in reason) for s in skipped)
            and bool(warned)
        )

    return ok


def _no_hang(fn, fifos=(), timeout: float = 4.0):
    """Run ``fn`` on a watchdog thread; a reader still blocked after ``timeout`` s fails the probe."""
    box: dict = {}

    def run():
        try:
            box["result"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed back to the probe's thread
            box["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        for _ in range(8):  # let a reader blocked in open() on the FIFO go (it then reads EOF)
            for f in fifos:
                try:
                    os.close(os.open(f, os.O_WRONLY | os.O_NONBLOCK))
                except OSError:
                    pass
            t.join(0.25)
        raise TimeoutError(f"the reader was still blocked after {timeout} s")
    if "error" in box:
        raise box["error"]
    return box["result"]


def _png(width: int, height: int, bit_depth: int = 8, colour: int = 2) -> bytes:
    """A PNG whose header claims ``width x height`` with almost no pixel data (a decompression-bomb shape)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(64))) + chunk(b"IEND", b"")


def _outside_png(root: Path) -> Path:
    """A valid 8x6 frame outside the recording folder (what a traversal would read)."""
    other = _write(root, "native", T=4, name="outside")
    return other / "rgb" / "000001.png"


# ---- section 2: corrupt frames are skipped, reported, and keep their frame numbers --------------------------


@register(A, "truncated rgb/000002.png", ok=_skipped_ok([0, 1, 3], "truncated", "unreadable"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        data = (r / "rgb/000002.png").read_bytes()
        (r / "rgb/000002.png").write_bytes(data[: len(data) // 2])
        return _read(r)


@register(A, "zero-byte depth/000002.png", ok=_skipped_ok([0, 1, 3], "not an image file"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "depth/000002.png").write_bytes(b"")
        return _read(r)


@register(A, "half-size rgb and depth frame 1", ok=_skipped_ok([0, 2, 3], "wrong size"))
def _():
    from dkpos.io.images import write_png_rgb, write_png_u16

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        write_png_rgb(r / "rgb/000001.png", np.zeros((3, 4, 3), np.uint8))
        write_png_u16(r / "depth/000001.png", np.zeros((3, 4), np.uint16))
        return _read(r)


@register(A, "half-size depth only", ok=_skipped_ok([0, 2, 3], "wrong size"))
def _():
    from dkpos.io.images import write_png_u16

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        write_png_u16(r / "depth/000001.png", np.zeros((3, 4), np.uint16))
        return _read(r)


@register(A, "missing depth/000002.png", ok=_skipped_ok([0, 1, 3], "file is missing"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "depth/000002.png").unlink()
        return _read(r)


def _gap_ok(out) -> bool:
    seq, _ = out
    return (
        _kept(seq) == [0, 2, 3]
        and seq.meta["follows_previous"].tolist() == [False, False, True]
        and seq.frame_indices().tolist() == [[0, 2, 3]]
        and seq.follows_previous().tolist() == [[False, False, True]]
        and seq.timestamps[0].tolist() == [0.0, 2 / 30, 3 / 30]
    )


@register(A, "a skipped frame leaves a gap the sequence reports", ok=_gap_ok)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "depth/000001.png").unlink()
        return _read(r)


@register(
    A,
    "a chunk read keeps the recording's frame numbers",
    ok=lambda s: s.meta["frame_indices"].tolist() == [2, 3] and s.meta["follows_previous"].tolist() == [False, True],
)
def _():
    from dkpos.io import open_recording

    with tempfile.TemporaryDirectory() as d:
        return open_recording(_write(Path(d))).read(2, 4)


@register(
    A,
    "streamed windows report their gaps",
    ok=lambda w: (
        [x.meta["frame_indices"].tolist() for x in w] == [[0, 2], [3]]
        and [x.meta["follows_previous"].tolist() for x in w] == [[False, False], [False]]
    ),
)
def _():
    from dkpos.io import open_recording

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000001.png").unlink()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return list(open_recording(r).chunks(2))


@register(A, "depth all 0", ok=lambda o: bool((o[0].raw_depth == 0).all()) and o[0].num_frames == 4)
def _():
    from dkpos.io.images import write_png_u16

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        for t in range(4):
            write_png_u16(r / f"depth/{t:06d}.png", np.zeros((H, W), np.uint16))
        return _read(r)


@register(A, "depth all 2047", ok=lambda o: bool((o[0].raw_depth == 2047).all()) and o[0].num_frames == 4)
def _():
    from dkpos.io.images import write_png_u16

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        for t in range(4):
            write_png_u16(r / f"depth/{t:06d}.png", np.full((H, W), 2047, np.uint16))
        return _read(r)


@register(A, "12-bit depth frame (4095)", ok=_skipped_ok([0, 1, 3], "wrong bit depth"))
def _():
    from dkpos.io.images import write_png_u16

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        write_png_u16(r / "depth/000002.png", np.full((H, W), 4095, np.uint16))
        return _read(r)


@register(A, "grayscale (L) rgb frame", ok=_skipped_ok([0, 1, 3], "mode 'L'"))
def _():
    from PIL import Image

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        Image.new("L", (W, H)).save(r / "rgb/000002.png")
        return _read(r)


@register(A, "RGBA rgb frame", ok=_skipped_ok([0, 1, 3], "mode 'RGBA'"))
def _():
    from PIL import Image

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        Image.new("RGBA", (W, H)).save(r / "rgb/000002.png")
        return _read(r)


@register(A, "every rgb frame junk", names="no readable frame")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        for t in range(4):
            (r / f"rgb/{t:06d}.png").write_bytes(b"junk")
        return _read(r)


@register(A, "folder named 'r09 my rec ü 東京 ✓'", ok=lambda o: o[0].num_frames == 4 and not o[1])
def _():
    with tempfile.TemporaryDirectory() as d:
        return _read(_write(Path(d), name="r09 my rec ü 東京 ✓"))


@register(A, "frame file a self-symlink loop", ok=_skipped_ok([0, 1, 3], "symbolic links"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000002.png").unlink()
        os.symlink("000002.png", r / "rgb/000002.png")
        return _read(r)


@register(A, "rgb/loop -> .", ok=lambda o: o[0].num_frames == 4 and any("not in the manifest" in w for w in o[1]))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        os.symlink(".", r / "rgb/loop")
        return _read(r)


@register(A, "a symlink to a frame inside the folder", ok=lambda o: _frame_ids(o[0]) == [0, 0, 2, 3])
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000001.png").unlink()
        (r / "depth/000001.png").unlink()
        os.symlink("000000.png", r / "rgb/000001.png")
        os.symlink("../depth/000000.png", r / "depth/000001.png")
        return _read(r)


@register(A, "recording folder itself a symlink", ok=lambda o: o[0].num_frames == 4 and not o[1])
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        os.symlink(r, Path(d) / "link")
        return _read(Path(d) / "link")


# ---- decompression bombs and sizes read from the header -----------------------------------------------------


@register(A, "20000x20000 PNG frame (decompression bomb)", ok=_skipped_ok([0, 1, 3], "wrong size", "too large"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000002.png").write_bytes(_png(20000, 20000, 1, 0))
        return _read(r)


@register(
    A,
    "PNG between Pillow's warning and error limits, warnings as errors",
    ok=_skipped_ok([0, 1, 3], "wrong size", "too large"),
)
def _():
    from PIL import Image

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000002.png").write_bytes(_png(10000, 10000))  # 1e8 px: DecompressionBombWarning
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            return _read(r)


@register(A, "16-bit depth PNG bomb", ok=_skipped_ok([0, 1, 3], "wrong size", "too large"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "depth/000002.png").write_bytes(_png(30000, 30000, 16, 0))
        return _read(r)


@register(
    A, "frame of the wrong size refused from its header, before decoding", ok=_skipped_ok([0, 1, 3], "wrong size")
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000002.png").write_bytes(_png(4000, 3000))  # decoding would fail as truncated
        return _read(r)


@register(
    A,
    "TUM without sidecar: first frame a PNG bomb",
    ok=lambda o: (
        o[0].num_frames == 3
        and o[0].image_size == (H, W)
        and o[0].camera.width == W
        and any(r in o[0].meta["skipped_frames"][0]["reason"] for r in ("wrong size", "too large"))
    ),
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum", sidecar=False)
        first = sorted((r / "rgb").iterdir())[0]
        first.write_bytes(_png(20000, 20000))
        return _read(r)


@register(
    A,
    "libfreenect depth PGM claiming 100000x100000",
    ok=lambda o: (
        o[0].num_frames == 3 and any(r in o[0].meta["skipped_frames"][0]["reason"] for r in ("wrong size", "too large"))
    ),
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "freenect")
        victim = sorted(r.glob("d-*.pgm"))[1]
        victim.write_bytes(b"P5 100000 100000 65535\n" + bytes(64))
        return _read(r)


@register(
    A,
    "libfreenect RGB PPM of the wrong size with a huge tail",
    ok=lambda o: o[0].num_frames == 3 and "wrong size" in o[0].meta["skipped_frames"][0]["reason"],
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "freenect")
        victim = sorted(r.glob("r-*.ppm"))[1]
        with open(victim, "wb") as f:
            f.write(b"P6 4000 3000 255\n")
            f.truncate(4000 * 3000 * 3 + 17)  # sparse: 36 MB that a reader should not load to learn the size
        return _read(r)


# ---- files that are not regular files: refused, never waited on ---------------------------------------------


def _fifo_probe(fmt: str, pick):
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), fmt)
        victim = pick(r)
        victim.unlink()
        os.mkfifo(victim)
        return _no_hang(lambda: _read(r, num_workers=2), [victim])


@register(A, "FIFO as native rgb frame", ok=_skipped_ok([0, 1, 3], "not a regular file"))
def _():
    return _fifo_probe("native", lambda r: r / "rgb/000002.png")


@register(A, "FIFO as native depth frame, one worker", ok=_skipped_ok([0, 1, 3], "not a regular file"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "depth/000002.png").unlink()
        os.mkfifo(r / "depth/000002.png")
        return _no_hang(lambda: _read(r, num_workers=1), [r / "depth/000002.png"])


@register(
    A,
    "FIFO as libfreenect depth frame",
    ok=lambda o: o[0].num_frames == 3 and "not a regular file" in o[0].meta["skipped_frames"][0]["reason"],
)
def _():
    return _fifo_probe("freenect", lambda r: sorted(r.glob("d-*.pgm"))[2])


@register(
    A,
    "FIFO as TUM rgb frame",
    ok=lambda o: o[0].num_frames == 3 and "not a regular file" in o[0].meta["skipped_frames"][0]["reason"],
)
def _():
    return _fifo_probe("tum", lambda r: sorted((r / "rgb").iterdir())[2])


@register(A, "FIFO as libfreenect INDEX.txt", names="INDEX.txt")
def _():
    from dkpos.io import read_recording

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "freenect")
        (r / "INDEX.txt").unlink()
        os.mkfifo(r / "INDEX.txt")
        return _no_hang(lambda: read_recording(r, format="freenect"), [r / "INDEX.txt"])


@register(A, "FIFO as a ground-truth .npy the manifest names", names="q.npy")
def _():
    from dkpos.io import read_recording

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), gt=True)
        (r / "ground_truth").mkdir(exist_ok=True)
        os.mkfifo(r / "ground_truth/q.npy")
        entry = {"dtype": "float32", "shape": [4, 5], "file": "ground_truth/q.npy", "per_frame": True}
        _manifest(r, lambda m: m["ground_truth"].__setitem__("q", entry))
        return _no_hang(lambda: read_recording(r), [r / "ground_truth/q.npy"])


@register(A, "FIFO as TUM groundtruth.txt", ok=lambda o: o[0].num_frames == 4)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum", sidecar=False)
        os.mkfifo(r / "groundtruth.txt")
        return _no_hang(lambda: _read(r), [r / "groundtruth.txt"])


@register(A, "UNIX socket as a frame", ok=_skipped_ok([0, 1, 3], "not a regular file"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000002.png").unlink()
        s = socket.socket(socket.AF_UNIX)
        try:
            s.bind(str(r / "rgb/000002.png"))
            return _no_hang(lambda: _read(r))
        finally:
            s.close()


@register(A, "a folder in place of a frame", ok=_skipped_ok([0, 1, 3], "not a regular file"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "rgb/000002.png").unlink()
        (r / "rgb/000002.png").mkdir()
        return _read(r)


# ---- entries resolve inside the recording folder only --------------------------------------------------------


@register(A, "manifest frame -> ../../outside/x.png", names="../")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), name="a/rec")
        _outside_png(Path(d))
        _manifest(r, lambda m: m["frames"].__setitem__(2, ["../../outside/rgb/000001.png", "depth/000002.png"]))
        return _read(r)


@register(A, "manifest frame -> an absolute path", names="/outside/rgb/000001.png")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        p = _outside_png(Path(d))
        _manifest(r, lambda m: m["frames"].__setitem__(2, ["rgb/000002.png", str(p)]))
        return _read(r)


@register(A, "manifest frame -> /etc/passwd", names="/etc/passwd")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["frames"].__setitem__(1, ["/etc/passwd", "/etc/shadow"]))
        return _read(r)


@register(A, "manifest frame 'rgb/../rgb/000001.png' stays inside", ok=lambda o: _frame_ids(o[0]) == [0, 1, 2, 3])
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["frames"].__setitem__(1, ["rgb/../rgb/000001.png", "depth/000001.png"]))
        return _read(r)


@register(A, "native frame a symlink leaving the folder", names="000001.png")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        p = _outside_png(Path(d))
        (r / "rgb/000001.png").unlink()
        os.symlink(p, r / "rgb/000001.png")
        return _read(r)


@register(A, "native frame a symlink to /dev/zero", names="000001.png")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        (r / "depth/000001.png").unlink()
        os.symlink("/dev/zero", r / "depth/000001.png")
        return _no_hang(lambda: _read(r))


@register(A, "rgb/ folder a symlink leaving the recording", names="rgb")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        other = _outside_png(Path(d)).parent
        shutil.rmtree(r / "rgb")
        os.symlink(other, r / "rgb")
        return _read(r)


@register(A, "manifest ground truth file -> ../secret.npy", names="../secret.npy")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), gt=True)
        np.save(r.parent / "secret.npy", np.zeros((4, 5), np.float32))
        _manifest(
            r,
            lambda m: m["ground_truth"].__setitem__(
                "q", {"dtype": "float32", "shape": [4, 5], "file": "../secret.npy", "per_frame": True}
            ),
        )
        return _read(r)


@register(A, "manifest meta tensor file -> an absolute path", names="/")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        np.save(Path(d) / "secret.npy", np.zeros(3, np.int64))
        path = str(Path(d) / "secret.npy")
        tensor = {"__tensor__": {"dtype": "int64", "shape": [3], "file": path}}
        _manifest(r, lambda m: m["meta"].__setitem__("x", tensor))
        return _read(r)


@register(A, "TUM depth.txt -> ../../outside_secret/tum_depth.png", names="../")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum", name="a/rec")
        lines = (r / "depth.txt").read_text().splitlines()
        t = lines[4].split()[0]
        lines[4] = f"{t} ../../outside_secret/tum_depth.png"
        (r / "depth.txt").write_text("\n".join(lines) + "\n")
        return _read(r)


@register(A, "TUM depth.txt -> /etc/passwd", names="/etc/passwd")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum")
        lines = (r / "depth.txt").read_text().splitlines()
        lines[4] = f"{lines[4].split()[0]} /etc/passwd"
        (r / "depth.txt").write_text("\n".join(lines) + "\n")
        return _read(r)


@register(A, "TUM rgb.txt -> an absolute path, on_error='skip'", names="rgb.txt")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum")
        p = _outside_png(Path(d))
        lines = (r / "rgb.txt").read_text().splitlines()
        lines[3] = f"{lines[3].split()[0]} {p}"
        (r / "rgb.txt").write_text("\n".join(lines) + "\n")
        return _read(r, on_error="skip")


@register(A, "TUM depth frame a symlink leaving the folder", names="depth")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum")
        other = _write(Path(d), "tum", name="other")
        victim = sorted((r / "depth").iterdir())[1]
        victim.unlink()
        os.symlink(sorted((other / "depth").iterdir())[1], victim)
        return _read(r)


@register(A, "libfreenect frame a symlink leaving the folder", names="r-")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "freenect")
        other = _write(Path(d), "freenect", name="other")
        victim = sorted(r.glob("r-*.ppm"))[1]
        victim.unlink()
        os.symlink(sorted(other.glob("r-*.ppm"))[1], victim)
        return _read(r)


@register(A, "libfreenect INDEX.txt a symlink leaving the folder", names="INDEX.txt")
def _():
    from dkpos.io import read_recording

    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "freenect")
        other = _write(Path(d), "freenect", name="other")
        (r / "INDEX.txt").unlink()
        os.symlink(other / "INDEX.txt", r / "INDEX.txt")
        return read_recording(r, format="freenect")


# ---- a claimed frame count never drives an allocation ---------------------------------------------------------


def _peak_bytes(fn) -> tuple[object, int]:
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@register(
    A, "manifest claiming 200 frames of 320x240, 4 on disk", ok=lambda o: o[0][0].num_frames == 4 and o[1] < 64 << 20
)
def _():
    from dkpos.geometry.camera import KinectV1
    from dkpos.io import write_recording
    from dkpos.types import RGBDSequence

    n, h, w = 200, 240, 320
    with tempfile.TemporaryDirectory() as d:
        rgb = torch.zeros(1, 4, 3, h, w, dtype=torch.uint8)
        seq = RGBDSequence(rgb, torch.zeros(1, 4, 1, h, w, dtype=torch.int64), KinectV1(width=w, height=h))
        r = write_recording(seq, Path(d) / "rec")
        frames = [[f"rgb/{i:06d}.png", f"depth/{i:06d}.png"] for i in range(n)]
        _manifest(r, lambda m: m.update(num_frames=n, frames=frames))
        return _peak_bytes(lambda: _read(r))  # a preallocation for the claim: n x 845 kB = 169 MB


@register(A, "num_frames 1e9 with 4 listed", names="num_frames")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m.update(num_frames=10**9))
        return _read(r)


@register(A, "ground-truth .npy whose header claims 4 x 2^30 elements", names="q.npy")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), gt=True)
        (r / "ground_truth").mkdir(exist_ok=True)
        with open(r / "ground_truth/q.npy", "wb") as f:
            header = {"descr": "<f4", "fortran_order": False, "shape": (4, 1 << 30)}
            np.lib.format.write_array_header_1_0(f, header)
            f.write(bytes(80))
        _manifest(
            r,
            lambda m: m["ground_truth"].__setitem__(
                "q", {"dtype": "float32", "shape": [4, 1 << 30], "file": "ground_truth/q.npy", "per_frame": True}
            ),
        )
        return _peak_bytes(lambda: _read(r))


# ---- manifest fields ------------------------------------------------------------------------------------------


@register(A, "manifest truncated", names="not valid JSON")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        text = (r / "sequence.json").read_text()
        (r / "sequence.json").write_text(text[: len(text) // 2])
        return _read(r)


@register(A, "manifest fps Infinity", names="fps")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m.update(fps=math.inf))
        return _read(r)


@register(A, "manifest fps NaN", names="fps")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m.update(fps=math.nan))
        return _read(r)


@register(A, "manifest camera size differs from the frame size", names="camera")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["camera"].update(width=640, height=480))
        return _read(r)


@register(A, "manifest camera fx NaN", names="fx")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["camera"].update(fx=math.nan))
        return _read(r)


@register(A, "manifest camera width 'abc'", names="width")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["camera"].update(width="abc"))
        return _read(r)


@register(A, "manifest camera depth model kind 'x'", names="kind")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["camera"]["depth"].update(kind="x"))
        return _read(r)


@register(A, "manifest height 100000 x width 100000", names="height")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: (m.update(height=100000, width=100000), m["camera"].update(width=100000, height=100000)))
        return _read(r)


@register(A, "manifest frame entry ''", names="frames[1]")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["frames"].__setitem__(1, ["", "depth/000001.png"]))
        return _read(r)


@register(A, "manifest ground truth target_class 7", names="target_class")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), gt=True)
        _manifest(r, lambda m: m["ground_truth"]["target_class"].update(data=[7]))
        return _read(r)


@register(A, "manifest per-frame 'q' stored as per-sequence", names="q")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), gt=True)
        _manifest(r, lambda m: m["ground_truth"]["q"].update(per_frame=False))
        return _read(r)


@register(
    A,
    "manifest meta 'frame_valid' of another batch",
    ok=lambda o: o[0].meta["frame_indices"].tolist() == [0, 1, 2, 3] and "frame_valid" not in o[0].meta,
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d))
        _manifest(r, lambda m: m["meta"].update(frame_valid="x", frame_indices=[9, 9], follows_previous=3))
        return _read(r)


@register(
    A,
    "manifest meta 'notes' a number, with a note to add",
    ok=lambda o: o[0].meta["notes"][0] == "5" and "timestamps all equal" in o[0].meta["notes"][1],
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), timestamps=[0.0, 0.0, 0.0, 0.0])
        _manifest(r, lambda m: m["meta"].update(notes=5))
        return _read(r)


@register(
    A,
    "TUM folder without lists, a depth file named nan.png",
    ok=lambda o: o[0].num_frames == 4 and any("nan.png" in b for b in o[0].meta["bad_list_lines"]),
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum", sidecar=False, timestamps=[1.0, 1.1, 1.2, 1.3])
        (r / "rgb.txt").unlink()
        (r / "depth.txt").unlink()
        shutil.copy(r / "depth/1.100000.png", r / "depth/nan.png")
        return _read(r)


# ---- timestamps ------------------------------------------------------------------------------------------------


def _times_warned(kept=(0, 1, 2, 3)):
    def ok(out) -> bool:
        seq, warned = out
        named = any("sequence.json" in w and "timestamps" in w for w in warned)
        return list(_kept(seq)) == list(kept) and named and bool(seq.meta.get("non_increasing_times"))

    return ok


@register(A, "timestamps reversed", ok=_times_warned())
def _():
    with tempfile.TemporaryDirectory() as d:
        return _read(_write(Path(d), timestamps=[0.3, 0.2, 0.1, 0.0]))


@register(A, "timestamps all 0.0", ok=_times_warned())
def _():
    with tempfile.TemporaryDirectory() as d:
        return _read(_write(Path(d), timestamps=[0.0, 0.0, 0.0, 0.0]))


@register(A, "NaN timestamp in manifest", names=("timestamps", "sequence.json"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), timestamps=[0.0, 0.1, 0.2, 0.3])
        _manifest(r, lambda m: m["timestamps"].__setitem__(2, math.nan))
        return _read(r)


@register(A, "infinite timestamp in manifest", names=("timestamps", "sequence.json"))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), timestamps=[0.0, 0.1, 0.2, 0.3])
        _manifest(r, lambda m: m["timestamps"].__setitem__(2, math.inf))
        return _read(r)


@register(A, "boolean timestamp in manifest", names="timestamps")
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), timestamps=[0.0, 0.1, 0.2, 0.3])
        _manifest(r, lambda m: m["timestamps"].__setitem__(2, True))
        return _read(r)


@register(A, "TUM sidecar timestamps reversed", ok=lambda o: any("dkpos.json" in w and "timestamps" in w for w in o[1]))
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum", timestamps=[10.0, 10.1, 10.2, 10.3])
        m = json.loads((r / "dkpos.json").read_text())
        m["timestamps"] = m["timestamps"][::-1]
        (r / "dkpos.json").write_text(json.dumps(m))
        return _read(r)


@register(
    A,
    "TUM lists with a repeated time",
    ok=lambda o: (
        o[0].meta.get("non_increasing_times") == [2] and any("depth.txt" in w and "timestamps" in w for w in o[1])
    ),
)
def _():
    with tempfile.TemporaryDirectory() as d:
        r = _write(Path(d), "tum", sidecar=False, timestamps=[10.0, 10.1, 10.2, 10.3])
        for name in ("depth.txt", "rgb.txt"):
            lines = (r / name).read_text().splitlines()
            body = [ln for ln in lines if not ln.startswith("#")]
            t1 = body[1].split()[0]
            body[2] = f"{t1} {body[2].split()[1]}"
            (r / name).write_text("\n".join(body) + "\n")
        return _read(r)


# ---- the data container --------------------------------------------------------------------------------------


def _container(**change):
    from dkpos.geometry.camera import KinectV1
    from dkpos.types import RGBDSequence

    fields = dict(
        rgb=torch.zeros(2, 4, 3, H, W, dtype=torch.uint8),
        raw_depth=torch.full((2, 4, 1, H, W), 700, dtype=torch.int64),
        camera=KinectV1(width=W, height=H),
    )
    fields.update(change)
    return RGBDSequence(**fields)


@register(A, "RGBDSequence(fps=0)", names="fps")
def _():
    return _container(fps=0)


@register(A, "RGBDSequence(fps=NaN)", names="fps")
def _():
    return _container(fps=math.nan)


@register(A, "RGBDSequence(fps=inf)", names="fps")
def _():
    return _container(fps=math.inf)


@register(A, "RGBDSequence(fps=-30)", names="fps")
def _():
    return _container(fps=-30.0)


@register(A, "RGBDSequence(fps='30')", names="fps")
def _():
    return _container(fps="30")


@register(A, "RGBDSequence(fps=True)", names="fps")
def _():
    return _container(fps=True)


@register(A, "RGBDSequence(fps=np.float32(15)) accepted", ok=lambda s: s.fps == 15.0)
def _():
    return _container(fps=np.float32(15))


@register(A, "RGBDSequence: float rgb in 0..255", names="rgb")
def _():
    return _container(rgb=torch.full((2, 4, 3, H, W), 200.0))


@register(A, "RGBDSequence: float rgb with a NaN pixel", names="rgb")
def _():
    rgb = torch.rand(2, 4, 3, H, W)
    rgb[1, 2, 0, 3, 3] = math.nan
    return _container(rgb=rgb)


@register(A, "RGBDSequence: float rgb in [0,1] accepted", ok=lambda s: s.rgb.dtype == torch.float64)
def _():
    return _container(rgb=torch.rand(2, 4, 3, H, W, dtype=torch.float64))


@register(A, "RGBDSequence: rgb int32", names="rgb")
def _():
    return _container(rgb=torch.zeros(2, 4, 3, H, W, dtype=torch.int32))


@register(A, "RGBDSequence: rgb bool", names="rgb")
def _():
    return _container(rgb=torch.zeros(2, 4, 3, H, W, dtype=torch.bool))


@register(A, "RGBDSequence: raw depth -7", names="raw_depth")
def _():
    return _container(raw_depth=torch.full((2, 4, 1, H, W), -7))


@register(A, "RGBDSequence: raw depth 1e9", names="raw_depth")
def _():
    return _container(raw_depth=torch.full((2, 4, 1, H, W), 10**9))


@register(A, "RGBDSequence: float raw depth (NaN depth)", names="raw_depth")
def _():
    return _container(raw_depth=torch.full((2, 4, 1, H, W), math.nan))


@register(A, "RGBDSequence: bool raw depth", names="raw_depth")
def _():
    return _container(raw_depth=torch.ones(2, 4, 1, H, W, dtype=torch.bool))


@register(A, "RGBDSequence: int16 raw depth accepted", ok=lambda s: s.raw_depth.dtype == torch.int16)
def _():
    return _container(raw_depth=torch.full((2, 4, 1, H, W), 2047, dtype=torch.int16))


@register(A, "RGBDSequence: raw depth on another device", names="raw_depth")
def _():
    return _container(raw_depth=torch.zeros(2, 4, 1, H, W, dtype=torch.int64, device="meta"))


@register(A, "RGBDSequence: camera 640x480 on 8x6 frames", names="camera")
def _():
    from dkpos.geometry.camera import KinectV1

    return _container(camera=KinectV1())


@register(A, "RGBDSequence: camera None", names="camera")
def _():
    return _container(camera=None)


@register(A, "RGBDSequence: zero-width frames", names="rgb")
def _():
    from dkpos.geometry.camera import KinectV1

    return _container(
        rgb=torch.zeros(2, 4, 3, H, 0, dtype=torch.uint8),
        raw_depth=torch.zeros(2, 4, 1, H, 0, dtype=torch.int64),
        camera=KinectV1(width=0, height=H),
    )


@register(
    A, "RGBDSequence: empty batch B = 0 accepted", ok=lambda s: s.batch_size == 0 and s.frame_indices().shape == (0, 4)
)
def _():
    raw = torch.zeros(0, 4, 1, H, W, dtype=torch.int64)
    return _container(rgb=torch.zeros(0, 4, 3, H, W, dtype=torch.uint8), raw_depth=raw)


@register(A, "RGBDSequence: NaN timestamps", names="timestamps")
def _():
    ts = torch.zeros(2, 4, dtype=torch.float64)
    ts[0, 1] = math.nan
    return _container(timestamps=ts)


@register(A, "RGBDSequence: integer timestamps", names="timestamps")
def _():
    return _container(timestamps=torch.zeros(2, 4, dtype=torch.int64))


@register(A, "RGBDSequence: timestamps (2,3) for T = 4", names="timestamps")
def _():
    return _container(timestamps=torch.zeros(2, 3, dtype=torch.float64))


@register(A, "RGBDSequence: ground truth 'q' with T = 3", names="q")
def _():
    return _container(ground_truth={"q": torch.zeros(2, 3, 5)})


@register(A, "RGBDSequence: ground truth without the batch dimension", names="tc_base")
def _():
    return _container(ground_truth={"tc_base": torch.zeros(3)})


@register(A, "RGBDSequence: ground truth target_class 7", names="target_class")
def _():
    return _container(ground_truth={"target_class": torch.tensor([0, 7])})


@register(A, "RGBDSequence: ground truth a list", names="ground_truth")
def _():
    return _container(ground_truth={"q": [[0.0] * 5] * 4})


@register(A, "RGBDSequence: meta not a dict", names="meta")
def _():
    return _container(meta=[1, 2])


@register(A, "RGBDSequence: meta frame_indices of the wrong length", names="frame_indices")
def _():
    return _container(meta={"frame_indices": torch.arange(3)})


@register(A, "RGBDSequence: meta frame_indices not increasing", names="frame_indices")
def _():
    return _container(meta={"frame_indices": torch.tensor([0, 2, 1, 3])})


@register(
    A,
    "RGBDSequence: frame_indices from meta, follows_previous derived",
    ok=lambda s: s.follows_previous().tolist() == [[False, True, False, True]] * 2,
)
def _():
    return _container(meta={"frame_indices": torch.tensor([3, 4, 6, 7])})


@register(
    A,
    "RGBDSequence: select keeps per-sequence meta aligned",
    ok=lambda s: (
        s.meta["frame_valid"].shape == (1, 4)
        and s.meta["frame_indices"].tolist() == [[0, 2, 3, -1]]
        and s.meta["sequences"][0]["source"] == "b"
        and s.follows_previous().tolist() == [[False, False, True, False]]
    ),
)
def _():
    from dkpos.io import stack_sequences

    a = _container().select(slice(0, 1))
    a.meta["source"] = "a"
    b = _container(
        rgb=torch.zeros(1, 3, 3, H, W, dtype=torch.uint8),
        raw_depth=torch.zeros(1, 3, 1, H, W, dtype=torch.int64),
        meta={"frame_indices": torch.tensor([0, 2, 3]), "source": "b"},
    )
    return stack_sequences([a, b], "max").select([1])


# ---- streaming, interruption and batches of recordings -------------------------------------------------------


class _Boom(Exception):
    pass


def _slow_recording(n: int, fail_at: int, delay: float):
    from dkpos.geometry.camera import KinectV1
    from dkpos.io.recording import FrameRef, Recording

    def rgb(path):
        if int(path.stem) == fail_at:
            raise _Boom(path)
        time.sleep(delay)
        return np.zeros((H, W, 3), np.uint8)

    def depth(path):
        return np.zeros((H, W), np.uint16)

    refs = [FrameRef(Path(f"{i}.x"), Path(f"{i}.y"), i / 30.0) for i in range(n)]
    return Recording(Path("mem"), "native", refs, rgb, depth, KinectV1(width=W, height=H), 30.0, num_workers=2)


@register(A, "an error during a whole read does not wait for the queued frames", ok=lambda dt: dt < 1.0)
def _():
    rec = _slow_recording(200, 3, 0.04)  # 200 x 40 ms on 2 threads: 4 s if the queue were drained
    t0 = time.perf_counter()
    try:
        rec.read()
    except _Boom:
        return time.perf_counter() - t0
    raise AssertionError("the decoder's error was lost")


@register(A, "an error while streaming does not wait for the frames decoded ahead", ok=lambda dt: dt < 1.0)
def _():
    rec = _slow_recording(200, 3, 0.04)
    t0 = time.perf_counter()
    try:
        list(rec.chunks(8))
    except _Boom:
        return time.perf_counter() - t0
    raise AssertionError("the decoder's error was lost")


@register(
    A,
    "iter_recordings: one unreadable recording among good ones",
    ok=lambda r: (
        [x.error is None for x in r] == [True, False, True]
        and "missing" in str(r[1].error)
        and r[0].sequence.num_frames == 4
        and r[1].sequence is None
    ),
)
def _():
    from dkpos.io import iter_recordings

    with tempfile.TemporaryDirectory() as d:
        a, b = _write(Path(d), name="a"), _write(Path(d), name="b")
        return list(iter_recordings([a, Path(d) / "missing", b]))


@register(
    A,
    "read_batch of recordings with a skipped frame reports frame numbers per sequence",
    ok=lambda s: (
        s.meta["frame_indices"].tolist() == [[0, 1, 2, 3], [0, 2, 3, -1]]
        and s.meta["frame_valid"].tolist() == [[True] * 4, [True, True, True, False]]
    ),
)
def _():
    from dkpos.io import read_batch

    with tempfile.TemporaryDirectory() as d:
        a, b = _write(Path(d), name="a"), _write(Path(d), name="b")
        (b / "rgb/000001.png").unlink()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return read_batch([a, b], length="max")
