"""The pipeline runs on recordings exactly as on the in-memory sequence (issue: recordings)."""

import json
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


@pytest.mark.parametrize("fmt", ["native", "freenect"])
def test_results_on_a_written_recording_equal_the_in_memory_ones(sequence, tmp_path, fmt):
    pipeline = PositioningPipeline()
    ref = pipeline(sequence, q=sequence.ground_truth["q"])
    write_recording(sequence, tmp_path / fmt, format=fmt)
    back = read_recording(tmp_path / fmt)
    out = pipeline(back, q=back.ground_truth["q"])
    _same(ref, out)
    assert bool(out.eec_observed.any()), "the end-effector should be observed while the arm moves"


def test_results_on_a_tum_recording_match_to_its_depth_quantisation(sequence, tmp_path):
    # TUM stores metric depth in 0.2 mm units, so the raw readings come back as metres within 0.1 mm: the
    # pixels and statuses stay, the end-effector's depth-based observation moves by a fraction of a pixel
    pipeline = PositioningPipeline()
    ref = pipeline(sequence, q=sequence.ground_truth["q"])
    write_recording(sequence, tmp_path / "tum", format="tum")
    back = read_recording(tmp_path / "tum")
    assert back.raw_depth is None
    z_ref, z_back = sequence.metric_depth(torch.float64), back.metric_depth(torch.float64)
    assert torch.equal(torch.isnan(z_ref), torch.isnan(z_back))
    assert float((z_ref - z_back).abs().nan_to_num(0).max()) <= 1e-4 + 1e-6
    out = pipeline(back, q=back.ground_truth["q"])
    for name in ("status", "target_label"):
        assert torch.equal(getattr(ref, name), getattr(out, name))
    for name, atol in (("tc_px", 1e-3), ("eec_px", 1.0), ("tc_base", 2e-3), ("eec_base", 2e-3)):
        torch.testing.assert_close(getattr(out, name), getattr(ref, name), equal_nan=True, rtol=0, atol=atol)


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
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    classes = [r["target_class"] for r in summary if "target_class" in r]
    assert classes and all(c in ("cylinder", "box", "sphere", None) for c in classes)  # names, not integers
    # what the target stage saw: the frame with its region, one figure per recording
    assert [r["target_figure"] for r in summary] == ["rec_target.png"]
    assert (tmp_path / "out" / "rec_target.png").stat().st_size > 10_000


def test_missing_recording_is_a_clear_error(tmp_path):
    exe = Path(sys.executable).parent / "dkpos"
    res = subprocess.run([str(exe), "run", "--input", str(tmp_path / "nope")], capture_output=True, text=True)
    assert res.returncode == 2
    assert "nope" in res.stderr
