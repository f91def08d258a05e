"""MATLAB's ``traingdx``: gradient descent with momentum and an adaptive learning rate.

The paper trains its BP network with it (section "Network training": initial
learning rate 0.01, increase ratio 1.05, decrease ratio 0.7, momentum 0.8,
goal MSE 1e-7, at most 10,000 epochs). Per epoch, full batch, with
``gX = -dperf/dX`` over all weights and biases X::

    dX = lr*gX                                   # before the first epoch
    each epoch:
        stop if perf <= goal, epoch == epochs, ||gX|| <= min_grad,
             or validation failed max_fail times in a row (restore the best net)
        dX = mc*dX + (1-mc)*lr*gX;  X2 = X + dX;  perf2 = perf(X2)
        if perf2/perf > max_perf_inc:  lr *= lr_dec;  dX = lr*gX      # step rejected, X kept
        else:  if perf2 < perf: lr *= lr_inc
               X = X2;  perf = perf2;  recompute gX

``torch.optim.SGD`` cannot express this (the rejection restores X and resets
the momentum), so :class:`TrainGDX` is its own optimizer, driven through
``step(closure)``: the closure zeroes the gradients, evaluates the
performance (the loss) at the current parameters, back-propagates and
returns it. The first call also evaluates the starting point. One deliberate
departure from MATLAB: a non-finite trial performance is treated as a
rejected step (MATLAB's ``NaN/perf > max_perf_inc`` is false and would accept
it).

:func:`train_gdx` is the full training loop with MATLAB's stopping rules
(:class:`StopRules`, :func:`check_stop`) and best-net tracking, used by the
training script's Lightning module too (:mod:`dkpos.recognition.lightning`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.optim import Optimizer

from dkpos._checks import check_finite, check_floating, check_shape

__all__ = ["TrainGDX", "StopRules", "check_stop", "BestTracker", "GDXHistory", "GDXResult", "train_gdx"]

_GLOBAL = "gdx"  # key of the optimizer's global (not per-parameter) state


class TrainGDX(Optimizer):
    """``traingdx`` as a ``torch.optim.Optimizer`` (one ``step`` = one epoch).

    Args:
        params: the parameters (or parameter groups) X.
        lr: initial learning rate (MATLAB ``lr`` 0.01; the paper's 0.01).
        lr_inc: ratio to increase the learning rate after an improving step
            (``lr_inc`` 1.05; the paper's 1.05).
        lr_dec: ratio to decrease it after a rejected step (``lr_dec`` 0.7;
            the paper's 0.7).
        momentum: momentum constant ``mc`` (MATLAB's default 0.9; the paper
            uses 0.8).
        max_perf_inc: largest accepted ratio perf2/perf (``max_perf_inc`` 1.04).

    The accept/reject decision is global (one performance); each group
    scales its own ``lr`` by its own ratios.

    After a ``step``: :attr:`perf` is the performance at the current
    (accepted) parameters, :attr:`grad_norm` the norm of its gradient over all
    parameters, :attr:`last_accepted` and :attr:`last_trial_perf` describe the
    trial step, :attr:`epoch` counts steps.
    """

    def __init__(
        self,
        params: Iterable,
        lr: float = 0.01,
        lr_inc: float = 1.05,
        lr_dec: float = 0.7,
        momentum: float = 0.9,
        max_perf_inc: float = 1.04,
    ):
        for name, v, ok in (
            ("lr", lr, lr > 0),
            ("lr_inc", lr_inc, lr_inc >= 1),
            ("lr_dec", lr_dec, 0 < lr_dec <= 1),
            ("momentum", momentum, 0 <= momentum <= 1),
            ("max_perf_inc", max_perf_inc, max_perf_inc >= 1),
        ):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok:
                raise ValueError(f"{name}: invalid value {v!r}")
        defaults = dict(lr=float(lr), lr_inc=float(lr_inc), lr_dec=float(lr_dec), momentum=float(momentum))
        super().__init__(params, defaults)
        self.max_perf_inc = float(max_perf_inc)

    # -- global state ---------------------------------------------------------------------------------------------
    @property
    def _g(self) -> dict:
        return self.state[_GLOBAL]

    @property
    def initialized(self) -> bool:
        """Whether the starting point has been evaluated."""
        return "perf" in self._g

    @property
    def perf(self) -> float:
        """Performance at the current parameters (NaN before the first evaluation)."""
        return self._g.get("perf", math.nan)

    @property
    def grad_norm(self) -> float:
        """``||gX||`` over all parameters at the current parameters (NaN before the first evaluation)."""
        return self._g.get("grad_norm", math.nan)

    @property
    def epoch(self) -> int:
        """Number of steps taken."""
        return self._g.get("epoch", 0)

    @property
    def last_accepted(self) -> bool | None:
        """Whether the last trial step was accepted (``None`` before the first step)."""
        return self._g.get("accepted")

    @property
    def last_trial_perf(self) -> float:
        """Performance at the last trial point X2 (NaN before the first step)."""
        return self._g.get("trial_perf", math.nan)

    @property
    def lr(self) -> float:
        """The first group's current learning rate."""
        return self.param_groups[0]["lr"]

    def state_dict(self) -> dict:
        sd = super().state_dict()
        if _GLOBAL in sd["state"]:
            sd["state"] = dict(sd["state"])
            sd["state"][_GLOBAL] = dict(sd["state"][_GLOBAL])  # a snapshot, not a live view
        return sd

    def load_state_dict(self, state_dict: dict) -> None:
        super().load_state_dict(state_dict)
        for k, st in list(self.state.items()):  # own copies: step() updates dX in place
            self.state[k] = {n: (v.clone() if isinstance(v, Tensor) else v) for n, v in st.items()}

    def reset_state(self) -> None:
        """Forget perf, gradients and momentum (after the parameters were replaced from outside)."""
        self.state.clear()

    # -- the algorithm --------------------------------------------------------------------------------------------
    @staticmethod
    def _evaluate(closure: Callable[[], Tensor]) -> float:
        with torch.enable_grad():
            loss = closure()
        if not isinstance(loss, Tensor) or loss.numel() != 1:
            raise TypeError("closure: expected it to return the performance as a one-element tensor")
        return float(loss.detach())

    def _store_gradient(self) -> None:
        sq = []
        for group in self.param_groups:
            ps = group["params"]
            grads = [torch.zeros_like(p) if p.grad is None else p.grad.detach() for p in ps]
            gX = torch._foreach_neg(grads) if grads else []
            for p, g in zip(ps, gX):
                self.state[p]["gX"] = g
            sq.extend(torch._foreach_norm(gX) if gX else [])
        norm = torch.stack([n.double() for n in sq]).square().sum().sqrt() if sq else torch.zeros(())
        self._g["grad_norm"] = float(norm)

    @torch.no_grad()
    def initialize(self, closure: Callable[[], Tensor]) -> float:
        """Evaluate perf and ``gX`` at the current parameters and set ``dX = lr*gX``; returns perf."""
        perf = self._evaluate(closure)
        self._g["perf"] = perf
        self._g.setdefault("epoch", 0)
        self._store_gradient()
        for group in self.param_groups:
            for p in group["params"]:
                st = self.state[p]
                st["dX"] = group["lr"] * st["gX"]
        return perf

    @torch.no_grad()
    def step(self, closure: Callable[[], Tensor] | None = None) -> Tensor:  # type: ignore[override]
        """One traingdx epoch; returns the performance at the (possibly unchanged) parameters.

        ``closure()`` must zero the gradients, compute the performance (a
        scalar tensor) at the current parameters, call ``backward`` on it and
        return it.
        """
        if closure is None:
            raise ValueError("closure: TrainGDX.step needs a closure that evaluates and back-propagates the loss")
        if not self.initialized:
            self.initialize(closure)
        perf = self._g["perf"]
        saved = []
        for group in self.param_groups:
            ps = group["params"]
            if not ps:
                continue
            dX = [self.state[p]["dX"] for p in ps]
            gX = [self.state[p]["gX"] for p in ps]
            mc = group["momentum"]
            # dX = mc*dX + (1-mc)*lr*gX ; X2 = X + dX
            torch._foreach_mul_(dX, mc)
            torch._foreach_add_(dX, torch._foreach_mul(gX, (1 - mc) * group["lr"]))
            saved.append([p.detach().clone() for p in ps])
            torch._foreach_add_([p.data for p in ps], dX)
        perf2 = self._evaluate(closure)
        if perf > 0:
            ratio = perf2 / perf
        else:
            ratio = math.inf if perf2 > perf else 1.0
        accepted = math.isfinite(perf2) and not (ratio > self.max_perf_inc)
        if not accepted:
            groups = [g for g in self.param_groups if g["params"]]
            for group, old in zip(groups, saved):
                group["lr"] = group["lr"] * group["lr_dec"]
                for p, o in zip(group["params"], old):
                    p.copy_(o)
                    st = self.state[p]
                    st["dX"] = group["lr"] * st["gX"]
        else:
            if perf2 < perf:
                for group in self.param_groups:
                    group["lr"] = group["lr"] * group["lr_inc"]
            self._g["perf"] = perf2
            self._store_gradient()
        self._g["accepted"] = accepted
        self._g["trial_perf"] = perf2
        self._g["epoch"] = self._g.get("epoch", 0) + 1
        return torch.tensor(self._g["perf"], dtype=torch.float64)


@dataclass
class StopRules:
    """traingdx's stopping rules (MATLAB ``trainParam``)."""

    goal: float = 1e-7  # paper: "The training stops when the MSE reaches 10^-7"
    epochs: int = 10000  # paper: "The maximum number of iterations is set to 10,000"
    min_grad: float = 1e-5  # MATLAB traingdx default (not given in the paper)
    max_fail: int = 6  # MATLAB default; applies only with a validation set (the paper has none)

    def __post_init__(self):
        if not self.goal >= 0:
            raise ValueError(f"goal: expected >= 0, got {self.goal!r}")
        if isinstance(self.epochs, bool) or not isinstance(self.epochs, int) or self.epochs < 0:
            raise ValueError(f"epochs: expected an int >= 0, got {self.epochs!r}")
        if not self.min_grad >= 0:
            raise ValueError(f"min_grad: expected >= 0, got {self.min_grad!r}")
        if isinstance(self.max_fail, bool) or not isinstance(self.max_fail, int) or self.max_fail < 1:
            raise ValueError(f"max_fail: expected an int >= 1, got {self.max_fail!r}")


def check_stop(rules: StopRules, epoch: int, perf: float, grad_norm: float, val_fail: int = 0) -> str | None:
    """MATLAB's stopping test at the start of an epoch, in its order; the reason or ``None``.

    Reasons: ``"goal"`` (perf <= goal), ``"epochs"`` (epoch == epochs),
    ``"min_grad"`` (||gX|| <= min_grad), ``"max_fail"`` (validation failed
    ``max_fail`` times in a row), ``"nonfinite"`` (perf is NaN/inf).
    """
    if not math.isfinite(perf):
        return "nonfinite"
    if perf <= rules.goal:
        return "goal"
    if epoch >= rules.epochs:
        return "epochs"
    if grad_norm <= rules.min_grad:
        return "min_grad"
    if val_fail >= rules.max_fail:
        return "max_fail"
    return None


class BestTracker:
    """MATLAB's best-network bookkeeping.

    With a validation performance: the best net is the one of lowest
    validation perf; a strictly higher one counts a validation failure, a
    strictly lower one resets the count. Without: the best net is the one of
    lowest training perf.
    """

    def __init__(self) -> None:
        self.best_perf = math.inf
        self.best_vperf = math.inf
        self.best_epoch = -1
        self.best_state: dict[str, Tensor] | None = None
        self.val_fail = 0

    def update(self, epoch: int, perf: float, vperf: float | None, module: nn.Module) -> int:
        """Record epoch ``epoch``; returns the current count of validation failures."""
        if vperf is not None and not math.isnan(vperf):
            if vperf < self.best_vperf:
                self._keep(epoch, perf, module)
                self.best_vperf = vperf
                self.val_fail = 0
            elif vperf > self.best_vperf:
                self.val_fail += 1
        elif perf < self.best_perf:
            self._keep(epoch, perf, module)
        return self.val_fail

    def _keep(self, epoch: int, perf: float, module: nn.Module) -> None:
        self.best_perf = perf
        self.best_epoch = epoch
        live = module.state_dict()
        if self.best_state is not None and self.best_state.keys() == live.keys():
            torch._foreach_copy_(list(self.best_state.values()), list(live.values()))
        else:
            self.best_state = {k: v.detach().clone() for k, v in live.items()}

    def restore(self, module: nn.Module) -> None:
        """Load the best state into ``module`` (no-op before the first update)."""
        if self.best_state is not None:
            module.load_state_dict(self.best_state)


@dataclass
class GDXHistory:
    """Per-epoch training record (MATLAB's ``tr``), epochs 0..E.

    ``perf``, ``vperf``, ``tperf``: train / validation / test MSE at the
    start of each epoch (NaN where there is no such set); ``lr`` and
    ``grad_norm`` likewise; ``accepted[e]`` and ``trial_perf[e]`` describe
    the step taken in epoch e (one fewer entry than ``perf``).
    """

    perf: list[float] = field(default_factory=list)
    vperf: list[float] = field(default_factory=list)
    tperf: list[float] = field(default_factory=list)
    lr: list[float] = field(default_factory=list)
    grad_norm: list[float] = field(default_factory=list)
    accepted: list[bool] = field(default_factory=list)
    trial_perf: list[float] = field(default_factory=list)


@dataclass
class GDXResult:
    """What :func:`train_gdx` returns: the record, why it stopped, the number of epochs run and the best epoch."""

    history: GDXHistory
    stop_reason: str
    epochs: int
    best_epoch: int


def _mse(out: Tensor, target: Tensor) -> Tensor:
    return F.mse_loss(out, target)


def train_gdx(
    model: nn.Module,
    x: Tensor,
    target: Tensor,
    *,
    lr: float = 0.01,
    lr_inc: float = 1.05,
    lr_dec: float = 0.7,
    momentum: float = 0.8,
    max_perf_inc: float = 1.04,
    rules: StopRules | None = None,
    val: tuple[Tensor, Tensor] | None = None,
    test: tuple[Tensor, Tensor] | None = None,
    restore_best: bool = True,
    callback: Callable[[int, GDXHistory], None] | None = None,
) -> GDXResult:
    """Train ``model`` full batch with traingdx and MATLAB's stopping rules (defaults: the paper's).

    Args:
        model: maps ``x (N,R)`` to outputs ``(N,S)``.
        x, target: training inputs ``(N,R)`` and targets ``(N,S)``.
        lr, lr_inc, lr_dec, momentum, max_perf_inc: see :class:`TrainGDX`.
        rules: stopping rules (the paper's goal and epochs by default).
        val: optional validation ``(x, target)``; enables ``max_fail``.
        test: optional test ``(x, target)``, only recorded (Figure 10).
        restore_best: load the best net (lowest validation perf, else lowest
            training perf) at the end, as MATLAB does.
        callback: called as ``callback(epoch, history)`` after each record.

    Returns:
        :class:`GDXResult`. The performance is MSE over outputs x samples.
    """
    check_shape("x", x, ("N", None), expected="(N,R)")
    check_shape("target", target, (x.shape[0], None), expected=f"({x.shape[0]},S)")
    for name, t in (("x", x), ("target", target)):
        check_floating(name, t)
        check_finite(name, t)
    rules = rules or StopRules()
    opt = TrainGDX(
        model.parameters(), lr=lr, lr_inc=lr_inc, lr_dec=lr_dec, momentum=momentum, max_perf_inc=max_perf_inc
    )

    def closure() -> Tensor:
        opt.zero_grad(set_to_none=False)
        loss = _mse(model(x), target)
        loss.backward()
        return loss

    def evaluate(pair: tuple[Tensor, Tensor] | None) -> float:
        if pair is None:
            return math.nan
        with torch.no_grad():
            return float(_mse(model(pair[0]), pair[1]))

    hist = GDXHistory()
    tracker = BestTracker()
    opt.initialize(closure)
    epoch = 0
    while True:
        vperf = evaluate(val)
        hist.perf.append(opt.perf)
        hist.vperf.append(vperf)
        hist.tperf.append(evaluate(test))
        hist.lr.append(opt.lr)
        hist.grad_norm.append(opt.grad_norm)
        val_fail = tracker.update(epoch, opt.perf, vperf if val is not None else None, model)
        if callback is not None:
            callback(epoch, hist)
        reason = check_stop(rules, epoch, opt.perf, opt.grad_norm, val_fail)
        if reason is not None:
            break
        opt.step(closure)
        hist.accepted.append(bool(opt.last_accepted))
        hist.trial_perf.append(opt.last_trial_perf)
        epoch += 1
    if restore_best:
        tracker.restore(model)
    return GDXResult(history=hist, stop_reason=reason, epochs=epoch, best_epoch=tracker.best_epoch)
