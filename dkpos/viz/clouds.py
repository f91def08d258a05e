"""Point-cloud figures: the paper's Figure 12 (the TPC before and after compression, and its triangular facets).

matplotlib is imported inside each function, so importing this module is cheap.
"""

from __future__ import annotations

import os

import torch
from torch import Tensor

from dkpos._checks import check_shape

__all__ = ["plot_cloud", "plot_mesh", "figure_tpc"]


def _np_points(points: Tensor, valid: Tensor | None, max_points: int, seed: int = 0):
    check_shape("points", points, [None, 3], expected="(N,3)")
    keep = torch.isfinite(points).all(-1)
    if valid is not None:
        check_shape("valid", valid, [points.shape[0]], expected=f"({points.shape[0]},)")
        keep = keep & valid
    p = points[keep].detach().cpu().double()
    if p.shape[0] > max_points:  # a fixed random subset keeps the figure light
        g = torch.Generator().manual_seed(seed)
        p = p[torch.randperm(p.shape[0], generator=g)[:max_points]]
    return p.numpy()


def _equal_axes(ax, pts) -> None:
    lo, hi = pts.min(0), pts.max(0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-6)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)


def plot_cloud(
    ax,
    points: Tensor,
    valid: Tensor | None = None,
    color="tab:blue",
    size: float = 1.0,
    max_points: int = 20000,
    title: str | None = None,
):
    """Scatter one cloud ``(N,3)`` (m) on a 3-D axes; returns the axes."""
    pts = _np_points(points, valid, max_points)
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=size, c=color, depthshade=False, linewidths=0)
    if len(pts):
        _equal_axes(ax, pts)
    return _label_axes(ax, title)


def _label_axes(ax, title: str | None):
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    if title:
        ax.set_title(title)
    return ax


def plot_mesh(
    ax, vertices: Tensor, faces: Tensor, color="tab:orange", edgecolor="k", alpha: float = 0.9, title: str | None = None
):
    """Draw a triangle mesh (``vertices`` ``(V,3)`` m, ``faces`` ``(F,3)``) on a 3-D axes; returns the axes."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    check_shape("vertices", vertices, [None, 3], expected="(V,3)")
    check_shape("faces", faces, [None, 3], expected="(F,3)")
    v = vertices.detach().cpu().double().numpy()
    tris = v[faces.cpu().numpy()]
    ax.add_collection3d(Poly3DCollection(tris, facecolor=color, edgecolor=edgecolor, linewidths=0.1, alpha=alpha))
    if len(v):
        _equal_axes(ax, v)
    return _label_axes(ax, title)


def figure_tpc(
    points: Tensor,
    valid: Tensor | None = None,
    keep: Tensor | None = None,
    mesh: tuple[Tensor, Tensor] | None = None,
    path: str | os.PathLike | None = None,
    title: str | None = None,
):
    """The paper's Figure 12 for one target: (a) TPC before compression, (b) after, (c) triangular facets.

    Args:
        points: ``(N,3)`` the TPC (m). valid: ``(N,)`` bool (after outlier removal).
        keep: ``(N,)`` bool, the simplification's keep mask (panel b).
        mesh: ``(vertices, faces)`` (panel c), e.g. from :func:`dkpos.geometry.mesh_cloud`.
        path: write the figure there (PNG/PDF by extension) if given.

    Returns:
        the matplotlib figure.
    """
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    panels = 1 + (keep is not None) + (mesh is not None)
    fig = plt.figure(figsize=(4.2 * panels, 4.2))
    n_valid = int((torch.isfinite(points).all(-1) & (valid if valid is not None else True)).sum())
    ax = fig.add_subplot(1, panels, 1, projection="3d")
    plot_cloud(ax, points, valid, title=f"(a) TPC before compression ({n_valid} pts)")
    i = 2
    if keep is not None:
        both = keep if valid is None else keep & valid
        ax = fig.add_subplot(1, panels, i, projection="3d")
        plot_cloud(
            ax, points, both, color="tab:green", size=2.0, title=f"(b) TPC after compression ({int(both.sum())} pts)"
        )
        i += 1
    if mesh is not None:
        ax = fig.add_subplot(1, panels, i, projection="3d")
        plot_mesh(ax, mesh[0], mesh[1], title=f"(c) triangular facets ({mesh[1].shape[0]})")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
