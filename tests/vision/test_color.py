import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.vision import to_gray
from dkpos.vision.color import GRAY_WEIGHTS, GRAY_WEIGHTS_Q15


def _all_colours() -> np.ndarray:
    """Every 24-bit colour once, as a 4096 x 4096 RGB image (H,W,3) uint8."""
    v = np.arange(1 << 24, dtype=np.uint32)
    return np.stack([v >> 16, (v >> 8) & 255, v & 255], -1).astype(np.uint8).reshape(4096, 4096, 3)


def test_uint8_matches_opencv_on_every_24bit_colour():
    img = _all_colours()
    ref = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    ours = to_gray(torch.from_numpy(img).permute(2, 0, 1)[None])[0, 0].numpy()  # a strided (HWC) view
    np.testing.assert_array_equal(ours, ref)
    # the rounding OpenCV (and we) use: the paper's weights in 15-bit fixed point, rounded half up
    wr, wg, wb = GRAY_WEIGHTS_Q15
    assert wr + wg + wb == 1 << 15 and all(abs(q / 2**15 - w) < 2**-15 for q, w in zip((wr, wg), GRAY_WEIGHTS))
    v = np.arange(256, dtype=np.int32)
    fixed = (np.add.outer(np.add.outer(wr * v, wg * v), wb * v + (1 << 14)) >> 15).reshape(4096, 4096)
    np.testing.assert_array_equal(ours, fixed)
    # against the real-valued formula rounded half up: one grey level at most, on a small share of colours
    f = v.astype(np.float64)
    real = np.floor(np.add.outer(np.add.outer(GRAY_WEIGHTS[0] * f, GRAY_WEIGHTS[1] * f), GRAY_WEIGHTS[2] * f + 0.5))
    diff = np.abs(real.reshape(4096, 4096) - ours)
    assert diff.max() == 1 and 0 < (diff > 0).mean() < 0.002


@pytest.mark.parametrize("shape", [(1, 3, 1, 1), (5, 3, 3, 7), (3, 3, 120, 1200), (41, 3, 64, 64), (2, 3, 1, 140000)])
def test_uint8_blocks_cover_every_pixel(rng, shape):
    # shapes that give one block, bands of rows within a frame, frames grouped with a remainder, one-row bands
    x = rng.integers(0, 256, shape, dtype=np.uint8)
    ref = np.stack([cv2.cvtColor(np.ascontiguousarray(f.transpose(1, 2, 0)), cv2.COLOR_RGB2GRAY) for f in x])
    ours = to_gray(torch.from_numpy(x))
    assert ours.shape == (shape[0], 1, *shape[2:]) and ours.dtype == torch.uint8
    np.testing.assert_array_equal(ours[:, 0].numpy(), ref.reshape(shape[0], *shape[2:]))


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(1, 4),
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    seed=st.integers(0, 2**31 - 1),
    extremes=st.booleans(),
)
def test_uint8_property_matches_fixed_point(n, h, w, seed, extremes):
    r = np.random.default_rng(seed)
    x = r.choice(np.array([0, 1, 127, 128, 254, 255]), (n, 3, h, w)) if extremes else r.integers(0, 256, (n, 3, h, w))
    x = x.astype(np.uint8)
    xi = x.astype(np.int64)
    ref = (9798 * xi[:, 0:1] + 19235 * xi[:, 1:2] + 3735 * xi[:, 2:3] + 16384) >> 15
    np.testing.assert_array_equal(to_gray(torch.from_numpy(x)).numpy(), ref)


def test_uint8_matches_opencv_exhaustively_on_rg_grid(rng):
    rg = np.stack(np.meshgrid(np.arange(256), np.arange(256), indexing="ij"), -1).reshape(-1, 2)
    b = rng.integers(0, 256, rg.shape[0])
    img = np.concatenate([rg, b[:, None]], 1).astype(np.uint8).reshape(256, 256, 3)
    ref = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    ours = to_gray(torch.from_numpy(img).permute(2, 0, 1)[None])[0, 0].numpy()
    np.testing.assert_array_equal(ours, ref)


def test_float_is_the_paper_weighting(rng):
    x = torch.from_numpy(rng.random((2, 3, 5, 7)))
    g = to_gray(x)
    assert g.shape == (2, 1, 5, 7) and g.dtype == torch.float64
    ref = 0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]
    torch.testing.assert_close(g[:, 0], ref)


def test_float_agrees_with_uint8_within_rounding(rng):
    x = torch.from_numpy(rng.integers(0, 256, (2, 3, 9, 8), dtype=np.uint8))
    d = to_gray(x).double() - to_gray(x.double() / 255) * 255
    # fixed-point weights differ from the paper's by < 2e-5 each: at most 255 * 2e-5 beyond the rounding
    assert d.abs().max() <= 0.5 + 0.005


def test_gradcheck():
    x = torch.rand(1, 3, 3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(to_gray, (x,))


@pytest.mark.parametrize("bad", [torch.zeros(1, 1, 4, 4), torch.zeros(3, 4, 4), torch.zeros(1, 4, 4, 4)])
def test_rejects_wrong_shapes(bad):
    with pytest.raises(ValueError, match="rgb"):
        to_gray(bad)


def test_rejects_wrong_dtype():
    with pytest.raises(TypeError, match="rgb"):
        to_gray(torch.zeros(1, 3, 2, 2, dtype=torch.int32))
    with pytest.raises(TypeError, match="rgb"):
        to_gray(np.zeros((1, 3, 2, 2)))


def test_uint8_empty_batch():
    g = to_gray(torch.zeros(0, 3, 4, 5, dtype=torch.uint8))
    assert g.shape == (0, 1, 4, 5) and g.dtype == torch.uint8
