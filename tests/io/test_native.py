import json
import warnings

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from dkpos.geometry.camera import KinectV1
from dkpos.io import RecordingError, RecordingWarning, detect_format, read_recording
from dkpos.io.errors import FrameError
from dkpos.io.native import open_native, read_sequence, write_sequence
from dkpos.types import RGBDSequence
from tests.io.helpers import assert_same_truth, make_sequence


@pytest.mark.parametrize("index", [0, 1, -1])
@pytest.mark.parametrize("timestamps", [False, True])
def test_round_trip_is_exact(tmp_path, index, timestamps):
    seq = make_sequence(timestamps=timestamps)
    write_sequence(seq, tmp_path / "rec", index)
    back = read_sequence(tmp_path / "rec")
    ref = seq.select(slice(index % 2, index % 2 + 1))
    assert back.batch_size == 1
    assert torch.equal(back.rgb, ref.rgb) and back.rgb.dtype == torch.uint8
    assert torch.equal(back.raw_depth, ref.raw_depth) and back.raw_depth.dtype == torch.int64
    if timestamps:
        assert back.timestamps.dtype == torch.float64 and torch.equal(back.timestamps, ref.timestamps)
    else:
        assert back.timestamps is None
    assert back.camera == seq.camera and back.fps == seq.fps
    assert_same_truth(back.ground_truth, ref.ground_truth)
    assert back.meta["seed"] == 0 and back.meta["scene"] == "synthetic"
    assert back.meta["skipped_frames"] == [] and back.meta["format"] == "native"
    assert detect_format(tmp_path / "rec") == "native"
    again = read_recording(tmp_path / "rec")
    assert torch.equal(again.raw_depth, back.raw_depth)


def test_files_are_standard_pngs_readable_by_opencv(tmp_path, seq):
    write_sequence(seq, tmp_path)
    manifest = json.loads((tmp_path / "sequence.json").read_text())
    for t, (rgb_name, depth_name) in enumerate(manifest["frames"]):
        bgr = cv2.imread(str(tmp_path / rgb_name), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(bgr[..., ::-1], seq.rgb[0, t].permute(1, 2, 0).numpy())
        d = cv2.imread(str(tmp_path / depth_name), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16
        np.testing.assert_array_equal(d, seq.raw_depth[0, t, 0].numpy())


def test_float_rgb_is_quantised_like_numpy(tmp_path):
    seq = make_sequence(B=1, T=3)
    f = torch.rand(seq.rgb.shape, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    fseq = RGBDSequence(f, seq.raw_depth, seq.camera)
    write_sequence(fseq, tmp_path)
    back = read_sequence(tmp_path)
    np.testing.assert_array_equal(back.rgb.numpy(), np.round(f.numpy() * 255).astype(np.uint8))


def test_meta_and_float16_survive(tmp_path):
    seq = make_sequence(B=1, T=3)
    seq.ground_truth["half"] = torch.randn(1, 3, 2).half()
    seq.ground_truth["flags"] = torch.tensor([[True, False, True]])
    seq.meta.update(path=tmp_path, nested={"a": [1, 2.5, None]}, arr=np.arange(4), obj=object())
    write_sequence(seq, tmp_path / "r")
    back = read_sequence(tmp_path / "r")
    assert torch.equal(back.ground_truth["half"], seq.ground_truth["half"])
    assert torch.equal(back.ground_truth["flags"], seq.ground_truth["flags"])
    assert back.meta["path"] == str(tmp_path) and back.meta["nested"] == {"a": [1, 2.5, None]}
    assert torch.equal(back.meta["arr"], torch.arange(4))
    assert "obj" not in back.meta
    assert json.loads((tmp_path / "r" / "sequence.json").read_text())["meta_dropped"] == ["obj"]


def test_start_stop_select_frames_and_truth(tmp_path, seq):
    write_sequence(seq, tmp_path)
    back = read_sequence(tmp_path, start=1, stop=4)
    assert torch.equal(back.rgb, seq.rgb[:1, 1:4])
    assert torch.equal(back.ground_truth["q"], seq.ground_truth["q"][:1, 1:4])
    assert torch.equal(back.ground_truth["tc_base"], seq.ground_truth["tc_base"][:1])
    # frames no longer start at 0, so the implicit times become explicit
    torch.testing.assert_close(back.timestamps, torch.tensor([[1, 2, 3]], dtype=torch.float64) / 30, rtol=0, atol=0)
    assert back.meta["frame_indices"].tolist() == [1, 2, 3]


def test_camera_argument_overrides_stored(tmp_path, seq):
    write_sequence(seq, tmp_path)
    cam = KinectV1(fx=500.0, width=16, height=12).with_depth_model("burrus")
    assert read_sequence(tmp_path, camera=cam).camera == cam


def test_lazy_open_reads_nothing_until_asked(tmp_path, seq):
    write_sequence(seq, tmp_path)
    rec = open_native(tmp_path)
    (tmp_path / "rgb" / "000004.png").unlink()  # lazily: opening succeeded, reading frame 4 fails
    assert len(rec) == 5
    assert torch.equal(rec[2].rgb, seq.rgb[0, 2])
    with pytest.raises(FrameError, match="000004.png: file is missing"):
        rec[4]


# ---- malformed recordings ---------------------------------------------------------------------------------


def test_native_frames_without_manifest_are_not_mistaken_for_tum(tmp_path, seq):
    write_sequence(seq, tmp_path)
    (tmp_path / "sequence.json").unlink()
    with pytest.raises(RecordingError, match="sequence.json: missing .*dkpos native recording"):
        read_recording(tmp_path)


def test_missing_folder_and_manifest(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        read_sequence(tmp_path / "nope")
    with pytest.raises(RecordingError, match="sequence.json: missing"):
        read_sequence(tmp_path)
    (tmp_path / "f").write_text("x")
    with pytest.raises(RecordingError, match="got a file"):
        read_sequence(tmp_path / "f")


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda m: m.update(version=99), "unsupported manifest version 99"),
        (lambda m: m.update(format="other"), "not a dkpos manifest"),
        (lambda m: m.pop("camera"), "missing key 'camera'"),
        (lambda m: m.update(num_frames=4), "5 frames listed, num_frames says 4"),
        (lambda m: m.update(timestamps=[0.0]), "'timestamps' must be null or 5 numbers"),
        (lambda m: m["ground_truth"]["q"].update(data=[1.0]), "expected 25 values"),
        (lambda m: m["camera"].update(bogus=1), "bad camera"),
        (lambda m: m["frames"].__setitem__(0, "x"), r"frames\[0\] must be"),
    ],
)
def test_malformed_manifest_is_rejected_naming_the_file(tmp_path, seq, edit, message):
    write_sequence(seq, tmp_path)
    path = tmp_path / "sequence.json"
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m))
    with pytest.raises(RecordingError, match=message) as info:
        read_sequence(tmp_path)
    assert "sequence.json" in str(info.value)


