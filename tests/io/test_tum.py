import math
import warnings

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dkpos.geometry.camera import DepthModel, KinectV1
from dkpos.io import RecordingError, RecordingWarning, detect_format, read_recording
from dkpos.io.errors import FrameError
from dkpos.io.tum import (
    depth_to_tum_lut,
    matrix_to_quaternion,
    quaternion_to_matrix,
    read_tum,
    write_tum,
)
from dkpos.types import RGBDSequence
from tests.io.helpers import assert_same_truth, make_sequence
from tests.io.test_associate import tum_associate


def paper_depth(raw):
    """The paper's depth model, d = K tan(H raw + L) - O (m), NaN outside [0.4, 5] m or past the pole."""
    raw = np.asarray(raw, dtype=np.float64)
    arg = 3.5e-4 * raw + 1.18
    d = np.where(arg < np.pi / 2, 0.1236 * np.tan(np.where(arg < np.pi / 2, arg, 0.0)) - 0.037, np.nan)
    return np.where((raw != 2047) & (d >= 0.4) & (d <= 5.0), d, np.nan)


def test_raw_readings_are_written_as_the_models_metres():
    cam = KinectV1()
    raw = np.arange(2048)
    png = depth_to_tum_lut(cam)[raw]
    d = paper_depth(raw)
    # torch's tan and numpy's differ in the last bits (SIMD vs libm), a few 1e-12 of d * 5000; the rounded PNG
    # values are equal exactly because no d * 5000 comes within 1e-4 of a rounding boundary (half-integer)
    frac = np.nan_to_num(d) * 5000 % 1
    assert np.abs(frac - 0.5).min() > 1e-4
    np.testing.assert_array_equal(png, np.where(np.isnan(d), 0, np.round(np.nan_to_num(d) * 5000)).astype(np.uint16))


