"""Figures of a positioning run (matplotlib, imported inside each function).

Each function returns a pyplot-free ``Figure``; save it with ``fig.savefig(path)``.
"""

from __future__ import annotations

import numpy as np
import torch

from dkpos.geometry.tabletop import TabletopStatus
from dkpos.types import TARGET_CLASSES

__all__ = ["plot_approach", "plot_errors", "plot_frames", "plot_target_candidates"]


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


def _outline(mask: np.ndarray) -> np.ndarray:
    """The pixels of ``mask (H,W)`` with a 4-neighbour outside it."""
    m = np.pad(mask, 1)
    inner = m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return mask & ~inner


def _reasons(res, b: int, k: int) -> str:
    """Why candidate ``k`` of frame ``b`` of a :class:`~dkpos.geometry.TabletopResult` is not plausible."""
    why = [name for flag, name in ((res.size_ok, "size"), (res.on_plane, "off the plane"),
                                   (res.in_workspace, "outside the workspace")) if not bool(flag[b, k])]  # fmt: skip
    return ", ".join(why)


def plot_target_candidates(rgb, target, index: int = 0, title: str = "", figsize=(8.0, 6.4)):
    """What the target stage saw in a frame: the candidates, the chosen one and why the others were left out.

    RGB-D segmentation (``target.candidates`` set): the support plane's inliers tinted blue, every candidate
    cluster outlined and numbered (the chosen target filled green, other plausible ones yellow, implausible
    ones red with the reason: size, off the plane, outside the workspace) and labelled with its footprint
    width x height above the plane (cm). Paper segmentation: its region, green when it has a target's size,
    red when it is implausible. The title gives the outcome and the recognised class.

    Args:
        rgb: ``(3,H,W)`` the frame the target stage ran on, uint8 (or float in [0, 1]).
        target: the :class:`~dkpos.pipeline.target.TargetEstimate` of the batch; ``index`` its sample.
    """
    from matplotlib.figure import Figure

    img = rgb.detach().to("cpu", torch.float64).permute(1, 2, 0).numpy()
    img = img if rgb.is_floating_point() else img / 255.0
    H, W = img.shape[:2]
    over = img * 0.55 + 0.45 * img.mean(-1, keepdims=True)  # desaturated, so the overlays read
    notes = []
    green, yellow, red, blue = (
        np.array([0.1, 0.85, 0.2]),
        np.array([1.0, 0.85, 0.1]),
        np.array([0.9, 0.1, 0.1]),
        np.array([0.2, 0.45, 1.0]),
    )
    res = target.candidates
    label = int(target.label[index])
    name = TARGET_CLASSES[label] if 0 <= label < len(TARGET_CLASSES) else "not recognised"
    if res is not None:
        b = index
        inl = res.plane_inliers[b].cpu().numpy()
        over[inl] = 0.75 * over[inl] + 0.25 * blue
        labels = res.labels[b].cpu().numpy()
        chosen = int(res.target[b])
        for k in np.flatnonzero(res.valid[b].cpu().numpy()):
            m = labels == k
            colour = green if k == chosen else (yellow if bool(res.plausible[b, k]) else red)
            over[m] = 0.5 * over[m] + 0.5 * colour
            over[_outline(m)] = colour
            v, u = np.nonzero(m)
            text = f"{k}: {100 * float(res.width[b, k]):.0f}x{100 * float(res.height[b, k]):.0f} cm"
            if not bool(res.plausible[b, k]):
                text += f" ({_reasons(res, b, k)})"
            notes.append((u.mean(), v.min() - 4, text, colour))
        outcome = TabletopStatus(int(res.status[b])).name.lower().replace("_", " ")
        head = f"RGB-D segmentation: {outcome}"
        if chosen >= 0:
            head += f"; target = candidate {chosen}, {name}"
    else:
        m = target.mask[index, 0].cpu().numpy()
        implausible = target.implausible is not None and bool(target.implausible[index])
        colour = red if implausible else green
        over[m] = 0.5 * over[m] + 0.5 * colour
        over[_outline(m)] = colour
        if m.any():
            v, u = np.nonzero(m)
            notes.append((u.mean(), v.min() - 4, "implausible: no target's size" if implausible else name, colour))
        head = "paper segmentation: " + (
            "no region" if not m.any() else ("implausible region" if implausible else f"target, {name}")
        )
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.add_subplot()
    ax.imshow(np.clip(over, 0, 1))
    for u, v, text, colour in notes:
        ax.text(u, max(v, 8), text, color="k", fontsize=7, ha="center", va="bottom",
                bbox=dict(boxstyle="round,pad=0.15", fc=tuple(colour), ec="none", alpha=0.85))  # fmt: skip
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title((title + "\n" if title else "") + head, fontsize=9)
    return fig
