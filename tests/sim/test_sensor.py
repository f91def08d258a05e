"""The Kinect sensor model: noise law, quantisation, dropout rules, RGB noise."""

import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from dkpos.geometry.camera import RAW_INVALID, DepthModel, depth_to_raw, raw_to_depth
from dkpos.sim.sensor import SensorModel

MODEL = DepthModel()  # the paper's constants


def _raw_step(z: float) -> float:
    """Depth change (m) of one raw step at depth z under the paper's model (closed form)."""
    m = MODEL
    raw = (math.atan((z + m.O) / m.K) - m.L) / m.H
    return m.K * m.H / math.cos(m.H * raw + m.L) ** 2


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize("z", [1.0, 3.0])
def test_depth_noise_follows_the_configured_law(z, fast):
    """Before rounding, the depth error has std k z^2 (within 10%; the model is first order)."""
    s = SensorModel(fast_noise=fast)
    g = torch.Generator().manual_seed(0)
    depth = torch.full((4, 1, 100, 100), z, dtype=torch.float64)
    raw_c, sigma, ok = s.raw_parameters(depth, MODEL)
    assert bool(ok.all())
    noisy = raw_c + sigma * s.standard_normal(tuple(raw_c.shape), g, raw_c.dtype, raw_c.device)
    measured = raw_to_depth(noisy, MODEL)  # float raw: the continuous inverse
    std = float(measured.std())
    law = s.depth_noise_coeff * z * z
    assert abs(std - law) / law < 0.10, (std, law)
    assert abs(float(measured.mean()) - z) < 0.1 * law


@pytest.mark.parametrize("z", [1.0, 2.5])
def test_quantised_depth_noise(z):
    """After rounding to raw steps, the error variance is sigma^2 + step^2 / 12 (uniform
    quantisation error on depths spread over many steps), within 10% in std."""
    s = SensorModel(edge_dropout=False)
    g = torch.Generator().manual_seed(1)
    step = _raw_step(z)
    depth = z + torch.rand(8, 1, 100, 100, generator=g, dtype=torch.float64) * 20 * step
    raw_c, sigma, ok = s.raw_parameters(depth, MODEL)
    raw = s.quantize(raw_c, sigma, ok, MODEL, g)
    err = raw_to_depth(raw, MODEL) - depth
    d = depth.flatten().numpy()
    steps = np.array([_raw_step(float(v)) for v in d[::97]])
    law = math.sqrt(float(np.mean((s.depth_noise_coeff * d[::97] ** 2) ** 2 + steps**2 / 12)))
    assert abs(float(err.std()) - law) / law < 0.10, (float(err.std()), law)


def test_ideal_quantisation_equals_depth_to_raw_and_inverts_within_one_step():
    s = SensorModel.ideal()
    depth = torch.linspace(0.45, 4.9, 4000, dtype=torch.float64).reshape(1, 1, 40, 100)
    raw = s.raw_depth(depth, MODEL)
    torch.testing.assert_close(raw, depth_to_raw(depth, MODEL), rtol=0, atol=0)
    back = raw_to_depth(raw, MODEL)
    steps = torch.tensor([_raw_step(float(z)) for z in depth.flatten()], dtype=torch.float64).reshape(depth.shape)
    assert bool(((back - depth).abs() <= steps).all())


def test_range_dropout():
    depth = torch.tensor([0.3, 1.0, 5.5], dtype=torch.float64).reshape(1, 1, 1, 3)
    raw = SensorModel(depth_noise=False, edge_dropout=False).raw_depth(depth, MODEL)
    assert raw[0, 0, 0].tolist() == [RAW_INVALID, int(depth_to_raw(depth[..., 1], MODEL)), RAW_INVALID]
    # without range dropout, 0.3 m is still representable by the 11-bit code (raw >= 0 from 0.263 m)
    raw2 = SensorModel(depth_noise=False, edge_dropout=False, range_dropout=False).raw_depth(depth, MODEL)
    assert raw2[0, 0, 0, 0] != RAW_INVALID


def test_edge_candidates_match_scipy(rng):
    s = SensorModel(edge_dropout_prob=1.0)
    z = rng.uniform(1.0, 1.02, (2, 1, 40, 50))
    z[:, :, 10:25, 12:30] = 0.8  # a near object
    z[0, 0, 30:, 40:] = np.inf  # no surface
    ours = s.edge_candidates(torch.from_numpy(z)).numpy()
    zz = np.where(np.isfinite(z), z, np.inf)
    near = ndimage.minimum_filter(zz, size=(1, 1, 3, 3), mode="constant", cval=np.inf)
    with np.errstate(invalid="ignore"):
        ref = (zz - near) > s.edge_jump * zz
    np.testing.assert_array_equal(ours, ref)
    assert ours.sum() > 40
    # the near side of the jump keeps its readings
    assert not ours[:, :, 10:25, 12:30].any()


def test_edge_thinning_probability():
    s = SensorModel(edge_dropout_prob=0.3)
    edge = torch.ones(1, 1, 200, 200, dtype=torch.bool)
    kept = s.thin_edges(edge, torch.Generator().manual_seed(0)).float().mean()
    assert abs(float(kept) - 0.3) < 0.02
    assert not bool(s.thin_edges(torch.zeros_like(edge)).any())


def test_grazing_dropout():
    s = SensorModel(depth_noise=False, edge_dropout=False, grazing_angle_deg=80.0)
    depth = torch.ones(1, 1, 1, 4, dtype=torch.float64)
    cos = torch.tensor([1.0, math.cos(math.radians(79)), math.cos(math.radians(81)), 0.0]).reshape(1, 1, 1, 4)
    raw = s.raw_depth(depth, MODEL, cos)
    assert (raw[0, 0, 0] == RAW_INVALID).tolist() == [False, False, True, True]
    assert not bool((SensorModel.ideal().raw_depth(depth, MODEL, cos) == RAW_INVALID).any())


def test_rgb_noise_std_and_seed():
    s = SensorModel(rgb_noise_std=3 / 255)
    img = torch.full((2, 3, 100, 100), 0.5)
    a = s.rgb(img, torch.Generator().manual_seed(0))
    b = s.rgb(img, torch.Generator().manual_seed(0))
    c = s.rgb(img, torch.Generator().manual_seed(1))
    assert a.dtype == torch.uint8 and torch.equal(a, b) and not torch.equal(a, c)
    std = float(a.double().std())
    assert abs(std - 3.0) / 3.0 < 0.1  # gray levels (rounding adds 1/12 in variance: 3.01)
    assert torch.equal(SensorModel(rgb_noise=False).rgb(img), torch.full_like(a, 128))


def test_noise_bank_frames_are_independent():
    s = SensorModel()
    x = s.standard_normal((64, 1000), torch.Generator().manual_seed(0), torch.float64, "cpu")
    corr = np.corrcoef(x.numpy())
    off = corr[~np.eye(64, dtype=bool)]
    assert np.abs(off).max() < 0.2 and abs(float(x.mean())) < 0.02 and abs(float(x.std()) - 1) < 0.02


@pytest.mark.parametrize(
    "kwargs",
    [
        {"depth_noise_coeff": -1.0},
        {"edge_jump": float("nan")},
        {"edge_dropout_prob": 1.5},
        {"grazing_angle_deg": 0.0},
        {"rgb_noise_std": -0.1},
    ],
)
def test_bad_settings(kwargs):
    with pytest.raises(ValueError, match="SensorModel"):
        SensorModel(**kwargs)


def test_dropout_mask_shape_check():
    with pytest.raises(ValueError, match="depth"):
        SensorModel().dropout_mask(torch.ones(4, 4))
