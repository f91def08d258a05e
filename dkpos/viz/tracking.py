"""Figure 9 of the paper: the end-effector centre, the particles and their geometric centre.

Panel (a) shows the first frame: the true EEC (red), the initial particle
cloud (black) and its centre (blue). Panel (b) shows every frame at once: the
EEC's path, all particle clouds and the path of the particle centre.
matplotlib is imported inside the functions, so ``import dkpos`` never loads it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from dkpos._checks import check_shape

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from dkpos.tracking import TrackResult

__all__ = ["plot_tracking"]


def _np(x: Tensor):
    return x.detach().to("cpu", torch.float64).numpy()


def plot_tracking(
    result: TrackResult,
    truth: Tensor | None = None,
    index: int = 0,
    frames: slice | None = None,
    image: Tensor | None = None,
    show_observations: bool = False,
    figsize: tuple[float, float] = (11.0, 4.8),
) -> Figure:
    """Figure-9-style plot of one sequence of a :class:`~dkpos.tracking.TrackResult` or a
    :class:`~dkpos.studies.distal.DistalTrack`.

    Args:
        result: the filter output (``center (B,T,2)``, ``particles (B,T,M,D)``, ``tracked (B,T)``,
            ``observations (B,T,2)``, NaN where none).
        truth: optional true EEC, ``(B,T,2)`` or ``(T,2)`` pixels (red).
        index: which sequence of the batch to draw.
        frames: optional slice of frames for panel (b) (default: all).
        image: optional background for both panels, ``(3,H,W)``/``(1,H,W)``/``(H,W)``,
            float in [0,1] or uint8; the axes then use image coordinates.
        show_observations: also draw the filter's observations (green crosses).
        figsize: figure size in inches.

    Returns:
        A matplotlib ``Figure`` (not registered with pyplot; ``fig.savefig(path)``)
        with two axes, "(a)" and "(b)", in image convention (``v`` grows downwards).
    """
    from matplotlib.figure import Figure

    b, t = result.center.shape[:2]
    if not isinstance(index, int) or not -b <= index < b:
        raise ValueError(f"index: expected an int in [-{b}, {b}), got {index!r}")
    if truth is not None:
        if truth.dim() == 2:
            check_shape("truth", truth, [t, 2], expected=f"(T,2) = ({t},2)")
            truth = truth[None].expand(b, t, 2)
        check_shape("truth", truth, [b, t, 2], expected=f"(B,T,2) = ({b},{t},2)")
    sel = frames if frames is not None else slice(None)
    if not isinstance(sel, slice):
        raise TypeError(f"frames: expected a slice, got {type(sel).__name__}")

    center = _np(result.center[index])
    parts = _np(result.particles[index, ..., :2])
    tracked = _np(result.tracked[index].to(torch.float64)) > 0
    # a pyplot-free Figure: no global state, works headless; save with fig.savefig(path)
    fig = Figure(figsize=figsize, layout="constrained")
    ax_a, ax_b = fig.subplots(1, 2)

    bg = None
    if image is not None:
        img = image.detach().cpu()
        if img.dim() == 3 and img.shape[0] in (1, 3):
            img = img.permute(1, 2, 0)
        if img.dim() == 3 and img.shape[-1] == 1:
            img = img[..., 0]
        if img.dim() not in (2, 3):
            raise ValueError(f"image: expected (3,H,W), (1,H,W) or (H,W), got {tuple(image.shape)}")
        bg = img.numpy() if img.dtype == torch.uint8 else img.to(torch.float64).clamp(0, 1).numpy()

    first = int(tracked.argmax()) if tracked.any() else 0
    # (a) the first tracked frame
    if bg is not None:
        ax_a.imshow(bg, cmap="gray" if bg.ndim == 2 else None)
    ax_a.scatter(parts[first, :, 0], parts[first, :, 1], s=6, c="k", label="particles")
    if truth is not None:
        tr = _np(truth[index])
        ax_a.scatter(tr[first, 0], tr[first, 1], s=40, c="r", label="EEC")
    ax_a.scatter(center[first, 0], center[first, 1], s=40, c="b", marker="o", label="particle centre")
    ax_a.set_title(f"(a) initial state, frame {first}")

    # (b) all frames
    if bg is not None:
        ax_b.imshow(bg, cmap="gray" if bg.ndim == 2 else None)
    idx = range(t)[sel]
    keep = [k for k in idx if tracked[k]]
    if keep:
        cloud = parts[keep].reshape(-1, 2)
        ax_b.scatter(cloud[:, 0], cloud[:, 1], s=1, c="k", alpha=0.3, label="particles")
        ax_b.plot(center[keep, 0], center[keep, 1], ".-", c="b", ms=4, lw=0.8, label="particle centre")
    if truth is not None:
        tr = _np(truth[index])
        ax_b.plot(tr[list(idx), 0], tr[list(idx), 1], ".-", c="r", ms=4, lw=0.8, label="EEC")
    if show_observations:
        ob = _np(result.observations[index])
        ax_b.scatter(ob[list(idx), 0], ob[list(idx), 1], s=12, c="g", marker="x", label="observation")
    ax_b.set_title("(b) EEC tracked by the particle centre")
    for ax in (ax_a, ax_b):
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        if bg is None:
            ax.invert_yaxis()
            ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="best", fontsize=8)
    return fig
