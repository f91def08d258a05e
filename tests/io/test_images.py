import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from dkpos.io.errors import FrameError
from dkpos.io.images import (
    read_netpbm,
    read_pgm_raw_depth,
    read_png_rgb,
    read_png_u16,
    read_ppm_rgb,
    write_netpbm,
    write_png_rgb,
    write_png_u16,
)


def test_ppm_matches_opencv_and_pillow(tmp_path, rng):
    img = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    write_netpbm(tmp_path / "a.ppm", img)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "a.ppm"))[..., ::-1], img)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "a.ppm")), img)
    np.testing.assert_array_equal(read_ppm_rgb(tmp_path / "a.ppm"), img)


def test_16bit_pgm_big_endian_matches_opencv(tmp_path, rng):
    img = rng.integers(0, 65536, (5, 11), dtype=np.uint16)
    write_netpbm(tmp_path / "a.pgm", img)  # standard netpbm: big-endian
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "a.pgm"), cv2.IMREAD_UNCHANGED), img)
    np.testing.assert_array_equal(read_netpbm(tmp_path / "a.pgm"), img)


def test_pgm_written_like_libfreenect_record(tmp_path, rng):
    # record.c: fprintf(fp, "P5 %d %d 65535\n", 640, 480); fwrite(depth buffer) in host (little-endian) order
    raw = rng.integers(0, 2048, (480, 640)).astype("<u2")
    (tmp_path / "d.pgm").write_bytes(b"P5 640 480 65535\n" + raw.tobytes())
    ours, order = read_pgm_raw_depth(tmp_path / "d.pgm")
    assert order == "little"
    np.testing.assert_array_equal(ours, raw)
    (tmp_path / "b.pgm").write_bytes(b"P5 640 480 65535\n" + raw.astype(">u2").tobytes())
    ours, order = read_pgm_raw_depth(tmp_path / "b.pgm")
    assert order == "big"
    np.testing.assert_array_equal(ours, raw)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "b.pgm"), cv2.IMREAD_UNCHANGED), raw)


def test_header_comments_and_whitespace(tmp_path):
    (tmp_path / "c.pgm").write_bytes(b"P5\n# a comment\n3\t2 # another\n255\n" + bytes(range(6)))
    np.testing.assert_array_equal(read_netpbm(tmp_path / "c.pgm"), np.arange(6, dtype=np.uint8).reshape(2, 3))
    np.testing.assert_array_equal(
        cv2.imread(str(tmp_path / "c.pgm"), cv2.IMREAD_UNCHANGED), read_netpbm(tmp_path / "c.pgm")
    )


@pytest.mark.parametrize(
    "content, message",
    [
        (b"P5 4 4 65535\n" + bytes(31), "truncated: 31 bytes of pixel data, expected 32"),
        (b"P5 4 4 65535\n" + bytes(33), "1 unexpected bytes after"),
        (b"P5 4 4", "truncated or malformed header"),
        (b"P5 4 4 255\n" + bytes(16), "wrong bit depth: 8-bit PGM"),
        (b"P6 2 2 65535\n" + bytes(24), "expected a grey PGM"),
        (b"P2 2 2 255\n1 2 3 4", "unsupported netpbm type 'P2'"),
        (b"GIF89a", "not a netpbm file"),
        (b"P5 0 4 65535\n", "bad image size"),
        (b"P5 2 1 70000\n" + bytes(4), "bad maxval"),
        (b"P5 2 1 65535\n\x10\x10\x10\x10", "exceed 11-bit raw depth"),
    ],
)
def test_malformed_depth_pgm_is_rejected_naming_the_file(tmp_path, content, message):
    (tmp_path / "d-1.0-1.pgm").write_bytes(content)
    with pytest.raises(FrameError, match=message) as info:
        read_pgm_raw_depth(tmp_path / "d-1.0-1.pgm")
    assert info.value.path.endswith("d-1.0-1.pgm")


def test_missing_file_and_ppm_bit_depth(tmp_path):
    with pytest.raises(FrameError, match="file is missing"):
        read_ppm_rgb(tmp_path / "nope.ppm")
    (tmp_path / "x.ppm").write_bytes(b"P6 1 1 65535\n" + bytes(6))
    with pytest.raises(FrameError, match="wrong bit depth: 16-bit PPM"):
        read_ppm_rgb(tmp_path / "x.ppm")
    (tmp_path / "g.pgm").write_bytes(b"P5 1 1 255\n\x00")
    with pytest.raises(FrameError, match="expected a colour PPM"):
        read_ppm_rgb(tmp_path / "g.pgm")


