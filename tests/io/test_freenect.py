import re
import warnings

import cv2
import numpy as np
import pytest
import torch

from dkpos.geometry.camera import DepthModel, KinectV1, depth_to_raw
from dkpos.io import RecordingError, RecordingWarning, detect_format, read_recording, write_recording
from dkpos.io.errors import FrameError
from dkpos.io.freenect import open_freenect, read_freenect, write_freenect
from dkpos.types import RGBDSequence
from tests.io.helpers import assert_same_truth, make_sequence
from tests.io.test_associate import tum_associate


@pytest.mark.parametrize("byteorder", ["little", "big"])
@pytest.mark.parametrize("timestamps", [False, True])
def test_round_trip_is_exact(tmp_path, byteorder, timestamps):
    seq = make_sequence(timestamps=timestamps)
    write_freenect(seq, tmp_path, 1, byteorder=byteorder)
    assert detect_format(tmp_path) == "freenect"
    back = read_recording(tmp_path)
    ref = seq.select(slice(1, 2))
    assert torch.equal(back.rgb, ref.rgb)
    assert torch.equal(back.raw_depth, ref.raw_depth) and back.raw_depth.dtype == torch.int64
    if timestamps:
        assert torch.equal(back.timestamps, ref.timestamps)
    else:
        assert back.timestamps is None
    assert back.camera == seq.camera and back.fps == seq.fps
    assert_same_truth(back.ground_truth, ref.ground_truth)
    assert back.meta["format"] == "freenect" and back.meta["skipped_frames"] == []


def test_written_files_follow_record_c(tmp_path, seq):
    write_freenect(seq, tmp_path)
    lines = (tmp_path / "INDEX.txt").read_text().splitlines()
    assert len(lines) == 2 * seq.num_frames
    times = seq.times()[0]
    for t in range(seq.num_frames):
        d, r = lines[2 * t], lines[2 * t + 1]
        # record.c: sprintf(fn, "%c-%f-%u.%s", type, cur_time, timestamp, extension)
        assert d == "d-%f-%u.pgm" % (float(times[t]), t)  # noqa: UP031
        assert r == "r-%f-%u.ppm" % (float(times[t]), t)  # noqa: UP031
        head = (tmp_path / d).read_bytes()
        assert head.startswith(b"P5 16 12 65535\n")
        little = np.frombuffer(head[len(b"P5 16 12 65535\n") :], "<u2").reshape(12, 16)
        np.testing.assert_array_equal(little, seq.raw_depth[0, t, 0].numpy())
        np.testing.assert_array_equal(cv2.imread(str(tmp_path / r))[..., ::-1], seq.rgb[0, t].permute(1, 2, 0).numpy())


def test_big_endian_files_are_standard_pgm(tmp_path, seq):
    write_freenect(seq, tmp_path, byteorder="big")
    name = (tmp_path / "INDEX.txt").read_text().splitlines()[0]
    np.testing.assert_array_equal(
        cv2.imread(str(tmp_path / name), cv2.IMREAD_UNCHANGED), seq.raw_depth[0, 0, 0].numpy()
    )


def _record_like_libfreenect(folder, rng, n=20, w=8, h=6):
    """Build a folder byte for byte as libfreenect's record tool would (independent of our writer):
    unsynchronised 30 Hz streams, accelerometer dumps interleaved, a depth frame before any colour."""
    folder.mkdir()
    t0 = 1305031102.0
    d_times = t0 + np.arange(n) / 30 + rng.normal(0, 0.001, n)
    r_times = t0 + 0.012 + np.arange(1, n) / 30 + rng.normal(0, 0.001, n - 1)
    events = [("d", t, i) for i, t in enumerate(d_times)] + [("r", t, i) for i, t in enumerate(r_times)]
    events += [("a", t + 0.005, i) for i, t in enumerate(d_times[::5])]
    events.sort(key=lambda e: e[1])
    depth, rgb, index = {}, {}, []
    for kind, t, i in events:
        ext = {"d": "pgm", "r": "ppm", "a": "dump"}[kind]
        name = "%c-%f-%u.%s" % (kind, t, 1000 * i + 7, ext)  # noqa: UP031
        index.append(name)
        if kind == "d":
            raw = rng.integers(0, 2048, (h, w)).astype("<u2")
            (folder / name).write_bytes(b"P5 %d %d 65535\n" % (w, h) + raw.tobytes())
            depth[name] = (float("%f" % t), raw)  # noqa: UP031
        elif kind == "r":
            img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            (folder / name).write_bytes(b"P6 %d %d 255\n" % (w, h) + img.tobytes())
            rgb[name] = (float("%f" % t), img)  # noqa: UP031
        else:
            (folder / name).write_bytes(bytes(20))
    (folder / "INDEX.txt").write_text("".join(f"{n}\n" for n in index))
    return depth, rgb


