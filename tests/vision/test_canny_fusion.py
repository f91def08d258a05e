import cv2
import numpy as np
import pytest
import scipy.ndimage as ndi
import torch

from dkpos.vision import canny, fuse_edges
from dkpos.vision.filters import sobel


def _images(rng, n=2, hw=(36, 44)):
    noise = rng.integers(0, 256, (n, *hw), dtype=np.uint8)
    smooth = (ndi.gaussian_filter(rng.random((n, *hw)), (0, 1.5, 1.5)) * 765).clip(0, 255).astype(np.uint8)
    steps = np.zeros((n, *hw), np.uint8)
    steps[:, hw[0] // 3 :, : hw[1] // 2] = 180
    steps[:, :, hw[1] // 4 * 3 :] = 90
    return np.concatenate([noise, smooth, steps])


@pytest.mark.parametrize("l2", [False, True])
@pytest.mark.parametrize("thresholds", [(50, 150), (20, 60), (30.5, 80.7), (100, 200), (0, 0)])
def test_matches_cv2_canny(rng, l2, thresholds):
    x = _images(rng)
    lo, hi = thresholds
    ours = canny(torch.from_numpy(x)[:, None], lo, hi, l2)[:, 0].numpy()
    ref = np.stack([cv2.Canny(a, lo, hi, L2gradient=l2) for a in x]) > 0
    np.testing.assert_array_equal(ours, ref)


def test_tiny_images_match_cv2(rng):
    for hw in [(1, 1), (1, 5), (4, 1), (3, 3)]:
        x = rng.integers(0, 256, (2, *hw), dtype=np.uint8)
        ours = canny(torch.from_numpy(x)[:, None], 10, 30)[:, 0].numpy()
        ref = np.stack([cv2.Canny(a, 10, 30) for a in x]) > 0
        np.testing.assert_array_equal(ours, ref)


def test_sobel_matches_cv2(rng):
    x = rng.integers(0, 256, (1, 1, 9, 11), dtype=np.uint8)
    dx, dy = sobel(torch.from_numpy(x))
    np.testing.assert_array_equal(
        dx[0, 0].numpy(), cv2.Sobel(x[0, 0], cv2.CV_16S, 1, 0, borderType=cv2.BORDER_REPLICATE)
    )
    np.testing.assert_array_equal(
        dy[0, 0].numpy(), cv2.Sobel(x[0, 0], cv2.CV_16S, 0, 1, borderType=cv2.BORDER_REPLICATE)
    )


def test_float_path_agrees_with_uint8_off_ties(rng):
    # the float direction test uses tan(22.5 deg) instead of its 15-bit fixed point: only exact ties may differ
    x = _images(rng)
    hard = canny(torch.from_numpy(x)[:, None], 50, 150).numpy()
    flt = canny(torch.from_numpy(x)[:, None].double() / 255, 50 / 255, 150 / 255).numpy()
    assert (hard != flt).mean() < 1e-3


def test_hysteresis_keeps_long_weak_chains():
    x = np.zeros((1, 20, 200), np.uint8)
    x[0, 10:, :] = 40  # a weak step along 200 columns...
    x[0, 10:, :3] = 255  # ...that is strong only at its left end
    ours = canny(torch.from_numpy(x)[:, None], 50, 300)[0, 0].numpy()
    ref = cv2.Canny(x[0], 50, 300) > 0
    np.testing.assert_array_equal(ours, ref)
    assert ref.sum() > 190


def test_soft_converges_and_gradcheck(rng):
    x = torch.from_numpy(_images(rng, 1, (12, 14))[:, None]).double() / 255
    hard = canny(x, 0.2, 0.5).double()
    errs = [(canny(x, 0.2, 0.5, temperature=t) - hard).abs().max().item() for t in (0.05, 5e-3, 1e-6)]
    assert errs[0] >= errs[1] >= errs[2] and errs[2] < 1e-3
    # continuous values: no exact ties, where |dx| and the hard edge choice are not differentiable
    xs = torch.from_numpy(rng.random((1, 1, 5, 6))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: canny(t, 0.2, 0.5, temperature=0.1), (xs,))


def test_fuse_edges_matches_add_weighted(rng):
    x = rng.integers(0, 256, (2, 1, 20, 30), dtype=np.uint8)
    e = rng.random((2, 1, 20, 30)) > 0.5
    for a, b, g in [(0.5, 0.5, 0.0), (0.7, 0.3, 0.0), (0.3, 0.9, 10.5), (0.25, 0.75, 0.5)]:
        ours = fuse_edges(torch.from_numpy(x), torch.from_numpy(e), a, b, g).numpy()
        ref = [cv2.addWeighted(x[i, 0], a, (e[i, 0] * 255).astype(np.uint8), b, g) for i in range(2)]
        np.testing.assert_array_equal(ours, np.stack(ref)[:, None])


def test_fuse_edges_float_and_gradcheck():
    x = torch.rand(1, 1, 4, 4, dtype=torch.float64, requires_grad=True)
    e = torch.rand(1, 1, 4, 4, dtype=torch.float64, requires_grad=True)
    out = fuse_edges(x, e, 0.6)
    torch.testing.assert_close(out, (0.6 * x + 0.4 * e).clamp(0, 1))
    assert torch.autograd.gradcheck(lambda a, b: fuse_edges(a, b, 0.6), (x, e))


def test_errors():
    x = torch.zeros(1, 1, 4, 4, dtype=torch.uint8)
    with pytest.raises(TypeError, match="low"):
        canny(x, "a", 3)
    with pytest.raises(TypeError, match="x"):
        canny(x, 1, 3, temperature=0.1)
    with pytest.raises(ValueError, match="edges"):
        fuse_edges(x, torch.zeros(1, 1, 4, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match="x"):
        canny(torch.zeros(4, 4), 1, 2)
    # OpenCV swaps a reversed pair silently; a reversed, negative or non-finite threshold is an error here
    with pytest.raises(ValueError, match="low, high"):
        canny(x, 150, 50)
    for lo, hi in ((-1, 3), (1, float("nan")), (1, float("inf"))):
        with pytest.raises(ValueError, match="low|high"):
            canny(x, lo, hi)
    with pytest.raises(TypeError, match="x"):
        canny(torch.zeros(1, 1, 4, 4, dtype=torch.bool), 1, 2)
    with pytest.raises(ValueError, match="edges"):
        fuse_edges(x, torch.zeros(1, 1, 4, 4, dtype=torch.bool, device="meta"))
    with pytest.raises(ValueError, match="alpha"):
        fuse_edges(x, x > 0, float("nan"))


def test_nan_pixels_make_no_edges():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 1, 12, 14, generator=g, dtype=torch.float64)
    x[0, 0, 5, 6] = float("nan")
    hard = canny(x, 0.05, 0.2)
    assert not hard[0, 0, 4:7, 5:8].any()  # the NaN and the pixels whose Sobel window holds it
    xr = x.clone().requires_grad_(True)
    soft = canny(xr, 0.05, 0.2, temperature=0.01)
    assert torch.isfinite(soft).all() and (soft[0, 0, 4:7, 5:8] == 0).all()
    soft.sum().backward()
    assert torch.isfinite(xr.grad).all()


@pytest.mark.parametrize("pixels", [1, 7, 50, 1 << 18])
@pytest.mark.parametrize("shape", [(2, 1, 9, 13), (1, 2, 1, 5), (3, 1, 17, 1)])
def test_blocked_sobel_equals_cv2_sobel(pixels, shape):
    """The cache-blocked uint8 Sobel behind Canny (frames or bands of rows with a halo) equals cv2.Sobel."""
    from dkpos.vision.filters import _sobel_l1_u8

    g = torch.Generator().manual_seed(pixels + shape[2])
    x = torch.randint(0, 256, shape, generator=g, dtype=torch.uint8)
    dx, dy, mag = _sobel_l1_u8(x, pixels=pixels)
    for b in range(shape[0]):
        for c in range(shape[1]):
            img = x[b, c].numpy()
            rx = cv2.Sobel(img, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
            ry = cv2.Sobel(img, cv2.CV_16S, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
            np.testing.assert_array_equal(dx[b, c].numpy(), rx)
            np.testing.assert_array_equal(dy[b, c].numpy(), ry)
            np.testing.assert_array_equal(mag[b, c].numpy(), np.abs(rx) + np.abs(ry))
