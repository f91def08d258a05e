"""Throughput of the whole perception + geometry chain (the positioning pipeline, hard mode).

Renders 73-frame sequences of random scenes (not timed), then times
``PositioningPipeline(seq)`` -- gray, median, three-frame differencing,
morphology, the end-effector observation and sphere fit, the particle filter,
the target chain (segmentation, features, BP net, TC, cloud clean-up,
class-aware centroid) and the frame transforms -- at batch 1 and batch 8.
There is no peer library for the whole chain; the reference is the Kinect's
own rate, 30 frames/s per stream (the target: faster than real time).

    python benchmarks/bench_pipeline.py [--quick] [--threads N]
"""

from __future__ import annotations

import argparse
import time

import torch

from dkpos.pipeline.positioning import PositioningPipeline
from dkpos.sim import Renderer, SceneBatch, default_scene, sample_scenes

KINECT_FPS = 30.0


def render(batch_size: int, frames: int) -> object:
    scenes = [default_scene()] + (sample_scenes(batch_size - 1, seed=7) if batch_size > 1 else [])
    batch = SceneBatch.from_scenes(scenes)
    q = batch.trajectory[:, :frames]
    return Renderer().render_sequence(batch, q, generator=torch.Generator().manual_seed(0))


def time_pipeline(pipeline, seq, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        pipeline(seq, q=seq.ground_truth["q"])
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="24 frames, batches 1 and 2")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    frames = 24 if args.quick else 73
    batches = (1, 2) if args.quick else (1, 8)
    pipeline = PositioningPipeline()
    print(
        f"perception + geometry chain, {frames} frames of 640x480, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads"
    )
    print(f"{'batch':>5} {'time (s)':>9} {'frames/s/stream':>16} {'total frames/s':>15} {'vs Kinect 30 fps':>17}")
    for b in batches:
        seq = render(b, frames)
        t = time_pipeline(pipeline, seq, args.repeats)
        per_stream = frames / t
        print(f"{b:5d} {t:9.2f} {per_stream:16.1f} {b * per_stream:15.1f} {per_stream / KINECT_FPS:16.2f}x")


if __name__ == "__main__":
    main()
