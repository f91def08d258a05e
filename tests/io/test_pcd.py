"""PCD files: read like Open3D (bit for bit), written so Open3D reads them back, LZF against liblzf (through
Open3D), the format as a recording, and bad files refused naming the file."""

import struct
import warnings
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dkpos.geometry.camera import KinectV1, backproject
from dkpos.geometry.open3d_interop import organized_from_open3d, organized_to_open3d
from dkpos.io import RecordingError, detect_format, read_recording, write_recording
from dkpos.io.errors import FrameError
from dkpos.io.pcd import (
    lzf_compress,
    lzf_decompress,
    open_pcd,
    pcd_sequence,
    read_pcd,
    read_pcd_header,
    write_pcd,
)
from dkpos.types import RGBDSequence

REAL = Path(__file__).resolve().parents[1] / "data" / "real" / "pcl-kinect" / "milk_cartoon_all_small_clorox.pcd"


def open3d_read(path):
    """Open3D's points ``(N,3)`` float64 and colours ``(N,3)`` in [0,1], NaN points kept."""
    pc = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    return np.asarray(pc.points), np.asarray(pc.colors)


def assert_reads_like_open3d(path):
    ours = read_pcd(path)
    pts, cols = open3d_read(path)
    mine = ours.points.reshape(-1, 3).numpy().astype(np.float64)  # float32 -> float64 is exact, as Open3D's
    np.testing.assert_array_equal(mine, pts)  # NaN where NaN, every other value bit for bit
    np.testing.assert_array_equal(ours.colour.reshape(-1, 3).numpy() / 255.0, cols)  # Open3D: byte / 255
    np.testing.assert_array_equal(ours.valid.reshape(-1).numpy(), np.isfinite(pts).all(1))
    return ours


@pytest.fixture(scope="module")
def milk():
    return read_pcd(REAL)


def test_the_pcl_kinect_cloud_reads_like_open3d(milk):
    ours = assert_reads_like_open3d(REAL)
    h = ours.header
    assert (h.width, h.height, h.fields, h.data) == (640, 480, ("x", "y", "z", "rgba"), "binary_compressed")
    assert ours.points.shape == (480, 640, 3) and ours.points.dtype == torch.float32
    assert ours.colour.dtype == torch.uint8 and ours.colour.shape == (480, 640, 3)


def small_cloud(rng, H=6, W=9, dtype=np.float32):
    """An organized cloud of a pinhole camera with NaN holes and random colours."""
    cam = KinectV1(fx=60.0, fy=61.0, cx=4.2, cy=2.9, width=W, height=H)
    z = torch.from_numpy(rng.uniform(0.5, 3.0, (1, 1, H, W)))
    z[0, 0, 0, :3] = float("nan")
    pts = backproject(z, cam)[0].numpy().astype(dtype)
    colour = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    return pts, colour


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
@pytest.mark.parametrize("field", ["rgb", "rgba"])
def test_our_files_read_the_same_in_open3d(tmp_path, rng, data, field):
    pts, colour = small_cloud(rng)
    write_pcd(tmp_path / "c.pcd", pts, colour, data=data, colour_field=field)
    if data == "ascii" and field == "rgb":
        # an ASCII packed rgb is written as its uint32 (as PCL does): Open3D parses it as a float, not its bits
        back = read_pcd(tmp_path / "c.pcd")
        assert torch.equal(back.colour, torch.from_numpy(colour))
        np.testing.assert_array_equal(back.points.numpy(), pts)
        return
    ours = assert_reads_like_open3d(tmp_path / "c.pcd")
    np.testing.assert_array_equal(ours.points.numpy(), pts)  # exact, NaN in place
    assert torch.equal(ours.colour, torch.from_numpy(colour))


