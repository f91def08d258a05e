"""Figures of a positioning run (matplotlib, imported inside each function).

Each function returns a pyplot-free ``Figure``; save it with ``fig.savefig(path)``.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["plot_approach", "plot_errors", "plot_frames"]


def _np(x):
    return x.detach().to("cpu", torch.float64).numpy()


def plot_approach(result, index: int = 0, figsize=(7.0, 6.0)):
    """The EEC approaching the TC in 3-D (base frame, mm): true and estimated paths."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.add_subplot(projection="3d")
    true = _np(result.true_eec_base[index]) * 1000
    est = _np(result.output.eec_base[index]) * 1000
    tc = _np(result.true_tc_base[index]) * 1000
    tc_est = _np(result.output.tc_base[index]) * 1000
    ax.plot(true[:, 0], true[:, 1], true[:, 2], "-", c="r", lw=1.5, label="EEC (true)")
    ok = np.isfinite(est).all(1)
    ax.plot(est[ok, 0], est[ok, 1], est[ok, 2], ".", c="b", ms=3, label="EEC (estimated)")
    ax.scatter(*tc, c="k", s=60, marker="*", label="TC (true)")
    if np.isfinite(tc_est).all():
        ax.scatter(*tc_est, c="g", s=40, marker="x", label="TC (estimated)")
    ax.scatter(*true[0], c="r", s=20, marker="o")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title("End-effector centre approaching the target centroid (base frame)")
    ax.legend(loc="upper left", fontsize=8)
    return fig


def plot_errors(result, permissible_mm, index: int = 0, figsize=(8.0, 4.5)):
    """EEC - TC per axis over the frames (true and estimated) against the permissible band."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(1, 3, sharex=True)
    true = _np(result.true_error[index]) * 1000
    est = _np(result.output.error_base[index]) * 1000
    ctrl = result.output.extras.get("controller_error")
    ctrl = _np(ctrl[index]) * 1000 if ctrl is not None else None
    t = np.arange(true.shape[0])
    for k, (ax, name) in enumerate(zip(axes, "xyz")):
        ax.axhspan(-permissible_mm[k], permissible_mm[k], color="g", alpha=0.12, label="permissible")
        ax.plot(t, true[:, k], "-", c="r", lw=1.2, label="true")
        ax.plot(t, est[:, k], ".", c="b", ms=2.5, label="particle-centre EEC - TC")
        if ctrl is not None:
            ax.plot(t, ctrl[:, k], "-", c="g", lw=1.0, label="controller's estimate")
        ax.axhline(0, c="k", lw=0.5)
        ax.set_title(f"{name} error (mm)")
        ax.set_xlabel("frame")
    axes[0].legend(fontsize=8)
    fig.suptitle("Positioning error EEC - TC")
    return fig


def plot_frames(frames: dict, figsize_per=(3.2, 2.4), title: str = "Rendered frames"):
    """A row of RGB frames ``{frame index: (3,H,W) uint8}``."""
    from matplotlib.figure import Figure

    keys = list(frames)
    fig = Figure(figsize=(figsize_per[0] * len(keys), figsize_per[1] + 0.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(keys)))
    for ax, k in zip(axes, keys):
        ax.imshow(frames[k].permute(1, 2, 0).cpu().numpy())
        ax.set_title(f"frame {k}" if k >= 0 else "last frame", fontsize=9)
        ax.axis("off")
    fig.suptitle(title)
    return fig