def test_reads_a_record_tool_folder(tmp_path, rng):
    depth, rgb = _record_like_libfreenect(tmp_path / "rec", rng)
    with pytest.warns(RecordingWarning, match="unpaired"):
        seq = read_freenect(tmp_path / "rec")
    d_names, r_names = sorted(depth, key=lambda k: depth[k][0]), sorted(rgb, key=lambda k: rgb[k][0])
    expected = tum_associate([depth[k][0] for k in d_names], [rgb[k][0] for k in r_names], 0.0, 0.02)
    d_by_t = {depth[k][0]: k for k in d_names}
    r_by_t = {rgb[k][0]: k for k in r_names}
    assert seq.num_frames == len(expected) == 19
    for t, (dt, rt) in enumerate(expected):
        np.testing.assert_array_equal(seq.raw_depth[0, t, 0].numpy(), depth[d_by_t[dt]][1])
        np.testing.assert_array_equal(seq.rgb[0, t].permute(1, 2, 0).numpy(), rgb[r_by_t[rt]][1])
        assert seq.timestamps[0, t].item() == dt
    assert seq.meta["unmatched"] == [d_names[0]]  # the first depth frame has no colour partner
    assert seq.fps == pytest.approx(30, rel=0.02)
    # no dkpos.json: the Kinect defaults, rescaled to the 8x6 frames
    cam = KinectV1()
    assert seq.camera.fx == pytest.approx(cam.fx * 8 / 640) and seq.camera.cy == pytest.approx(
        (cam.cy + 0.5) * 6 / 480 - 0.5
    )
    assert (seq.camera.width, seq.camera.height) == (8, 6) and seq.ground_truth == {}


def test_camera_and_fps_overrides(tmp_path, seq):
    write_freenect(seq, tmp_path, sidecar=False)
    cam = KinectV1(fx=10.0, fy=10.0, cx=7.5, cy=5.5, width=16, height=12)
    back = read_freenect(tmp_path, cam, fps=15.0)
    assert back.camera == cam and back.fps == 15.0
    torch.testing.assert_close(back.timestamps, seq.times()[:1], atol=1e-6, rtol=0)
    with pytest.raises(RecordingError, match="wrong size: 16x12, expected 640x480"):
        read_freenect(tmp_path, KinectV1())


# ---- malformed recordings ---------------------------------------------------------------------------------


def test_missing_index(tmp_path, seq):
    write_freenect(seq, tmp_path)
    (tmp_path / "INDEX.txt").unlink()
    with pytest.raises(RecordingError, match="INDEX.txt: missing"):
        detect_format(tmp_path)
    with pytest.raises(RecordingError, match="INDEX.txt: missing"):
        read_freenect(tmp_path)
    with pytest.raises(RecordingError, match="does not exist"):
        read_freenect(tmp_path / "nope")


def _names(folder):
    return (folder / "INDEX.txt").read_text().splitlines()


def test_truncated_pgm_is_skipped_and_reported(tmp_path, seq):
    write_freenect(seq, tmp_path)
    victim = tmp_path / _names(tmp_path)[4]  # depth of frame 2
    victim.write_bytes(victim.read_bytes()[:-7])
    with pytest.warns(RecordingWarning, match=re.escape(victim.name)):
        back = read_freenect(tmp_path)
    assert back.meta["frame_indices"].tolist() == [0, 1, 3, 4]
    assert torch.equal(back.raw_depth, seq.raw_depth[:1, [0, 1, 3, 4]])
    assert torch.equal(back.ground_truth["eec_px"], seq.ground_truth["eec_px"][:1, [0, 1, 3, 4]])
    (skip,) = back.meta["skipped_frames"]
    assert skip["frame"] == 2 and skip["file"] == str(victim) and "truncated" in skip["reason"]
    with pytest.raises(FrameError, match="truncated"):
        read_freenect(tmp_path, on_error="raise")


@pytest.mark.parametrize(
    "corrupt, reason",
    [
        (lambda p: p.write_bytes(b"P5 16 12 255\n" + bytes(192)), "wrong bit depth: 8-bit PGM"),
        (lambda p: p.write_bytes(b"P5 16 12 65535\n" + np.full(192, 3000, "<u2").tobytes()), "exceed 11-bit"),
        (lambda p: p.write_bytes(b"P5 8 12 65535\n" + bytes(192)), "wrong size: 8x12, expected 16x12"),
        (lambda p: p.unlink(), "file is missing"),
        (lambda p: p.write_bytes(b""), "not a netpbm file"),
    ],
)
def test_bad_depth_frames(tmp_path, seq, corrupt, reason):
    write_freenect(seq, tmp_path)
    victim = tmp_path / _names(tmp_path)[0]
    corrupt(victim)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        back = read_freenect(tmp_path)
    assert back.meta["frame_indices"].tolist() == [1, 2, 3, 4]
    assert reason in back.meta["skipped_frames"][0]["reason"]
    assert back.meta["skipped_frames"][0]["file"] == str(victim)


