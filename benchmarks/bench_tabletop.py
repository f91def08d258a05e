"""Tabletop segmentation on a real 640x480 Kinect frame: dkpos against Open3D doing the same stage.

The frame is PCL's organized Kinect cloud of a milk carton and three bottles on a carpet
(``milk_cartoon_all_small_clorox.pcd``, BSD-3-Clause, PointCloudLibrary/pcl ``test/``), replicated to the
batch size. Rows, each the median of ``--repeat`` runs, ours and the peer taking turns in every round:

- ours: :func:`dkpos.geometry.segment_tabletop` (support plane by RANSAC + refits, points above it inside
  its footprint, depth-jump clusters on the image grid, sizes, plausibility, target) at batch 1 and 8,
  per frame; also the plane alone (:func:`dkpos.geometry.segment_plane`);
- ours, the whole target stage (:class:`dkpos.pipeline.target.TargetStage` with ``segmentation="rgbd"``:
  the segmentation above, the 7 shape features and the classifier, the grey-weighted centroid, the
  target's cloud with its outlier removal and simplification, the fitted-primitive centroid) on the
  frame's colour and depth (one depth frame, no robot: the dominant plane), at the same batch sizes;
- Open3D, one frame: ``segment_plane(0.01, 3, N)`` on the valid points, ``cluster_dbscan(0.02, 10)`` on the
  points off the plane, and ``remove_statistical_outlier(26, 4.0)`` (the paper's m = 25, n = 4) on them,
  each step timed too.

Per frame at batch 8 is the figure of the stage's budget (30 frames/s: 33 ms per frame for the whole target
stage). The machine is shared: compare the ratio of one run, not milliseconds across runs; the ``(cpu)`` rows
give our process CPU time per frame, which the other processes inflate less than the wall time (with one
torch thread; Open3D runs its own threads). On an oversubscribed machine keep ``--threads 1``: with more,
every op's OpenMP barrier waits for a descheduled thread.

Run: ``python benchmarks/bench_tabletop.py [--repeat R] [--threads T] [--iterations N] [--pcd PATH]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from dkpos.geometry import TabletopConfig, segment_plane, segment_tabletop  # noqa: E402

PCD = "pcl-kinect/milk_cartoon_all_small_clorox.pcd"
PLACES = (REPO / "tests/data/real" / PCD, REPO.parent / "shared/data/real" / PCD)


def load_frame(path: str | None) -> np.ndarray:
    """``(480,640,3)`` float32 points of the organized cloud, NaN where the Kinect gave no reading."""
    import open3d as o3d

    p = Path(path) if path else next((q for q in PLACES if q.exists()), None)
    if p is None:
        raise SystemExit(f"bench_tabletop: the PCL cloud is in none of {[str(q) for q in PLACES]}; pass --pcd")
    pc = o3d.io.read_point_cloud(str(p), remove_nan_points=False, remove_infinite_points=False)
    return np.asarray(pc.points, dtype=np.float32).reshape(480, 640, 3)


def open3d_stage(points: np.ndarray, iterations: int) -> dict[str, float]:
    """Open3D's plane + DBSCAN + statistical outlier removal on one frame; seconds per step."""
    import open3d as o3d

    flat = points.reshape(-1, 3)
    t0 = time.perf_counter()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat[np.isfinite(flat).all(1)].astype(np.float64)))
    t1 = time.perf_counter()
    _, inl = pc.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=iterations)
    off = pc.select_by_index(inl, invert=True)
    t2 = time.perf_counter()
    off.cluster_dbscan(eps=0.02, min_points=10)
    t3 = time.perf_counter()
    off.remove_statistical_outlier(nb_neighbors=26, std_ratio=4.0)
    t4 = time.perf_counter()
    return {"load": t1 - t0, "plane": t2 - t1, "dbscan": t3 - t2, "sor": t4 - t3, "total": t4 - t0}


