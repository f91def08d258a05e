import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dkpos.pipeline.commands_evaluate import format_aggregate
from dkpos.pipeline.evaluate import SceneBatches, aggregate, merge_rank_files, scene_seed


def test_scene_batches_cover_every_index_once():
    ds = SceneBatches(count=10, batch_size=4)
    assert len(ds) == 3
    got = torch.cat([ds[k] for k in range(len(ds))]).tolist()
    assert got == list(range(10))
    with pytest.raises(ValueError, match="count"):
        SceneBatches(0, 4)


def test_scene_seeds_are_distinct_across_runs_and_indices():
    seeds = {scene_seed(s, i) for s in range(3) for i in range(1000)}
    assert len(seeds) == 3000


def _row(i, ok, err):
    return {
        "index": i,
        "success": ok,
        "status": "positioned" if ok else "not_converged",
        "true_class": "cylinder",
        "predicted_class": "cylinder" if ok else "box",
        "frames": 20,
        "positioned_frame": 10,
        "final_true_error_m": err,
        "final_estimated_error_m": err,
        "tc_error_m": [0.001, 0.001, 0.001],
        "batch_wall_s": 2.0,
        "batch_frames": 40,
    }


def test_aggregate_statistics():
    rows = [_row(0, True, [0.001, -0.002, 0.003]), _row(1, False, [0.03, 0.0, -0.01])]
    agg = aggregate(rows, (20.0, 25.0, 20.0))
    assert agg["scenes"] == 2 and agg["successes"] == 1 and agg["success_rate"] == 0.5
    assert agg["final_true_error_mm"]["max"] == [30.0, 2.0, 10.0]
    assert agg["final_true_error_mm"]["mean"] == [15.5, 1.0, 6.5]
    assert agg["recognition_rate"] == 0.5
    assert agg["recognition_by_class"] == {"cylinder": [1, 2], "box": [0, 0], "sphere": [0, 0]}
    assert "cylinder 1/2)" in format_aggregate(agg)
    assert agg["statuses"] == {"positioned": 1, "not_converged": 1}
    assert agg["frames_per_second"] == 20.0


def test_merge_drops_padded_duplicates(tmp_path):
    # Two ranks wrote overlapping rows (DistributedSampler pads the last round with repeats).
    (tmp_path / "rank0.json").write_text(json.dumps([_row(0, True, [0, 0, 0]), _row(2, True, [0, 0, 0])]))
    (tmp_path / "rank1.json").write_text(json.dumps([_row(1, True, [0, 0, 0]), _row(0, True, [0, 0, 0])]))
    rows = merge_rank_files(tmp_path)
    assert [r["index"] for r in rows] == [0, 1, 2]


def _evaluate_cli(out: Path, devices: int) -> list[dict]:
    exe = Path(sys.executable).parent / "dkpos"
    cmd = [
        str(exe),
        "evaluate",
        "--count",
        "2",
        "--batch-size",
        "1",
        "--devices",
        str(devices),
        "--output",
        str(out),
        "--quiet",
        "pipeline.control.max_frames=14",
    ]
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=1800)
    return json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_two_ddp_processes_give_the_results_of_one(tmp_path):
    one = _evaluate_cli(tmp_path / "one", 1)
    two = _evaluate_cli(tmp_path / "two", 2)
    strip = ("batch_wall_s",)
    assert [{k: v for k, v in r.items() if k not in strip} for r in one] == [
        {k: v for k, v in r.items() if k not in strip} for r in two
    ]
    assert [r["index"] for r in two] == [0, 1]