def test_wrong_size_rgb_without_sidecar_uses_first_frame_size(tmp_path, seq):
    write_freenect(seq, tmp_path, sidecar=False)
    victim = tmp_path / _names(tmp_path)[7]  # rgb of frame 3
    victim.write_bytes(b"P6 4 4 255\n" + bytes(48))
    with pytest.warns(RecordingWarning):
        back = read_freenect(tmp_path)
    assert back.meta["frame_indices"].tolist() == [0, 1, 2, 4]
    assert "wrong size: 4x4, expected 16x12" in back.meta["skipped_frames"][0]["reason"]


def test_extra_files_and_bad_index_lines(tmp_path, seq):
    write_freenect(seq, tmp_path)
    stray = tmp_path / "d-99.000000-99.pgm"
    stray.write_bytes(b"P5 16 12 65535\n" + bytes(384))
    with pytest.warns(RecordingWarning, match="not in the index"):
        back = read_freenect(tmp_path)
    assert back.meta["extra_files"] == [str(stray)] and back.num_frames == 5
    with pytest.raises(RecordingError, match="d-99.000000-99.pgm: not listed in"):
        read_freenect(tmp_path, on_error="raise")
    stray.unlink()
    with open(tmp_path / "INDEX.txt", "a") as f:
        f.write("garbage line\n\nd-1.0-2.ppm\n")
    with pytest.warns(RecordingWarning, match="bad index line"):
        back = read_freenect(tmp_path)
    assert len(back.meta["bad_index_lines"]) == 2 and "INDEX.txt:11: cannot parse" in back.meta["bad_index_lines"][0]
    assert "should end in .pgm" in back.meta["bad_index_lines"][1]
    with pytest.raises(RecordingError, match="INDEX.txt:11"):
        read_freenect(tmp_path, on_error="raise")


def test_no_pairs_or_one_stream_only(tmp_path, seq, rng):
    _record_like_libfreenect(tmp_path / "rec", rng)  # colour lags depth by about 12 ms
    with pytest.raises(RecordingError, match="no RGB frame within 0.002 s"):
        read_freenect(tmp_path / "rec", max_time_difference=0.002)
    write_freenect(seq, tmp_path)
    names = _names(tmp_path)
    (tmp_path / "INDEX.txt").write_text("".join(n + "\n" for n in names if n.startswith("d-")))
    with pytest.raises(RecordingError, match="lists 5 depth and 0 RGB frames"):
        read_freenect(tmp_path)


def test_lazy_open_and_overwrite(tmp_path, seq):
    write_freenect(seq, tmp_path)
    rec = open_freenect(tmp_path)
    assert len(rec) == 5 and torch.equal(rec[-1].raw_depth, seq.raw_depth[0, 4])
    with pytest.raises(RecordingError, match="already there"):
        write_freenect(seq, tmp_path)
    short = make_sequence(T=2, seed=3)
    write_freenect(short, tmp_path, overwrite=True)
    back = read_freenect(tmp_path)  # the five old frames are gone, not reported as extra files
    assert "extra_files" not in back.meta and torch.equal(back.raw_depth, short.raw_depth[:1])
    assert len(list(tmp_path.glob("*.p?m"))) == 4


def test_writer_rejects_negative_times(tmp_path):
    seq = make_sequence(timestamps=True)
    seq.timestamps = seq.timestamps - 1e10
    with pytest.raises(ValueError, match="non-negative"):
        write_freenect(seq, tmp_path)
    with pytest.raises(ValueError, match="byteorder"):
        write_freenect(make_sequence(), tmp_path, byteorder="pdp")


def test_metric_depth_is_recorded_as_the_nearest_raw_step(tmp_path):
    g = torch.Generator().manual_seed(2)
    depth = torch.rand(1, 3, 1, 12, 16, generator=g, dtype=torch.float64) * 6 + 0.3  # beyond the model's 5 m too
    rgb = torch.randint(0, 256, (1, 3, 3, 12, 16), generator=g, dtype=torch.uint8)
    cam = KinectV1(width=16, height=12)
    write_recording(RGBDSequence(rgb, None, cam, depth=depth), tmp_path / "rec", "freenect")
    back = read_recording(tmp_path / "rec")
    assert torch.equal(back.raw_depth, depth_to_raw(depth.float(), cam))  # 2047 where the model has no step
    tum = KinectV1(width=16, height=12, depth=DepthModel.metric(5000.0))
    with pytest.raises(ValueError, match="libfreenect records raw readings"):
        write_recording(RGBDSequence(rgb, None, tum, depth=depth), tmp_path / "tum", "freenect")
