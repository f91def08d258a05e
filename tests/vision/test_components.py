import cv2
import numpy as np
import pytest
import scipy.ndimage as ndi
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.vision import connected_components, largest_component

EIGHT = np.ones((3, 3), int)


def _check(mask, conn):
    labels, num = connected_components(torch.from_numpy(mask), conn, return_num=True)
    assert labels.dtype == torch.int64 and labels.shape == mask.shape
    for i in range(mask.shape[0]):
        ref, k = ndi.label(mask[i, 0], structure=EIGHT if conn == 8 else None)
        np.testing.assert_array_equal(labels[i, 0].numpy(), ref)  # same numbering as scipy, not just a permutation
        assert num[i] == k


@pytest.mark.parametrize("conn", [4, 8])
@pytest.mark.parametrize("p", [0.0, 0.2, 0.45, 0.6, 1.0])
@pytest.mark.parametrize("hw", [(1, 1), (1, 9), (8, 1), (2, 2), (19, 27)])
def test_random_masks_match_scipy(rng, conn, p, hw):
    _check(rng.random((3, 1, *hw)) < p, conn)


def test_matches_opencv_up_to_permutation(rng):
    m = rng.random((2, 1, 30, 40)) < 0.45
    labels = connected_components(torch.from_numpy(m)).numpy()
    for i in range(2):
        k, ref = cv2.connectedComponents(m[i, 0].astype(np.uint8), connectivity=8)
        ours = labels[i, 0]
        assert ours.max() == k - 1
        pairs = set(zip(ours.ravel().tolist(), ref.ravel().tolist()))
        assert len(pairs) == k  # a bijection between the two labellings


def _spiral(n):
    g = np.zeros((n, n), bool)
    top, left, bottom, right = 0, 0, n - 1, n - 1
    while top <= bottom and left <= right:
        g[top, left : right + 1] = True
        g[top : bottom + 1, right] = True
        if top + 2 <= bottom:
            g[bottom, left : right + 1] = True
        if left + 2 <= right and top + 2 <= bottom:
            g[top + 2 : bottom + 1, left] = True
        top, left, bottom, right = top + 2, left + 2, bottom - 2, right - 2
        if top <= bottom:
            g[top - 1, left] = True if left <= right else g[top - 1, left - 1]
    return g


def test_long_thin_shapes_stay_whole():
    snake = np.zeros((101, 101), bool)
    snake[::2] = True
    snake[1::4, -1] = True
    snake[3::4, 0] = True  # one 1-px-wide path of ~5,200 pixels
    diag = np.eye(64, dtype=bool) | np.eye(64, k=1, dtype=bool)[::-1]
    spiral = _spiral(61)
    for m in (snake, diag, spiral):
        ref, k = ndi.label(m, structure=EIGHT)
        _check(m[None, None], 8)
        _check(m[None, None], 4)
    assert ndi.label(snake, structure=EIGHT)[1] == 1
    assert connected_components(torch.from_numpy(snake)[None, None]).max() == 1


def test_diagonal_pixels_join_only_with_8_connectivity():
    m = torch.from_numpy(np.eye(5, dtype=bool))[None, None]
    assert connected_components(m, 8).max() == 1
    assert connected_components(m, 4).max() == 5


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 12), w=st.integers(1, 12), p=st.floats(0, 1), seed=st.integers(0, 2**31))
def test_property_matches_scipy(h, w, p, seed):
    m = np.random.default_rng(seed).random((2, 1, h, w)) < p
    _check(m, 8)
    _check(m, 4)


def test_largest_component(rng):
    m = rng.random((4, 1, 25, 25)) < 0.45
    m[3] = False
    ours = largest_component(torch.from_numpy(m)).numpy()
    for i in range(4):
        ref, k = ndi.label(m[i, 0], structure=EIGHT)
        if k == 0:
            assert not ours[i].any()
            continue
        sizes = np.bincount(ref.ravel())[1:]
        np.testing.assert_array_equal(ours[i, 0], ref == np.argmax(sizes) + 1)  # ties: first label


def test_largest_component_soft_keeps_values_and_gradient():
    m = torch.zeros(1, 1, 6, 6, dtype=torch.float64)
    m[0, 0, 0, :2] = 0.9
    m[0, 0, 3:, 3:] = 0.8
    m.requires_grad_(True)
    out = largest_component(m)
    assert out.dtype == torch.float64
    assert out[0, 0, 3:, 3:].eq(0.8).all() and out[0, 0, 0, :2].eq(0).all()
    out.sum().backward()
    assert m.grad[0, 0, 3:, 3:].eq(1).all() and m.grad[0, 0, 0, :2].eq(0).all()


def test_errors():
    with pytest.raises(ValueError, match="connectivity"):
        connected_components(torch.zeros(1, 1, 3, 3, dtype=torch.bool), 6)
    with pytest.raises(TypeError, match="mask"):
        connected_components(torch.zeros(1, 1, 3, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="mask"):
        largest_component(torch.zeros(3, 3, dtype=torch.bool))
