"""The tracking benchmark script runs and prints its rows (a small workload; the timing itself is not tested)."""

from __future__ import annotations

import importlib.util
from pathlib import Path


def test_bench_tracking_runs(capsys):
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_tracking.py"
    spec = importlib.util.spec_from_file_location("bench_tracking", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--sequences", "12", "--frames", "10", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "fused C frame + RNG thread" in out
    assert "torch, " in out and "resample systematic (12,100)" in out
    assert "particle filter speed-up" in out
    err = [ln for ln in out.splitlines() if ln.startswith("same work check")][0]
    ours, peer = (float(err.split(key)[1].split(",")[0]) for key in ("ours ", "peer "))
    assert abs(ours - peer) < 0.5  # the same filter on both sides
