import math

import numpy as np
import pytest
import torch

from dkpos.recognition import BPNet, nguyen_widrow_

from . import gdx_reference as ref


def test_paper_topology_by_default():
    net = BPNet()
    assert [tuple(layer.weight.shape) for layer in net.layers] == [(20, 7), (3, 20), (3, 3)]
    assert net.transfer == ("logsig", "purelin", "purelin")
    assert sum(p.numel() for p in net.parameters()) == 20 * 8 + 3 * 21 + 3 * 4


def test_forward_matches_numpy_reference(rng):
    net = BPNet(sizes=(7, 6, 5, 3), transfer=("logsig", "tansig", "purelin"), dtype=torch.float64)
    x = rng.uniform(size=(11, 7))
    ws = [layer.weight.detach().numpy() for layer in net.layers]
    bs = [layer.bias.detach().numpy() for layer in net.layers]
    # three layers of <= 7-term dot products and a logsig / tanh (well conditioned for |n| ~ 1): the two
    # implementations' summation orders and libm differ by a few ulps of the terms summed, ~1e-14 relative for an
    # output that cancels to ~1e-2 of them (the init is unseeded); 1e-12 leaves >10x
    np.testing.assert_allclose(
        net(torch.from_numpy(x)).detach().numpy(), ref.forward(ws, bs, net.transfer, x)[-1], rtol=1e-12, atol=1e-14
    )


def test_nguyen_widrow_closed_form_properties():
    S, R = 20, 7
    net = BPNet(generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    W, b = net.layers[0].weight.detach(), net.layers[0].bias.detach()
    w_mag = 0.7 * S ** (1 / R)
    # [-1,1] net inputs -> logsig's active region [-4,4] (x4), inputs [0,1] -> [-1,1] (x2): row norms 8*w_mag
    np.testing.assert_allclose(W.norm(dim=1).numpy(), 8 * w_mag, rtol=1e-12)
    # at the centre of the input space the net inputs are spread evenly over the active region
    centre = W @ torch.full((R,), 0.5, dtype=torch.float64) + b
    expected = 4 * w_mag * torch.linspace(-1, 1, S, dtype=torch.float64) * torch.sign(W[:, 0])
    np.testing.assert_allclose(centre.numpy(), expected.numpy(), rtol=1e-12, atol=1e-12)
    # purelin layers get MATLAB rands: uniform in [-1,1]
    for layer in net.layers[1:]:
        assert layer.weight.abs().max() <= 1 and layer.bias.abs().max() <= 1


def test_nguyen_widrow_input_range_and_constant_inputs():
    layer = torch.nn.Linear(3, 5, dtype=torch.float64)
    pr = torch.tensor([[-2.0, 6.0], [1.0, 1.0], [0.0, 0.5]], dtype=torch.float64)
    nguyen_widrow_(layer, pr, (-4, 4), torch.Generator().manual_seed(0))
    W, b = layer.weight.detach(), layer.bias.detach()
    assert torch.all(W[:, 1] == 0)  # constant input: no weight
    w_mag = 0.7 * 5 ** (1 / 2)
    scale = torch.tensor([2 / 8, 2 / 0.5], dtype=torch.float64)
    np.testing.assert_allclose((W[:, [0, 2]] / (4 * scale)).norm(dim=1).numpy(), w_mag, rtol=1e-12)
    centre = W @ torch.tensor([2.0, 1.0, 0.25], dtype=torch.float64) + b
    expected = 4 * w_mag * torch.linspace(-1, 1, 5, dtype=torch.float64) * torch.sign(W[:, 0])
    np.testing.assert_allclose(centre.numpy(), expected.numpy(), rtol=1e-12, atol=1e-12)


def test_initialisation_is_seeded_and_dtype_independent():
    a = BPNet(generator=torch.Generator().manual_seed(7))
    b = BPNet(generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    c = BPNet(generator=torch.Generator().manual_seed(8))
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb.float())
    assert not torch.equal(a.layers[0].weight, c.layers[0].weight)
    t1 = BPNet(init="torch", generator=torch.Generator().manual_seed(7))
    t2 = BPNet(init="torch", generator=torch.Generator().manual_seed(7))
    assert torch.equal(t1.layers[0].weight, t2.layers[0].weight)
    assert t1.layers[0].weight.abs().max() <= 1 / math.sqrt(7)


def test_gradcheck():
    net = BPNet(dtype=torch.float64)
    x = torch.rand(5, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(net, (x,))


def test_bad_config_and_input():
    with pytest.raises(ValueError, match="sizes"):
        BPNet(sizes=(7,), transfer=())
    with pytest.raises(ValueError, match="transfer"):
        BPNet(sizes=(7, 3), transfer=("logsig", "purelin"))
    with pytest.raises(ValueError, match="unknown function"):
        BPNet(sizes=(7, 3), transfer=("relu",))
    with pytest.raises(ValueError, match="init"):
        BPNet(init="xavier")
    with pytest.raises(ValueError, match=r"x: expected \(B,7\)"):
        BPNet()(torch.rand(4, 6))
    with pytest.raises(TypeError, match="floating"):
        BPNet()(torch.ones(4, 7, dtype=torch.int64))
    with pytest.raises(ValueError, match="finite region"):
        nguyen_widrow_(torch.nn.Linear(2, 2), torch.zeros(2, 2), (-math.inf, math.inf))