def _png_folder(folder, pngs, rng):
    """A TUM folder written with OpenCV (not our writer): one colour and one depth PNG per frame."""
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    h, w = pngs[0].shape
    lines = {"rgb": [], "depth": []}
    for t, d in enumerate(pngs):
        stamp = f"{1305031102.175304 + t / 30:.6f}"
        cv2.imwrite(str(folder / f"rgb/{stamp}.png"), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        cv2.imwrite(str(folder / f"depth/{stamp}.png"), d)
        for k in lines:
            lines[k].append(f"{stamp} {k}/{stamp}.png")
    for k, v in lines.items():
        (folder / f"{k}.txt").write_text("# list\n" + "\n".join(v) + "\n")


def test_the_reader_keeps_tum_depth_metric(tmp_path, rng):
    # every 16-bit value, beyond the Kinect raw model's 5 m too, in two frames
    values = np.arange(65536, dtype=np.uint16)
    rng.shuffle(values)
    pngs = list(values.reshape(2, 128, 256))
    _png_folder(tmp_path, pngs, rng)
    seq = read_tum(tmp_path)
    assert seq.raw_depth is None and seq.depth.dtype == torch.float32 and seq.depth.shape == (1, 2, 1, 128, 256)
    for t, png in enumerate(pngs):
        ref = np.where(png == 0, np.nan, png / 5000.0).astype(np.float32)  # metres, rounded once to float32
        np.testing.assert_array_equal(seq.depth[0, t, 0].numpy(), ref)
    assert float(np.nanmax(seq.depth.numpy())) == np.float32(65535 / 5000)
    assert seq.camera.depth == DepthModel.metric(5000.0) and seq.metric_depth() is seq.depth
    back = read_tum(tmp_path, depth_scale=1000.0)  # a millimetre depth image
    np.testing.assert_array_equal(
        back.depth[0, 0, 0].numpy(), np.where(pngs[0] == 0, np.nan, pngs[0] / 1000.0).astype(np.float32)
    )
    assert back.camera.depth == DepthModel.metric(1000.0)


def test_round_trip(tmp_path):
    seq = make_sequence(timestamps=True)
    write_tum(seq, tmp_path, 1)
    assert detect_format(tmp_path) == "tum"
    back = read_recording(tmp_path)
    ref = seq.select(slice(1, 2))
    assert torch.equal(back.rgb, ref.rgb) and back.raw_depth is None
    d = paper_depth(ref.raw_depth.numpy())
    got = back.depth.numpy()
    np.testing.assert_array_equal(np.isnan(got), np.isnan(d))
    # the PNG's unit is 0.2 mm: half of it, plus float32's rounding of metres up to 5 m (2.4e-7 m)
    np.testing.assert_allclose(got[~np.isnan(d)], d[~np.isnan(d)], rtol=0, atol=1e-4 + 5e-7)
    assert torch.equal(back.timestamps, ref.timestamps) and back.camera == seq.camera
    assert_same_truth(back.ground_truth, ref.ground_truth)


def test_metric_round_trip_within_the_png_unit_and_past_5_m(tmp_path, rng):
    H, W = 12, 16
    depth = rng.uniform(0.3, 13.0, (1, 3, 1, H, W)).astype(np.float32)
    depth[..., 0, :] = np.nan
    depth[0, 0, 0, 5, 5] = 13.107  # the largest depth the 16-bit PNG holds at 5000 units per metre
    rgb = torch.from_numpy(rng.integers(0, 256, (1, 3, 3, H, W), dtype=np.uint8))
    cam = KinectV1(width=W, height=H, depth=DepthModel.metric(5000.0))
    seq = RGBDSequence(rgb, None, cam, depth=torch.from_numpy(depth))
    write_tum(seq, tmp_path, sidecar=False)
    back = read_recording(tmp_path)
    got = back.depth.numpy()
    np.testing.assert_array_equal(np.isnan(got), np.isnan(depth))
    ok = ~np.isnan(depth)
    # half the 0.2 mm unit, plus float32 rounding at 13 m (4.8e-7 m) of both the input and the result
    assert np.abs(got[ok] - depth[ok]).max() <= 1e-4 + 2e-6
    assert (depth[ok] > 5.0).mean() > 0.5 and np.isfinite(got[depth > 5.0]).all()  # nothing past 5 m is lost
    # with dkpos.json: the camera's unbounded metric range (max_depth inf) survives the JSON manifest too
    side = read_recording(write_tum(seq, tmp_path / "side"))
    assert side.camera == cam and side.camera.depth.max_depth == math.inf
    assert torch.equal(side.depth.nan_to_num(-1), back.depth.nan_to_num(-1))
    too_far = RGBDSequence(rgb, None, cam, depth=torch.from_numpy(np.full_like(depth, 13.2)))
    with pytest.raises(ValueError, match="past 16 bits"):
        write_tum(too_far, tmp_path / "far")


def test_written_files_are_tum_pngs(tmp_path, seq):
    write_tum(seq, tmp_path)
    lines = [ln for ln in (tmp_path / "depth.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == 5
    for t, line in enumerate(lines):
        stamp, name = line.split()
        assert name == f"depth/{stamp}.png" and float(stamp) == pytest.approx(t / 30, abs=1e-6)
        png = cv2.imread(str(tmp_path / name), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16
        d = paper_depth(seq.raw_depth[0, t, 0].numpy())
        # exact: raw readings are 0..2047, whose rounding margin the metric round-trip test checks
        np.testing.assert_array_equal(png, np.round(np.nan_to_num(d) * 5000))
    rgb_line = [ln for ln in (tmp_path / "rgb.txt").read_text().splitlines() if not ln.startswith("#")][2]
    bgr = cv2.imread(str(tmp_path / rgb_line.split()[1]))
    np.testing.assert_array_equal(bgr[..., ::-1], seq.rgb[0, 2].permute(1, 2, 0).numpy())


def test_quaternions_match_scipy():
    R = Rotation.random(200, random_state=3)
    R = Rotation.concatenate([R, Rotation.from_rotvec([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi]])])
    q = matrix_to_quaternion(R.as_matrix())
    ref = R.as_quat()  # (x, y, z, w), the TUM order
    ref = np.where(ref[:, 3:] < 0, -ref, ref)
    np.testing.assert_allclose(np.abs(q), np.abs(ref), atol=1e-12)  # sign of w = 0 quaternions is free
    np.testing.assert_allclose(quaternion_to_matrix(q), R.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(ref * 3.0), R.as_matrix(), atol=1e-12)


def _tum_like_folder(folder, rng, n=12, w=8, h=6):
    """A folder laid out as the TUM benchmark's (written with OpenCV, not our writer), depth at other instants
    than colour, a dropped colour frame, and a 100 Hz motion-capture trajectory."""
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    t0 = 1305031102.175304
    rgb_t = t0 + np.arange(n) / 30 + 0.004
    rgb_t = np.delete(rgb_t, 5)
    depth_t = t0 + np.arange(n) / 30 + rng.normal(0, 0.002, n)
    frames = {}
    rgb_lines, depth_lines = [], []
    for t in rgb_t:
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / f"rgb/{t:.6f}.png"), img[..., ::-1])
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        frames[f"{t:.6f}"] = img
    for t in depth_t:
        d = rng.integers(2500, 20000, (h, w)).astype(np.uint16)
        d[0, :3] = 0
        cv2.imwrite(str(folder / f"depth/{t:.6f}.png"), d)
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png")
        frames[f"{t:.6f}"] = d
    head = "# color images\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n# timestamp filename\n"
    (folder / "rgb.txt").write_text(head + "\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text(head.replace("color images", "depth maps") + "\n".join(depth_lines) + "\n")
    gt_t = t0 - 0.1 + np.arange(int(n / 30 * 100) + 20) / 100
    quats = Rotation.random(len(gt_t), random_state=4).as_quat()
    pos = rng.normal(0, 1, (len(gt_t), 3))
    (folder / "groundtruth.txt").write_text(
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n"
        + "".join(f"{t:.4f} " + " ".join(f"{v:.4f}" for v in (*p, *q)) + "\n" for t, p, q in zip(gt_t, pos, quats))
    )
    return rgb_t, depth_t, frames, (np.round(gt_t, 4), np.round(pos, 4), np.round(quats, 4))


def test_reads_a_tum_benchmark_folder(tmp_path, rng):
    rgb_t, depth_t, frames, (gt_t, pos, quats) = _tum_like_folder(tmp_path, rng)
    with pytest.warns(RecordingWarning, match="unpaired"):
        seq = read_tum(tmp_path)
    r_vals = [float(f"{t:.6f}") for t in rgb_t]
    d_vals = [float(f"{t:.6f}") for t in depth_t]
    expected = tum_associate(r_vals, d_vals, 0.0, 0.02)  # associate.py rgb.txt depth.txt
    expected = sorted((d, r) for r, d in expected)
    assert seq.num_frames == len(expected) == 11
    # TUM's documented 525/525/319.5/239.5, scaled to the 8x6 frames, with its metric depth
    assert seq.camera == KinectV1(
        fx=525 * 8 / 640,
        fy=525 * 6 / 480,
        cx=8 / 2 - 0.5,
        cy=6 / 2 - 0.5,
        width=8,
        height=6,
        depth=DepthModel.metric(5000.0),
    )
    for t, (d, r) in enumerate(expected):
        np.testing.assert_array_equal(seq.rgb[0, t].permute(1, 2, 0).numpy(), frames[f"{r:.6f}"])
        png = frames[f"{d:.6f}"]
        assert seq.timestamps[0, t].item() == d
        np.testing.assert_array_equal(
            seq.depth[0, t, 0].numpy(), np.where(png == 0, np.nan, png / 5000).astype(np.float32)
        )
        # the motion-capture pose nearest in time
        k = int(np.argmin(np.abs(gt_t - d)))
        T = seq.ground_truth["T_world_cam"][0, t].numpy()
        np.testing.assert_allclose(T[:3, 3], pos[k], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], Rotation.from_quat(quats[k]).as_matrix(), atol=1e-12)


def test_tum_folder_without_lists_uses_file_names(tmp_path, rng):
    _tum_like_folder(tmp_path, rng)
    (tmp_path / "rgb.txt").unlink()
    (tmp_path / "depth.txt").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        seq = read_tum(tmp_path)
    assert seq.num_frames == 11 and any("no rgb.txt" in n for n in seq.meta["notes"])


# ---- malformed ----------------------------------------------------------------------------------------------


def test_missing_lists_and_folders(tmp_path):
    (tmp_path / "rgb").mkdir()
    with pytest.raises(RecordingError, match="depth.txt: missing, and no depth/ folder"):
        read_tum(tmp_path)
    with pytest.raises(RecordingError, match="cannot tell the recording format"):
        detect_format(tmp_path)


def test_bad_lines_and_bad_frames(tmp_path, seq):
    write_tum(seq, tmp_path)
    with open(tmp_path / "depth.txt", "a") as f:
        f.write("1.5\n")
    depth_names = [ln.split()[1] for ln in (tmp_path / "depth.txt").read_text().splitlines()[3:8]]
    cv2.imwrite(str(tmp_path / depth_names[1]), np.zeros((12, 16), np.uint8))  # 8-bit depth
    (tmp_path / depth_names[3]).write_bytes(b"\x89PNG\r\n")  # truncated
    with pytest.warns(RecordingWarning):
        back = read_tum(tmp_path)
    assert back.meta["frame_indices"].tolist() == [0, 2, 4]
    assert "depth.txt:9: cannot parse" in back.meta["bad_list_lines"][0]
    reasons = {s["frame"]: s["reason"] for s in back.meta["skipped_frames"]}
    assert "wrong bit depth" in reasons[1] and reasons.keys() == {1, 3}
    with pytest.raises(RecordingError, match="depth.txt:9"):
        read_tum(tmp_path, on_error="raise")


def test_extra_files_and_wrong_size(tmp_path, seq):
    write_tum(seq, tmp_path)
    cv2.imwrite(str(tmp_path / "rgb" / "9.000000.png"), np.zeros((12, 16, 3), np.uint8))
    with pytest.warns(RecordingWarning, match="1 unlisted file"):
        back = read_tum(tmp_path)
    assert back.meta["extra_files"] == [str(tmp_path / "rgb" / "9.000000.png")]
    with pytest.raises(RecordingError, match="9.000000.png: not listed"):
        read_tum(tmp_path, on_error="raise")
    (tmp_path / "rgb" / "9.000000.png").unlink()
    name = [ln.split()[1] for ln in (tmp_path / "rgb.txt").read_text().splitlines()[3:]][0]
    cv2.imwrite(str(tmp_path / name), np.zeros((5, 5, 3), np.uint8))
    with pytest.raises(FrameError, match="wrong size: 5x5, expected 16x12"):
        read_tum(tmp_path, on_error="raise")


def test_writer_checks(tmp_path):
    seq = make_sequence(timestamps=True)
    seq.timestamps[0, 1] = seq.timestamps[0, 0] + 1e-8
    with pytest.raises(ValueError, match="same %.6f time"):
        write_tum(seq, tmp_path)
    with pytest.raises(ValueError, match="depth_scale"):
        write_tum(make_sequence(), tmp_path, depth_scale=-1)
    with pytest.raises(ValueError, match="past 16 bits"):
        write_tum(make_sequence(), tmp_path, depth_scale=1e5)
    write_tum(make_sequence(), tmp_path)
    with pytest.raises(RecordingError, match="already there"):
        write_tum(make_sequence(), tmp_path)
    write_tum(make_sequence(T=2, seed=4), tmp_path, overwrite=True)
    assert len(list((tmp_path / "rgb").iterdir())) == 2 and not math.isnan(read_tum(tmp_path).fps)


def test_frames_without_a_nearby_pose_get_nan(tmp_path, rng):
    _tum_like_folder(tmp_path, rng)
    lines = (tmp_path / "groundtruth.txt").read_text().splitlines()
    head, rows = lines[:2], lines[2:]
    (tmp_path / "groundtruth.txt").write_text("\n".join(head + rows[:25]) + "\nnot a pose\n")  # poses end early
    with pytest.warns(RecordingWarning):
        seq = read_tum(tmp_path)
    T = seq.ground_truth["T_world_cam"][0]
    last_pose_t = float(rows[24].split()[0])
    has = ~torch.isnan(T).any(-1).any(-1)
    assert torch.equal(has, seq.timestamps[0] < last_pose_t + 0.02)
    assert has.any() and not has.all()
    assert any("cannot parse 'not a pose'" in m for m in seq.meta["bad_list_lines"])
