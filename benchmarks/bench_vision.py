"""Vision front end: dkpos.vision vs kornia vs OpenCV on the same frames, one run.

Work: 73 RGB frames of 640x480 (the paper's sequence length and size), a
textured end-effector moving over a static scene with a target object.
Each row times one operation on the whole batch: ours (batched torch, the
hard uint8/bool path), kornia's equivalent (float tensors; "-" where kornia
has none), and OpenCV (a loop over frames, as a user would write it). The
last rows are the chains: the hard motion front end (gray -> median ->
three-frame difference -> opening + closing) and the target path (gray ->
median -> opening -> Canny fusion -> Otsu -> largest component -> 7 shape
features).

The frames arrive as uint8 (the Kinect's format). kornia's gray row is the
faster of its two ways from uint8 frames to grey: its own uint8 path (int32
fixed point, exact as OpenCV) and float (``/ 255``, then the weighted sum; the
conversion is timed, it is part of the work). The other kornia rows get their
float inputs ready-made (untimed); its medians use replicated borders, as
ours and OpenCV's. Before timing, the rows with comparable outputs (gray,
medians, three-frame difference) are checked equal to OpenCV's.

Columns: times in ms (best of ``--repeat`` for ours and OpenCV, best of
``--kornia-repeat`` for kornia, which is slow), ``k/ours`` = how many times
faster than kornia, ``ours/cv`` = how many times slower than OpenCV. On a
busy machine use ``--threads 1 --cpu-time``: process CPU time instead of wall
time, so time spent descheduled is not counted (every column alike).

    python benchmarks/bench_vision.py            # 73 x 640x480
    python benchmarks/bench_vision.py --quick    # 8 x 240x320, for a smoke run
    python benchmarks/bench_vision.py --threads 1 --cpu-time
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
import torch

from dkpos import vision as V


def make_frames(t: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """``(T,H,W,3)`` uint8: smooth background + noise, a static bright box (target), a moving textured block."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w]
    base = (60 + 40 * np.sin(xx / 37.0) * np.cos(yy / 23.0)).astype(np.float32)
    frames = np.repeat(base[None, :, :, None], t, 0).repeat(3, -1)
    frames += rng.normal(0, 1.0, frames.shape).astype(np.float32)
    th, tw = h // 4, w // 6
    frames[:, h // 2 : h // 2 + th, w // 2 : w // 2 + tw] = (210, 200, 190)
    bh, bw = h // 6, w // 8
    tex = rng.integers(0, 256, (bh, bw, 3))
    for i in range(t):
        y0 = h // 8 + (i * h) // (3 * t)
        x0 = w // 10 + (i * w) // (2 * t)
        frames[i, y0 : y0 + bh, x0 : x0 + bw] = tex
    return frames.clip(0, 255).astype(np.uint8)


def best_of(fn, repeat: int, clock=time.perf_counter) -> float:
    """Best time of ``repeat`` calls of ``fn``, in ms, by ``clock`` (wall or process CPU time)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="8 frames of 240x320")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--kornia-repeat", type=int, default=1)
    ap.add_argument("--cpu-time", action="store_true", help="time by process CPU time (all threads) instead of wall")
    ap.add_argument("--only", default=None, help="comma-separated row names (prefixes) to run, e.g. 'gray,median'")
    ap.add_argument("--no-kornia", action="store_true", help="skip the (slow) kornia column")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (OpenCV gets the same)")
    ap.add_argument(
        "--mallopt",
        action="store_true",
        help="keep freed large buffers in glibc's heap (M_MMAP_THRESHOLD 1 GiB): new tensors then reuse memory "
        "instead of page-faulting fresh pages; applies to every column alike",
    )
    args = ap.parse_args()
    if args.mallopt:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 2**30)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, 2**31 - 1)  # M_TRIM_THRESHOLD
    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    t, h, w = (8, 240, 320) if args.quick else (73, 480, 640)
    if args.frames:
        t = args.frames
    rep = args.repeat
    clock = time.process_time if args.cpu_time else time.perf_counter
    use_kornia = not args.no_kornia
    if use_kornia:
        import kornia

    frames = make_frames(t, h, w)
    rgb_u8 = torch.from_numpy(frames).permute(0, 3, 1, 2).contiguous()  # (T,3,H,W)
    rgb_f = rgb_u8.float() / 255.0
    gray_u8 = V.to_gray(rgb_u8)
    gray_f = gray_u8.float() / 255.0
    med_u8 = V.median_blur(gray_u8, 3)
    mask_b = V.motion_masks(med_u8[None])[0]  # (T-2,1,H,W) bool
    mask_f = mask_b.float()
    cv_rgb = [np.ascontiguousarray(f) for f in frames]
    cv_gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in cv_rgb]
    cv_med = [cv2.medianBlur(g, 3) for g in cv_gray]
    cv_mask = [m[0].numpy().astype(np.uint8) for m in mask_b]
    el = np.ones((3, 3), np.uint8)
    seg = V.TargetSegmenter()
    target_u8 = seg(gray_u8)
    cv_target = [m[0].numpy().astype(np.uint8) for m in target_u8]
    k3 = torch.ones(3, 3)

    def cv_motion(gray):
        out = []
        for i in range(1, len(gray) - 1):
            d1 = cv2.threshold(cv2.absdiff(gray[i], gray[i - 1]), 3, 1, cv2.THRESH_BINARY)[1]
            d2 = cv2.threshold(cv2.absdiff(gray[i + 1], gray[i]), 3, 1, cv2.THRESH_BINARY)[1]
            out.append(cv2.bitwise_and(d1, d2))
        return out

    def torch_float_motion(g):
        d = (g[1:] - g[:-1]).abs() > 0.0118
        return d[:-1] & d[1:]

    def cv_front():
        g = [cv2.medianBlur(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), 3) for f in cv_rgb]
        return [cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, el), cv2.MORPH_CLOSE, el) for m in cv_motion(g)]

    det = V.MotionDetector()

    def kornia_front():
        g = kornia.filters.median_blur(kornia.color.rgb_to_grayscale(rgb_f), 3)
        m = torch_float_motion(g).float()
        m = kornia.morphology.opening(m, k3)
        return kornia.morphology.closing(m, k3)

    def cv_features(masks):
        out = []
        for m in masks:
            cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            if not cs:
                out.append(None)
                continue
            c = max(cs, key=cv2.contourArea)
            hull = cv2.convexHull(c)[:, 0].astype(np.float64)
            d = np.sqrt(((hull[:, None] - hull[None]) ** 2).sum(-1))
            i, j = np.unravel_index(np.argmax(d), d.shape)
            rect = cv2.minAreaRect(c)
            out.append((len(c), cv2.arcLength(c, True), int(m.sum()), d[i, j], rect))
        return out

    def cv_target_path():
        out = []
        for f in cv_rgb:
            g = cv2.morphologyEx(cv2.medianBlur(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), 3), cv2.MORPH_OPEN, el)
            e = cv2.Canny(g, 50, 150)
            fu = cv2.addWeighted(g, 0.5, e, 0.5, 0)
            _, m = cv2.threshold(fu, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
            n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
            big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])) if n > 1 else 0
            out.append((lab == big).astype(np.uint8))
        return cv_features(out)

    def kornia_target_path():
        g = kornia.filters.median_blur(kornia.color.rgb_to_grayscale(rgb_f), 3)
        g = kornia.morphology.opening(g, k3)
        _, e = kornia.filters.canny(g, 50 / 255, 150 / 255)
        fu = 0.5 * g + 0.5 * e
        m = (fu > fu.mean((-2, -1), keepdim=True)).float()
        return kornia.contrib.connected_components(m, num_iterations=100)

    # exactness of the compared outputs before timing
    same = {
        "gray": np.array_equal(gray_u8[:, 0].numpy(), np.stack(cv_gray)),
        "median 3x3": np.array_equal(med_u8[:, 0].numpy(), np.stack(cv_med)),
        "median 5x5": np.array_equal(V.median_blur(gray_u8, 5)[:, 0].numpy(),
                                     np.stack([cv2.medianBlur(g, 5) for g in cv_gray])),
        "three-frame diff": np.array_equal(mask_b[:, 0].numpy(), np.stack(cv_motion(cv_med)).astype(bool)),
    }  # fmt: skip
    if use_kornia:
        same["gray"] &= torch.equal(kornia.color.rgb_to_grayscale(rgb_u8), gray_u8)

    def kornia_gray():
        return kornia.color.rgb_to_grayscale(rgb_u8.float() / 255.0)

    def kornia_gray_u8():
        return kornia.color.rgb_to_grayscale(rgb_u8)

    rows = [
        ("gray", lambda: V.to_gray(rgb_u8), (kornia_gray, kornia_gray_u8),
         lambda: [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in cv_rgb]),
        ("median 3x3", lambda: V.median_blur(gray_u8, 3), lambda: kornia.filters.median_blur(gray_f, 3, "replicate"),
         lambda: [cv2.medianBlur(g, 3) for g in cv_gray]),
        ("median 5x5", lambda: V.median_blur(gray_u8, 5), lambda: kornia.filters.median_blur(gray_f, 5, "replicate"),
         lambda: [cv2.medianBlur(g, 5) for g in cv_gray]),
        ("three-frame diff", lambda: V.motion_masks(med_u8[None]), lambda: torch_float_motion(gray_f),
         lambda: cv_motion(cv_med)),
        ("erode 3x3", lambda: V.erode(mask_b, 3), lambda: kornia.morphology.erosion(mask_f, k3),
         lambda: [cv2.erode(m, el) for m in cv_mask]),
        ("dilate 3x3", lambda: V.dilate(mask_b, 3), lambda: kornia.morphology.dilation(mask_f, k3),
         lambda: [cv2.dilate(m, el) for m in cv_mask]),
        ("open+close 3x3", lambda: V.closing(V.opening(mask_b, 3), 3),
         lambda: kornia.morphology.closing(kornia.morphology.opening(mask_f, k3), k3),
         lambda: [cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, el), cv2.MORPH_CLOSE, el) for m in cv_mask]),
        ("grey opening 3x3", lambda: V.opening(med_u8, 3), lambda: kornia.morphology.opening(gray_f, k3),
         lambda: [cv2.morphologyEx(g, cv2.MORPH_OPEN, el) for g in cv_med]),
        ("canny 50/150", lambda: V.canny(med_u8, 50, 150), lambda: kornia.filters.canny(gray_f, 50 / 255, 150 / 255),
         lambda: [cv2.Canny(g, 50, 150) for g in cv_med]),
        ("otsu threshold", lambda: V.threshold(med_u8, "otsu"), None,
         lambda: [cv2.threshold(g, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU) for g in cv_med]),
        ("connected comp.", lambda: V.connected_components(target_u8 | mask_b[:1].expand_as(target_u8)),
         lambda: kornia.contrib.connected_components((target_u8 | mask_b[:1]).float(), num_iterations=100),
         lambda: [cv2.connectedComponents(m | cv_mask[0], connectivity=8) for m in cv_target]),
        ("shape features", lambda: V.shape_features(target_u8), None, lambda: cv_features(cv_target)),
        ("FRONT END (hard)", lambda: det(rgb_u8[None]), kornia_front, cv_front),
        ("TARGET PATH", lambda: V.shape_features(seg(rgb_u8)), kornia_target_path, cv_target_path),
    ]  # fmt: skip

    print(f"dkpos.vision benchmark: {t} frames of {h}x{w}, torch threads {torch.get_num_threads()}, "
          f"OpenCV threads {cv2.getNumThreads()}, ours/OpenCV best of {rep}, kornia best of {args.kornia_repeat}, "
          f"{'process CPU' if args.cpu_time else 'wall'} time, mallopt {'on' if args.mallopt else 'off'}")  # fmt: skip
    print(f"{'operation':<18} {'ours ms':>9} {'kornia ms':>10} {'opencv ms':>10} {'k/ours':>8} {'ours/cv':>8} "
          f"{'= cv2':>6}")  # fmt: skip
    if args.only:
        keep = [k.strip().lower() for k in args.only.split(",") if k.strip()]
        rows = [r for r in rows if any(r[0].lower().startswith(k) for k in keep)]
    front_ms = None
    for name, ours, peer, cvf in rows:
        o = best_of(ours, rep, clock)
        k = None
        if use_kornia and peer is not None:
            k = min(best_of(p, args.kornia_repeat, clock) for p in (peer if isinstance(peer, tuple) else (peer,)))
        c = best_of(cvf, rep, clock)
        ks = f"{k:10.1f}" if k is not None else f"{'-':>10}"
        kr = f"{k / o:7.1f}x" if k is not None else f"{'-':>8}"
        eq = ("yes" if same[name] else "NO") if name in same else "-"
        print(f"{name:<18} {o:9.1f} {ks} {c:10.1f} {kr} {o / c:7.1f}x {eq:>6}", flush=True)
        if name.startswith("FRONT"):
            front_ms = o
    if front_ms is not None:
        fps = t / (front_ms / 1000.0)
        print(f"hard front end: {fps:.0f} frames/s per stream (target >= 300 on 2 cores; Kinect v1 streams 30)")


if __name__ == "__main__":
    main()
