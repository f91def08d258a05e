"""MATLAB's ``trainlm``: Levenberg-Marquardt training of a small network, full batch.

MATLAB's ``newff`` trains with ``trainlm`` unless told otherwise; the paper
names traingdx's parameters, but its reported run (47 epochs, MSE 1.24e-8
in 5 s) is what Levenberg-Marquardt does on a 7-20-3-3 net, not what
gradient descent does (:mod:`dkpos.recognition.traingdx` needs thousands of
epochs). We offer both; the paper-settings run uses traingdx.

Per epoch, with ``e`` the errors ``output - target`` of all samples and
outputs flattened, ``J = de/dX`` (one row per error, one column per weight
or bias) and ``perf = mean(e^2)``::

    stop if perf <= goal, epoch == epochs, ||2 J'e / numel(e)|| <= min_grad, or mu > mu_max
    loop:
        dX = -(J'J + mu I)^-1 J'e;  perf2 = perf(X + dX)
        if perf2 < perf:  X = X + dX;  mu *= mu_dec;  break
        mu *= mu_inc;  if mu > mu_max: break      # (stop)

Defaults are MATLAB's (``mu`` 0.001, ``mu_dec`` 0.1, ``mu_inc`` 10,
``mu_max`` 1e10, ``min_grad`` 1e-7). The Jacobian is computed per sample
in closed form for a BPNet (back-propagation of each output, batched over the samples), else with
``torch.func.jacrev``; its size
is ``numel(e) x numel(X)`` (2700 x 235 for the paper's net and 900 samples).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.func import functional_call, jacrev

from dkpos._checks import check_finite, check_floating, check_shape
from dkpos.recognition.bpnet import TRANSFER_FUNCTIONS, BPNet
from dkpos.recognition.traingdx import BestTracker, GDXHistory, GDXResult

__all__ = ["LMRules", "train_lm", "jacobian"]


@dataclass(frozen=True)
class LMRules:
    """trainlm's parameters and stopping rules (MATLAB defaults; ``goal`` and ``epochs`` as the paper's run)."""

    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    goal: float = 1e-7
    epochs: int = 1000
    min_grad: float = 1e-7

    def __post_init__(self) -> None:
        if not (self.mu > 0 and 0 < self.mu_dec < 1 < self.mu_inc and self.mu_max > self.mu):
            raise ValueError(
                f"mu, mu_dec, mu_inc, mu_max: expected mu > 0, 0 < mu_dec < 1 < mu_inc and mu_max > mu, got "
                f"{self.mu}, {self.mu_dec}, {self.mu_inc}, {self.mu_max}"
            )
        if isinstance(self.epochs, bool) or not isinstance(self.epochs, int) or self.epochs < 0:
            raise ValueError(f"epochs: expected an int >= 0, got {self.epochs!r}")


def _flat_params(model: nn.Module) -> tuple[list[str], list[torch.Size], list[int], Tensor]:
    named = list(model.named_parameters())
    names = [n for n, _ in named]
    shapes = [p.shape for _, p in named]
    sizes = [p.numel() for _, p in named]
    flat = torch.cat([p.detach().reshape(-1) for _, p in named])
    return names, shapes, sizes, flat


def _bpnet_jacobian(net, x: Tensor) -> tuple[Tensor, Tensor]:
    """Closed-form back-propagation of every output of a :class:`BPNet`, all samples at once."""
    a = [x]
    for layer, name in zip(net.layers, net.transfer):
        a.append(TRANSFER_FUNCTIONS[name][0](layer(a[-1])))
    out = a[-1]
    N, S = out.shape
    # delta[n, k, :] = d out[n, k] / d (net input of the current layer); start at the output layer
    delta = torch.eye(S, dtype=x.dtype, device=x.device).expand(N, S, S)
    blocks = []
    for m in range(len(net.layers) - 1, -1, -1):
        name = net.transfer[m]
        y = a[m + 1][:, None, :]
        if name == "logsig":
            delta = delta * (y * (1 - y))
        elif name == "tansig":
            delta = delta * (1 - y * y)
        elif name != "purelin":
            raise ValueError(f"transfer: no closed-form derivative for {name!r}")
        gW = delta[..., :, None] * a[m][:, None, None, :]  # (N,S,S_m,R_m)
        blocks.append(torch.cat([gW.reshape(N, S, -1), delta], dim=-1))
        delta = delta @ net.layers[m].weight
    return out, torch.cat(blocks[::-1], dim=-1).reshape(N * S, -1)


def jacobian(model: nn.Module, x: Tensor, flat: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Outputs ``(N,S)`` of ``model`` at ``x (N,R)`` and their Jacobian ``(N*S, P)`` w.r.t. the flattened parameters.

    Rows are sample-major (sample n's S outputs, then sample n+1's), columns follow
    ``model.parameters()`` order, each parameter flattened row-major. ``flat`` (``(P,)``)
    evaluates at other parameter values than the module's. A :class:`~dkpos.recognition.BPNet`
    at its own parameters is differentiated in closed form (back-propagation per output, batched
    over the samples: O(N S P)); anything else by ``torch.func.jacrev``.
    """
    if flat is None and isinstance(model, BPNet):
        with torch.no_grad():
            return _bpnet_jacobian(model, x)
    names, shapes, sizes, cur = _flat_params(model)
    flat = cur if flat is None else flat

    def f(v: Tensor) -> Tensor:
        params = {n: c.reshape(s) for n, c, s in zip(names, torch.split(v, sizes), shapes)}
        out = functional_call(model, params, (x,))
        return out.reshape(-1), out

    J, out = jacrev(f, has_aux=True)(flat)  # reverse mode, one vmapped vector-Jacobian product per output
    return out, J


