"""Peak memory of ``dkpos evaluate --input`` over 1, 8 and 64 full-size recordings.

Evaluation reads and runs recordings ``--chunk`` at a time, so its peak resident memory is bounded
by the chunk, not by the number of inputs. Each row runs the command in a child process on N
inputs (links to one rendered 640x480 recording of the paper's 73 frames) and reports the child's
peak RSS (``getrusage``) and its wall time, with the default chunk (8) and with the whole batch in
one chunk (``--chunk N``, how evaluation held every input before chunking), and their ratio.

Run: ``python benchmarks/bench_evaluate_memory.py [--counts 1 8 64] [--frames 73]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import torch


def render(folder: Path, frames: int) -> Path:
    from dkpos.io import write_recording
    from dkpos.sim import Renderer, SceneBatch, default_scene

    batch = SceneBatch.from_scenes([default_scene()])
    q = batch.trajectory[:, :frames]
    seq = Renderer().render_sequence(batch, q, generator=torch.Generator().manual_seed(0))
    return write_recording(seq, folder / "rec", format="native")


def peak_rss(args: list[str]) -> tuple[float, float]:
    """Run ``args`` in a child process; its peak RSS (GiB) and wall time (s)."""
    code = (
        "import resource, subprocess, sys, time; t = time.perf_counter(); "
        "rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode; "
        "print(rc, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, time.perf_counter() - t)"
    )
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, check=True)
    rc, kib, wall = out.stdout.split()
    if int(rc) != 0:
        raise RuntimeError(f"{' '.join(args)} exited {rc}")
    return int(kib) / 2**20, float(wall)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--counts", type=int, nargs="+", default=[1, 8, 64])
    p.add_argument("--frames", type=int, default=73)
    p.add_argument("--whole-up-to", type=int, default=16, help="also run in one chunk up to this many inputs")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        rec = render(root, a.frames)
        links = []
        for i in range(max(a.counts)):
            link = root / f"in{i:03d}"
            os.symlink(rec, link)
            links.append(str(link))
        exe = [sys.executable, "-m", "dkpos.cli", "evaluate", "--quiet"]
        print(f"{'inputs':>6} {'chunk 8: GiB':>13} {'s':>6} {'one chunk: GiB':>15} {'s':>6} {'ratio':>6}")
        for n in a.counts:
            chunked = peak_rss([*exe, "--input", *links[:n], "--output", str(root / f"o{n}"), "--chunk", "8"])
            row = f"{n:>6} {chunked[0]:>13.2f} {chunked[1]:>6.0f}"
            if n <= a.whole_up_to:
                whole = peak_rss([*exe, "--input", *links[:n], "--output", str(root / f"w{n}"), "--chunk", str(n)])
                row += f" {whole[0]:>15.2f} {whole[1]:>6.0f} {whole[0] / chunked[0]:>6.2f}"
            else:  # 3.4 MB a frame: 64 recordings of 73 frames would need ~16 GB in one chunk
                row += f" {'-':>15} {'-':>6} {'-':>6}"
            print(row, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
