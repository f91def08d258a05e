"""The round trip simulator -> write in every format -> read back: identical tensors (raw readings where the format
keeps them, the metres to the format's precision where it stores metric depth)."""

import pytest
import torch

from dkpos.geometry.camera import KinectV1, raw_to_depth
from dkpos.io import FORMATS, read_batch, read_recording, write_recording
from dkpos.sim import Renderer, SceneBatch, default_scene
from tests.io.helpers import assert_same_depth, assert_same_truth


def small_camera(factor: int = 8) -> KinectV1:
    c = KinectV1()
    return KinectV1(
        fx=c.fx / factor,
        fy=c.fy / factor,
        cx=(c.cx + 0.5) / factor - 0.5,
        cy=(c.cy + 0.5) / factor - 0.5,
        width=c.width // factor,
        height=c.height // factor,
    )


@pytest.fixture(scope="module")
def rendered():
    batch = SceneBatch.from_scenes([default_scene(), default_scene()])
    q = batch.trajectory[:, ::12]  # 7 of the paper's 73 frames
    return Renderer(camera=small_camera()).render_sequence(batch, q, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("fmt", FORMATS)
def test_simulator_round_trip(tmp_path, rendered, fmt):
    write_recording(rendered, tmp_path, fmt, index=1)
    back = read_recording(tmp_path)
    ref = rendered.select(slice(1, 2))
    assert torch.equal(back.rgb, ref.rgb)
    # the simulator's raw readings all have a depth inside the model's range (or are 2047)
    assert bool(((raw_to_depth(ref.raw_depth, ref.camera).isnan()) == (ref.raw_depth == 2047)).all())
    assert (back.raw_depth is None) == (fmt in ("tum", "pcd"))  # the metric formats read metres
    assert_same_depth(back, ref, fmt)
    assert back.camera == rendered.camera and back.fps == rendered.fps and back.timestamps is None
    assert_same_truth(back.ground_truth, ref.ground_truth)
    assert back.meta["source"] == str(tmp_path) and back.meta["scenes"] == rendered.meta["scenes"]


def test_simulated_batch_round_trip(tmp_path, rendered):
    paths = [write_recording(rendered, tmp_path / f"s{b}", "freenect", index=b) for b in range(2)]
    batch = read_batch(paths)
    assert torch.equal(batch.rgb, rendered.rgb) and torch.equal(batch.raw_depth, rendered.raw_depth)
    assert_same_truth(batch.ground_truth, rendered.ground_truth)