def test_float64_clouds_and_unorganized_ones(tmp_path, rng):
    # Open3D reads F 8 fields as zeros, so the reference here is the cloud written
    pts, colour = small_cloud(rng, dtype=np.float64)
    for data in ("ascii", "binary", "binary_compressed"):
        write_pcd(tmp_path / f"{data}.pcd", pts.reshape(-1, 3), colour.reshape(-1, 3), data=data)
        ours = read_pcd(tmp_path / f"{data}.pcd")
        assert ours.points.shape == (1, pts.size // 3, 3) and ours.points.dtype == torch.float64
        np.testing.assert_array_equal(ours.points[0].numpy(), pts.reshape(-1, 3))
        np.testing.assert_array_equal(ours.colour[0].numpy(), colour.reshape(-1, 3))
        assert ours.header.height == 1 and torch.equal(
            ours.valid[0], torch.from_numpy(np.isfinite(pts).all(-1).reshape(-1))
        )


@pytest.mark.parametrize("ascii_, compressed", [(True, False), (False, False), (False, True)])
def test_open3d_written_files_read_the_same(tmp_path, rng, ascii_, compressed):
    pts = rng.normal(0, 2, (500, 3))
    cols = rng.integers(0, 256, (500, 3)) / 255.0
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(cols)
    path = str(tmp_path / "o3d.pcd")
    assert o3d.io.write_point_cloud(path, pc, write_ascii=ascii_, compressed=compressed)
    if not ascii_:
        assert_reads_like_open3d(path)
        return
    # ASCII: Open3D keeps the doubles of its 10-digit decimals; the file says F 4, and we read float32 (as PCL)
    ours, (o3d_pts, o3d_cols) = read_pcd(path), open3d_read(path)
    np.testing.assert_array_equal(ours.points[0].numpy(), o3d_pts.astype(np.float32))
    np.testing.assert_array_equal(ours.colour[0].numpy() / 255.0, o3d_cols)


def test_organized_open3d_interop(milk):
    pc = organized_to_open3d(milk.points, milk.colour)
    pts, cols = open3d_read(REAL)
    np.testing.assert_array_equal(np.asarray(pc.points), pts)
    np.testing.assert_array_equal(np.asarray(pc.colors), cols)
    back, colour, valid = organized_from_open3d(pc, 480, 640)
    assert torch.equal(back.nan_to_num(7.0), milk.points.nan_to_num(7.0))
    assert torch.equal(colour, milk.colour) and torch.equal(valid, milk.valid)
    with pytest.raises(ValueError, match="pc: expected 2 x 3"):
        organized_from_open3d(pc, 2, 3)


# ---- LZF --------------------------------------------------------------------------------------------------


@settings(max_examples=80, deadline=None)
@given(data=st.binary(max_size=3000), repeats=st.integers(0, 400), distance=st.sampled_from([1, 4, 8]))
def test_lzf_round_trip(data, repeats, distance):
    blob = data + (data[-distance:] or b"\x00") * repeats  # long repeats for the back-references
    comp = lzf_compress(blob, distance)
    assert bytes(lzf_decompress(comp, len(blob))) == blob


def test_lzf_handles_overlapping_back_references():
    # a hand-made stream: literal "ab", then a back-reference of 9 bytes at distance 2 ("ababababa")
    stream = bytes([1]) + b"ab" + bytes([(7 << 5) | 0, 9 - 9, 1])
    assert bytes(lzf_decompress(stream, 11)) == b"abababababa"
    with pytest.raises(FrameError, match="before the start"):
        lzf_decompress(bytes([(1 << 5), 5]), 3)
    with pytest.raises(FrameError, match="ends inside a token"):
        lzf_decompress(bytes([1]) + b"ab" + bytes([(7 << 5)]), 12)
    with pytest.raises(FrameError, match="2 bytes decompressed, the header says 5"):
        lzf_decompress(bytes([1]) + b"ab", 5)


def test_our_lzf_stream_is_what_liblzf_decodes(tmp_path, milk):
    """Open3D decodes binary_compressed data with liblzf: our encoder's stream of a real cloud reads the same."""
    path = write_pcd(tmp_path / "milk.pcd", milk.points, milk.colour, colour_field="rgba")
    assert_reads_like_open3d(path)
    assert path.stat().st_size < 0.9 * (307200 * 16)  # the NaN runs do compress


# ---- as a recording ---------------------------------------------------------------------------------------


def test_a_pcd_file_as_an_rgbd_sequence(milk):
    seq = pcd_sequence(REAL)
    assert seq.raw_depth is None and seq.depth.shape == (1, 1, 1, 480, 640)
    z = milk.points[..., 2]
    assert torch.equal(seq.depth[0, 0, 0].nan_to_num(-1), torch.where(milk.valid, z, torch.nan).nan_to_num(-1))
    assert torch.equal(seq.rgb[0, 0].permute(1, 2, 0), milk.colour)
    # the OpenNI driver projects with the PrimeSense default 525/525/319.5/239.5; float32 points recover it to
    # ~1e-5 px (x/z carries 1.2e-7 relative rounding, times 320 px), far inside 1e-3
    cam = seq.camera
    assert cam.fx == pytest.approx(525.0, abs=1e-3) and cam.fy == pytest.approx(525.0, abs=1e-3)
    assert cam.cx == pytest.approx(319.5, abs=1e-3) and cam.cy == pytest.approx(239.5, abs=1e-3)
    assert (cam.width, cam.height) == (640, 480)


def test_a_folder_of_pcd_files_is_a_recording(tmp_path, rng):
    H, W = 6, 9
    pts = []
    for t in range(3):
        p, c = small_cloud(rng, H, W)
        pts.append((p, c))
        write_pcd(
            tmp_path / f"1305031102.{175304 + 33333 * t}.pcd", p, c, data=["ascii", "binary", "binary_compressed"][t]
        )
    assert detect_format(tmp_path) == "pcd"
    seq = read_recording(tmp_path)
    assert seq.meta["format"] == "pcd" and seq.num_frames == 3 and seq.fps == pytest.approx(30.0, rel=1e-3)
    for t, (p, c) in enumerate(pts):
        np.testing.assert_array_equal(seq.depth[0, t, 0].numpy(), p[..., 2])
        np.testing.assert_array_equal(seq.rgb[0, t].permute(1, 2, 0).numpy(), c)
    cam = seq.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((60.0, 61.0, 4.2, 2.9), abs=1e-4)
    # the names' microseconds, from times of 1.3e9 s (float64 spacing 2.4e-7 s)
    torch.testing.assert_close(
        seq.timestamps[0] - seq.timestamps[0, 0], torch.arange(3.0).double() * 0.033333, rtol=0, atol=1e-6
    )


def test_a_sequence_written_as_pcd_reads_back(tmp_path, rng):
    H, W = 6, 9
    depth = torch.from_numpy(rng.uniform(0.5, 4.0, (1, 4, 1, H, W)).astype(np.float32))
    depth[:, :, :, 2, 3] = float("nan")
    rgb = torch.from_numpy(rng.integers(0, 256, (1, 4, 3, H, W), dtype=np.uint8))
    cam = KinectV1(fx=50.0, fy=52.0, cx=4.0, cy=2.5, width=W, height=H)
    seq = RGBDSequence(rgb, None, cam, 15.0, depth=depth, ground_truth={"tc_base": torch.ones(1, 3)})
    write_recording(seq, tmp_path, "pcd", data="binary")
    back = read_recording(tmp_path)
    assert torch.equal(back.depth.nan_to_num(-1), depth.nan_to_num(-1)) and torch.equal(back.rgb, rgb)
    assert back.camera == cam and back.fps == 15.0 and torch.equal(back.ground_truth["tc_base"], torch.ones(1, 3))
    # the points themselves are the back-projection of the depth
    cloud = read_pcd(tmp_path / "000001.pcd")
    ref = backproject(depth[:, 1].double(), cam)[0].float()
    assert torch.equal(cloud.points.nan_to_num(9.0), ref.nan_to_num(9.0))
    with pytest.raises(RecordingError, match="PCD files are already there"):
        write_recording(seq, tmp_path, "pcd")
    write_recording(seq.select([0]), tmp_path, "pcd", overwrite=True)


def test_recordings_refuse_clouds_that_are_no_image(tmp_path, rng):
    p, c = small_cloud(rng)
    write_pcd(tmp_path / "flat.pcd", p.reshape(-1, 3), c.reshape(-1, 3))
    with pytest.raises(RecordingError, match="unorganized cloud"):
        open_pcd(tmp_path)
    with pytest.raises(FrameError, match="flat.pcd: an unorganized cloud"):
        pcd_sequence(tmp_path / "flat.pcd")
    write_pcd(tmp_path / "grey.pcd", p)
    with pytest.raises(FrameError, match="grey.pcd: no rgb or rgba field"):
        pcd_sequence(tmp_path / "grey.pcd", camera=KinectV1(width=9, height=6))
    warped = p.copy()
    warped[..., 0] += warped[..., 2] * rng.normal(0, 3 / 60, warped.shape[:2])  # 3 px of scatter: no pinhole
    write_pcd(tmp_path / "warped.pcd", warped, c)
    with pytest.raises(FrameError, match="warped.pcd: not a pinhole camera's organized cloud"):
        pcd_sequence(tmp_path / "warped.pcd")
    (tmp_path / "mm.pcd").unlink(missing_ok=True)
    write_pcd(tmp_path / "mm.pcd", p * 1000, c)  # millimetres
    with pytest.raises(FrameError, match="mm.pcd: z up to .*not metres"):
        pcd_sequence(tmp_path / "mm.pcd")


# ---- bad files ----------------------------------------------------------------------------------------------


HEADER = (
    "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\n"
    "COUNT 1 1 1 1\nWIDTH 3\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6\nDATA binary\n"
)


def _file(tmp_path, header: str, body: bytes = bytes(6 * 16)) -> Path:
    path = tmp_path / "bad.pcd"
    path.write_bytes(header.encode() + body)
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        (("FIELDS x y z rgb", "FIELDS x y rgb"), "TYPE has 4 values for 3 FIELDS|SIZE has 4 values for 3 FIELDS"),
        (("FIELDS x y z rgb", "FIELDS x y q rgb"), "no 'z' \\(need x y z\\)"),
        (("TYPE F F F F", "TYPE U F F F"), "field 'x': TYPE U COUNT 1 \\(need F, 1\\)"),
        (("TYPE F F F F", "TYPE F F F X"), "unsupported PCD field 'rgb': TYPE X SIZE 4"),
        (("COUNT 1 1 1 1", "COUNT 1 1 1 2"), "'rgb': SIZE 4 COUNT 2 \\(need 4, 1\\)"),
        (("SIZE 4 4 4 4", "SIZE 4 4 4 3"), "unsupported PCD field 'rgb': TYPE F SIZE 3"),
        (("COUNT 1 1 1 1", "COUNT 1 1 2 1"), "field 'z': TYPE F COUNT 2"),
        (("POINTS 6", "POINTS 7"), "POINTS 7 is not WIDTH x HEIGHT"),
        (("WIDTH 3", "WIDTH three"), "expected one integer"),
        (("DATA binary", "DATA lzma"), "unsupported PCD DATA 'lzma'"),
        (("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0"), "expected 7 numbers"),
        (("VERSION 0.7", "COLOR red"), "unknown line 'COLOR red'"),
        (("DATA binary\n", ""), "no DATA line"),
        (("WIDTH 3\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6", "WIDTH 100000\nHEIGHT 100000"), "too large"),
    ],
)
def test_a_bad_header_is_refused_naming_the_file(tmp_path, change, message):
    path = _file(tmp_path, HEADER.replace(*change))
    with pytest.raises(FrameError, match=message) as e:
        read_pcd(path)
    assert str(path) in str(e.value)


