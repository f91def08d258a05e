"""The Figure 12 style cloud figures render and write files."""

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402

from dkpos.geometry import average_distance_simplify, marching_tetrahedra, sdf_sphere  # noqa: E402
from dkpos.viz.clouds import figure_tpc  # noqa: E402


def test_figure_tpc_writes_a_png(tmp_path):
    import matplotlib.pyplot as plt

    g = torch.Generator().manual_seed(0)
    d = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=torch.float64), dim=-1)
    p = 0.05 * d + torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    p[0] = float("nan")
    keep = average_distance_simplify(p[None], None, 0.02, 0.3)[0]
    grid = torch.stack(torch.meshgrid(*[torch.arange(8, dtype=torch.float64) * 0.02] * 3, indexing="ij"), -1)
    V, F = marching_tetrahedra(sdf_sphere(grid, torch.full((3,), 0.07, dtype=torch.float64), 0.05), 0.0, None, 0.02)
    path = tmp_path / "fig12.png"
    fig = figure_tpc(p, keep=keep, mesh=(V, F), path=path, title="cylinder target")
    assert path.stat().st_size > 10_000
    assert len(fig.axes) == 3 and "499 pts" in fig.axes[0].get_title()
    assert f"({int(keep.sum())} pts)" in fig.axes[1].get_title()
    plt.close(fig)
