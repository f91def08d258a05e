"""Recordings as untrusted input: what the probes of ``probes_recordings.py`` cannot show in one call.

A real process that meets a FIFO and a real SIGINT, interruption of a read in this process, writers
that fail half way, every manifest field given junk, and the reading API a caller uses to read long
or many recordings piece by piece.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from dkpos.geometry.camera import KinectV1
from dkpos.io import (
    FrameError,
    RecordingError,
    RecordingWarning,
    iter_recordings,
    open_recording,
    read_batch,
    read_recording,
    write_recording,
)
from dkpos.io._files import NotRegularFile, OutsideRecording, check_entry, open_regular
from dkpos.io.recording import FrameRef, Recording
from dkpos.types import RGBDSequence

H, W = 6, 8
ROOT = Path(__file__).resolve().parents[2]


def _seq(T: int = 5, timestamps=None) -> RGBDSequence:
    g = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (1, T, 3, H, W), generator=g, dtype=torch.uint8)
    raw = torch.randint(400, 1000, (1, T, 1, H, W), generator=g)
    raw[0, :, 0, 0, 0] = torch.arange(T) + 500  # frame t holds 500 + t at pixel (0, 0)
    ts = None if timestamps is None else torch.tensor([timestamps], dtype=torch.float64)
    gt = {"q": torch.randn(1, T, 5, generator=g), "target_class": torch.tensor([2]), "tc_base": torch.zeros(1, 3)}
    return RGBDSequence(rgb, raw, KinectV1(width=W, height=H), 30.0, ts, gt, {"scene": "test"})


def _slow_recording(n: int, delay: float, decoded: list) -> Recording:
    lock = threading.Lock()

    def rgb(path):
        time.sleep(delay)
        with lock:
            decoded.append(int(path.stem))
        return np.zeros((H, W, 3), np.uint8)

    def depth(path):
        return np.zeros((H, W), np.uint16)

    refs = [FrameRef(Path(f"{i}.x"), Path(f"{i}.y"), i / 30.0) for i in range(n)]
    return Recording(Path("mem"), "native", refs, rgb, depth, KinectV1(width=W, height=H), 30.0, num_workers=2)


# ---- a real process: a FIFO frame, then SIGINT during a long read --------------------------------------------


_CHILD = """
import os, sys, time, warnings
from pathlib import Path
import numpy as np, torch
sys.path.insert(0, {root!r})
from dkpos.geometry.camera import KinectV1
from dkpos.io import read_recording, write_recording
from dkpos.io.recording import FrameRef, Recording
from dkpos.types import RGBDSequence

rec = Path({folder!r}) / "rec"
seq = RGBDSequence(torch.zeros(1, 4, 3, 6, 8, dtype=torch.uint8), torch.zeros(1, 4, 1, 6, 8, dtype=torch.int64),
                   KinectV1(width=8, height=6))
write_recording(seq, rec)
(rec / "rgb/000002.png").unlink()
os.mkfifo(rec / "rgb/000002.png")
warnings.simplefilter("ignore")
out = read_recording(rec, num_workers=2)
print("fifo", out.meta["frame_indices"].tolist(), out.meta["skipped_frames"][0]["reason"], flush=True)

def slow(path):
    time.sleep(0.05)
    return np.zeros((6, 8, 3), np.uint8)

refs = [FrameRef(Path(f"{{i}}.x"), Path(f"{{i}}.y"), i / 30) for i in range(2000)]
long = Recording(Path("mem"), "native", refs, slow, lambda p: np.zeros((6, 8), np.uint16), KinectV1(width=8, height=6),
                 30.0, num_workers=2)
print("reading", flush=True)
long.read()  # 2000 x 50 ms on 2 threads: 50 s, unless SIGINT stops it
print("finished", flush=True)
"""


def test_fifo_frame_then_sigint_in_a_real_process(tmp_path):
    script = _CHILD.format(root=str(ROOT), folder=str(tmp_path))
    child = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
    )
    try:
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = child.stdout.readline()
            if not line:
                break
            lines.append(line.strip())
            if line.startswith("reading"):
                break
        assert lines and lines[0] == "fifo [0, 1, 3] not a regular file: a FIFO", (lines, child.stderr.read())
        assert lines[-1] == "reading"
        time.sleep(0.5)
        t0 = time.monotonic()
        child.send_signal(signal.SIGINT)
        rc = child.wait(timeout=30)
        stopped = time.monotonic() - t0
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    err = child.stderr.read()
    assert rc != 0 and "KeyboardInterrupt" in err
    assert "finished" not in child.stdout.read()
    assert stopped < 5, f"the process took {stopped:.1f} s to stop after SIGINT"


# ---- interruption in this process ------------------------------------------------------------------------------


class _Interrupted(BaseException):
    """What the test's SIGINT handler raises (a KeyboardInterrupt escaping a test would stop pytest)."""


