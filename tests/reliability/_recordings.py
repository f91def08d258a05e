"""Small rendered recordings for the reliability tests (160x120 px, made once per process)."""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

import torch


@functools.cache
def small_sequence(frames: int = 8):
    """The paper's scene at a quarter of the Kinect's resolution, ``frames`` frames while the arm moves."""
    from dkpos.sim import Renderer, SceneBatch, default_scene
    from dkpos.sim.renderer import downscaled_camera

    renderer = Renderer(camera=downscaled_camera(Renderer().camera, 4))
    batch = SceneBatch.from_scenes([default_scene()])
    q = batch.trajectory[:, 30 : 30 + frames]
    return renderer.render_sequence(batch, q, generator=torch.Generator().manual_seed(0))


@functools.cache
def _written(frames: int) -> Path:
    import tempfile

    from dkpos.io import write_recording

    root = Path(tempfile.mkdtemp(prefix="dkpos-reliability-"))
    return write_recording(small_sequence(frames), root / "rec", format="native")


def small_recording(dest: Path, frames: int = 8) -> Path:
    """A copy of the small native recording at ``dest`` (a fresh folder the caller may damage)."""
    shutil.copytree(_written(frames), dest)
    return dest
