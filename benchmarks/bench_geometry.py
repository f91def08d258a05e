"""Geometry benchmark: statistical outlier removal on a Kinect frame (ours, both modes, vs Open3D and
SciPy's cKDTree), plus accuracy figures (SOR agreement, class-aware centroids, mesh distance) and a
few side timings.

    python benchmarks/bench_geometry.py            # full: 640x480 simulator frame, 30 simulator targets
    python benchmarks/bench_geometry.py --quick    # 320x240 frame, fewer targets
    python benchmarks/bench_geometry.py --sor-only --repeat 5 --threads 1   # the SOR rows, best of 5

Each timing row: ours, the peer on the same work in the same run, and peer/ours (>1: ours faster).
One run each (``--repeat`` for best of n, the SOR rows taking turns; the unorganized exact row runs once).
``--sor-only`` times the outlier removal alone; ``--skip-unorganized`` drops its slow grid-kNN row.
Timings on a busy machine are noisy; compare ratios. On an oversubscribed machine pass
``--threads 1``: torch's OpenMP threads then stop fighting other processes (Open3D and cKDTree
still use both cores).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch


def _time(fn, repeat: int) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _time_interleaved(fns: dict, repeat: int) -> dict:
    """Best time and last output of each function, the functions taking turns in every round (so that
    a change in the machine's load hits ours and the peers alike)."""
    best = {name: (math.inf, None) for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t = time.perf_counter()
            out = fn()
            best[name] = (min(best[name][0], time.perf_counter() - t), out)
    return best


def kinect_frame(quick: bool, outlier_frac: float, seed: int):
    """A simulator frame (the paper's default scene) with planted outliers; returns cloud (1,H,W,3), camera."""
    from dkpos.geometry import backproject
    from dkpos.sim import Renderer, SceneBatch, default_scene

    scene = default_scene()
    batch = SceneBatch.from_scenes([scene])
    r = Renderer()
    fr = r.render(batch, batch.trajectory[:, 0], torch.Generator().manual_seed(seed))
    depth = fr.depth().float()
    cam = fr.camera
    if quick:
        depth = depth[:, :, ::2, ::2].contiguous()
        from dataclasses import replace

        cam = replace(
            cam,
            fx=cam.fx / 2,
            fy=cam.fy / 2,
            cx=cam.cx / 2,
            cy=cam.cy / 2,
            width=cam.width // 2,
            height=cam.height // 2,
        )
    g = torch.Generator().manual_seed(seed + 1)
    flat = depth.view(-1)
    n_out = int(outlier_frac * flat.numel())
    idx = torch.randperm(flat.numel(), generator=g)[:n_out]
    flat[idx] = 0.5 + 3.0 * torch.rand(n_out, generator=g)  # flying pixels along their rays
    return backproject(depth, cam), cam


def _ckdtree_sor(P: np.ndarray, k: int, n: float) -> np.ndarray:
    """PCL's statistical outlier removal with SciPy's KD-tree (both cores): the second peer."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(P).query(P, k + 1, workers=2)
    s = d[:, 1:].mean(1)
    return s <= s.mean() + n * s.std(ddof=1)


def bench_sor(args, rows, notes):
    import open3d as o3d

    from dkpos.geometry import statistical_outlier_removal, statistical_outlier_removal_organized

    cloud, _ = kinect_frame(args.quick, 0.005, 0)
    H, W = cloud.shape[1:3]
    pts = cloud.reshape(1, -1, 3)
    valid = torch.isfinite(pts).all(-1)
    P = pts[0][valid[0]].double().numpy()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    res = _time_interleaved(
        {
            "o3d": lambda: pc.remove_statistical_outlier(nb_neighbors=26, std_ratio=4.0),
            "exact": lambda: statistical_outlier_removal(cloud, None, 25, 4.0),
            "kd": lambda: _ckdtree_sor(P, 25, 4.0),
            "org": lambda: statistical_outlier_removal_organized(cloud, 25, 4.0),
        },
        args.repeat,
    )
    (t_o3d, (_, ind)), (t_ex, keep_x), (t_kd, ref_kd), (t_org, keep_o) = (res[n] for n in ("o3d", "exact", "kd", "org"))
    ref = np.zeros(len(P), bool)
    ref[np.asarray(ind)] = True
    kx = keep_x.reshape(1, -1)[0][valid[0]].numpy()
    ko = keep_o.reshape(1, -1)[0][valid[0]].numpy()
    label = f"SOR m=25 n=4, {H}x{W} frame ({int(valid.sum())} valid pts)"
    rows.append((f"{label}: exact (certified window + tree)", t_ex, "Open3D", t_o3d))
    rows.append((f"{label}: exact (certified window + tree)", t_ex, "SciPy cKDTree (2 workers)", t_kd))
    rows.append((f"{label}: organized (window, approx.)", t_org, "Open3D", t_o3d))
    notes.append(
        f"exact (organized input) vs Open3D remove_statistical_outlier(26, 4.0): agreement "
        f"{100 * (kx == ref).mean():.4f}% ({int((kx != ref).sum())} points differ; kept {int(kx.sum())} vs "
        f"{int(ref.sum())}); vs the cKDTree PCL reference: {int((kx != ref_kd).sum())} differ"
    )
    if not args.skip_unorganized:
        t_un, keep_u = _time(lambda: statistical_outlier_removal(pts, valid, 25, 4.0), 1)
        ku = keep_u[0][valid[0]].numpy()
        rows.append((f"{label}: exact, unorganized input (grid kNN)", t_un, "Open3D", t_o3d))
        notes.append(
            f"exact (unorganized input, grid kNN) vs Open3D: agreement {100 * (ku == ref).mean():.4f}% "
            f"({int((ku != ref).sum())} differ); same kept set as the organized input: {bool((ku == kx).all())}"
        )
    notes.append(
        f"organized (window) vs exact: agreement {100 * (ko == kx).mean():.3f}% ({int((ko != kx).sum())} points "
        f"differ; organized keeps {int(ko.sum())})"
    )


def bench_side(args, rows, notes):
    import open3d as o3d
    from skimage.measure import marching_cubes

    from dkpos.geometry import average_distance_simplify, marching_tetrahedra, sdf_sphere

    n = 40 if args.quick else 64
    sp = 1.0 / n
    g = torch.stack(torch.meshgrid(*[torch.arange(n, dtype=torch.float32) * sp] * 3, indexing="ij"), -1)
    f = sdf_sphere(g, torch.tensor([0.5, 0.5, 0.5]), 0.35)
    t_mt, _ = _time(lambda: marching_tetrahedra(f, 0.0, None, sp), args.repeat)
    fn = f.numpy()
    t_mc, _ = _time(lambda: marching_cubes(fn, 0.0, spacing=(sp, sp, sp)), args.repeat)
    rows.append((f"surface {n}^3 grid: marching tetrahedra (6 tets/cube)", t_mt, "skimage marching_cubes", t_mc))
    gen = torch.Generator().manual_seed(0)
    N = 20000 if args.quick else 100000
    p = torch.rand(1, N, 3, generator=gen) * torch.tensor([0.3, 0.3, 0.01]) + torch.tensor([0.0, 0.0, 1.0])
    t_s, keep = _time(lambda: average_distance_simplify(p, None, 0.01, 0.3), args.repeat)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[0].double().numpy()))
    t_v, _ = _time(lambda: pc.voxel_down_sample(0.01), args.repeat)
    rows.append(
        (f"simplification {N} pts, L=1 cm, xi=0.3 (a different algorithm)", t_s, "Open3D voxel_down_sample", t_v)
    )
    notes.append(f"simplification kept {int(keep.sum())} of {N} (requested {round(0.3 * N)})")


def eval_centroids(args, notes):
    from dkpos.geometry import (
        backproject,
        class_aware_centroid,
        cloud_centroid,
        statistical_outlier_removal,
        target_cloud,
        transform_cloud,
    )
    from dkpos.sim import Instance, Renderer, SceneBatch, sample_scenes
    from dkpos.types import TARGET_CLASSES

    n = args.targets
    errs, surf, rng, labels = [], [], [], []
    r = Renderer()
    for start in range(0, n, 8):
        batch = SceneBatch.from_scenes(sample_scenes(min(8, n - start), seed=100 + start))
        q = batch.trajectory[:, 0].clone()
        q[:, 0] += math.pi  # the arm parked, turned away, so that it hides no target
        fr = r.render(batch, q, torch.Generator().manual_seed(start))
        cloud = backproject(fr.depth().double(), fr.camera)
        pts, valid = target_cloud(cloud, fr.ground_truth["instance"] == Instance.TARGET)
        keep = statistical_outlier_removal(pts, valid)
        T = fr.ground_truth["T_base_cam"].double()
        pb = transform_cloud(pts, T)
        lab = fr.ground_truth["target_class"]
        c, _ = class_aware_centroid(pb, keep, lab, viewpoint=T[:, :3, 3])
        s, _ = cloud_centroid(pb, keep)
        tc = fr.ground_truth["tc_base"].double()
        errs.append((c - tc).norm(dim=-1))
        surf.append((s - tc).norm(dim=-1))
        rng.append((tc - T[:, :3, 3]).norm(dim=-1))
        labels.append(lab)
    e, s, d, lab = (torch.cat(x) for x in (errs, surf, rng, labels))
    notes.append(
        f"class-aware centroid on {n} simulator targets at {float(d.min()):.2f}-{float(d.max()):.2f} m: "
        f"error mean {1000 * float(e.mean()):.2f} mm, p95 {1000 * float(e.quantile(0.95)):.2f} mm, "
        f"max {1000 * float(e.max()):.2f} mm (visible-surface centroid: mean {1000 * float(s.mean()):.1f} mm)"
    )
    for i, name in enumerate(TARGET_CLASSES):
        m = lab == i
        if m.any():
            notes.append(
                f"  {name:8s} n={int(m.sum()):2d}: mean {1000 * float(e[m].mean()):.2f} mm, "
                f"p95 {1000 * float(e[m].quantile(0.95)):.2f} mm"
            )


def eval_mesh(args, notes):
    from dkpos.geometry import mesh_cloud, sdf_cylinder, sdf_sphere
    from dkpos.geometry.camera import KinectV1, depth_to_raw, raw_to_depth

    cam = KinectV1().with_depth_model("burrus")
    v, u = torch.meshgrid(
        torch.arange(480.0, dtype=torch.float64), torch.arange(640.0, dtype=torch.float64), indexing="ij"
    )
    d = torch.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, torch.ones_like(u)], -1)
    g = torch.Generator().manual_seed(0)
    c = torch.tensor([0.05, 0.0, 1.0], dtype=torch.float64)
    axis = torch.tensor([0.0, -0.94, -0.34], dtype=torch.float64)
    axis = axis / axis.norm()
    for name, sdf in (
        ("sphere r=5 cm", lambda x: sdf_sphere(x, c, 0.05)),
        ("cylinder r=4 cm h=15 cm", lambda x: sdf_cylinder(x, c, axis, 0.04, 0.15)),
    ):
        # sphere-trace the true surface along each pixel ray (an independent renderer), then Kinect noise
        t = torch.full(d.shape[:2], 0.5, dtype=torch.float64)
        n = d.norm(dim=-1)
        for _ in range(200):
            t = t + sdf(d * t[..., None]) / n
        hit = sdf(d * t[..., None]).abs() < 1e-6
        z = torch.where(hit, t, torch.full_like(t, math.nan))
        z = z + 1.4e-3 * z.square() * torch.randn(z.shape, generator=g, dtype=torch.float64)
        z = raw_to_depth(depth_to_raw(z, cam), cam).double()
        pts = (d * z[..., None])[torch.isfinite(z)]
        ((V, F),) = mesh_cloud(pts[None], voxel=0.004)
        dist = sdf(V).abs()
        notes.append(
            f"mesh of a simulated {name} at 1 m ({pts.shape[0]} pts, voxel 4 mm): {F.shape[0]} faces, "
            f"mean distance to the true surface {1000 * float(dist.mean()):.2f} mm, "
            f"p95 {1000 * float(dist.quantile(0.95)):.2f} mm"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small frame, few targets")
    ap.add_argument("--repeat", type=int, default=1, help="best of n runs per timing")
    ap.add_argument("--targets", type=int, default=None, help="simulator targets for the centroid figures")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument(
        "--skip-unorganized", action="store_true", help="skip the exact SOR on the flattened frame (grid kNN, slow)"
    )
    ap.add_argument("--sor-only", action="store_true", help="only the outlier-removal rows")
    args = ap.parse_args(argv)
    if args.targets is None:
        args.targets = 8 if args.quick else 30
    if args.threads:
        torch.set_num_threads(args.threads)
    rows, notes = [], []
    bench_sor(args, rows, notes)
    if not args.sor_only:
        bench_side(args, rows, notes)
        eval_centroids(args, notes)
        eval_mesh(args, notes)
    w = max(len(r[0]) for r in rows)
    print(f"torch threads: {torch.get_num_threads()}, best of {args.repeat}")
    print(f"{'work':{w}s}  {'ours s':>9s}  {'peer':26s} {'peer s':>9s}  {'peer/ours':>9s}")
    for name, t_ours, peer, t_peer in rows:
        print(f"{name:{w}s}  {t_ours:9.4f}  {peer:26s} {t_peer:9.4f}  {t_peer / t_ours:9.2f}")
    print()
    for n in notes:
        print(n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