def _interrupt_main_after(delay: float):
    armed = threading.Event()
    armed.set()

    def handler(signum, frame):
        if armed.is_set():
            raise _Interrupted

    old = signal.signal(signal.SIGINT, handler)
    timer = threading.Timer(delay, lambda: signal.pthread_kill(threading.main_thread().ident, signal.SIGINT))
    timer.start()

    def restore():
        armed.clear()
        timer.cancel()
        signal.signal(signal.SIGINT, old)

    return restore


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals go to the main thread")
@pytest.mark.parametrize("how", ["read", "frames", "chunks"])
def test_interrupt_stops_a_read_without_draining_the_queue(how):
    decoded: list[int] = []
    rec = _slow_recording(400, 0.05, decoded)  # 10 s of queued work on 2 threads
    restore = _interrupt_main_after(0.3)
    t0 = time.perf_counter()
    try:
        with pytest.raises(_Interrupted):
            if how == "read":
                rec.read()
            elif how == "frames":
                for _ in rec.frames():
                    pass
            else:
                for _ in rec.chunks(8):
                    pass
        stopped = time.perf_counter() - t0
    finally:
        restore()
    assert stopped < 1.5
    seen = len(decoded)
    time.sleep(0.3)
    assert len(decoded) <= seen + rec.num_workers, "queued frames kept being decoded after the interrupt"


def test_an_abandoned_stream_does_not_wait_for_the_frames_decoded_ahead():
    decoded: list[int] = []
    rec = _slow_recording(100, 0.2, decoded)
    it = rec.frames()
    next(it)
    t0 = time.perf_counter()
    it.close()
    assert time.perf_counter() - t0 < 0.3


@pytest.mark.parametrize("fmt", ["native", "tum"])
def test_a_failing_writer_cancels_the_queued_frames(tmp_path, monkeypatch, fmt):
    import dkpos.io.native as native
    import dkpos.io.tum as tum

    module = native if fmt == "native" else tum
    attempts = []
    real = module.write_png_rgb

    def write(path, image, *args):
        attempts.append(path)
        time.sleep(0.1)
        if len(attempts) > 3:
            raise OSError(28, "No space left on device")
        return real(path, image, *args)

    monkeypatch.setattr(module, "write_png_rgb", write)
    seq = _seq(T=80, timestamps=[1.0 + t / 30 for t in range(80)])
    t0 = time.perf_counter()
    with pytest.raises(OSError, match="No space"):
        write_recording(seq, tmp_path / "out", fmt, num_workers=2)
    assert time.perf_counter() - t0 < 2.0  # 80 x 100 ms on 2 threads (4 s) if the queue were drained
    n = len(attempts)
    time.sleep(0.5)
    assert len(attempts) <= n + 2, "queued frames kept being written after the error"


# ---- opening files -----------------------------------------------------------------------------------------------


def test_open_regular_refuses_what_is_not_a_regular_file(tmp_path):
    (tmp_path / "f").write_bytes(b"x")
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "dir").mkdir()
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(tmp_path / "sock"))
    try:
        with open_regular(tmp_path / "f", tmp_path) as f:
            assert f.read() == b"x"
        for name, kind in (("fifo", "a FIFO"), ("dir", "a folder"), ("sock", "a socket")):
            with pytest.raises(NotRegularFile, match=kind):
                open_regular(tmp_path / name)
        with pytest.raises(NotRegularFile, match="character device"):
            open_regular("/dev/null")
        os.symlink("/dev/null", tmp_path / "null")
        with pytest.raises(OutsideRecording, match="outside the recording folder"):
            open_regular(tmp_path / "null", tmp_path)
        os.symlink("f", tmp_path / "inner")
        with open_regular(tmp_path / "inner", tmp_path) as f:
            assert f.read() == b"x"
        with pytest.raises(FileNotFoundError):
            open_regular(tmp_path / "nope", tmp_path)
    finally:
        s.close()


