import cv2
import numpy as np
import pytest
import scipy.ndimage as ndi
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.vision import median_blur

SIZES = [(1, 1), (1, 6), (5, 1), (2, 2), (7, 5), (24, 33)]


@pytest.mark.parametrize("k", [3, 5])
@pytest.mark.parametrize("hw", SIZES)
def test_uint8_matches_cv2_median_blur(rng, k, hw):
    x = rng.integers(0, 256, (3, 1, *hw), dtype=np.uint8)
    ours = median_blur(torch.from_numpy(x), k).numpy()
    ref = np.stack([cv2.medianBlur(np.ascontiguousarray(f[0]), k) for f in x])[:, None]
    np.testing.assert_array_equal(ours, ref)


@pytest.mark.parametrize("k", [3, 5, 7])
def test_float_matches_scipy_nearest(rng, k):
    x = rng.random((2, 2, 11, 9)).astype(np.float32)
    ours = median_blur(torch.from_numpy(x), k).numpy()
    ref = ndi.median_filter(x, size=(1, 1, k, k), mode="nearest")
    np.testing.assert_array_equal(ours, ref)


def test_float32_matches_cv2(rng):
    x = rng.random((1, 1, 13, 17)).astype(np.float32)
    for k in (3, 5):
        np.testing.assert_array_equal(median_blur(torch.from_numpy(x), k)[0, 0].numpy(), cv2.medianBlur(x[0, 0], k))


def test_low_entropy_images_with_ties(rng):
    x = rng.integers(0, 3, (2, 1, 16, 16), dtype=np.uint8)
    for k in (3, 5):
        ref = np.stack([cv2.medianBlur(np.ascontiguousarray(f[0]), k) for f in x])[:, None]
        np.testing.assert_array_equal(median_blur(torch.from_numpy(x), k).numpy(), ref)


@settings(max_examples=30, deadline=None)
@given(
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    k=st.sampled_from([1, 3, 5, 7]),
    seed=st.integers(0, 2**31),
)
def test_property_matches_scipy(h, w, k, seed):
    x = np.random.default_rng(seed).integers(0, 256, (1, 1, h, w), dtype=np.uint8)
    ref = ndi.median_filter(x, size=(1, 1, k, k), mode="nearest")
    np.testing.assert_array_equal(median_blur(torch.from_numpy(x), k).numpy(), ref)


def test_gradient_flows_to_the_selected_pixel():
    x = torch.rand(1, 1, 4, 4, dtype=torch.float64, requires_grad=True)
    median_blur(x, 3).sum().backward()
    # every output is one input pixel, so the gradient counts how often each pixel is selected
    assert x.grad.sum().item() == pytest.approx(16.0)


def test_rejects_bad_ksize_and_input():
    x = torch.zeros(1, 1, 4, 4, dtype=torch.uint8)
    for k in (0, 2, 4, -3):
        with pytest.raises(ValueError, match="ksize"):
            median_blur(x, k)
    with pytest.raises(TypeError, match="ksize"):
        median_blur(x, 3.0)
    with pytest.raises(ValueError, match="x"):
        median_blur(torch.zeros(4, 4), 3)
    with pytest.raises(TypeError, match="x"):
        median_blur(torch.zeros(1, 1, 4, 4, dtype=torch.bool), 3)


# ----------------------------------------------------------------------------------------------------------------------
# the blocked min/max programs (uint8 and no-grad paths)


