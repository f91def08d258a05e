"""Simulator: dkpos.sim's batched torch ray caster against Open3D's (Embree) ray caster.

The target: rendering the paper's 73 frames of 640x480 for one scene take well under
the 2.4 s those frames last at 30 fps, on 2 CPU cores. Rows:

- ``sequence 73 x 640x480``: ``Renderer.render_sequence`` of the paper's scene (RGB shading,
  textures, instance masks, the full Kinect sensor model, ground truth). The peer casts the
  same camera rays into the same scene with Open3D's ``RaycastingScene`` (triangle meshes of
  the same primitives; the arm's meshes re-posed every frame, as the scene changes), depth
  only: no shading, no sensor model, no masks. So the peer does strictly less work.
- ``closed-loop step``: ``Renderer.render(batch, q)`` one frame at a time, as the pipeline's
  closed loop calls it (static layer cached); the peer: one Open3D frame.
- ``8 scenes x 1 frame``: one batched call for eight different scenes (static layers cached).
- ``static layer``: the once-per-scene cost of the static layer (no peer).
- ``ShapeSampleDataset``: the paper's 1000-sample protocol, rendered (no peer).

Frames per second are printed for the sequence rows; the ratio is peer time / our time
(> 1: we are faster). Run: ``python benchmarks/bench_sim.py [--quick] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dkpos.sim import Renderer, SceneBatch, ShapeSampleDataset, default_scene, sample_scenes  # noqa: E402
from dkpos.sim.renderer import arm_segments  # noqa: E402
from dkpos.sim.shapes_open3d import scene_meshes  # noqa: E402


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def open3d_caster(scene, renderer):
    """A function rendering depth frames of ``scene`` for joint vectors with Open3D."""
    import open3d as o3d

    cam = renderer.camera
    static = scene_meshes(scene, renderer.style)
    T = scene.T_base_cam.numpy()
    v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
    d_cam = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1).reshape(-1, 3)
    d_base = d_cam @ T[:3, :3].T
    norm = np.linalg.norm(d_base, axis=1, keepdims=True)
    rays = o3d.core.Tensor(
        np.concatenate([np.broadcast_to(T[:3, 3], d_base.shape), d_base / norm], 1).astype(np.float32)
    )
    z_per_t = (d_cam[:, 2:] / norm[:, :1]).reshape(-1)  # depth = t * (unit dir)_z in the camera frame

    def capsule_mesh(a, b, r):
        parts = [o3d.geometry.TriangleMesh.create_sphere(r, 12).translate(a)]
        axis = b - a
        length = float(np.linalg.norm(axis))
        if length > 1e-9:
            cyl = o3d.geometry.TriangleMesh.create_cylinder(r, length, 16)
            z = axis / length
            x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
            x /= np.linalg.norm(x)
            R = np.stack([x, np.cross(z, x), z], 1)
            cyl.rotate(R, center=(0, 0, 0)).translate((a + b) / 2)
            parts += [cyl, o3d.geometry.TriangleMesh.create_sphere(r, 12).translate(b)]
        m = parts[0]
        for p in parts[1:]:
            m += p
        return m

    def frame(q):
        rc = o3d.t.geometry.RaycastingScene()
        for m in static:
            rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        a, b, r = arm_segments(renderer.arm, q[None].double(), renderer.style)
        for i in range(a.shape[1]):
            rc.add_triangles(
                o3d.t.geometry.TriangleMesh.from_legacy(capsule_mesh(a[0, i].numpy(), b[0, i].numpy(), float(r[i])))
            )
        t = rc.cast_rays(rays)["t_hit"].numpy()
        return (t * z_per_t).reshape(cam.height, cam.width)

    return frame


def row(name: str, ours: float, peer: float | None, extra: str = "") -> None:
    p = f"{peer * 1000:10.1f}" if peer is not None else f"{'n/a':>10}"
    ratio = f"{peer / ours:7.2f}" if peer is not None else f"{'n/a':>7}"
    print(f"{name:<28} {ours * 1000:10.1f} {p} {ratio}  {extra}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="16 frames, fewer repeats, no dataset row")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads (the target machine: 2 cores)")
    ap.add_argument("--repeat", type=int, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    repeat = args.repeat or (2 if args.quick else 3)
    frames = 16 if args.quick else 73

    scene = default_scene(num_frames=73)
    renderer = Renderer()
    batch = SceneBatch.from_scenes([scene])
    q = scene.trajectory[:frames][None]
    g = torch.Generator().manual_seed(0)
    renderer.static_layers(batch)
    renderer.render_sequence(batch, q[:, :2], generator=g)  # warm-up (noise bank, caches)

    try:
        o3d_frame = open3d_caster(scene, renderer)
        o3d_frame(scene.trajectory[0])
    except ImportError:
        o3d_frame = None

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; times in ms (best of {repeat})")
    print(f"{'work':<28} {'dkpos':>10} {'open3d':>10} {'ratio':>7}")
    t_seq = best_of(lambda: renderer.render_sequence(batch, q, generator=g), repeat)
    peer = best_of(lambda: [o3d_frame(qq) for qq in q[0]], max(1, repeat - 1)) if o3d_frame else None
    row(f"sequence {frames} x 640x480", t_seq, peer, f"{frames / t_seq:.1f} frames/s (target: {frames / 30:.2f} s)")
    t_step = best_of(lambda: [renderer.render(batch, qq[None], generator=g) for qq in q[0, :8]], repeat) / 8
    peer = best_of(lambda: o3d_frame(q[0, 4]), repeat) if o3d_frame else None
    row("closed-loop step", t_step, peer, f"{1 / t_step:.1f} frames/s")

    scenes = sample_scenes(8, seed=0, num_frames=2)
    b8 = SceneBatch.from_scenes(scenes)
    t_static = best_of(lambda: renderer._render_static(b8, b8.T_base_cam), 1) / 8
    renderer.static_layers(b8)
    t8 = best_of(lambda: renderer.render(b8, b8.trajectory[:, 0], generator=g), repeat)
    row("8 scenes x 1 frame", t8, None, f"{8 / t8:.1f} frames/s")
    row("static layer (per scene)", t_static, None, "once per SceneBatch, then cached")
    if not args.quick:
        from dkpos.sim import datasets

        def shapes():
            datasets._SHAPE_CACHE.clear()
            ShapeSampleDataset(seed=0)

        row("ShapeSampleDataset (1000)", best_of(shapes, 1), None, "the paper's 600/200/200 x 20-view protocol")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