def train_lm(
    model: nn.Module,
    x: Tensor,
    target: Tensor,
    *,
    rules: LMRules | None = None,
    test: tuple[Tensor, Tensor] | None = None,
    callback: Callable[[int, GDXHistory], None] | None = None,
) -> GDXResult:
    """Train ``model`` with trainlm (MATLAB's algorithm, see the module docstring), full batch.

    Args:
        model: maps ``x (N,R)`` to outputs ``(N,S)``.
        x, target: training inputs ``(N,R)`` and targets ``(N,S)`` (floating, finite).
        rules: :class:`LMRules`.
        test: optional test ``(x, target)``, only recorded (Figure 10).
        callback: called as ``callback(epoch, history)`` after each record.

    Returns:
        a :class:`~dkpos.recognition.traingdx.GDXResult`; its history's ``lr`` holds ``mu``
        per epoch and ``grad_norm`` the norm of the MSE gradient. The model ends at the best
        (lowest training MSE) parameters, which with trainlm are the last accepted ones.
    """
    check_shape("x", x, ("N", None), expected="(N,R)")
    check_shape("target", target, (x.shape[0], None), expected=f"({x.shape[0]},S)")
    for name, t in (("x", x), ("target", target)):
        check_floating(name, t)
        check_finite(name, t)
    rules = rules or LMRules()
    names, shapes, sizes, flat = _flat_params(model)
    t_flat = target.reshape(-1).to(flat.dtype)
    n_err = t_flat.numel()

    def set_params(v: Tensor) -> None:
        with torch.no_grad():
            for p, c in zip(model.parameters(), torch.split(v, sizes)):
                p.copy_(c.reshape(p.shape))

    def test_perf() -> float:
        if test is None:
            return math.nan
        with torch.no_grad():
            return float((model(test[0]) - test[1]).square().mean())

    hist = GDXHistory()
    tracker = BestTracker()
    mu = float(rules.mu)
    eye = torch.eye(flat.numel(), dtype=flat.dtype, device=flat.device)
    epoch = 0
    with torch.no_grad():
        out, J = jacobian(model, x)
    e = out.reshape(-1) - t_flat
    perf = float(e.square().mean())
    reason = "epochs"
    while True:
        g = J.T @ e
        grad_norm = float((2.0 / n_err) * g.norm())
        hist.perf.append(perf)
        hist.vperf.append(math.nan)
        hist.tperf.append(test_perf())
        hist.lr.append(mu)
        hist.grad_norm.append(grad_norm)
        tracker.update(epoch, perf, None, model)
        if callback is not None:
            callback(epoch, hist)
        if perf <= rules.goal:
            reason = "goal"
            break
        if epoch >= rules.epochs:
            reason = "epochs"
            break
        if grad_norm <= rules.min_grad:
            reason = "min_grad"
            break
        JtJ = J.T @ J
        accepted = False
        trial = math.nan
        while mu <= rules.mu_max:
            dx = -torch.linalg.solve(JtJ + mu * eye, g)
            with torch.no_grad():
                set_params(flat + dx)
                out2 = model(x)
            e2 = out2.reshape(-1) - t_flat
            trial = float(e2.square().mean())
            if math.isfinite(trial) and trial < perf:
                flat = flat + dx
                perf = trial
                mu *= rules.mu_dec
                accepted = True
                break
            mu *= rules.mu_inc
        set_params(flat)
        hist.accepted.append(accepted)
        hist.trial_perf.append(trial)
        if not accepted:
            reason = "mu_max"
            break
        epoch += 1
        with torch.no_grad():
            out, J = jacobian(model, x)
        e = out.reshape(-1) - t_flat
    tracker.restore(model)
    return GDXResult(history=hist, stop_reason=reason, epochs=epoch, best_epoch=tracker.best_epoch)
