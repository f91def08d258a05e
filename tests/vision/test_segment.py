import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.vision import adaptive_threshold, otsu_threshold, threshold


def _imgs(rng):
    x = rng.integers(0, 256, (5, 1, 23, 31), dtype=np.uint8)
    x[1] = rng.integers(50, 60, (1, 23, 31))
    x[2] = 7  # flat: degenerate Otsu
    x[3, 0, :5] = 200
    x[4] = np.where(rng.random((1, 23, 31)) < 0.3, 220, 30)
    return x


def test_otsu_matches_cv2(rng):
    x = _imgs(rng)
    t = otsu_threshold(torch.from_numpy(x))
    mask = threshold(torch.from_numpy(x), "otsu")
    for i in range(x.shape[0]):
        ref_t, ref = cv2.threshold(x[i, 0], 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        assert t[i].item() == ref_t
        np.testing.assert_array_equal(mask[i, 0].numpy(), ref > 0)


def test_otsu_float_is_levels_over_255(rng):
    x = _imgs(rng)
    tf = otsu_threshold(torch.from_numpy(x).double() / 255)
    torch.testing.assert_close(tf * 255, otsu_threshold(torch.from_numpy(x)))


@pytest.mark.parametrize("t", [0, 100, 127.5, 254.9, 255, -3])
def test_fixed_matches_cv2(rng, t):
    x = _imgs(rng)
    ours = threshold(torch.from_numpy(x), float(t)).numpy()
    ref = np.stack([cv2.threshold(a[0], t, 255, cv2.THRESH_BINARY)[1] for a in x])[:, None] > 0
    np.testing.assert_array_equal(ours, ref)


def test_per_image_thresholds_and_float():
    x = torch.rand(3, 1, 4, 4, dtype=torch.float64)
    t = torch.tensor([0.2, 0.5, 0.8], dtype=torch.float64)
    torch.testing.assert_close(threshold(x, t), x > t[:, None, None, None])


@pytest.mark.parametrize("block", [3, 5, 11])
@pytest.mark.parametrize("c", [2, 0, -3, 2.5, 7.2])
def test_adaptive_matches_cv2(rng, block, c):
    x = _imgs(rng)
    ours = adaptive_threshold(torch.from_numpy(x), block, c).numpy()
    ref = [cv2.adaptiveThreshold(a[0], 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block, c) for a in x]
    np.testing.assert_array_equal(ours, np.stack(ref)[:, None] > 0)


@settings(max_examples=30, deadline=None)
@given(h=st.integers(1, 9), w=st.integers(1, 9), seed=st.integers(0, 2**31), block=st.sampled_from([3, 5, 7]))
def test_property_adaptive_and_otsu(h, w, seed, block):
    x = np.random.default_rng(seed).integers(0, 256, (1, 1, h, w), dtype=np.uint8)
    ref = cv2.adaptiveThreshold(x[0, 0], 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block, 2)
    np.testing.assert_array_equal(adaptive_threshold(torch.from_numpy(x), block, 2)[0, 0].numpy(), ref > 0)
    ref_t, _ = cv2.threshold(x[0, 0], 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    assert otsu_threshold(torch.from_numpy(x)).item() == ref_t


def test_soft_converges_and_gradcheck(rng):
    x = torch.from_numpy(rng.random((2, 1, 6, 7)))
    for hard_fn, soft_fn in [
        (lambda: threshold(x, 0.4), lambda t: threshold(x, 0.4, temperature=t)),
        (lambda: adaptive_threshold(x, 3, 0.05), lambda t: adaptive_threshold(x, 3, 0.05, temperature=t)),
    ]:
        hard = hard_fn().double()
        errs = [(soft_fn(t) - hard).abs().max().item() for t in (1e-1, 1e-3, 1e-6)]
        assert errs[0] > errs[2] and errs[2] < 1e-3
    xs = torch.rand(1, 1, 4, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: threshold(t, 0.5, temperature=0.1), (xs,))
    assert torch.autograd.gradcheck(lambda t: adaptive_threshold(t, 3, 0.01, temperature=0.1), (xs,))


def test_errors():
    x = torch.zeros(1, 1, 4, 4, dtype=torch.uint8)
    with pytest.raises(ValueError, match="thresh"):
        threshold(x, "mean")
    with pytest.raises(ValueError, match="thresh"):
        threshold(x, torch.zeros(3))
    with pytest.raises(TypeError, match="thresh"):
        threshold(x, None)
    with pytest.raises(ValueError, match="block_size"):
        adaptive_threshold(x, 4)
    with pytest.raises(TypeError, match="x"):
        threshold(torch.zeros(1, 1, 2, 2, dtype=torch.bool), 0.5)
