"""dkpos.viz: the paper's figures, each a function that returns a matplotlib ``Figure`` (or draws on axes).

Point clouds (:mod:`dkpos.viz.clouds`, Figure 12):

- :func:`plot_cloud`: one cloud ``(N,3)`` on a 3-D axes.
- :func:`plot_mesh`: a triangle mesh on a 3-D axes.
- :func:`figure_tpc`: Figure 12, the TPC before and after compression and its triangular facets.

A positioning run (:mod:`dkpos.viz.pipeline`):

- :func:`plot_approach`: the EEC approaching the TC in 3-D, true and estimated paths.
- :func:`plot_errors`: EEC - TC per axis over the frames, against the permissible band.
- :func:`plot_frames`: a row of RGB frames.
- :func:`plot_target_candidates`: what the target stage saw: the candidates, the chosen one, why the others
  were left out.

Recognition (:mod:`dkpos.viz.recognition`, Figures 10 and 11):

- :func:`plot_training_mse`: Figure 10, the MSE per epoch.
- :func:`plot_test_predictions`: Figure 11, the classification value of each test sample.
- :func:`plot_confusion`: the confusion matrix.

Tracking (:mod:`dkpos.viz.tracking`, Figure 9):

- :func:`plot_tracking`: the end-effector centre, the particles and their centre.

The names load lazily. ``import dkpos.viz`` imports none of the submodules, and matplotlib loads only
when a figure is drawn.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from dkpos.viz.clouds import figure_tpc, plot_cloud, plot_mesh
    from dkpos.viz.pipeline import plot_approach, plot_errors, plot_frames, plot_target_candidates
    from dkpos.viz.recognition import plot_confusion, plot_test_predictions, plot_training_mse
    from dkpos.viz.tracking import plot_tracking

#: public name -> the submodule that defines it
_EXPORTS: dict[str, str] = {
    "plot_cloud": "clouds",
    "plot_mesh": "clouds",
    "figure_tpc": "clouds",
    "plot_approach": "pipeline",
    "plot_errors": "pipeline",
    "plot_frames": "pipeline",
    "plot_target_candidates": "pipeline",
    "plot_training_mse": "recognition",
    "plot_test_predictions": "recognition",
    "plot_confusion": "recognition",
    "plot_tracking": "tracking",
}

__all__ = [
    "plot_cloud",
    "plot_mesh",
    "figure_tpc",
    "plot_approach",
    "plot_errors",
    "plot_frames",
    "plot_target_candidates",
    "plot_training_mse",
    "plot_test_predictions",
    "plot_confusion",
    "plot_tracking",
]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value  # later look-ups skip __getattr__
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
