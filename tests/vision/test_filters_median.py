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