def _target_stage(path: str | None, iterations: int, dev: torch.device):
    """The pipeline's target stage in RGB-D mode and the frame as its inputs: ``(stage, (rgb (1,3,H,W) uint8,
    depth (1,1,H,W) m, camera))``."""
    from dataclasses import replace

    from dkpos.io.pcd import pcd_sequence
    from dkpos.pipeline.config import PipelineConfig
    from dkpos.pipeline.target import TargetStage
    from dkpos.recognition.classifier import load_default_classifier

    p = Path(path) if path else next(q for q in PLACES if q.exists())
    seq = pcd_sequence(p)
    cfg = PipelineConfig()
    tabletop = replace(cfg.target.tabletop, plane_select="dominant", num_iterations=iterations)
    target = replace(cfg.target, segmentation="rgbd", tabletop=tabletop)
    stage = TargetStage(cfg.vision, target, load_default_classifier()).to(dev)
    return stage, (seq.rgb[:, 0].to(dev), seq.metric_depth(torch.float32)[:, 0].to(dev), seq.camera)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=7, help="rounds (median); Open3D runs once per round")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (1 on a shared machine)")
    ap.add_argument("--iterations", type=int, default=100, help="RANSAC hypotheses, both sides")
    ap.add_argument("--batches", default="1,8")
    ap.add_argument("--pcd", default=None, help="the .pcd file (default: tests/data/real or ../shared/data/real)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-open3d", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    frame = load_frame(args.pcd)
    dev = torch.device(args.device)
    one = torch.from_numpy(frame)[None].to(dev)
    cfg = TabletopConfig(num_iterations=args.iterations)
    batches = [int(b) for b in args.batches.split(",")]
    clouds = {B: one.expand(B, -1, -1, -1).contiguous() for B in batches}
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)

    stage, rgbd = _target_stage(args.pcd, args.iterations, dev)
    rgbs = {B: rgbd[0].expand(B, -1, -1, -1).contiguous() for B in batches}
    depths = {B: rgbd[1].expand(B, -1, -1, -1).contiguous() for B in batches}

    def whole(B: int) -> tuple[float, float]:
        sync()
        t, c = time.perf_counter(), time.process_time()
        stage(rgbs[B], depths[B], rgbd[2])
        sync()
        return time.perf_counter() - t, time.process_time() - c

    def ours(B: int, plane_only: bool = False) -> tuple[float, float]:
        """Wall and process CPU seconds of one call."""
        g = torch.Generator().manual_seed(0)
        sync()
        t, c = time.perf_counter(), time.process_time()
        if plane_only:
            segment_plane(clouds[B], num_iterations=args.iterations, generator=g)
        else:
            segment_tabletop(clouds[B], config=cfg, generator=g)
        sync()
        return time.perf_counter() - t, time.process_time() - c

    for B in batches:  # warm-up (allocator, first-call dispatch)
        ours(B)
        whole(B)
    times: dict[str, list[float]] = {}
    for _ in range(args.repeat):
        for B in batches:
            for name, plane_only in (("tabletop", False), ("plane", True)):
                wall, cpu = ours(B, plane_only)
                times.setdefault(f"ours {name} b{B}", []).append(wall / B)
                times.setdefault(f"ours {name} b{B} (cpu)", []).append(cpu / B)
            wall, cpu = whole(B)
            times.setdefault(f"ours target stage b{B}", []).append(wall / B)
            times.setdefault(f"ours target stage b{B} (cpu)", []).append(cpu / B)
        if not args.no_open3d:
            for k, v in open3d_stage(frame, args.iterations).items():
                times.setdefault(f"open3d {k}", []).append(v)
    med = {k: 1e3 * statistics.median(v) for k, v in times.items()}
    res = segment_tabletop(clouds[batches[0]][:1], config=cfg, generator=torch.Generator().manual_seed(0))
    print(
        f"frame 640x480, {int(np.isfinite(frame).all(-1).sum())} valid points; torch {torch.__version__}, "
        f"{args.threads} thread(s), device {dev}; median of {args.repeat}; RANSAC {args.iterations} hypotheses"
    )
    print(
        f"ours: {int(res.valid.sum())} candidates, {int(res.plausible.sum())} plausible, target slot "
        f"{int(res.target[0])}, status {int(res.status[0])}"
    )
    print(f"{'row':28s} {'ms per frame':>14s}")
    for k, v in med.items():
        print(f"{k:28s} {v:14.2f}")
    if not args.no_open3d:
        peer = med["open3d total"]
        for B in batches:
            ms = med[f"ours tabletop b{B}"]
            whole_ms = med[f"ours target stage b{B}"]
            print(
                f"open3d / ours at batch {B}: {peer / ms:.1f}x; the whole target stage {whole_ms:.1f} ms per frame "
                f"({'under' if whole_ms < 33 else 'over'} 33 ms)"
            )


if __name__ == "__main__":
    main()