@pytest.mark.parametrize(
    "name, refused",
    [
        ("rgb/000001.png", False),
        ("rgb/../rgb/000001.png", False),
        ("./depth/x.png", False),
        ("../x.png", True),
        ("rgb/../../x.png", True),
        ("..\\..\\x.png", True),
        ("/etc/passwd", True),
        ("", True),
        (".", True),
        ("rgb/..", True),
        ("a\x00b", True),
        (7, True),
    ],
)
def test_check_entry(name, refused):
    assert (check_entry(name) is not None) == refused


def test_every_frame_a_fifo_with_on_error_raise_names_the_first(tmp_path):
    rec = write_recording(_seq(), tmp_path / "rec")
    for t in range(5):
        (rec / f"depth/{t:06d}.png").unlink()
        os.mkfifo(rec / f"depth/{t:06d}.png")
    with pytest.raises(FrameError, match=r"depth/000000.png: not a regular file: a FIFO"):
        read_recording(rec, on_error="raise")
    with warnings.catch_warnings(), pytest.raises(RecordingError, match="no readable frame"):
        warnings.simplefilter("ignore")
        read_recording(rec)


def test_a_huge_netpbm_header_is_refused_without_reading_the_file(tmp_path):
    rec = write_recording(_seq(), tmp_path / "rec", "freenect", sidecar=False)
    victim = sorted(rec.glob("d-*.pgm"))[0]
    with open(victim, "wb") as f:
        f.write(b"P5 60000 60000 65535\n")
        f.truncate(60000 * 60000 * 2 + 21)  # 7.2 GB, sparse
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        seq = read_recording(rec)
    assert time.perf_counter() - t0 < 2
    assert seq.meta["frame_indices"].tolist() == [1, 2, 3, 4] and seq.image_size == (H, W)
    assert any(r in seq.meta["skipped_frames"][0]["reason"] for r in ("too large", "wrong size"))


# ---- every manifest field, given junk ----------------------------------------------------------------------------

_JUNK = [None, -1, 0, 10**30, math.nan, math.inf, "x", [], {}, True, [1, "a"]]


def _fields(m: dict):
    for key in m:
        yield (key,)
    for key in m["camera"]:
        yield ("camera", key)
    for key in m["camera"]["depth"]:
        yield ("camera", "depth", key)
    yield ("ground_truth", "q")
    for key in ("dtype", "shape", "data", "per_frame"):
        yield ("ground_truth", "q", key)
    yield ("frames", 1)
    yield ("frames", 1, 0)
    yield ("timestamps", 2)
    for key in ("notes", "frame_indices", "skipped_frames", "source"):
        yield ("meta", key)


def test_junk_in_any_manifest_field_is_read_or_refused_naming_the_manifest(tmp_path):
    rec = write_recording(_seq(timestamps=[0.0, 0.1, 0.2, 0.3, 0.4]), tmp_path / "rec")
    good = json.loads((rec / "sequence.json").read_text())
    outcomes = {"read": 0, "refused": 0}
    for field in _fields(good):
        for junk in _JUNK:
            m = json.loads(json.dumps(good))
            node = m
            for k in field[:-1]:
                node = node[k]
            node[field[-1]] = junk
            (rec / "sequence.json").write_text(json.dumps(m))
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RecordingWarning)
                    seq = read_recording(rec)
            except RecordingError as e:
                assert "sequence.json" in str(e) or str(rec) in str(e), (field, junk, e)
                outcomes["refused"] += 1
            else:
                assert isinstance(seq, RGBDSequence), (field, junk)
                outcomes["read"] += 1
    assert outcomes["refused"] > outcomes["read"] > 0


# ---- frame numbers, chunks and several recordings -----------------------------------------------------------------


