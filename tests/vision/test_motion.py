import numpy as np
import pytest
import torch

from dkpos.vision import frame_difference_mask, motion_masks, three_frame_difference


def _ref(prev, cur, nxt, t):
    d1 = np.abs(cur.astype(np.float64) - prev)
    d2 = np.abs(nxt.astype(np.float64) - cur)
    return (d1 > t) & (d2 > t)


def test_uint8_equals_float_rule(rng):
    f = rng.integers(0, 256, (3, 2, 1, 12, 10), dtype=np.uint8)
    # concentrate differences around the threshold (3/255 < 0.0118 < 4/255)
    f[1] = np.clip(f[0].astype(int) + rng.integers(-6, 7, f[0].shape), 0, 255)
    f[2] = np.clip(f[1].astype(int) + rng.integers(-6, 7, f[0].shape), 0, 255)
    p, c, n = (torch.from_numpy(a) for a in f)
    ours = three_frame_difference(p, c, n)
    assert ours.dtype == torch.bool and ours.shape == (2, 1, 12, 10)
    np.testing.assert_array_equal(ours.numpy(), _ref(f[0] / 255, f[1] / 255, f[2] / 255, 0.0118))
    torch.testing.assert_close(ours, three_frame_difference(p.double() / 255, c.double() / 255, n.double() / 255))


@pytest.mark.parametrize("t", [1e-6, 0.0118, 0.2, 0.5, 0.999, 0.9999])
def test_uint8_threshold_range(rng, t):
    f = rng.integers(0, 256, (3, 1, 1, 9, 9), dtype=np.uint8)
    p, c, n = (torch.from_numpy(a) for a in f)
    ref = _ref(f[0] / 255, f[1] / 255, f[2] / 255, t)
    np.testing.assert_array_equal(three_frame_difference(p, c, n, t).numpy(), ref)


def test_sequence_form_matches_framewise(rng):
    seq = torch.from_numpy(rng.integers(0, 256, (2, 6, 1, 5, 7), dtype=np.uint8))
    m = motion_masks(seq)
    assert m.shape == (2, 4, 1, 5, 7)
    for t in range(1, 5):
        torch.testing.assert_close(m[:, t - 1], three_frame_difference(seq[:, t - 1], seq[:, t], seq[:, t + 1]))
    s = motion_masks(seq.double() / 255, temperature=0.01)
    for t in range(1, 5):
        d = three_frame_difference(seq[:, t - 1].double() / 255, seq[:, t].double() / 255, seq[:, t + 1].double() / 255,
                                   temperature=0.01)  # fmt: skip
        torch.testing.assert_close(s[:, t - 1], d)