def _tiled_centre_medians(tiles: np.ndarray, k: int, cols: int) -> np.ndarray:
    """Lay ``(N,k,k)`` tiles side by side (``cols`` a row) in one image, filter it, read each tile's centre.

    The window of a tile's centre pixel is exactly the tile.
    """
    n = len(tiles)
    rows = -(-n // cols)
    img = np.zeros((rows * cols, k, k), np.uint8)
    img[:n] = tiles
    img = img.reshape(rows, cols, k, k).transpose(0, 2, 1, 3).reshape(rows * k, cols * k)
    out = median_blur(torch.from_numpy(img)[None, None], k)[0, 0].numpy()
    return out[k // 2 :: k, k // 2 :: k].reshape(-1)[:n]


@pytest.mark.parametrize("k", [3, 5])
def test_every_zero_one_window_with_sorted_columns(k):
    # 0-1 principle: a min/max network is correct on every input iff it is on every 0-1 input, and after the
    # column sorter a 0-1 window is one of the (k+1)**k with sorted columns
    counts = np.array(np.meshgrid(*[np.arange(k + 1)] * k, indexing="ij")).reshape(k, -1).T  # ones per column
    rows = np.arange(k)[None, :, None]
    x = (rows >= k - counts[:, None, :]).astype(np.uint8) * 255  # (N, k, k), columns sorted (ones at the bottom)
    ours = _tiled_centre_medians(x, k, 108)
    np.testing.assert_array_equal(ours, np.where(counts.sum(1) >= (k * k + 1) // 2, 255, 0))


@pytest.mark.parametrize("k", [3, 5])
def test_the_column_sorters_sort_every_zero_one_column(k):
    from dkpos.vision._median_net import NET3, NET5

    net = {3: NET3, 5: NET5}[k]
    cols = (np.arange(2**k)[:, None] >> np.arange(k)) & 1  # every 0-1 column
    w = [cols[:, i].copy() for i in range(k)]
    for i, j in net:
        w[i], w[j] = np.minimum(w[i], w[j]), np.maximum(w[i], w[j])
    np.testing.assert_array_equal(np.stack(w, 1), np.sort(cols, 1))


@pytest.mark.parametrize("k", [3, 5])
def test_arbitrary_zero_one_windows(rng, k):
    x = rng.integers(0, 2, (20000, k, k), dtype=np.uint8)
    ours = _tiled_centre_medians(x, k, 160)
    np.testing.assert_array_equal(ours, (x.reshape(len(x), -1).sum(1) >= (k * k + 1) // 2).astype(np.uint8))


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 5),
    c=st.integers(1, 2),
    h=st.integers(1, 12),
    w=st.integers(1, 12),
    k=st.sampled_from([3, 5]),
    block=st.integers(1, 300),
    seed=st.integers(0, 2**31),
)
def test_blocks_of_any_size_match_cv2(n, c, h, w, k, block, seed):
    # tiny blocks: frames grouped with a remainder, bands of rows (down to one row), borders inside bands
    from dkpos.vision import filters

    x = np.random.default_rng(seed).integers(0, 256, (n, c, h, w), dtype=np.uint8)
    ref = np.stack([[cv2.medianBlur(np.ascontiguousarray(p), k) for p in f] for f in x])
    saved = filters._MEDIAN_BLOCK_PIXELS
    try:
        filters._MEDIAN_BLOCK_PIXELS = {3: block, 5: block}
        ours = median_blur(torch.from_numpy(x), k).numpy()
    finally:
        filters._MEDIAN_BLOCK_PIXELS = saved
    np.testing.assert_array_equal(ours, ref)


@pytest.mark.parametrize("k", [3, 5])
def test_default_blocks_on_large_and_strided_input(rng, k):
    # 3 frames of 700 x 800: bands of rows at the default block size; a transposed (non-contiguous) view
    x = rng.integers(0, 256, (3, 1, 800, 700), dtype=np.uint8)
    xt = torch.from_numpy(x).transpose(-1, -2)
    ours = median_blur(xt, k).numpy()
    ref = np.stack([cv2.medianBlur(np.ascontiguousarray(f[0].T), k) for f in x])[:, None]
    np.testing.assert_array_equal(ours, ref)


@pytest.mark.parametrize("dtype", [torch.int16, torch.float64])
def test_other_dtypes_in_blocks_match_scipy(rng, dtype):
    x = torch.from_numpy(rng.integers(-500, 500, (2, 3, 9, 14))).to(dtype)
    for k in (3, 5):
        ours = median_blur(x, k)
        assert ours.dtype == dtype
        ref = ndi.median_filter(x.numpy(), size=(1, 1, k, k), mode="nearest")
        np.testing.assert_array_equal(ours.numpy(), ref)


def test_no_grad_float_path_equals_the_autograd_path(rng):
    x = torch.from_numpy(rng.random((2, 1, 10, 13)))
    for k in (3, 5):
        xg = x.clone().requires_grad_(True)
        torch.testing.assert_close(median_blur(xg, k).detach(), median_blur(x, k), rtol=0, atol=0)


def test_selection_programs_reuse_slots_and_honour_outputs(rng):
    # a small program checked against numpy: slot reuse at last use, an output read again after it is final
    from dkpos.vision._selection import compile_program, run_program

    # v3 = min(v0, v1); v4 = max(v0, v1); v5 = max(v3, v2); v6 = min(v4, v5); outputs v5 (read by v6) and v6
    ops = [(False, 3, 0, 1), (True, 4, 0, 1), (True, 5, 3, 2), (False, 6, 4, 5), (True, 7, 0, 2)]
    prog = compile_program(3, ops, [5, 6])
    assert len(prog.instructions) == 4 and prog.n_slots <= 3  # v7 is dead
    x = [torch.from_numpy(rng.integers(0, 256, (4, 5), dtype=np.uint8)) for _ in range(3)]
    slots = [torch.empty(4, 5, dtype=torch.uint8) for _ in range(prog.n_slots)]
    outs = [torch.empty(4, 5, dtype=torch.uint8), torch.empty(4, 5, dtype=torch.uint8)]
    run_program(prog, x, slots, outs)
    a, b, c = (t.numpy() for t in x)
    v5 = np.maximum(np.minimum(a, b), c)
    np.testing.assert_array_equal(outs[0].numpy(), v5)
    np.testing.assert_array_equal(outs[1].numpy(), np.minimum(np.maximum(a, b), v5))


def test_empty_batches():
    for k in (3, 5):
        assert median_blur(torch.zeros(0, 1, 4, 5, dtype=torch.uint8), k).shape == (0, 1, 4, 5)
        assert median_blur(torch.zeros(2, 0, 4, 5, dtype=torch.uint8), k).shape == (2, 0, 4, 5)
