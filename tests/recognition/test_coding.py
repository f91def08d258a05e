import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.recognition import PAPER_CLASS_VALUES, OutputCoding


def test_paper_coding_targets_and_decision():
    c = OutputCoding("paper")
    t = c.encode(torch.tensor([0, 1, 2]))
    torch.testing.assert_close(t, torch.tensor([[0.1] * 3, [0.2] * 3, [1.0] * 3]))
    # nearest class value to the mean output, by brute force over the values
    out = torch.tensor(
        [[0.11, 0.09, 0.1], [0.16, 0.16, 0.16], [0.7, 0.8, 0.9], [0.13, 0.14, 0.14]], dtype=torch.float64
    )
    d = c.decide(out)
    mean = out.mean(1).numpy()
    want = np.abs(mean[:, None] - np.array(PAPER_CLASS_VALUES)[None]).argmin(1)
    np.testing.assert_array_equal(d.label.numpy(), want)
    # score: 1 - distance / half-gap (half-gaps: codes 0.1, 0.2 -> sqrt(3)*0.05; code 1.0 -> sqrt(3)*0.4)
    codes = np.array(PAPER_CLASS_VALUES)[want][:, None]
    dist = np.linalg.norm(out.numpy() - codes, axis=1)
    h = np.sqrt(3) * np.array([0.05, 0.05, 0.4])[want]
    score = np.clip(1 - dist / h, 0, 1)
    np.testing.assert_allclose(d.score.numpy(), score, rtol=1e-12)
    np.testing.assert_array_equal(d.recognised.numpy(), score >= 0.5)
    assert d.recognised.tolist() == [True, False, False, False]


def test_onehot_is_argmax():
    c = OutputCoding("onehot")
    g = torch.Generator().manual_seed(0)
    out = torch.rand(50, 3, generator=g)
    np.testing.assert_array_equal(c.decide(out).label.numpy(), out.argmax(1).numpy())
    d = c.decide(torch.eye(3))
    assert d.score.tolist() == [1.0, 1.0, 1.0] and d.recognised.all()
    assert c.value(torch.eye(3)).tolist() == pytest.approx(list(PAPER_CLASS_VALUES))


def test_invalid_rows_and_nan_outputs_are_not_recognised():
    c = OutputCoding("paper")
    out = torch.tensor([[0.1, 0.1, 0.1], [float("nan")] * 3, [1.0, 1.0, 1.0]])
    d = c.decide(out, valid=torch.tensor([True, False, False]))
    assert d.label.tolist() == [0, -1, -1]
    assert d.recognised.tolist() == [True, False, False]
    assert d.score.tolist() == [1.0, 0.0, 0.0]
    d = c.decide(out)
    assert d.label.tolist() == [0, -1, 2]


def test_soft_assign_tends_to_hard_and_is_differentiable():
    c = OutputCoding("paper").double()
    out = torch.tensor([[0.12, 0.1, 0.09], [0.95, 1.0, 1.1]], dtype=torch.float64, requires_grad=True)
    p = c.soft_assign(out, 1e-4)
    assert p.argmax(1).tolist() == c.decide(out.detach()).label.tolist()
    assert torch.autograd.gradcheck(lambda o: c.soft_assign(o, 0.05), (out,))


def test_bad_input():
    with pytest.raises(ValueError, match="kind"):
        OutputCoding("binary")
    with pytest.raises(ValueError, match="distinct"):
        OutputCoding(class_values=(0.1, 0.1, 1.0))
    with pytest.raises(ValueError, match="one output per class"):
        OutputCoding("onehot", num_outputs=2)
    c = OutputCoding()
    with pytest.raises(ValueError, match="labels"):
        c.encode(torch.tensor([0, 3]))
    with pytest.raises(TypeError, match="integer"):
        c.encode(torch.tensor([0.0]))
    with pytest.raises(ValueError, match=r"outputs: expected \(B,3\)"):
        c.decide(torch.zeros(2, 4))
    with pytest.raises(TypeError, match="valid"):
        c.decide(torch.zeros(2, 3), valid=torch.ones(2))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.sampled_from(["paper", "onehot"]))
def test_decision_is_nearest_code(y, kind):
    c = OutputCoding(kind)
    out = torch.tensor([y], dtype=torch.float64)
    d = c.decide(out)
    dist = np.linalg.norm(c.codes.numpy() - np.array(y)[None], axis=1)
    assert dist[d.label.item()] == pytest.approx(dist.min())
    assert 0.0 <= d.score.item() <= 1.0
