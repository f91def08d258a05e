"""Lightning training of the classifier with traingdx, one training step = one traingdx epoch.

:class:`ClassifierModule` uses manual optimisation: each ``training_step``
gets the whole training set (a Lightning epoch may hold several such
steps, see ``ShapeFeatureDataModule(steps_per_epoch=...)``), records the epoch (train / validation / test
MSE and accuracy, learning rate, gradient norm), applies MATLAB's stopping
rules, and otherwise takes one :class:`~dkpos.recognition.traingdx.TrainGDX`
step. At the end it restores the best net (lowest validation MSE, else lowest
training MSE) and marks the classifier trained. The per-epoch record is
``module.history`` (a :class:`~dkpos.recognition.traingdx.GDXHistory`), the
same as :func:`~dkpos.recognition.traingdx.train_gdx` returns, so the two
paths are comparable number for number.

Callbacks: :class:`EpochProgressBar` (one tqdm bar over the epochs) and
:class:`SaveBestClassifier` (writes the best net with its scaler as a
:meth:`Classifier.save` checkpoint at the end of fit).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F
from torch import Tensor

from dkpos.recognition.classifier import Classifier
from dkpos.recognition.traingdx import BestTracker, GDXHistory, StopRules, TrainGDX, check_stop

__all__ = ["ClassifierModule", "EpochProgressBar", "SaveBestClassifier"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


class ClassifierModule(L.LightningModule):
    """The classifier and its traingdx training.

    Args:
        spec: :class:`Classifier` constructor arguments (``Classifier.spec()`` form).
        optim: TrainGDX settings ``lr``, ``lr_inc``, ``lr_dec``, ``momentum``,
            ``max_perf_inc``, and stopping rules ``goal``, ``epochs``,
            ``min_grad``, ``max_fail``.
        seed: the initialisation seed.
        dtype: ``"float64"`` (MATLAB's double) or ``"float32"``.
        log_every: log metrics every this many epochs (1 = every epoch).

    The scaler is fitted on the data module's training features at
    ``setup`` (or beforehand with ``module.classifier.fit_scaler``).
    """

    def __init__(
        self,
        spec: dict[str, Any] | None = None,
        optim: dict[str, Any] | None = None,
        seed: int = 0,
        dtype: str = "float64",
        log_every: int = 1,
    ):
        super().__init__()
        self.save_hyperparameters()
        if dtype not in _DTYPES:
            raise ValueError(f"dtype: expected 'float32' or 'float64', got {dtype!r}")
        spec = dict(spec or {})
        optim = dict(optim or {})
        self.gdx_kwargs = {
            k: optim.pop(k) for k in ("lr", "lr_inc", "lr_dec", "momentum", "max_perf_inc") if k in optim
        }
        self.gdx_kwargs.setdefault("momentum", 0.8)  # the paper's
        self.rules = StopRules(**optim)
        self.classifier = Classifier(**spec, generator=torch.Generator().manual_seed(int(seed)), dtype=_DTYPES[dtype])
        self.automatic_optimization = False
        self.log_every = max(1, int(log_every))
        self.history = GDXHistory()
        self.tracker = BestTracker()
        self.stop_reason: str | None = None
        self._monitor: dict[str, tuple[Tensor, Tensor] | None] = {"val": None, "test": None}
        self._prepared: dict[tuple[int, int], tuple[Tensor, Tensor, Tensor, Tensor]] = {}

    # -- setup -------------------------------------------------------------------------------------------------------
    def setup(self, stage: str) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        if dm is None:
            return
        dm.setup(stage)
        if not self.classifier.scaler.fitted:
            self.classifier.fit_scaler(dm.train.features)
        for name in ("val", "test"):
            part = getattr(dm, name, None)
            if part is not None and part.labels.numel():
                self._monitor[name] = (part.features, part.labels)

    def set_monitor(self, val: tuple[Tensor, Tensor] | None = None, test: tuple[Tensor, Tensor] | None = None) -> None:
        """Validation / test ``(features, labels)`` to record each epoch (without a data module)."""
        self._monitor = {"val": val, "test": test}

    def configure_optimizers(self):
        return TrainGDX(self.classifier.parameters(), **self.gdx_kwargs)

    # -- training ----------------------------------------------------------------------------------------------------
    def _prepare(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """Scaled inputs and coded targets of ``(x, y)``, cached per tensor (the full batch repeats every step).

        The scaler is fixed during training, so scaling once equals scaling
        in every forward (``classifier(x) == classifier.net(scaler(x))``).
        """
        key = (id(x), id(y))
        hit = self._prepared.get(key)
        if hit is not None and hit[0] is x and hit[1] is y:
            return hit[2], hit[3]
        dtype = self.classifier.net.layers[0].weight.dtype
        xs = self.classifier.scaler(self.classifier._features(x).to(dtype))
        t = self.classifier.coding.encode(y, dtype=dtype)
        self._prepared[key] = (x, y, xs, t)
        return xs, t

    @torch.no_grad()
    def _evaluate(self, pair: tuple[Tensor, Tensor] | None, with_acc: bool) -> tuple[float, float]:
        if pair is None:
            return math.nan, math.nan
        xs, t = self._prepare(*pair)
        out = self.classifier.net(xs)
        perf = float(F.mse_loss(out, t))
        acc = float((self.classifier.coding.decide(out).label == pair[1]).double().mean()) if with_acc else math.nan
        return perf, acc

    def training_step(self, batch: tuple[Tensor, Tensor], batch_idx: int) -> None:
        x, y = batch
        xs, t = self._prepare(x, y)
        net = self.classifier.net
        opt = self.optimizers()
        gdx: TrainGDX = opt.optimizer

        def closure() -> Tensor:
            opt.zero_grad(set_to_none=False)
            loss = F.mse_loss(net(xs), t)
            self.manual_backward(loss)
            return loss

        if not gdx.initialized:
            gdx.initialize(closure)
        epoch = len(self.history.perf)  # traingdx epochs (a Lightning epoch may hold several)
        log_now = epoch % self.log_every == 0
        vperf, vacc = self._evaluate(self._monitor["val"], log_now)
        tperf, tacc = self._evaluate(self._monitor["test"], log_now)
        h = self.history
        h.perf.append(gdx.perf)
        h.vperf.append(vperf)
        h.tperf.append(tperf)
        h.lr.append(gdx.lr)
        h.grad_norm.append(gdx.grad_norm)
        val_fail = self.tracker.update(
            epoch, gdx.perf, None if self._monitor["val"] is None else vperf, self.classifier
        )
        reason = check_stop(self.rules, epoch, gdx.perf, gdx.grad_norm, val_fail)
        if log_now or reason is not None:
            _, acc = self._evaluate((x, y), True)
            if not log_now:
                vperf, vacc = self._evaluate(self._monitor["val"], True)
                tperf, tacc = self._evaluate(self._monitor["test"], True)
            metrics = {"epoch_gdx": float(epoch), "train_mse": gdx.perf, "lr": gdx.lr, "grad_norm": gdx.grad_norm}
            metrics["train_acc"] = acc
            if self._monitor["val"] is not None:
                metrics.update(val_mse=vperf, val_acc=vacc, val_fail=float(val_fail))
            if self._monitor["test"] is not None:
                metrics.update(test_mse=tperf, test_acc=tacc)
            # straight to the logger: LightningModule.log costs ~20 ms a call, more than 10 traingdx epochs
            for lg in self.loggers:
                lg.log_metrics(metrics, step=epoch)
            if reason is not None:  # the final values, for callbacks and trainer.callback_metrics
                self.log_dict(metrics, on_step=True, on_epoch=False, batch_size=int(y.numel()))
        if reason is not None:
            self.stop_reason = reason
            self.trainer.should_stop = True
            return
        opt.step(closure=closure)
        h.accepted.append(bool(gdx.last_accepted))
        h.trial_perf.append(gdx.last_trial_perf)

    def on_train_batch_start(self, batch: Any, batch_idx: int) -> int | None:
        return -1 if self.stop_reason is not None else None  # -1: skip the rest of this Lightning epoch

    def on_train_end(self) -> None:
        self.finalize()

    def finalize(self) -> None:
        """Restore the best net, mark the classifier trained, record provenance (idempotent)."""
        if bool(self.classifier.trained):
            return
        if self.stop_reason is None:  # Lightning's max_epochs ended it first
            self.stop_reason = "epochs"
        self.tracker.restore(self.classifier)
        self.classifier.trained.fill_(True)
        self.classifier.metadata.update(
            epochs=len(self.history.perf) - 1,
            stop_reason=self.stop_reason,
            best_epoch=self.tracker.best_epoch,
            final_mse=self.tracker.best_perf,
        )


class EpochProgressBar(L.Callback):
    """One tqdm bar over the epochs (MSE and learning rate in the postfix), instead of Lightning's per-epoch bars."""

    def __init__(self, total: int, refresh_every: int = 25):
        self.total = total
        self.refresh_every = max(1, refresh_every)
        self.bar = None

    def on_train_start(self, trainer, pl_module) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.total, desc="traingdx", unit="epoch", dynamic_ncols=True)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.bar is None:
            return
        self.bar.update(1)
        h = pl_module.history
        if h.perf and (len(h.perf) % self.refresh_every == 0 or trainer.should_stop):
            self.bar.set_postfix(mse=f"{h.perf[-1]:.3g}", lr=f"{h.lr[-1]:.3g}", refresh=False)

    def on_train_end(self, trainer, pl_module) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class SaveBestClassifier(L.Callback):
    """At the end of fit, write the (best, restored) classifier with its scaler to ``path``."""

    def __init__(self, path: str | Path, metadata: dict[str, Any] | None = None):
        self.path = Path(path)
        self.metadata = dict(metadata or {})

    def on_train_end(self, trainer, pl_module: ClassifierModule) -> None:
        pl_module.finalize()
        pl_module.classifier.save(self.path, metadata=self.metadata)
