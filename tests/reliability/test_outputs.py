"""Outputs are atomic (defect D6): a folder never mixes two runs, and a stop request ends a command at once."""

from __future__ import annotations

import hashlib
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dkpos.outputs import MARKER, OutputError, output_folder


def _snapshot(folder: Path) -> dict[str, str]:
    if not folder.exists():
        return {}
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_a_completed_block_replaces_the_folder_whole(tmp_path):
    dest = tmp_path / "out"
    with output_folder(dest) as d:
        (d / "a.txt").write_text("1")
        (d / "b.txt").write_text("1")
        assert not dest.exists(), "nothing appears at the destination before the block ends"
    with output_folder(dest) as d:
        (d / "a.txt").write_text("2")
    assert sorted(p.name for p in dest.iterdir()) == [MARKER, "a.txt"], "the old run's b.txt must not survive"
    assert (dest / "a.txt").read_text() == "2"
    assert [p.name for p in tmp_path.iterdir()] == ["out"], "no temporary folder is left beside it"


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt, SystemExit])
def test_an_interrupted_block_leaves_the_previous_output_untouched(tmp_path, exc):
    dest = tmp_path / "out"
    with output_folder(dest) as d:
        (d / "a.txt").write_text("old")
    before = _snapshot(dest)
    with pytest.raises(exc), output_folder(dest) as d:
        (d / "a.txt").write_text("new")
        (d / "c.txt").write_text("new")
        raise exc()
    assert _snapshot(dest) == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_destinations_that_must_not_be_replaced_are_refused_before_any_work(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is not a folder"), output_folder(tmp_path / "file"):
        pytest.fail("the block must not run")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputError, match="did not write"), output_folder(foreign):
        pytest.fail("the block must not run")
    assert (foreign / "thesis.tex").read_text() == "years of work"
    with output_folder(tmp_path / "ours") as d:
        (d / "x").write_text("1")
    with pytest.raises(OutputError, match="--overwrite"), output_folder(tmp_path / "ours", overwrite=False):
        pytest.fail("the block must not run")


def test_an_unwritable_destination_is_refused_before_any_work(tmp_path):
    with pytest.raises(OutputError, match="cannot write"), output_folder("/proc/dkpos-no/such"):
        pytest.fail("the block must not run")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(OutputError, match="cannot write"), output_folder(ro / "out"):
            pytest.fail("the block must not run")


def test_an_empty_existing_folder_is_used(tmp_path):
    (tmp_path / "empty").mkdir()
    with output_folder(tmp_path / "empty") as d:
        (d / "x").write_text("1")
    assert (tmp_path / "empty" / "x").read_text() == "1"


# --------------------------------------------------------------------------- fault test (SIGINT, SIGTERM)

DKPOS = [sys.executable, "-m", "dkpos.cli"]


def _command(kind: str, out: Path, seed: int) -> list[str]:
    if kind == "run":
        return [*DKPOS, "run", "--output", str(out), "--seed", str(seed), "--quiet", "control.max_frames=10"]
    return [
        *DKPOS,
        "evaluate",
        "--output",
        str(out),
        "--count",
        "1",
        "--batch-size",
        "1",
        "--seed",
        str(seed),
        "--quiet",
        "pipeline.control.max_frames=10",
    ]


def _run_to_end(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode in (0, 1), res.stderr[-2000:]
    return time.perf_counter() - t0


@pytest.mark.parametrize("kind", ["run", "evaluate"])
def test_a_stop_request_at_any_time_never_leaves_a_mixed_folder(tmp_path, kind):
    """10 runs into one folder, each stopped at a random time (SIGINT, every third SIGTERM): each ends within
    1 s of the signal, and the folder then holds either the previous complete output or a new complete one."""
    out = tmp_path / "out"
    full = _run_to_end(_command(kind, out, 100))  # a complete output to start from, and the run's duration
    expected = set(_snapshot(out))
    rng = random.Random(f"{kind}-faults")
    for trial in range(10):
        before = _snapshot(out)
        sig = signal.SIGTERM if trial % 3 == 2 else signal.SIGINT
        delay = rng.uniform(0.2, full * 1.05)
        proc = subprocess.Popen(
            _command(kind, out, trial), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        time.sleep(delay)
        sent = time.perf_counter()
        proc.send_signal(sig)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            pytest.fail(f"trial {trial}: {sig.name} after {delay:.2f} s did not end the command within 30 s")
        took = time.perf_counter() - sent
        err = proc.stderr.read()
        assert took <= 1.0, f"trial {trial}: {sig.name} after {delay:.2f} s took {took:.2f} s to end the command"
        assert "Traceback" not in err, f"trial {trial}: {err[-2000:]}"
        after = _snapshot(out)
        if after != before:
            assert set(after) == expected, f"trial {trial}: an incomplete output {sorted(set(after) ^ expected)}"
            same = [f for f in after if f != MARKER and after[f] == before.get(f)]
            assert not same, f"trial {trial}: files of the previous run survived beside new ones: {same}"
        leftovers = [p.name for p in tmp_path.iterdir() if p.name != "out"]
        assert not leftovers, f"trial {trial}: left {leftovers} beside the output"


def test_a_stop_request_swallowed_by_a_callback_is_raised_again():
    """A KeyboardInterrupt raised inside a weakref callback (as during garbage collection) is swallowed by the
    interpreter; stop_on_signals raises it again within a second, and without an "Exception ignored" report."""
    import weakref

    from dkpos.outputs import stop_on_signals, stop_requested

    class Obj:
        pass

    reports = []
    hook = sys.unraisablehook
    sys.unraisablehook = reports.append
    try:
        with pytest.raises(KeyboardInterrupt):
            with stop_on_signals():
                obj = Obj()
                ref = weakref.ref(obj, lambda _: os.kill(os.getpid(), signal.SIGINT))  # noqa: F841
                del obj  # the callback runs here; the handler's KeyboardInterrupt is raised inside it
                assert stop_requested()
                t0 = time.perf_counter()
                while time.perf_counter() - t0 < 2.0:
                    time.sleep(0.01)
                pytest.fail("the swallowed stop request was never raised again")
        assert time.perf_counter() - t0 < 1.0
    finally:
        sys.unraisablehook = hook
    assert not reports
