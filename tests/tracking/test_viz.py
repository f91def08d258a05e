"""The Figure-9 plot draws the EEC, the particles and their centre."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dkpos.tracking import ParticleFilter, ParticleFilterConfig
from dkpos.viz.tracking import plot_tracking


def _result():
    k = torch.arange(12, dtype=torch.float64)
    truth = torch.stack([100 + 2 * k, 80 + k], dim=-1).expand(2, 12, 2).clone()
    obs = truth + torch.randn((2, 12, 2), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    valid = torch.ones(2, 12, dtype=torch.bool)
    valid[1, :3] = False
    res = ParticleFilter(ParticleFilterConfig(num_particles=20))(obs, valid, generator=torch.Generator().manual_seed(0))
    return res, truth


def test_plot_tracking_draws_the_figure(tmp_path):
    res, truth = _result()
    fig = plot_tracking(res, truth, index=1, show_observations=True)
    ax_a, ax_b = fig.axes
    assert ax_a.get_title().startswith("(a)") and "frame 3" in ax_a.get_title()  # first tracked frame
    assert ax_b.get_title().startswith("(b)")
    # panel (a): the initial cloud of M points, the red EEC and the blue centre
    offsets = [c.get_offsets() for c in ax_a.collections]
    assert [len(o) for o in offsets] == [20, 1, 1]
    np.testing.assert_allclose(offsets[0], res.particles[1, 3, :, :2].numpy())
    np.testing.assert_allclose(offsets[2][0], res.center[1, 3].numpy())
    # panel (b): the centre path over the tracked frames, the EEC path over all frames
    lines = {ln.get_label(): ln.get_xydata() for ln in ax_b.lines}
    np.testing.assert_allclose(lines["particle centre"], res.center[1, 3:].numpy())
    np.testing.assert_allclose(lines["EEC"], truth[1].numpy())
    assert len(ax_b.collections[0].get_offsets()) == 9 * 20
    assert ax_a.yaxis_inverted()
    out = tmp_path / "fig9.png"
    fig.savefig(out)
    assert out.stat().st_size > 1000


def test_plot_tracking_with_image_and_frames():
    res, truth = _result()
    img = torch.rand(3, 160, 200)
    fig = plot_tracking(res, truth[0], index=0, frames=slice(2, 8), image=img)
    lines = {ln.get_label(): ln.get_xydata() for ln in fig.axes[1].lines}
    np.testing.assert_allclose(lines["particle centre"], res.center[0, 2:8].numpy())
    assert len(fig.axes[0].images) == 1


def test_plot_tracking_bad_input():
    res, truth = _result()
    with pytest.raises(ValueError, match="index"):
        plot_tracking(res, index=5)
    with pytest.raises(ValueError, match="truth"):
        plot_tracking(res, truth[:, :5])
    with pytest.raises(TypeError, match="frames"):
        plot_tracking(res, frames=[1, 2])
    with pytest.raises(ValueError, match="image"):
        plot_tracking(res, image=torch.zeros(2, 3, 4, 5))