def test_old_headers_read_with_pcls_defaults(tmp_path, rng):
    """v0.5 files (COLUMNS, no SIZE/TYPE/COUNT, no HEIGHT or VIEWPOINT): float32 fields, an unorganized cloud."""
    pts = rng.normal(0, 1, (5, 3)).astype(np.float32)
    path = tmp_path / "v05.pcd"
    path.write_bytes(b"# .PCD v.5\nCOLUMNS x y z\nPOINTS 5\nDATA binary\n" + pts.tobytes())
    cloud = read_pcd(path)
    assert cloud.points.shape == (1, 5, 3) and cloud.colour is None and cloud.header.version == ""
    np.testing.assert_array_equal(cloud.points[0].numpy(), pts)
    path.write_bytes(b"VERSION .6\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 5\nPOINTS 5\nDATA ascii\n")
    with open(path, "a") as f:
        f.write("\n".join(" ".join(repr(float(v)) for v in row) for row in pts) + "\n")
    np.testing.assert_array_equal(read_pcd(path).points[0].numpy(), pts)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0, 0.999), data=st.sampled_from(["ascii", "binary", "binary_compressed"]))
def test_a_truncated_file_is_refused_naming_it(tmp_path_factory, cut, data):
    rng = np.random.default_rng(5)
    folder = tmp_path_factory.mktemp("cut")
    pts, colour = small_cloud(rng)
    pts[np.isnan(pts)] = 1.0  # ascii lines of equal length, so a cut always removes a value
    whole = write_pcd(folder / "whole.pcd", pts, colour, data=data).read_bytes()
    head_end = whole.index(b"DATA") + len(f"DATA {data}\n")
    n = int(cut * len(whole))
    if data == "ascii" and n > head_end:
        n = whole.rfind(b" ", 0, n) if whole.rfind(b" ", head_end, n) > 0 else head_end  # cut between values
    path = folder / "cut.pcd"
    path.write_bytes(whole[:n])
    with pytest.raises(FrameError) as e:
        read_pcd(path)
    assert str(path) in str(e.value)


