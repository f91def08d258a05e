"""The paper's recognition figures: training convergence (Figure 10), test predictions (Figure 11), and
the confusion matrix.

Both build a ``matplotlib.figure.Figure`` directly (no pyplot, no global
backend change) and optionally save it; matplotlib is imported only here.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

__all__ = ["plot_training_mse", "plot_test_predictions", "plot_confusion"]


def _np(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64)


def plot_training_mse(
    train_mse: Sequence[float],
    test_mse: Sequence[float] | None = None,
    goal: float | None = None,
    val_mse: Sequence[float] | None = None,
    best_epoch: int | None = None,
    path: str | Path | None = None,
):
    """Figure 10: MSE per epoch, log scale; training in blue, test in red, the goal dotted.

    Args:
        train_mse: ``(E+1,)`` training MSE at epochs 0..E.
        test_mse: optional ``(E+1,)`` test MSE (NaN entries are skipped).
        goal: the stopping goal (a dotted line).
        val_mse: optional validation MSE (green).
        best_epoch: marks the returned net's epoch.
        path: where to save (PNG/PDF/SVG by extension).

    Returns:
        the ``matplotlib.figure.Figure``.
    """
    from matplotlib.figure import Figure

    tr = _np(train_mse)
    if tr.ndim != 1 or tr.size == 0:
        raise ValueError(f"train_mse: expected a non-empty 1-D sequence, got shape {tr.shape}")
    epochs = np.arange(tr.size)
    fig = Figure(figsize=(6.4, 4.4), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    ax.semilogy(epochs, tr, color="tab:blue", label="Train")
    for series, name, color in ((val_mse, "Validation", "tab:green"), (test_mse, "Test", "tab:red")):
        if series is None:
            continue
        s = _np(series)
        if s.shape != tr.shape:
            raise ValueError(f"{name.lower()}_mse: expected shape {tr.shape} like train_mse, got {s.shape}")
        if np.isfinite(s).any():
            ax.semilogy(epochs, s, color=color, label=name)
    if goal is not None and goal > 0:
        ax.axhline(goal, color="k", linestyle=":", label="Goal")
    if best_epoch is not None and 0 <= best_epoch < tr.size:
        ax.axvline(best_epoch, color="0.5", linestyle="--", linewidth=0.8)
        ax.set_title(f"Best training performance is {tr[best_epoch]:.3g} at epoch {best_epoch}")
    ax.set_xlabel(f"{tr.size - 1} Epochs")
    ax.set_ylabel("Mean Squared Error (mse)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig


def plot_test_predictions(
    predicted: Sequence[float],
    actual: Sequence[float],
    class_values: Sequence[float] = (0.1, 0.2, 1.0),
    class_names: Sequence[str] = ("cylinder", "box", "sphere"),
    path: str | Path | None = None,
):
    """Figure 11: per test sample, the network's classification value (blue dots) and the actual one (red circles).

    Args:
        predicted: ``(N,)`` the net's classification value per test sample
            (the mean output for the paper coding).
        actual: ``(N,)`` the true class value per sample.
        class_values, class_names: the coding's values and their names (y ticks).
        path: where to save.

    Returns:
        the ``matplotlib.figure.Figure``.
    """
    from matplotlib.figure import Figure

    p, a = _np(predicted), _np(actual)
    if p.ndim != 1 or p.shape != a.shape:
        raise ValueError(f"predicted, actual: expected two 1-D sequences of one length, got {p.shape} and {a.shape}")
    if len(class_values) != len(class_names):
        raise ValueError("class_names: expected one name per class value")
    idx = np.arange(1, p.size + 1)
    fig = Figure(figsize=(7.0, 4.0), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(idx, a, "o", markerfacecolor="none", markeredgecolor="tab:red", label="Actual class")
    ax.plot(idx, p, ".", color="tab:blue", label="Network prediction")
    ax.set_yticks(list(class_values))
    ax.set_yticklabels([f"{v:g} ({n})" for v, n in zip(class_values, class_names)])
    ax.set_xlabel("Test sample")
    ax.set_ylabel("Classification")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig


def plot_confusion(
    confusion: Sequence[Sequence[int]],
    class_names: Sequence[str] = ("cylinder", "box", "sphere"),
    title: str = "Confusion matrix",
    path: str | Path | None = None,
):
    """The confusion matrix ``(K,K)`` (rows: actual class, columns: predicted) as an annotated image.

    Returns:
        the ``matplotlib.figure.Figure``.
    """
    from matplotlib.figure import Figure

    c = _np(confusion)
    k = len(class_names)
    if c.shape != (k, k):
        raise ValueError(f"confusion: expected a ({k},{k}) matrix (one row and column per class), got {c.shape}")
    fig = Figure(figsize=(4.2, 3.8), dpi=120)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(c, cmap="Blues", vmin=0)
    for i in range(k):
        for j in range(k):
            ax.text(
                j, i, f"{int(c[i, j])}", ha="center", va="center", color="black" if c[i, j] < c.max() / 2 else "white"
            )
    ax.set_xticks(range(k))
    ax.set_xticklabels(class_names)
    ax.set_yticks(range(k))
    ax.set_yticklabels(class_names)
    ax.set_xlabel("Predicted")
    ax.set_ylabel("Actual")
    ax.set_title(title)
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    return fig
