"""Per-sequence failures come back as statuses beside the results, never as exceptions."""

import dataclasses

import pytest
import torch

from dkpos.geometry.transforms import make_transform, rot_x
from dkpos.pipeline.config import PipelineConfig
from dkpos.pipeline.loop import run_closed_loop
from dkpos.pipeline.positioning import PositioningPipeline, Status
from dkpos.sim import Renderer, SceneBatch, default_scene


class FrozenArm:
    """A robot whose joints ignore their commands (the arm never moves)."""

    def __init__(self, renderer, q0):
        self.renderer, self.q0, self.camera = renderer, q0, renderer.camera

    def render(self, batch, q, generator=None):
        return self.renderer.render(batch, self.q0.to(q.dtype), generator=generator)


@pytest.fixture(scope="module")
def pipeline():
    cfg = PipelineConfig()
    cfg.control.max_frames = 8
    return PositioningPipeline(cfg)


def test_failures_are_statuses_in_one_batch(pipeline):
    base = default_scene()
    away = dataclasses.replace(
        base, T_base_cam=base.T_base_cam @ make_transform(rot_x(torch.tensor(-1.2, dtype=base.T_base_cam.dtype)))
    )
    # the table raised so far that the target centroid is beyond the arm's 1 m reach from J2
    high = dataclasses.replace(base, target_centroid=(0.2142, -0.0039, 1.25))
    # a table as dark as a target: the paper's threshold takes the table top, which is no target's size
    dark = dataclasses.replace(base, table_color=(0.05, 0.05, 0.05))
    scenes = SceneBatch.from_scenes([away, high, dark])
    res = run_closed_loop(pipeline, Renderer(), scenes, generator=torch.Generator().manual_seed(0))
    status = res.output.status.tolist()
    assert status[0] == Status.TARGET_NOT_FOUND
    assert status[1] == Status.OUT_OF_REACH
    assert status[2] == Status.TARGET_IMPLAUSIBLE
    assert res.output.target.implausible.tolist() == [False, False, True]
    assert torch.isfinite(res.q).all()
    assert not res.success.any()


def test_arm_that_never_moves_is_reported(pipeline):
    scenes = SceneBatch.from_scenes([default_scene()])
    q0 = scenes.trajectory[:, 0]
    res = run_closed_loop(pipeline, FrozenArm(Renderer(), q0), scenes, generator=torch.Generator().manual_seed(0))
    assert res.output.status.tolist() == [Status.ARM_NOT_SEEN]
    assert bool(res.output.target.ok[0])
