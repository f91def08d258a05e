import numpy as np
import pytest
import scipy.ndimage as ndi
import torch

from dkpos.vision import mask_centroid, target_centroid


def test_mask_centroid_matches_scipy_center_of_mass(rng):
    m = rng.random((3, 1, 12, 17)) < 0.3
    m[2] = False
    uv, valid = mask_centroid(torch.from_numpy(m))
    assert uv.shape == (3, 2) and valid.tolist() == [True, True, False]
    for i in range(2):
        r, c = ndi.center_of_mass(m[i, 0].astype(float))
        np.testing.assert_allclose(uv[i].numpy(), [c, r], atol=1e-5)
    assert uv[2].eq(0).all() and torch.isfinite(uv).all()


def test_mask_centroid_soft_dtype_and_gradcheck():
    w = torch.rand(2, 1, 4, 5, dtype=torch.float64, requires_grad=True)
    uv, valid = mask_centroid(w)
    assert uv.dtype == torch.float64 and valid.all()
    assert torch.autograd.gradcheck(lambda t: mask_centroid(t)[0], (w,))


def _tc_ref(g, m, t, sign):
    rows, cols = np.nonzero(m)
    box = g[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1].astype(float)
    w = np.maximum(sign * (box - t), 0)
    ii, jj = np.mgrid[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
    return np.array([(w * jj).sum() / w.sum(), (w * ii).sum() / w.sum()])


def test_target_centroid_fixed_threshold_matches_formula(rng):
    g = rng.integers(0, 256, (2, 1, 20, 24), dtype=np.uint8)
    m = np.zeros_like(g, dtype=bool)
    m[0, 0, 3:9, 5:15] = True
    m[1, 0, 10:18, 2:6] = True
    uv, valid = target_centroid(torch.from_numpy(g), torch.from_numpy(m), threshold=100.0, polarity="bright")
    assert valid.all()
    for i in range(2):
        np.testing.assert_allclose(uv[i].numpy(), _tc_ref(g[i, 0], m[i, 0], 100.0, 1), rtol=1e-5)
    uv, _ = target_centroid(torch.from_numpy(g), torch.from_numpy(m), threshold=100.0, polarity="dark")
    np.testing.assert_allclose(uv[1].numpy(), _tc_ref(g[1, 0], m[1, 0], 100.0, -1), rtol=1e-5)


def test_target_centroid_adaptive_finds_a_bright_disc():
    yy, xx = np.mgrid[:40, :50]
    g = np.where((yy - 17.0) ** 2 + (xx - 30.0) ** 2 <= 36, 200, 40).astype(np.uint8)[None, None]
    m = g > 100
    m2 = np.zeros_like(m)
    m2[0, 0, 8:27, 20:40] = True  # a loose box around it
    for mask in (m, m2):
        uv, valid = target_centroid(torch.from_numpy(g), torch.from_numpy(mask))
        assert valid.all()
        np.testing.assert_allclose(uv[0].numpy(), [30.0, 17.0], atol=1e-9)
    dark = (255 - g).astype(np.uint8)
    uv, valid = target_centroid(torch.from_numpy(dark), torch.from_numpy(m))
    np.testing.assert_allclose(uv[0].numpy(), [30.0, 17.0], atol=1e-9)


def test_target_centroid_empty_and_weightless_are_invalid():
    g = torch.full((2, 1, 6, 6), 0.5, dtype=torch.float64)
    m = torch.zeros(2, 1, 6, 6, dtype=torch.bool)
    m[1, 0, 2:4, 2:4] = True
    uv, valid = target_centroid(g, m)
    assert valid.tolist() == [False, True] and uv[0].eq(0).all()
    torch.testing.assert_close(uv[1], torch.tensor([2.5, 2.5], dtype=torch.float64))  # flat box: its centre
    uv, valid = target_centroid(g, m, threshold=0.5, polarity="bright")  # nothing above T
    assert not valid.any() and uv.eq(0).all()


def test_target_centroid_soft_converges_and_gradcheck(rng):
    g = torch.from_numpy(rng.random((1, 1, 8, 9)))
    m = torch.zeros(1, 1, 8, 9, dtype=torch.bool)
    m[0, 0, 2:6, 1:7] = True
    hard, _ = target_centroid(g, m, threshold=0.5, polarity="bright")
    errs = [
        (target_centroid(g, m, 0.5, "bright", temperature=t)[0] - hard).abs().max().item() for t in (0.1, 1e-2, 1e-4)
    ]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3
    gg = g.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: target_centroid(x, m, 0.5, "bright", temperature=0.1)[0], (gg,))


def test_errors():
    g = torch.zeros(1, 1, 4, 4)
    with pytest.raises(ValueError, match="mask"):
        target_centroid(g, torch.zeros(1, 1, 4, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match="polarity"):
        target_centroid(g, torch.zeros(1, 1, 4, 4, dtype=torch.bool), polarity="up")
    with pytest.raises(TypeError, match="mask"):
        mask_centroid(torch.zeros(1, 1, 4, 4, dtype=torch.int32))
