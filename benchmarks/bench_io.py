"""Recording I/O: dkpos.io against OpenCV (and imageio) on the same files.

The target: reading 73 frames of 640x480 (the paper's sequence
length) in under a second on 2 cores. Each row times one piece of work
producing the same result both ways: ``(1,T,3,H,W)`` uint8 RGB and
``(1,T,1,H,W)`` int64 raw depth tensors from the folder.

- native: RGB PNG + 16-bit PNG raw depth (dkpos's format, what ``dkpos render`` writes);
- freenect: libfreenect ``record`` folder (P6 PPM + little-endian P5 PGM, INDEX.txt,
  pairing by time); the peer reads the files listed, pairs them in order and byte-swaps;
- tum: TUM RGB-D folder (16-bit PNG metres x 5000), depth kept metric (float32 m, NaN
  where 0); the peer divides in NumPy;
- stream: ``iter_frames`` one frame at a time (native files);
- write native: PNG encoding of the whole sequence (zlib level 1 both ways).

Frames are a synthetic table-top scene (smooth shading, objects, sensor noise,
depth holes), which compresses like real Kinect data rather than like noise;
``--sim`` renders the paper's scene with ``dkpos.sim`` instead.

Run: ``python benchmarks/bench_io.py [--quick] [--frames N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dkpos.geometry.camera import KinectV1  # noqa: E402
from dkpos.io import iter_frames, read_recording, write_recording  # noqa: E402
from dkpos.types import RGBDSequence  # noqa: E402


def scene(T: int, H: int = 480, W: int = 640, seed: int = 0) -> RGBDSequence:
    """A Kinect-like sequence: shaded table and wall, three objects, an arm moving across, noise, holes."""
    g = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    base = np.stack([90 + 60 * v / H, 80 + 40 * u / W, 70 + 30 * (u + v) / (H + W)], -1)
    depth = np.where(v > H * 0.45, 900 - 200 * (v - H * 0.45) / H, 980).astype(np.float32)
    rgbs, raws = [], []
    for t in range(T):
        img = base.copy()
        d = depth.copy()
        for k, (cu, cv, r, col) in enumerate(
            [(200, 300, 40, (200, 40, 40)), (330, 310, 35, (40, 180, 60)), (460, 290, 45, (50, 60, 200))]
        ):
            m = (u - cu) ** 2 + (v - cv) ** 2 < r**2
            img[m] = col
            d[m] = 760 - 10 * k
        ax = 80 + 6 * t
        arm = (np.abs(u - ax) < 18) & (v < 260)
        img[arm] = (160, 160, 170)
        d[arm] = 700
        img += g.normal(0, 2.0, img.shape)
        d += np.round(g.normal(0, 1.0, d.shape))
        d[g.random(d.shape) < 0.03] = 2047  # no reading
        d[:, :8] = 2047  # the Kinect's blind left band
        rgbs.append(np.clip(img, 0, 255).astype(np.uint8))
        raws.append(np.clip(d, 0, 2047).astype(np.int64))
    rgb = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2)[None].contiguous()
    raw = torch.from_numpy(np.stack(raws))[:, None][None]
    return RGBDSequence(rgb, raw, KinectV1(), 30.0)


def best_of(fn, repeat: int) -> tuple[tuple[float, float], object]:
    """``((best wall time, process CPU time of all threads in that run), output)`` over ``repeat`` runs."""
    best, out = (float("inf"), float("inf")), None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        best = min(best, (wall, cpu))
    return best, out


def listed(folder: Path, name: str) -> list[str]:
    return [ln.split()[1] for ln in (folder / name).read_text().splitlines() if ln and not ln.startswith("#")]


def peer_native(cv2, folder: Path):
    import json

    frames = json.loads((folder / "sequence.json").read_text())["frames"]
    rgb = np.stack([cv2.cvtColor(cv2.imread(str(folder / r), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for r, _ in frames])
    raw = np.stack([cv2.imread(str(folder / d), cv2.IMREAD_UNCHANGED) for _, d in frames])
    return torch.from_numpy(rgb).permute(0, 3, 1, 2)[None].contiguous(), torch.from_numpy(raw.astype(np.int64))[
        None, :, None
    ]


def peer_freenect(cv2, folder: Path):
    names = (folder / "INDEX.txt").read_text().split()
    d_names = sorted((n for n in names if n.startswith("d-")), key=lambda n: float(n.split("-")[1]))
    r_names = sorted((n for n in names if n.startswith("r-")), key=lambda n: float(n.split("-")[1]))
    rgb = np.stack([cv2.cvtColor(cv2.imread(str(folder / n), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) for n in r_names])
    raw = np.stack([cv2.imread(str(folder / n), cv2.IMREAD_UNCHANGED).byteswap() for n in d_names])  # host order
    return torch.from_numpy(rgb).permute(0, 3, 1, 2)[None].contiguous(), torch.from_numpy(raw.astype(np.int64))[
        None, :, None
    ]


def peer_tum(cv2, folder: Path):
    rgb = np.stack(
        [
            cv2.cvtColor(cv2.imread(str(folder / n), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            for n in listed(folder, "rgb.txt")
        ]
    )
    depths = []
    for n in listed(folder, "depth.txt"):
        d = cv2.imread(str(folder / n), cv2.IMREAD_UNCHANGED).astype(np.float32) / np.float32(5000.0)
        depths.append(np.where(d > 0, d, np.nan).astype(np.float32))
    return torch.from_numpy(rgb).permute(0, 3, 1, 2)[None].contiguous(), torch.from_numpy(np.stack(depths))[
        None, :, None
    ]


def peer_imageio_native(folder: Path):
    import json

    import imageio.v3 as iio

    frames = json.loads((folder / "sequence.json").read_text())["frames"]
    rgb = np.stack([iio.imread(folder / r) for r, _ in frames])
    raw = np.stack([iio.imread(folder / d) for _, d in frames])
    return torch.from_numpy(rgb).permute(0, 3, 1, 2)[None].contiguous(), torch.from_numpy(raw.astype(np.int64))[
        None, :, None
    ]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="20 frames, best of 2")
    p.add_argument("--frames", type=int, default=None, help="frames per sequence (default 73, quick 20)")
    p.add_argument("--repeat", type=int, default=None, help="best of R runs (default 3, quick 2)")
    p.add_argument("--sim", action="store_true", help="frames from dkpos.sim (the paper's scene; slow to render)")
    args = p.parse_args(argv)
    T = args.frames or (20 if args.quick else 73)
    R = args.repeat or (2 if args.quick else 3)
    try:
        import cv2
    except ImportError:
        print("bench_io: needs opencv-python-headless (the dev extra) for the peer timings", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)  # imread is single-threaded anyway; keep the comparison about decoding
    if args.sim:
        from dkpos.sim import Renderer, SceneBatch, default_scene

        batch = SceneBatch.from_scenes([default_scene(num_frames=T)])
        seq = Renderer().render_sequence(batch, generator=torch.Generator().manual_seed(0))
        seq = RGBDSequence(seq.rgb, seq.raw_depth, seq.camera, seq.fps)  # frames only, as a real recording
    else:
        seq = scene(T)
    print(
        f"dkpos.io vs OpenCV {cv2.__version__}: {T} frames 640x480, best of {R}, "
        f"{len(os.sched_getaffinity(0))} usable CPU(s), torch {torch.__version__}"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        folders = {fmt: write_recording(seq, tmp / fmt, fmt) for fmt in ("native", "freenect", "tum")}
        # what both sides produce must agree before timing means anything
        ours_n = read_recording(folders["native"])
        ref_n = peer_native(cv2, folders["native"])
        assert torch.equal(ours_n.rgb, ref_n[0]) and torch.equal(ours_n.raw_depth, ref_n[1])
        ours_f = read_recording(folders["freenect"])
        ref_f = peer_freenect(cv2, folders["freenect"])
        assert torch.equal(ours_f.rgb, ref_f[0]) and torch.equal(ours_f.raw_depth, ref_f[1])
        ours_t = read_recording(folders["tum"])
        ref_t = peer_tum(cv2, folders["tum"])
        assert torch.equal(ours_t.rgb, ref_t[0])
        assert torch.allclose(ours_t.depth, ref_t[1], rtol=1e-6, atol=0, equal_nan=True)

        t_ours, _ = best_of(lambda: read_recording(folders["native"]), R)
        t_peer, _ = best_of(lambda: peer_native(cv2, folders["native"]), R)
        rows.append(("read native (PNG + 16-bit PNG)", "cv2.imread loop", t_ours, t_peer))
        try:
            t_io, _ = best_of(lambda: peer_imageio_native(folders["native"]), R)
            rows.append(("read native (PNG + 16-bit PNG)", "imageio.v3 loop", t_ours, t_io))
        except ImportError:
            pass
        t_ours1, _ = best_of(lambda: read_recording(folders["native"], num_workers=1), R)
        rows.append(("read native, 1 thread", "cv2.imread loop", t_ours1, t_peer))
        t_ours, _ = best_of(lambda: read_recording(folders["freenect"]), R)
        t_peer, _ = best_of(lambda: peer_freenect(cv2, folders["freenect"]), R)
        rows.append(("read libfreenect (PPM + PGM)", "cv2.imread loop", t_ours, t_peer))
        t_ours, _ = best_of(lambda: read_recording(folders["tum"]), R)
        t_peer, _ = best_of(lambda: peer_tum(cv2, folders["tum"]), R)
        rows.append(("read TUM (metric)", "cv2.imread + numpy", t_ours, t_peer))

        def stream():
            n = 0
            for f in iter_frames(folders["native"]):
                n += int(f.raw_depth[0, 0, 0])
            return n

        def stream_peer():
            import json

            n = 0
            frames = json.loads((folders["native"] / "sequence.json").read_text())["frames"]
            for r, d in frames:
                rgb = torch.from_numpy(cv2.cvtColor(cv2.imread(str(folders["native"] / r)), cv2.COLOR_BGR2RGB)).permute(
                    2, 0, 1
                )
                raw = torch.from_numpy(cv2.imread(str(folders["native"] / d), cv2.IMREAD_UNCHANGED).astype(np.int64))
                n += int(raw[0, 0]) + 0 * int(rgb[0, 0, 0])
            return n

        t_ours, _ = best_of(stream, R)
        t_peer, _ = best_of(stream_peer, R)
        rows.append(("stream native frame by frame", "cv2.imread loop", t_ours, t_peer))

        def write_ours():
            write_recording(seq, tmp / "w", "native", overwrite=True)

        def write_peer():
            out = tmp / "wp"
            out.mkdir(exist_ok=True)
            rgb = seq.rgb[0].permute(0, 2, 3, 1).numpy()
            raw = seq.raw_depth[0, :, 0].numpy().astype(np.uint16)
            for t in range(T):
                cv2.imwrite(str(out / f"r{t}.png"), rgb[t][..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 1])
                cv2.imwrite(str(out / f"d{t}.png"), raw[t], [cv2.IMWRITE_PNG_COMPRESSION, 1])

        t_ours, _ = best_of(write_ours, R)
        t_peer, _ = best_of(write_peer, R)
        rows.append(("write native", "cv2.imwrite loop", t_ours, t_peer))

    w = max(len(r[0]) for r in rows)
    pw = max(len(r[1]) for r in rows)
    print(
        f"{'work':<{w}}  {'peer':<{pw}}  {'ours ms':>9}  {'peer ms':>9}  {'ours/peer':>9}"
        f"  {'ours cpu':>9}  {'peer cpu':>9}"
    )
    for work, peer, (a, ac), (b, bc) in rows:
        print(
            f"{work:<{w}}  {peer:<{pw}}  {a * 1e3:9.1f}  {b * 1e3:9.1f}  {a / b:9.2f}  {ac * 1e3:9.1f}  {bc * 1e3:9.1f}"
        )
    print("(ms: best wall time; cpu: process CPU time of that run, all threads; ours uses a thread pool)")
    target = rows[0][2][0] * 73 / T
    print(f"native read scaled to 73 frames: {target:.2f} s (target < 1 s on 2 cores)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
