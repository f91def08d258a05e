import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.vision import closing, dilate, erode, opening

SIZES = [(1, 1), (1, 7), (6, 1), (3, 2), (17, 23)]


def _cv(fn, x, kernel, iterations=1):
    out = []
    for a in x:
        a = np.ascontiguousarray(a[0])
        src = a.astype(np.uint8) if a.dtype == bool else a
        r = fn(src, kernel, iterations=iterations)
        out.append(r.astype(bool) if a.dtype == bool else r)
    return np.stack(out)[:, None]


def _image(rng, kind, hw):
    if kind == "bool":
        return rng.random((2, 1, *hw)) > 0.4
    if kind == "uint8":
        return rng.integers(0, 256, (2, 1, *hw), dtype=np.uint8)
    return rng.random((2, 1, *hw)).astype(np.float32)


@pytest.mark.parametrize("kind", ["bool", "uint8", "float32"])
@pytest.mark.parametrize("hw", SIZES)
@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, (3, 5), (4, 1)])
def test_square_elements_match_opencv(rng, kind, hw, k):
    x = _image(rng, kind, hw)
    kh, kw = (k, k) if isinstance(k, int) else k
    el = np.ones((kh, kw), np.uint8)
    t = torch.from_numpy(x)
    np.testing.assert_array_equal(erode(t, k).numpy(), _cv(cv2.erode, x, el))
    np.testing.assert_array_equal(dilate(t, k).numpy(), _cv(cv2.dilate, x, el))


@pytest.mark.parametrize("kind", ["bool", "uint8", "float32"])
def test_given_elements_match_opencv(rng, kind):
    x = _image(rng, kind, (15, 12))
    elements = [
        cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3)),
        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)),
        (rng.random((3, 4)) > 0.5).astype(np.uint8),
        np.array([[1, 0, 0], [0, 0, 0], [0, 0, 0]], np.uint8),  # anchor outside the element
    ]
    for el in elements:
        if not el.any():
            continue
        kt = torch.from_numpy(el)
        t = torch.from_numpy(x)
        np.testing.assert_array_equal(erode(t, kernel=kt).numpy(), _cv(cv2.erode, x, el))
        np.testing.assert_array_equal(dilate(t, kernel=kt).numpy(), _cv(cv2.dilate, x, el))


def test_opening_closing_iterations_match_morphology_ex(rng):
    x = rng.random((2, 1, 20, 21)) > 0.5
    el = np.ones((3, 3), np.uint8)
    for it in (1, 2):
        for ours, op in ((opening, cv2.MORPH_OPEN), (closing, cv2.MORPH_CLOSE)):
            ref = np.stack([cv2.morphologyEx(a[0].astype(np.uint8), op, el, iterations=it) for a in x])[:, None]
            np.testing.assert_array_equal(ours(torch.from_numpy(x), 3, iterations=it).numpy(), ref.astype(bool))


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 8), w=st.integers(1, 8), k=st.integers(1, 5), seed=st.integers(0, 2**31))
def test_property_binary_matches_opencv(h, w, k, seed):
    x = np.random.default_rng(seed).random((1, 1, h, w)) > 0.5
    el = np.ones((k, k), np.uint8)
    np.testing.assert_array_equal(erode(torch.from_numpy(x), k).numpy(), _cv(cv2.erode, x, el))
    np.testing.assert_array_equal(dilate(torch.from_numpy(x), k).numpy(), _cv(cv2.dilate, x, el))


def test_duality_and_single_pixel():
    x = torch.zeros(1, 1, 5, 5, dtype=torch.bool)
    x[0, 0, 0, 4] = True  # corner pixel
    assert dilate(x, 3).sum() == 4  # clipped by the border
    assert not erode(x, 3).any()
    assert erode(torch.ones(1, 1, 3, 3, dtype=torch.bool), 3).all()  # outside ignored


@pytest.mark.parametrize("op", [erode, dilate, opening, closing])
def test_soft_converges_to_hard(rng, op):
    x = torch.from_numpy(rng.random((2, 1, 9, 10)))
    hard = op(x, 3)
    errs = [(op(x, 3, temperature=t) - hard).abs().max().item() for t in (1e-1, 1e-2, 1e-4)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3
    el = torch.tensor([[0, 1, 0], [1, 1, 1]])
    assert (op(x, kernel=el, temperature=1e-4) - op(x, kernel=el)).abs().max() < 1e-3


def test_soft_is_exact_on_constant_images():
    x = torch.full((1, 1, 4, 5), 0.7, dtype=torch.float64)
    torch.testing.assert_close(erode(x, 3, temperature=0.5), x)
    torch.testing.assert_close(dilate(x, (3, 5), temperature=0.5), x)


@pytest.mark.parametrize("op", [erode, dilate, opening, closing])
def test_gradcheck(op):
    x = torch.rand(1, 1, 4, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: op(t, 3, temperature=0.2), (x,))
    el = torch.tensor([[1, 0], [1, 1]])
    assert torch.autograd.gradcheck(lambda t: op(t, kernel=el, temperature=0.2), (x,))


def test_errors():
    x = torch.zeros(1, 1, 4, 4, dtype=torch.bool)
    with pytest.raises(TypeError, match="x"):
        erode(x, 3, temperature=0.1)
    with pytest.raises(ValueError, match="ksize"):
        erode(x, 0)
    with pytest.raises(TypeError, match="ksize"):
        erode(x, "3")
    with pytest.raises(ValueError, match="kernel"):
        erode(x, kernel=torch.ones(3))
    with pytest.raises(ValueError, match="iterations"):
        erode(x, 3, iterations=-1)
    with pytest.raises(ValueError, match="x"):
        erode(torch.zeros(4, 4), 3)