def test_other_bad_files(tmp_path, rng):
    with pytest.raises(FrameError, match="missing"):
        read_pcd(tmp_path / "none.pcd")
    (tmp_path / "dir.pcd").mkdir()
    with pytest.raises(FrameError, match="dir.pcd"):
        read_pcd(tmp_path / "dir.pcd")
    pts, colour = small_cloud(rng)
    path = write_pcd(tmp_path / "c.pcd", pts, colour)
    data = bytearray(path.read_bytes())
    at = data.index(b"binary_compressed\n") + len(b"binary_compressed\n")
    struct.pack_into("<I", data, at + 4, 6 * 9 * 16 + 4)  # the uncompressed size the header implies, plus 4
    path.write_bytes(bytes(data))
    with pytest.raises(FrameError, match="bad binary_compressed sizes"):
        read_pcd(path)
    path.write_text(HEADER.replace("binary", "ascii") + "1 2 3 4\n" * 6 + "5\n")
    with pytest.raises(FrameError, match="extra values"):
        read_pcd(path)
    path.write_text(HEADER.replace("binary", "ascii") + "1 2 x 4\n" * 6)
    with pytest.raises(FrameError, match="bad ASCII value in field 'z'"):
        read_pcd(path)
    assert read_pcd_header(REAL).points == 307200


