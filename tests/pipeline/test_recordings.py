"""The pipeline runs on recordings exactly as on the in-memory sequence (issue: recordings)."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dkpos.io import read_recording, write_recording
from dkpos.pipeline.positioning import PositioningPipeline
from dkpos.sim import Renderer, SceneBatch, default_scene


@pytest.fixture(scope="module")
def sequence():
    batch = SceneBatch.from_scenes([default_scene()])
    q = batch.trajectory[:, 30:42]  # a stretch where the arm moves fast
    return Renderer().render_sequence(batch, q, generator=torch.Generator().manual_seed(0))


def _same(a, b):
    for name in ("eec_px", "eec_base", "error_base", "tc_px", "tc_base", "status", "target_label"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), equal_nan=True, rtol=0, atol=0)


@pytest.mark.parametrize("fmt", ["native", "freenect", "tum"])
def test_results_on_a_written_recording_equal_the_in_memory_ones(sequence, tmp_path, fmt):
    pipeline = PositioningPipeline()
    ref = pipeline(sequence, q=sequence.ground_truth["q"])
    write_recording(sequence, tmp_path / fmt, format=fmt)
    back = read_recording(tmp_path / fmt)
    out = pipeline(back, q=back.ground_truth["q"])
    _same(ref, out)
    assert bool(out.eec_observed.any()), "the end-effector should be observed while the arm moves"


def test_dkpos_run_on_a_recording(sequence, tmp_path):
    write_recording(sequence, tmp_path / "rec", format="freenect")
    exe = Path(sys.executable).parent / "dkpos"
    res = subprocess.run(
        [str(exe), "run", "--input", str(tmp_path / "rec"), "--output", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "out" / "summary.json").is_file()
    assert '"true_error_mm"' in res.stdout


def test_missing_recording_is_a_clear_error(tmp_path):
    exe = Path(sys.executable).parent / "dkpos"
    res = subprocess.run([str(exe), "run", "--input", str(tmp_path / "nope")], capture_output=True, text=True)
    assert res.returncode == 2
    assert "nope" in res.stderr
