"""The real captures of tests/data/real (see its README.md) read as the reference libraries read them: the TUM frame
in metres as its PNG says (and as Open3D's TUM conversion), the NYU v2 raw frame as Open3D's NYU conversion, the PCL
cloud as Open3D's PCD reader."""

import shutil
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
import torch

from dkpos.geometry.camera import DepthModel
from dkpos.geometry.cameras import camera_preset
from dkpos.io import RecordingError, read_recording
from dkpos.io.images import read_pgm_raw_depth

REAL = Path(__file__).resolve().parents[1] / "data" / "real"
TUM, NYU, PCL = REAL / "open3d-tum", REAL / "open3d-nyu", REAL / "pcl-kinect"


@pytest.fixture(scope="module")
def tum(tmp_path_factory):
    """The TUM frame laid out as a TUM RGB-D folder (the benchmark names files by time)."""
    folder = tmp_path_factory.mktemp("tum")
    (folder / "rgb").mkdir()
    (folder / "depth").mkdir()
    shutil.copy(TUM / "TUM_color.png", folder / "rgb/1305031102.175304.png")
    shutil.copy(TUM / "TUM_depth.png", folder / "depth/1305031102.160407.png")
    (folder / "rgb.txt").write_text("# color images\n1305031102.175304 rgb/1305031102.175304.png\n")
    (folder / "depth.txt").write_text("# depth maps\n1305031102.160407 depth/1305031102.160407.png\n")
    return read_recording(folder)


def test_the_tum_frame_reads_in_metres(tum):
    png = cv2.imread(str(TUM / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (480, 640)
    assert tum.raw_depth is None and tum.meta["format"] == "tum"
    ref = np.where(png == 0, np.nan, png / 5000.0).astype(np.float32)  # TUM: 5000 units per metre, 0 = none
    np.testing.assert_array_equal(tum.depth[0, 0, 0].numpy(), ref)
    far = (png > 5 * 5000).sum()
    assert far > 0 and int((tum.depth > 5.0).sum()) == far  # past the Kinect raw model's 5 m: kept
    bgr = cv2.imread(str(TUM / "TUM_color.png"), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(tum.rgb[0, 0].permute(1, 2, 0).numpy(), bgr[..., ::-1])
    assert tum.camera == camera_preset("tum")  # the intrinsics TUM documents for its registered depth


def test_the_tum_frame_reads_like_open3ds_tum_conversion(tum):
    color = o3d.io.read_image(str(TUM / "TUM_color.png"))
    depth = o3d.io.read_image(str(TUM / "TUM_depth.png"))
    rgbd = o3d.geometry.RGBDImage.create_from_tum_format(color, depth, convert_rgb_to_intensity=False)
    ref = np.asarray(rgbd.depth)  # float32 metres, 0 for none and past Open3D's 4 m truncation
    ours = tum.depth[0, 0, 0].numpy()
    kept = ref > 0
    np.testing.assert_array_equal(ours[kept], ref[kept])
    assert np.all(np.isnan(ours[~kept]) | (ours[~kept] > 4.0))


@pytest.fixture(scope="module")
def nyu(tmp_path_factory):
    """The NYU v2 raw frame as the libfreenect recording it was dumped from (r-/d- files and INDEX.txt)."""
    folder = tmp_path_factory.mktemp("nyu")
    shutil.copy(NYU / "NYU_depth.pgm", folder / "d-1.000000-0.pgm")
    shutil.copy(NYU / "NYU_color.ppm", folder / "r-1.000000-0.ppm")
    (folder / "INDEX.txt").write_text("d-1.000000-0.pgm\nr-1.000000-0.ppm\n")
    return read_recording(folder, camera=camera_preset("nyu_v2"))


def _open3d_nyu():
    """Open3D's NYU path as its tutorial runs it: the PGM's samples read big-endian (its header's netpbm
    order), then create_from_nyu_format swaps the bytes and applies NYU's calibration."""
    data = (NYU / "NYU_depth.pgm").read_bytes()
    assert data[:2] == b"P5"  # the samples are the file's last 640 x 480 x 2 bytes, behind the header
    raw_be = np.frombuffer(data, dtype=">u2", count=640 * 480, offset=len(data) - 640 * 480 * 2).reshape(480, 640)
    color = cv2.imread(str(NYU / "NYU_color.ppm"), cv2.IMREAD_COLOR)[..., ::-1].copy()
    rgbd = o3d.geometry.RGBDImage.create_from_nyu_format(
        o3d.geometry.Image(color), o3d.geometry.Image(raw_be.astype(np.uint16)), convert_rgb_to_intensity=False
    )
    return raw_be.byteswap(), np.asarray(rgbd.depth)


def test_the_nyu_frame_reads_like_open3ds_nyu_conversion(nyu):
    raw, ref = _open3d_nyu()
    assert nyu.raw_depth is not None and torch.equal(nyu.raw_depth[0, 0, 0], torch.from_numpy(raw.astype(np.int64)))
    assert 839 <= raw.min() and raw.max() == 2047  # little-endian 11-bit readings, as the README says
    ours = nyu.metric_depth(torch.float64)[0, 0, 0].numpy()
    kept = ref > 0
    # Open3D rounds to the millimetre (0.5 mm) and stores float32 (2.5e-7 relative)
    np.testing.assert_allclose(ours[kept], ref[kept], rtol=0, atol=0.5e-3 + 2.5e-7 * 7)
    # what Open3D drops is "no reading" here, or past its 7 m truncation (NYU's own range reaches 10 m)
    assert np.all(np.isnan(ours[~kept]) | (ours[~kept] > 7.0 - 0.5e-3))
    closed = np.where(raw < 1092.5, 351.3 / (1092.5 - raw.astype(np.float64)), np.nan)
    closed = np.where((closed > 0) & (closed <= 10.0) & (raw != 2047), closed, np.nan)
    np.testing.assert_allclose(ours, closed, rtol=1e-14, equal_nan=True)  # NYU's formula, to round-off
    assert nyu.camera.depth == DepthModel.preset("nyu") and nyu.camera.fx == pytest.approx(582.62, abs=0.01)


def test_the_nyu_raw_frame_is_little_endian_as_libfreenect_writes():
    raw, order = read_pgm_raw_depth(NYU / "NYU_depth.pgm")
    ref, _ = _open3d_nyu()
    assert order == "little" and np.array_equal(raw, ref)


def test_the_pcl_cloud_as_a_recording_reads_like_open3d():
    seq = read_recording(PCL)  # a folder of .pcd files
    pc = o3d.io.read_point_cloud(
        str(PCL / "milk_cartoon_all_small_clorox.pcd"), remove_nan_points=False, remove_infinite_points=False
    )
    pts, cols = np.asarray(pc.points), np.asarray(pc.colors)
    z = pts[:, 2].reshape(480, 640)
    np.testing.assert_array_equal(seq.depth[0, 0, 0].numpy().astype(np.float64), z)  # NaN where Open3D's NaN
    np.testing.assert_array_equal(seq.rgb[0, 0].permute(1, 2, 0).reshape(-1, 3).numpy() / 255.0, cols)
    assert seq.meta["format"] == "pcd" and seq.camera.fx == pytest.approx(525.0, abs=1e-3)


def test_raw_readings_need_a_raw_depth_model(nyu):
    folder = Path(nyu.meta["source"])
    with pytest.raises(RecordingError, match="camera: a 'linear' depth model for the raw readings of"):
        read_recording(folder, camera=camera_preset("tum"))