def test_a_damaged_frame_of_a_pcd_recording_is_skipped(tmp_path, rng):
    for t in range(3):
        write_pcd(tmp_path / f"{t:06d}.pcd", *small_cloud(rng))
    data = (tmp_path / "000001.pcd").read_bytes()
    (tmp_path / "000001.pcd").write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = read_recording(tmp_path)
    assert seq.meta["frame_indices"].tolist() == [0, 2] and "truncated" in seq.meta["skipped_frames"][0]["reason"]
    with pytest.raises(FrameError, match="000001.pcd: truncated"):
        read_recording(tmp_path, on_error="raise")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    data=st.sampled_from(["ascii", "binary", "binary_compressed"]),
    at=st.floats(0, 1),
    byte=st.integers(0, 255),
    span=st.sampled_from(["header", "anywhere"]),
)
def test_a_changed_byte_gives_a_cloud_or_a_frame_error(tmp_path_factory, data, at, byte, span):
    """Any one byte changed, in the header or the data: the file reads, or FrameError names it; nothing else."""
    rng = np.random.default_rng(8)
    folder = tmp_path_factory.mktemp("flip")
    blob = bytearray(write_pcd(folder / "c.pcd", *small_cloud(rng), data=data).read_bytes())
    end = blob.index(b"DATA") + 4 if span == "header" else len(blob)
    blob[int(at * (end - 1))] = byte
    path = folder / "c.pcd"
    path.write_bytes(bytes(blob))
    try:
        cloud = read_pcd(path)
    except FrameError as e:
        assert str(path) in str(e)
        return
    assert cloud.points.shape[-1] == 3 and cloud.valid.shape == cloud.points.shape[:-1]
