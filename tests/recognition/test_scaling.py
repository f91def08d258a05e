import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dkpos.recognition import MinMaxScaler, NotFittedError


def mapminmax_reference(x_train, x, ymin=0.0, ymax=1.0):
    """mapminmax by its documented formula, per feature (column); a constant feature (zero range, or a
    gain over 1e14 as in MATLAB) gets gain 1 and offset xmin."""
    xmin, xmax = x_train.min(axis=0), x_train.max(axis=0)
    rng = xmax - xmin
    with np.errstate(divide="ignore", over="ignore"):
        gain = (ymax - ymin) / rng
    gain = np.where((rng == 0) | ~np.isfinite(gain) | (np.abs(gain) > 1e14), 1.0, gain)
    return (x - xmin) * gain + ymin


def test_matches_mapminmax_formula(rng):
    xt = rng.normal(size=(50, 7)) * rng.uniform(0.1, 100, size=7) + rng.uniform(-50, 50, size=7)
    xn = rng.normal(size=(9, 7)) * 30
    s = MinMaxScaler(7).fit(torch.from_numpy(xt))
    np.testing.assert_allclose(s.transform(torch.from_numpy(xn)).numpy(), mapminmax_reference(xt, xn), rtol=1e-12)
    y = s.transform(torch.from_numpy(xt)).numpy()
    np.testing.assert_allclose(y.min(0), 0.0, atol=1e-15)
    np.testing.assert_allclose(y.max(0), 1.0, atol=1e-12)


def test_custom_range_and_inverse(rng):
    xt = torch.from_numpy(rng.uniform(-3, 9, size=(20, 4)))
    s = MinMaxScaler(4, ymin=-1, ymax=1).fit(xt)
    y = s(xt)
    np.testing.assert_allclose(y.numpy(), mapminmax_reference(xt.numpy(), xt.numpy(), -1, 1), rtol=1e-12)
    torch.testing.assert_close(s.inverse_transform(y), xt, rtol=1e-12, atol=1e-12)


def test_constant_feature_maps_to_ymin_and_stays_finite():
    xt = torch.tensor([[1.0, 5.0], [2.0, 5.0], [3.0, 5.0]])
    s = MinMaxScaler(2).fit(xt)
    y = s(xt)
    assert torch.all(y[:, 1] == 0.0)
    assert torch.isfinite(s(torch.tensor([[0.0, 7.0]]))).all()
    np.testing.assert_allclose(s(torch.tensor([[2.0, 7.0]])).numpy(), [[0.5, 2.0]])


def test_dtype_follows_input_and_state_dict_round_trip():
    xt = torch.rand(10, 3, generator=torch.Generator().manual_seed(0))
    s = MinMaxScaler(3).fit(xt)
    assert s(xt).dtype == torch.float32 and s(xt.double()).dtype == torch.float64
    s2 = MinMaxScaler(3)
    s2.load_state_dict(s.state_dict())
    assert bool(s2.fitted)
    torch.testing.assert_close(s2(xt), s(xt))


def test_gradcheck():
    xt = torch.rand(10, 3, dtype=torch.float64)
    s = MinMaxScaler(3).fit(xt)
    x = torch.rand(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(s, (x,))


def test_bad_input():
    s = MinMaxScaler(3)
    with pytest.raises(NotFittedError, match="not fitted"):
        s(torch.rand(2, 3))
    with pytest.raises(ValueError, match=r"x: expected \(N,3\)"):
        s.fit(torch.rand(5, 4))
    with pytest.raises(ValueError, match="finite"):
        s.fit(torch.tensor([[1.0, float("nan"), 2.0]]))
    with pytest.raises(ValueError, match="at least one"):
        s.fit(torch.zeros(0, 3))
    with pytest.raises(TypeError, match="floating"):
        s.fit(torch.ones(3, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="num_features"):
        MinMaxScaler(0)
    with pytest.raises(ValueError, match="ymin"):
        MinMaxScaler(3, ymin=1, ymax=0)
    s.fit(torch.rand(5, 3))
    with pytest.raises(ValueError, match=r"x: expected \(\.\.\.,3\)"):
        s(torch.rand(2, 2))


@settings(max_examples=50, deadline=None)
@given(
    hnp.arrays(
        np.float64, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12), elements=st.floats(-1e6, 1e6)
    )
)
def test_training_data_lands_in_unit_interval(x):
    s = MinMaxScaler(x.shape[1]).fit(torch.from_numpy(x))
    y = s(torch.from_numpy(x)).numpy()
    assert np.isfinite(y).all()
    assert y.min() >= -1e-9 and y.max() <= 1 + 1e-9
    np.testing.assert_allclose(y, mapminmax_reference(x, x), atol=1e-9)