def test_invalid_json_and_missing_npy(tmp_path, seq):
    write_sequence(seq, tmp_path)
    (tmp_path / "ground_truth" / "depth.npy").unlink()
    with pytest.raises(RecordingError, match="depth.npy: missing"):
        read_sequence(tmp_path)
    (tmp_path / "sequence.json").write_text("{not json")
    with pytest.raises(RecordingError, match="sequence.json: not valid JSON"):
        read_sequence(tmp_path)


def test_corrupt_frames_are_skipped_and_reported(tmp_path, seq):
    write_sequence(seq, tmp_path)
    data = (tmp_path / "depth" / "000001.png").read_bytes()
    (tmp_path / "depth" / "000001.png").write_bytes(data[: len(data) // 2])  # truncated PNG
    Image.fromarray(np.zeros((12, 16), np.uint8)).save(tmp_path / "depth" / "000002.png")  # 8-bit
    Image.fromarray(np.zeros((10, 16, 3), np.uint8)).save(tmp_path / "rgb" / "000003.png")  # wrong size
    with pytest.warns(RecordingWarning, match="skipped 3 corrupt frame"):
        back = read_sequence(tmp_path)
    assert back.meta["frame_indices"].tolist() == [0, 4]
    assert torch.equal(back.rgb, seq.rgb[:1, [0, 4]])
    assert torch.equal(back.ground_truth["q"], seq.ground_truth["q"][:1, [0, 4]])
    skipped = {s["frame"]: s for s in back.meta["skipped_frames"]}
    assert skipped[1]["file"].endswith("depth/000001.png") and "unreadable" in skipped[1]["reason"]
    assert "wrong bit depth" in skipped[2]["reason"]
    assert skipped[3]["file"].endswith("rgb/000003.png") and "wrong size" in skipped[3]["reason"]
    torch.testing.assert_close(back.timestamps, torch.tensor([[0.0, 4 / 30]], dtype=torch.float64))
    with pytest.raises(FrameError, match="000001.png"):
        read_sequence(tmp_path, on_error="raise")


def test_depth_beyond_11_bits_is_wrong_bit_depth(tmp_path, seq):
    write_sequence(seq, tmp_path)
    Image.fromarray(np.full((12, 16), 4000, np.uint16)).save(tmp_path / "depth" / "000000.png")
    with pytest.raises(FrameError, match="000000.png: wrong bit depth"):
        read_sequence(tmp_path, on_error="raise")


def test_all_frames_corrupt_is_an_error(tmp_path, seq):
    write_sequence(seq, tmp_path)
    for f in (tmp_path / "rgb").iterdir():
        f.write_bytes(b"garbage")
    with warnings.catch_warnings(), pytest.raises(RecordingError, match="no readable frame"):
        warnings.simplefilter("ignore")
        read_sequence(tmp_path)


def test_extra_files_are_reported_or_rejected(tmp_path, seq):
    write_sequence(seq, tmp_path)
    (tmp_path / "rgb" / "stray.png").write_bytes(b"")
    with pytest.warns(RecordingWarning, match="not in the manifest"):
        back = read_sequence(tmp_path)
    assert back.meta["extra_files"][0].endswith("stray.png")
    with pytest.raises(RecordingError, match="stray.png: not listed"):
        read_sequence(tmp_path, on_error="raise")


def test_writer_refuses_to_overwrite_unless_asked(tmp_path, seq):
    write_sequence(seq, tmp_path, 0)
    with pytest.raises(RecordingError, match="already there"):
        write_sequence(seq, tmp_path, 1)
    short = make_sequence(T=2, seed=5)
    write_sequence(short, tmp_path, 1, overwrite=True)
    back = read_sequence(tmp_path)  # no stale frames 2..4 remain as "extra files"
    assert "extra_files" not in back.meta
    assert torch.equal(back.raw_depth, short.raw_depth[1:2])


def test_writer_input_checks(tmp_path, seq):
    with pytest.raises(TypeError, match="seq: expected an RGBDSequence"):
        write_sequence(seq.rgb, tmp_path)
    with pytest.raises(ValueError, match="index: 2 out of range"):
        write_sequence(seq, tmp_path, 2)
    with pytest.raises(ValueError, match="raw_depth: expected 11-bit"):
        RGBDSequence(seq.rgb, seq.raw_depth + 2048, seq.camera)
    bad = seq.select(slice(0, 1))
    bad.raw_depth = bad.raw_depth + 2048  # a field assigned after construction: the writer checks it again
    with pytest.raises(ValueError, match="seq.raw_depth: expected 11-bit"):
        write_sequence(bad, tmp_path)
    with pytest.raises(ValueError, match="compress_level"):
        write_sequence(seq, tmp_path, compress_level=11)
    (tmp_path / "file").write_text("")
    with pytest.raises(RecordingError, match="not a folder"):
        write_sequence(seq, tmp_path / "file")


@pytest.mark.parametrize("fmt", ["native", "freenect", "tum"])
def test_timestamp_dtype_survives(tmp_path, fmt):
    from dkpos.io import write_recording

    seq = make_sequence(B=1)
    seq.timestamps = (torch.arange(5, dtype=torch.float32) * 0.0333)[None]
    write_recording(seq, tmp_path, fmt)
    back = read_recording(tmp_path)
    assert back.timestamps.dtype == torch.float32 and torch.equal(back.timestamps, seq.timestamps)
    bad = make_sequence(B=1)
    bad.timestamps = torch.arange(5)[None]
    with pytest.raises(TypeError, match="seq.timestamps: expected float"):
        write_recording(bad, tmp_path / "bad", fmt)


def test_metric_depth_round_trips_exactly(tmp_path):
    g = torch.Generator().manual_seed(3)
    depth = torch.rand(1, 4, 1, 12, 16, generator=g) * 9 + 0.3
    depth[:, :, :, 2, :5] = float("nan")
    rgb = torch.randint(0, 256, (1, 4, 3, 12, 16), generator=g, dtype=torch.uint8)
    seq = RGBDSequence(rgb, None, KinectV1(width=16, height=12), depth=depth)
    write_sequence(seq, tmp_path / "rec")
    assert sorted(p.name for p in (tmp_path / "rec/depth").iterdir())[0] == "000000.npy"
    back = read_sequence(tmp_path / "rec")
    assert back.raw_depth is None and back.depth.dtype == torch.float32
    assert torch.equal(back.depth.nan_to_num(-1), depth.nan_to_num(-1)) and torch.equal(back.rgb, rgb)
    np.save(tmp_path / "rec/depth/000001.npy", np.full((12, 16), -2.0, np.float32))  # no depth in metres
    np.save(tmp_path / "rec/depth/000002.npy", np.zeros((12, 16), np.float64))  # not float32
    (tmp_path / "rec/depth/000003.npy").write_bytes((tmp_path / "rec/depth/000000.npy").read_bytes()[:-8])
    with pytest.warns(RecordingWarning):
        part = read_sequence(tmp_path / "rec")
    reasons = {s["frame"]: s["reason"] for s in part.meta["skipped_frames"]}
    assert part.meta["frame_indices"].tolist() == [0] and sorted(reasons) == [1, 2, 3]
    assert "depth: expected metric depth" in reasons[1] and "float32" in reasons[2] and "truncated" in reasons[3]
