"""The paper's back-propagation network (section "Neural network recognition").

7 inputs (the shape features), a first hidden layer of 20 ``logsig``
neurons, a second of 3 ``purelin`` neurons and 3 linear outputs: the
MATLAB ``newff([..], [20 3 3], {'logsig','purelin','purelin'})`` network.
Any topology and transfer functions can be configured.

Initialisation, as MATLAB's ``initnw`` does it layer by layer:

* a layer whose transfer function has a finite active input region
  (``logsig`` [-4,4], ``tansig`` [-2,2]) gets Nguyen-Widrow weights:
  magnitude ``0.7 S^(1/R)`` times unit-norm random rows (``randnr``: uniform
  [-1,1] rows, normalised), biases ``magnitude * linspace(-1,1,S) *
  sign(w[:,0])``, then mapped from net inputs in [-1,1] to the active
  region and from the layer's input range (the scaler's [0,1] for the first
  layer, the previous layer's output range otherwise, infinite ranges clipped
  to [-1,1]) to [-1,1];
* a layer with an infinite active region (``purelin``) gets ``rands``:
  weights and biases uniform in [-1,1].

``init="torch"`` keeps PyTorch's default ``nn.Linear`` initialisation.
All random draws go through an explicit ``torch.Generator`` (float64, then
cast), so a seed gives the same net in float32 and float64.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor, nn

from dkpos._checks import check_floating, check_shape

__all__ = ["TRANSFER_FUNCTIONS", "BPNet", "nguyen_widrow_", "rands_"]

#: name -> (function, active input region, output range); MATLAB's ``fcn('active')`` and ``fcn('output')``.
TRANSFER_FUNCTIONS: dict[str, tuple] = {
    "logsig": (torch.sigmoid, (-4.0, 4.0), (0.0, 1.0)),
    "tansig": (torch.tanh, (-2.0, 2.0), (-1.0, 1.0)),
    "purelin": (lambda n: n, (-math.inf, math.inf), (-math.inf, math.inf)),
}


def _uniform(shape: tuple[int, ...], generator: torch.Generator | None) -> Tensor:
    """MATLAB ``rands``: uniform in [-1,1], float64."""
    return torch.rand(shape, generator=generator, dtype=torch.float64) * 2.0 - 1.0


@torch.no_grad()
def rands_(layer: nn.Linear, generator: torch.Generator | None = None) -> nn.Linear:
    """MATLAB ``rands`` initialisation: weights then biases uniform in [-1,1] (in place)."""
    w = _uniform(tuple(layer.weight.shape), generator)
    layer.weight.copy_(w.to(layer.weight.dtype))
    if layer.bias is not None:
        layer.bias.copy_(_uniform(tuple(layer.bias.shape), generator).to(layer.bias.dtype))
    return layer


@torch.no_grad()
def nguyen_widrow_(
    layer: nn.Linear,
    input_range: Tensor,
    active: tuple[float, float] = (-4.0, 4.0),
    generator: torch.Generator | None = None,
) -> nn.Linear:
    """MATLAB ``initnw``/``calcnw`` Nguyen-Widrow initialisation of one layer (in place).

    Args:
        layer: an ``nn.Linear`` with S outputs and R inputs and a bias.
        input_range: ``(R,2)`` [min, max] of each input; constant inputs
            (min == max) get zero weights, as MATLAB removes them.
        active: the active input region [Nmin, Nmax] of the layer's transfer
            function (logsig: [-4,4]).
        generator: the random source.

    Returns:
        ``layer``, with ``weight (S,R)`` and ``bias (S,)`` set.
    """
    if not isinstance(layer, nn.Linear) or layer.bias is None:
        raise TypeError("layer: expected an nn.Linear with a bias")
    S, R = layer.weight.shape
    pr = check_shape("input_range", input_range, (R, 2), expected=f"({R},2)").to(torch.float64)
    if not (math.isfinite(active[0]) and math.isfinite(active[1])):
        raise ValueError(f"active: expected a finite region, got {active!r} (use rands_ for purelin layers)")
    nmin, nmax = float(active[0]), float(active[1])
    if nmax == nmin:  # MATLAB: force a spread across hardlim
        nmin, nmax = nmin - 1.0, nmax + 1.0
    pr = torch.where(torch.isfinite(pr).all(dim=1, keepdim=True), pr, torch.tensor([0.0, 1.0], dtype=torch.float64))
    ind = (pr[:, 0] != pr[:, 1]).nonzero().flatten()
    r = int(ind.numel())
    w_full = torch.zeros(S, R, dtype=torch.float64)
    if r == 0 or S == 0:
        layer.weight.copy_(w_full.to(layer.weight.dtype))
        layer.bias.zero_()
        return layer
    prv = pr[ind]
    w_mag = 0.7 * S ** (1.0 / r)
    direction = _uniform((S, r), generator)
    direction = direction / direction.norm(dim=1, keepdim=True).clamp_min(torch.finfo(torch.float64).tiny)
    w = w_mag * direction
    if S == 1:
        b = torch.zeros(1, dtype=torch.float64)
    else:
        b = w_mag * torch.linspace(-1.0, 1.0, S, dtype=torch.float64) * torch.sign(w[:, 0])
    # net inputs [-1,1] -> active region
    x = 0.5 * (nmax - nmin)
    y = 0.5 * (nmax + nmin)
    w = x * w
    b = x * b + y
    # inputs in pr -> [-1,1]
    xs = 2.0 / (prv[:, 1] - prv[:, 0])
    ys = 1.0 - prv[:, 1] * xs
    b = w @ ys + b
    w = w * xs[None, :]
    w_full[:, ind] = w
    layer.weight.copy_(w_full.to(layer.weight.dtype))
    layer.bias.copy_(b.to(layer.bias.dtype))
    return layer


class BPNet(nn.Module):
    """A feed-forward back-propagation network with MATLAB transfer functions.

    Args:
        sizes: ``(R, S1, ..., SM)``, the input size then each layer's size;
            the paper's is ``(7, 20, 3, 3)``.
        transfer: one transfer function per layer (``"logsig"``,
            ``"tansig"``, ``"purelin"``); the paper's is
            ``("logsig", "purelin", "purelin")``.
        init: ``"nguyen-widrow"`` (MATLAB ``initnw``) or ``"torch"``
            (PyTorch's ``nn.Linear`` default).
        input_range: ``(min, max)`` of every input for Nguyen-Widrow (the
            scaler's output range, [0,1] in the paper).
        generator: the random source for the initialisation.
        dtype: parameter dtype (float32 by default; float64 for gradcheck and
            the exactness tests).

    ``forward(x (B,R)) -> (B,SM)``.
    """

    def __init__(
        self,
        sizes: Sequence[int] = (7, 20, 3, 3),
        transfer: Sequence[str] = ("logsig", "purelin", "purelin"),
        init: Literal["nguyen-widrow", "torch"] = "nguyen-widrow",
        input_range: tuple[float, float] = (0.0, 1.0),
        generator: torch.Generator | None = None,
        dtype: torch.dtype | None = None,
    ):
        super().__init__()
        sizes = tuple(sizes)
        transfer = tuple(transfer)
        if len(sizes) < 2 or any(isinstance(s, bool) or not isinstance(s, int) or s < 1 for s in sizes):
            raise ValueError(f"sizes: expected at least two positive ints (inputs, layers...), got {sizes!r}")
        if len(transfer) != len(sizes) - 1:
            raise ValueError(f"transfer: expected {len(sizes) - 1} names (one per layer), got {len(transfer)}")
        for name in transfer:
            if name not in TRANSFER_FUNCTIONS:
                raise ValueError(f"transfer: unknown function {name!r}; expected one of {sorted(TRANSFER_FUNCTIONS)}")
        if init not in ("nguyen-widrow", "torch"):
            raise ValueError(f"init: expected 'nguyen-widrow' or 'torch', got {init!r}")
        lo, hi = float(input_range[0]), float(input_range[1])
        if not hi > lo:
            raise ValueError(f"input_range: expected (min, max) with min < max, got {input_range!r}")
        self.sizes = sizes
        self.transfer = transfer
        self.init = init
        self.input_range = (lo, hi)
        self.layers = nn.ModuleList(nn.Linear(a, b, dtype=dtype) for a, b in zip(sizes[:-1], sizes[1:]))
        self.reset_parameters(generator)

    @property
    def num_inputs(self) -> int:
        return self.sizes[0]

    @property
    def num_outputs(self) -> int:
        return self.sizes[-1]

    def extra_repr(self) -> str:
        return f"sizes={self.sizes}, transfer={self.transfer}, init={self.init!r}"

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Re-initialise every layer, first to last, with ``self.init``."""
        if self.init == "torch":
            if generator is None:
                for layer in self.layers:
                    layer.reset_parameters()
                return
            # nn.Linear's default (Kaiming-uniform weights, fan-in biases) drawn from ``generator``
            with torch.no_grad():
                for layer in self.layers:
                    bound = 1.0 / math.sqrt(layer.in_features)
                    for p in (layer.weight, layer.bias):
                        p.copy_((_uniform(tuple(p.shape), generator) * bound).to(p.dtype))
            return
        rng = torch.tensor([list(self.input_range)] * self.sizes[0], dtype=torch.float64)
        for layer, name in zip(self.layers, self.transfer):
            _, active, out_range = TRANSFER_FUNCTIONS[name]
            if math.isfinite(active[0]) and math.isfinite(active[1]):
                nguyen_widrow_(layer, rng, active, generator)
            else:
                rands_(layer, generator)
            lo, hi = max(out_range[0], -1.0), min(out_range[1], 1.0)
            rng = torch.tensor([[lo, hi]] * layer.out_features, dtype=torch.float64)

    def forward(self, x: Tensor) -> Tensor:
        """Outputs ``(B,SM)`` of inputs ``x (B,R)`` (already scaled); differentiable."""
        check_shape("x", x, ("B", self.sizes[0]), expected=f"(B,{self.sizes[0]})")
        check_floating("x", x)
        for layer, name in zip(self.layers, self.transfer):
            x = TRANSFER_FUNCTIONS[name][0](layer(x))
        return x
