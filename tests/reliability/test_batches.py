"""Batches survive bad members (defect D5) and skipped frames keep their numbers (defect D7)."""

from __future__ import annotations

import functools
import json
import shutil
import weakref

import pytest
import torch

from tests.reliability._probe import run_cli
from tests.reliability._recordings import small_recording, small_sequence


def _summary(out):
    return {s["name"]: s for s in json.loads((out / "summary.json").read_text())}


def test_one_unreadable_and_one_short_recording_do_not_sink_the_others(tmp_path):
    good = small_recording(tmp_path / "good")
    short = small_recording(tmp_path / "short")
    for f in list((short / "rgb").iterdir())[2:]:
        f.unlink()
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "sequence.json").write_text("{ not json")
    r = run_cli("evaluate", "--input", str(good), str(junk), str(short), "--output", str(tmp_path / "out"), "--quiet")
    assert r.rc == 0, r.err
    s = _summary(tmp_path / "out")
    assert s["junk"]["status"] == "unreadable" and "sequence.json" in s["junk"]["reason"]
    assert s["short"]["status"] == "too_short" and "3" in s["short"]["reason"]
    assert "last_estimated_frame" in s["good"], "the readable recording is evaluated"
    assert (tmp_path / "out" / "good_frames.json").is_file()


def test_nothing_readable_is_a_one_line_error(tmp_path):
    junk = tmp_path / "junk"
    junk.mkdir()
    r = run_cli("evaluate", "--input", str(junk), str(tmp_path / "missing"), "--output", str(tmp_path / "o"))
    assert r.one_line_error, r.err
    assert "junk" in r.err and "missing" in r.err
    assert not (tmp_path / "o").exists(), "a run that evaluated nothing writes no output folder"


def test_inputs_with_the_same_folder_name_get_distinct_tables(tmp_path):
    a = small_recording(tmp_path / "a" / "rec")
    b = small_recording(tmp_path / "b" / "rec")
    r = run_cli("evaluate", "--input", str(a), str(b), str(a), "--output", str(tmp_path / "out"), "--quiet")
    assert r.rc == 0, r.err
    tables = sorted(p.name for p in (tmp_path / "out").glob("*_frames.json"))
    assert tables == ["a-rec-2_frames.json", "a-rec_frames.json", "b-rec_frames.json"]
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [x["recording"] for x in s] == [str(a), str(b), str(a)]


def test_a_skipped_frame_keeps_its_number_and_the_others_their_length(tmp_path):
    full = small_recording(tmp_path / "full")
    gap = small_recording(tmp_path / "gap")
    (gap / "depth" / "000003.png").unlink()
    r = run_cli("evaluate", "--input", str(full), str(gap), "--output", str(tmp_path / "out"), "--quiet")
    assert r.rc == 0, r.err
    s = _summary(tmp_path / "out")
    assert s["full"]["frames"] == 8 and s["gap"]["frames"] == 7, "no recording is trimmed to the shortest"
    assert [f["frame"] for f in s["gap"]["skipped_frames"]] == [3]
    rows = json.loads((tmp_path / "out" / "gap_frames.json").read_text())
    assert [row["frame"] for row in rows] == [0, 1, 2, 4, 5, 6, 7]


def test_evaluation_holds_at_most_a_chunk_of_recordings(tmp_path, monkeypatch):
    import dkpos.io.api as api

    alive: set[int] = set()
    peak = [0]
    real = api.read_recording

    def counting(*args, **kwargs):
        seq = real(*args, **kwargs)
        key = id(seq)
        alive.add(key)
        weakref.finalize(seq, alive.discard, key)
        peak[0] = max(peak[0], len(alive))
        return seq

    monkeypatch.setattr(api, "read_recording", counting)
    paths = [str(small_recording(tmp_path / f"r{i}")) for i in range(5)]
    r = run_cli("evaluate", "--input", *paths, "--chunk", "2", "--output", str(tmp_path / "out"), "--quiet")
    assert r.rc == 0, r.err
    assert len(_summary(tmp_path / "out")) == 5
    assert 1 <= peak[0] <= 2, f"{peak[0]} recordings were held at once with --chunk 2"


@functools.lru_cache(maxsize=1)
def _moving_sequence():
    """Eight full-size frames of the paper's scene while the arm moves (the motion masks are not empty)."""
    from dkpos.sim import Renderer, SceneBatch, default_scene

    batch = SceneBatch.from_scenes([default_scene()])
    return Renderer().render_sequence(batch, batch.trajectory[:, 30:38], generator=torch.Generator().manual_seed(0))


def test_motion_differencing_never_spans_a_gap():
    from dkpos.pipeline.positioning import PositioningPipeline
    from dkpos.types import RGBDSequence

    seq = _moving_sequence()
    pipeline = PositioningPipeline()
    whole = pipeline(seq, q=seq.ground_truth["q"], keep_intermediates=True)
    moving = whole.extras["motion_masks"].flatten(2).any(-1)[0]  # (T-2,) windows t-2..t for t = 2..7
    assert bool(moving.all()), "every window of the moving arm has motion"
    # frame 4 of the recording was skipped: the kept frames are 0 1 2 3 5 6 7 8
    gapped = RGBDSequence(
        seq.rgb, seq.raw_depth, seq.camera, ground_truth=seq.ground_truth,
        meta={"frame_indices": torch.tensor([0, 1, 2, 3, 5, 6, 7, 8])},
    )  # fmt: skip
    out = pipeline(gapped, q=seq.ground_truth["q"], keep_intermediates=True)
    motion = out.extras["motion_masks"].flatten(2).any(-1)[0]
    # windows ending at kept positions 4 and 5 (frames 3,5 and 5,6 around the gap) span it
    assert motion.tolist() == [True, True, False, False, True, True]
    assert not bool(out.eec_observed[0, 3:5].any()), "no end-effector is measured from a window across the gap"
    torch.testing.assert_close(out.eec_px[0, :3], whole.eec_px[0, :3], rtol=0, atol=0, equal_nan=True)


@pytest.mark.parametrize("fmt", ["native", "freenect", "tum"])
def test_the_readers_mark_the_frame_after_a_gap(tmp_path, fmt):
    from dkpos.io import read_recording, write_recording

    rec = write_recording(small_sequence(), tmp_path / fmt, format=fmt)
    pattern = {"native": "depth/*.png", "freenect": "d-*.pgm", "tum": "depth/*.png"}[fmt]
    depth = sorted(rec.glob(pattern))
    assert len(depth) == 8
    shutil.move(depth[5], tmp_path / "removed")
    with pytest.warns(Warning):
        seq = read_recording(rec)
    assert seq.frame_indices()[0].tolist() == [0, 1, 2, 3, 4, 6, 7]
    assert seq.follows_previous()[0].tolist() == [False, True, True, True, True, False, True]