def test_maxval_below_255_is_checked(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"P5 2 1 100\n\x05\xc8")
    with pytest.raises(FrameError, match="above the header's maxval 100"):
        read_netpbm(tmp_path / "m.pgm")


def test_png_round_trip_and_opencv(tmp_path, rng):
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    d = rng.integers(0, 65536, (6, 8), dtype=np.uint16)
    write_png_rgb(tmp_path / "c.png", rgb)
    write_png_u16(tmp_path / "d.png", d)
    np.testing.assert_array_equal(read_png_rgb(tmp_path / "c.png"), rgb)
    np.testing.assert_array_equal(read_png_u16(tmp_path / "d.png"), d)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED), d)
    # and what OpenCV writes, we read
    cv2.imwrite(str(tmp_path / "cv.png"), d)
    np.testing.assert_array_equal(read_png_u16(tmp_path / "cv.png"), d)


def test_png_type_errors(tmp_path):
    Image.fromarray(np.zeros((2, 2), np.uint8)).save(tmp_path / "g.png")
    Image.fromarray(np.zeros((2, 2, 4), np.uint8)).save(tmp_path / "a.png")
    Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(tmp_path / "j.jpg")
    with pytest.raises(FrameError, match="wrong bit depth: 8-bit PNG"):
        read_png_u16(tmp_path / "g.png")
    with pytest.raises(FrameError, match="mode 'RGBA', expected 8-bit RGB"):
        read_png_rgb(tmp_path / "a.png")
    with pytest.raises(FrameError, match="wrong image type"):
        read_png_u16(tmp_path / "a.png")
    with pytest.raises(FrameError, match="expected a PNG file, got JPEG"):
        read_png_rgb(tmp_path / "j.jpg")
    (tmp_path / "t.png").write_bytes((tmp_path / "g.png").read_bytes()[:30])
    with pytest.raises(FrameError, match="t.png"):
        read_png_u16(tmp_path / "t.png")


def test_writer_input_checks(tmp_path):
    with pytest.raises(TypeError, match="image: expected uint8 or uint16"):
        write_netpbm(tmp_path / "x.pgm", np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="image: expected"):
        write_netpbm(tmp_path / "x.pgm", np.zeros((2, 2, 2), np.uint8))
    with pytest.raises(ValueError, match="maxval"):
        write_netpbm(tmp_path / "x.pgm", np.zeros((2, 2), np.uint16), maxval=255)
    with pytest.raises(ValueError, match="byteorder"):
        read_netpbm(tmp_path / "x.pgm", byteorder="middle")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    data=st.binary(max_size=64),
    prefix=st.sampled_from([b"", b"P5 ", b"P5 2 2 65535\n", b"P6 1 1 255\n", b"P5 2 2 255 "]),
)
def test_arbitrary_bytes_raise_only_frame_error(tmp_path, data, prefix):
    path = tmp_path / "f.pgm"
    path.write_bytes(prefix + data)
    for reader in (read_netpbm, read_ppm_rgb, read_pgm_raw_depth):
        try:
            out = reader(path)
        except FrameError as e:
            assert str(path) in str(e)
        else:
            arr = out[0] if isinstance(out, tuple) else out
            assert arr.dtype in (np.uint8, np.uint16) and arr.flags.writeable


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(h=st.integers(1, 6), w=st.integers(1, 6), cut=st.integers(0, 200), seed=st.integers(0, 2**16))
def test_any_truncation_of_a_valid_pgm_is_detected(tmp_path, h, w, cut, seed):
    raw = np.random.default_rng(seed).integers(0, 2048, (h, w)).astype(np.uint16)
    write_netpbm(tmp_path / "d.pgm", raw, byteorder="little")
    full = (tmp_path / "d.pgm").read_bytes()
    cut = min(cut, len(full) - 1)
    (tmp_path / "d.pgm").write_bytes(full[:cut])
    with pytest.raises(FrameError):
        read_pgm_raw_depth(tmp_path / "d.pgm")