def test_soft_converges_to_hard(rng):
    f = torch.from_numpy(rng.random((3, 2, 1, 8, 8)))
    hard = three_frame_difference(*f).double()
    errs = [(three_frame_difference(*f, temperature=t) - hard).abs().max().item() for t in (1e-2, 1e-3, 1e-5)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3


def test_gradcheck():
    f = [torch.rand(1, 1, 3, 3, dtype=torch.float64, requires_grad=True) for _ in range(3)]
    assert torch.autograd.gradcheck(lambda a, b, c: three_frame_difference(a, b, c, 0.05, temperature=0.1), f)
    s = torch.rand(1, 4, 1, 3, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: motion_masks(x, 0.05, temperature=0.1), (s,))


def test_errors():
    a = torch.zeros(1, 1, 4, 4)
    with pytest.raises(ValueError, match="next"):
        three_frame_difference(a, a, torch.zeros(1, 1, 4, 5))
    with pytest.raises(ValueError, match="gray_seq"):
        motion_masks(torch.zeros(1, 2, 1, 4, 4))
    with pytest.raises(ValueError, match="gray_seq"):
        motion_masks(torch.zeros(2, 1, 4, 4))
    with pytest.raises(ValueError, match="temperature"):
        three_frame_difference(a, a, a, temperature=0.0)
    with pytest.raises(TypeError, match="threshold"):
        three_frame_difference(a, a, a, threshold="x")
    with pytest.raises(TypeError, match="cur"):
        three_frame_difference(a, a.double(), a)
    with pytest.raises(TypeError, match="b"):
        frame_difference_mask(a, a.double())
    for bad in (0.0, -1.0, 1.0, float("inf")):
        with pytest.raises(ValueError, match="threshold"):
            three_frame_difference(a, a, a, threshold=bad)
        with pytest.raises(ValueError, match="threshold"):
            motion_masks(torch.zeros(1, 3, 1, 4, 4, dtype=torch.uint8), threshold=bad)
    with pytest.raises(ValueError, match="next"):
        three_frame_difference(a, a, torch.zeros(1, 1, 4, 4, device="meta"))
    with pytest.raises(TypeError, match="gray_seq"):
        motion_masks(torch.zeros(1, 3, 1, 4, 4, dtype=torch.bool))


def test_nan_pixels_never_move():
    g = torch.Generator().manual_seed(3)
    f = [torch.rand(2, 1, 5, 6, generator=g, dtype=torch.float64) for _ in range(3)]
    f[1][0, 0, 2, 3] = float("nan")
    hard = three_frame_difference(*f, threshold=0.05)
    assert not hard[0, 0, 2, 3]
    ref = _ref(*(x.numpy() for x in f), 0.05)
    np.testing.assert_array_equal(hard.numpy(), ref)  # numpy's NaN comparisons are False too
    xs = [x.clone().requires_grad_(True) for x in f]
    soft = three_frame_difference(*xs, threshold=0.05, temperature=0.01)
    assert soft[0, 0, 2, 3] == 0 and torch.isfinite(soft).all()
    soft.sum().backward()
    for x in xs:
        assert torch.isfinite(x.grad).all()
    clean = [x.clone() for x in f]
    clean[1][0, 0, 2, 3] = 0.5
    ref_soft = three_frame_difference(*clean, threshold=0.05, temperature=0.01)
    keep = torch.ones_like(soft, dtype=torch.bool)
    keep[0, 0, 2, 3] = False
    torch.testing.assert_close(soft.detach()[keep], ref_soft[keep])


@pytest.mark.parametrize(
    "shape, t",
    [
        ((2, 7, 1, 5, 6), 0.0118),  # one block per sequence
        ((1, 200, 1, 16, 64), 0.0118),  # frames grouped in blocks, with a remainder
        ((2, 5, 1, 40, 4000), 0.02),  # bands of rows within a frame
        ((1, 4, 1, 3, 140000), 0.5 / 255),  # one-row bands; c = 0
        ((1, 6, 1, 8, 8), 254.5 / 255),  # c = 254, the largest level with the integer path
    ],
)
def test_sequence_blocks_match_the_float_rule(rng, shape, t):
    seq = rng.integers(0, 256, shape, dtype=np.uint8)
    # odd frames near their predecessor: many differences around the threshold
    odd = seq[:, 1::2].shape
    seq[:, 1::2] = np.clip(seq[:, ::2][:, : odd[1]].astype(int) + rng.integers(-6, 7, odd), 0, 255)
    ours = motion_masks(torch.from_numpy(seq), t)
    f = seq.astype(np.float64) / 255
    ref = _ref(f[:, :-2], f[:, 1:-1], f[:, 2:], t)
    assert ours.dtype == torch.bool and ours.shape == ref.shape
    np.testing.assert_array_equal(ours.numpy(), ref)


def test_uint8_empty_batch_and_strided_frames(rng):
    assert motion_masks(torch.zeros(0, 4, 1, 4, 5, dtype=torch.uint8)).shape == (0, 2, 1, 4, 5)
    seq = rng.integers(0, 256, (1, 6, 1, 7, 12), dtype=np.uint8)
    view = torch.from_numpy(seq)[..., ::2]  # non-contiguous frames
    f = seq[..., ::2].astype(np.float64) / 255
    np.testing.assert_array_equal(motion_masks(view).numpy(), _ref(f[:, :-2], f[:, 1:-1], f[:, 2:], 0.0118))