def test_reading_in_pieces_gives_the_frame_numbers_of_a_whole_read(tmp_path):
    rec_path = write_recording(_seq(T=9), tmp_path / "rec")
    (rec_path / "rgb/000004.png").unlink()
    rec = open_recording(rec_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        whole = rec.read()
        pieces = [rec.read(s, s + 3) for s in range(0, len(rec), 3)]
    assert whole.meta["frame_indices"].tolist() == [0, 1, 2, 3, 5, 6, 7, 8]
    assert whole.meta["follows_previous"].tolist() == [False, True, True, True, False, True, True, True]
    assert torch.cat([p.meta["frame_indices"] for p in pieces]).tolist() == whole.meta["frame_indices"].tolist()
    assert torch.equal(torch.cat([p.raw_depth for p in pieces], 1), whole.raw_depth)
    follows = [p.meta["follows_previous"].tolist() for p in pieces]
    assert follows == [[False, True, True], [False, False], [False, True, True]]
    assert (whole.raw_depth[0, :, 0, 0, 0] - 500).tolist() == whole.meta["frame_indices"].tolist()
    assert torch.equal(whole.ground_truth["q"][0], _seq(T=9).ground_truth["q"][0, whole.meta["frame_indices"]])


def test_iter_recordings_reads_each_recording_when_reached(tmp_path):
    a = write_recording(_seq(), tmp_path / "a")
    it = iter_recordings([a, tmp_path / "b", tmp_path / "c"])
    first = next(it)
    assert first.error is None and first.sequence.meta["source"] == str(a)
    write_recording(_seq(T=3), tmp_path / "b")  # written after the iteration started: read when reached
    second, third = next(it), next(it)
    assert second.sequence.num_frames == 3
    assert third.sequence is None and isinstance(third.error, RecordingError) and "does not exist" in str(third.error)
    with pytest.raises(TypeError, match="paths"):
        next(iter_recordings(a))


def test_a_written_batch_does_not_carry_its_rows_into_the_recording(tmp_path):
    a, b = write_recording(_seq(), tmp_path / "a"), write_recording(_seq(T=3), tmp_path / "b")
    (b / "rgb/000001.png").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        batch = read_batch([a, b], length="max")
    assert batch.meta["frame_indices"].tolist() == [[0, 1, 2, 3, 4], [0, 2, -1, -1, -1]]
    assert batch.meta["follows_previous"].tolist() == [[False, True, True, True, True], [False] * 5]
    assert [m["source"] for m in batch.select([1]).meta["sequences"]] == [str(b)]
    out = write_recording(batch, tmp_path / "again", index=1)
    back = read_recording(out)
    assert "frame_valid" not in back.meta and "sequences" not in back.meta
    assert back.meta["frame_indices"].tolist() == [0, 1, 2, 3, 4]


def test_timestamp_reports_name_the_file_and_frames(tmp_path):
    rec = write_recording(_seq(timestamps=[0.0, 0.1, 0.1, 0.05, 0.4]), tmp_path / "rec")
    with pytest.warns(RecordingWarning, match=r"sequence.json: timestamps not increasing: frame\(s\) 2, 3 of 5") as w:
        seq = read_recording(rec)
    assert seq.meta["non_increasing_times"] == [2, 3] and any("not later" in n for n in seq.meta["notes"])
    assert len(w) == 1
    assert seq.timestamps[0].tolist() == [0.0, 0.1, 0.1, 0.05, 0.4]  # reported, not reordered


def test_a_camera_of_another_size_is_refused_naming_it(tmp_path):
    rec = write_recording(_seq(), tmp_path / "rec")
    with pytest.raises(RecordingError, match="camera: a 640x480 camera for the 8x6 frames"):
        read_recording(rec, camera=KinectV1())
    tum = write_recording(_seq(timestamps=[1.0, 1.1, 1.2, 1.3, 1.4]), tmp_path / "tum", "tum")
    with pytest.raises(RecordingError, match="camera: a 640x480 camera"):
        read_recording(tum, camera=KinectV1())


def test_tum_folder_names_that_are_no_time_and_zero_quaternions(tmp_path):
    rec = write_recording(_seq(timestamps=[1.0, 1.1, 1.2, 1.3, 1.4]), tmp_path / "rec", "tum", sidecar=False)
    (rec / "rgb.txt").unlink()
    (rec / "depth.txt").unlink()
    (rec / "depth/nan.png").write_bytes((rec / "depth/1.100000.png").read_bytes())
    gt = (rec / "groundtruth.txt").read_text() if (rec / "groundtruth.txt").exists() else ""
    (rec / "groundtruth.txt").write_text(gt + "1.0 0 0 0 0 0 0 0\n1.1 0 0 0 0 0 0 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        seq = read_recording(rec)
    assert seq.num_frames == 5
    assert any("nan.png" in b for b in seq.meta["bad_list_lines"])
    assert any("0 0 0 0 0 0 0" in b for b in seq.meta["bad_list_lines"])
    T = seq.ground_truth["T_world_cam"][0]
    assert torch.isnan(T[0]).all() and torch.isfinite(T[1]).all()  # the zero quaternion gives no pose
