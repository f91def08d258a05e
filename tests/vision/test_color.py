import cv2
import numpy as np
import pytest
import torch

from dkpos.vision import to_gray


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
