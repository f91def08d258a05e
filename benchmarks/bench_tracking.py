"""Tracking: dkpos's batched particle filter against a filterpy-based per-sequence loop.

The workload: 1000 sequences x 100 particles x 73 frames (the paper's
video length), the paper's filter (random-walk state, process noise 10,
measurement noise 1, pixels), systematic resampling when ESS < M/2, about
10 % of frames without an observation. Both sides do the same work per
sequence and frame: predict, Gaussian log-likelihood update, normalisation,
ESS test, resampling, the weighted mean and the particles' geometric centre,
and both keep every frame's particle cloud and weights (for Figure 9).

- ours: ``dkpos.tracking.ParticleFilter`` on the whole batch (torch, float32);
- peer: a NumPy loop over sequences and frames with
  ``filterpy.monte_carlo.systematic_resample`` (float64, NumPy's own RNG).

Further rows time the resampling functions alone on ``(B,M)`` weights
against filterpy's looped over the rows (filterpy's residual resampling is
biased, filterpy issue 290; it is timed for reference only), and the differentiable
resampling schemes, which have no peer.

If the peer loop would take long, ``--peer-sequences N`` times it on the
first N sequences and extrapolates linearly to B (the output says so).

Ours is timed three ways: the default, where every frame after the first runs in the
fused C frame (``dkpos.tracking._native``, built by ``setup.py``; one thread) while the
random numbers are drawn ahead in a background thread on the spare core
(``run_filter(prefetch=...)``: the same numbers, in the same order, as drawing them frame
by frame); and the pure-torch path (``native=False``) with torch's default threads and
with one thread plus the drawing thread. ``--threads`` sets torch's intra-op threads.

``--accuracy N`` adds the EEC accuracy table on N simulated Kinect sequences
(``dkpos.studies.tracking_accuracy``: ``sample_scenes(N, seed=0)`` rendered at 320x240, motion
masks of ``dkpos.vision.MotionDetector``, errors in 640x480 pixels against the renderer's
true ``eec_px``): the paper's raw observation (the largest motion blob's
centroid), the distal blob (the one farthest from the arm base's pixel), and the filters
on each. ``--calibrate`` also prints the end-effector blob's scatter on the calibration
scenes (seed 101) from which the constant-velocity filter's measurement noise was set.
Rendering takes about 5 s per sequence on 2 cores.

Run: ``python benchmarks/bench_tracking.py [--quick] [--sequences B] [--peer-sequences N] [--repeat R]
[--threads N] [--accuracy N [--calibrate]]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dkpos.tracking import (  # noqa: E402
    ParticleFilterConfig,
    native_available,
    ot_resample,
    resample_multinomial,
    resample_residual,
    resample_stratified,
    resample_systematic,
    run_filter,
    soft_resample,
)


def workload(b: int, t: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Curved end-effector-like tracks (pixels), 1.5 px observation noise, ~10 % frames missing."""
    g = torch.Generator().manual_seed(seed)
    k = torch.arange(t, dtype=torch.float64)
    start = torch.rand(b, 1, 2, generator=g, dtype=torch.float64) * torch.tensor([400.0, 300.0]) + 100
    vel = (torch.rand(b, 1, 2, generator=g, dtype=torch.float64) - 0.5) * 4
    bend = (torch.rand(b, 1, 1, generator=g, dtype=torch.float64) - 0.5) * 0.08
    truth = start + vel * k[None, :, None] + bend * torch.stack([k**2, -(k**2)], -1)[None] / 2
    obs = truth + 1.5 * torch.randn(b, t, 2, generator=g, dtype=torch.float64)
    valid = torch.rand(b, t, generator=g) > 0.1
    valid[:, 0] = True  # every sequence starts observed (the peer loop below relies on it)
    return truth, obs, valid


def peer_filter(obs: np.ndarray, valid: np.ndarray, cfg: ParticleFilterConfig, seed: int = 0):
    """The same filter, one sequence at a time, with filterpy's systematic resampling."""
    from filterpy.monte_carlo import systematic_resample

    rng = np.random.default_rng(seed)
    b, t, _ = obs.shape
    m = cfg.num_particles
    sq, r = np.sqrt(cfg.process_noise_var), cfg.measurement_noise_var
    parts = np.empty((b, t, m, 2))
    weights = np.empty((b, t, m))
    center = np.empty((b, t, 2))
    mean = np.empty((b, t, 2))
    for j in range(b):
        # sequences in this workload are observed at frame 0 (the batched filter also handles late starts)
        x = obs[j, 0] + np.sqrt(cfg.init_position_var) * rng.standard_normal((m, 2))
        lw = np.full(m, -np.log(m))
        parts[j, 0], weights[j, 0] = x, np.exp(lw)
        center[j, 0] = mean[j, 0] = x.mean(0)
        for k in range(1, t):
            x = x + sq * rng.standard_normal((m, 2))
            if valid[j, k]:
                d = x - obs[j, k]
                lw = lw - 0.5 * (d * d).sum(1) / r
                lw = lw - (lw.max() + np.log(np.exp(lw - lw.max()).sum()))
            w = np.exp(lw)
            mean[j, k] = w @ x
            if 1.0 / (w @ w) < cfg.resample_threshold * m:
                idx = systematic_resample(w)
                x = x[idx]
                lw = np.full(m, -np.log(m))
            parts[j, k], weights[j, k] = x, np.exp(lw)
            center[j, k] = x.mean(0)
    return center, mean, parts, weights


def accuracy(n: int, calibrate: bool = False) -> None:
    """Print the EEC accuracy table of :mod:`dkpos.studies.tracking_accuracy` on ``n`` simulated sequences."""
    from dkpos.studies.tracking_accuracy import accuracy_table, simulate_tracks

    if calibrate:
        cal = simulate_tracks(n, seed=101)
        d = (cal.candidates - cal.truth[:, :, None]).norm(dim=-1)
        d = torch.where(cal.candidate_valid, d, torch.full_like(d, float("inf")))
        dmin, kmin = d.min(dim=-1)
        near = dmin < 40.0  # the end-effector's own blob, when the frame has one
        res = torch.gather(cal.candidates, 2, kmin[..., None, None].expand(-1, -1, 1, 2))[:, :, 0] - cal.truth
        both = near[:, 1:] & near[:, :-1]
        jitter = (res[:, 1:] - res[:, :-1])[both].std(dim=0) / 2**0.5
        largest = ((kmin == 0) & near & cal.valid).sum() / cal.valid.sum()
        print(
            f"calibration scenes (seed 101, {n}): the end-effector blob is among the blobs in "
            f"{near.float().mean():.0%} of frames, the largest in {largest:.0%} of frames with motion; its "
            f"centroid's offset from the centre {[round(x, 1) for x in res[near].mean(0).tolist()]} px, "
            f"frame-to-frame scatter {[round(x, 1) for x in jitter.tolist()]} px (u, v)"
        )
    t0 = time.perf_counter()
    tracks = simulate_tracks(n, seed=0)
    print(f"EEC accuracy on {n} simulated sequences (scene seed 0, {time.perf_counter() - t0:.0f} s to render):")
    rows = accuracy_table(tracks)
    w = max(len(r.tracker) for r in rows)
    print(f"  {'estimate':<{w}}  {'frames':>6}  {'mean px':>7}  {'p95 px':>7}")
    for r in rows:
        print(f"  {r.tracker:<{w}}  {r.frames:6d}  {r.tracker_mean:7.1f}  {r.tracker_p95:7.1f}")


def best_of(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="100 sequences, best of 2")
    p.add_argument("--sequences", type=int, default=None, help="B (default 1000, quick 100)")
    p.add_argument("--frames", type=int, default=73, help="T (default 73, the paper's video)")
    p.add_argument("--particles", type=int, default=100, help="M (default 100, the paper's)")
    p.add_argument("--peer-sequences", type=int, default=None, help="time the peer on N sequences and extrapolate")
    p.add_argument("--repeat", type=int, default=None, help="best of R runs for ours (default 3, quick 2)")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    p.add_argument("--accuracy", type=int, default=0, help="also report EEC accuracy on N simulated sequences")
    p.add_argument("--calibrate", action="store_true", help="with --accuracy: the blob scatter on calibration scenes")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        import filterpy.monte_carlo as fmc
    except ImportError:
        print("bench_tracking: needs filterpy (the dev extra) for the peer timings", file=sys.stderr)
        return 2
    b = args.sequences or (100 if args.quick else 1000)
    t, m = args.frames, args.particles
    repeat = args.repeat or (2 if args.quick else 3)
    nb_peer = min(args.peer_sequences or b, b)
    print(
        f"tracking benchmark: B={b} sequences x M={m} particles x T={t} frames; torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; ours best of {repeat}, peer one run"
        + (f" on {nb_peer} sequences, extrapolated x{b / nb_peer:.1f}" if nb_peer < b else "")
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    if load > (os.cpu_count() or 1) and torch.get_num_threads() > 1:
        print(f"note: load average {load:.1f} > {os.cpu_count()} cores; multi-threaded torch suffers, try --threads 1")
    rows = []
    truth, obs, valid = workload(b, t)
    cfg = ParticleFilterConfig(num_particles=m)
    obs32 = obs.float()
    # ours: the default (the fused C frame where it applies, its random numbers drawn ahead on
    # the spare core), then the pure-torch path with torch's threads and (unless --threads)
    # with one thread plus the drawing thread
    default_threads = torch.get_num_threads()
    cores = os.cpu_count() or 1
    settings = [("native", default_threads)] if native_available() else []
    settings += [("torch", default_threads)]
    if not args.threads and default_threads > 1:
        settings.append(("torch", 1))
    timed = {}
    with torch.no_grad():
        for path, nt in settings:
            torch.set_num_threads(nt)
            native = path == "native"

            def run(native=native):
                return run_filter(obs32, valid, cfg, torch.Generator().manual_seed(0), native=native)

            run_filter(obs32[:2], valid[:2], cfg, native=native)  # warm-up
            timed[(path, nt)] = best_of(run, repeat)
        torch.set_num_threads(default_threads)
    t0 = time.perf_counter()
    p_center, p_mean, _, _ = peer_filter(obs[:nb_peer].numpy(), valid[:nb_peer].numpy(), cfg)
    peer_s = (time.perf_counter() - t0) * b / nb_peer
    for (path, nt), (sec, _) in timed.items():
        if path == "native":
            how = "fused C frame" + (" + RNG thread" if cores > 1 else "")
        else:
            how = f"torch, {nt} thread{'s' if nt > 1 else ''}" + (" + RNG thread" if cores > nt else "")
        rows.append((f"particle filter {b}x{m}x{t}, {how}", "numpy loop + filterpy", sec, peer_s))
    ours_s, res = timed[settings[0]]
    err_ours = (res.center.double() - truth).norm(dim=-1).mean().item()
    err_peer = np.linalg.norm(p_center - truth[:nb_peer].numpy(), axis=-1).mean()
    err_raw = (obs - truth).norm(dim=-1)[valid].mean().item()

    # resampling alone on (B, M) weights
    g = torch.Generator().manual_seed(1)
    w = torch.rand(b, m, generator=g, dtype=torch.float64) ** 4
    w = w / w.sum(-1, keepdim=True)
    wn = w.numpy()
    for name, ours_fn, peer_fn in (
        ("systematic", resample_systematic, fmc.systematic_resample),
        ("stratified", resample_stratified, fmc.stratified_resample),
        ("multinomial", resample_multinomial, fmc.multinomial_resample),
        ("residual", resample_residual, fmc.residual_resample),
    ):
        o, _ = best_of(lambda f=ours_fn: f(w, generator=g), repeat)
        t0 = time.perf_counter()
        for j in range(nb_peer):
            peer_fn(wn[j])
        pr = (time.perf_counter() - t0) * b / nb_peer
        rows.append((f"resample {name} ({b},{m})", f"filterpy x{b} rows", o, pr))

    wk = max(len(r[0]) for r in rows)
    pk = max(len(r[1]) for r in rows)
    print(f"{'work':<{wk}}  {'peer':<{pk}}  {'ours ms':>9}  {'peer ms':>10}  {'speed-up':>8}")
    for work, peer, a, bb in rows:
        print(f"{work:<{wk}}  {peer:<{pk}}  {a * 1e3:9.1f}  {bb * 1e3:10.1f}  {bb / a:7.1f}x")
    print(
        f"same work check, mean EEC error (px): ours {err_ours:.3f}, peer {err_peer:.3f}, "
        f"raw observations {err_raw:.3f}"
    )
    what = "fused C frame" if settings[0][0] == "native" else "torch path (the C extension is not built)"
    print(f"particle filter speed-up {peer_s / ours_s:.1f}x, {what} (target >= 50x)")

    # differentiable resampling, no peer
    print("differentiable resampling (ours only):")
    x = torch.randn(b, m, 2, generator=g) * 10
    lw = torch.randn(b, m, generator=g)
    s_s, _ = best_of(lambda: soft_resample(x, lw, alpha=0.5, generator=g), repeat)
    print(f"  soft_resample ({b},{m},2): {s_s * 1e3:.1f} ms")
    nb_ot = min(b, 100)  # O(B M^2) per Sinkhorn iteration: slow on CPU at the full batch
    o_s, _ = best_of(lambda: ot_resample(x[:nb_ot], lw[:nb_ot], epsilon=0.5, iterations=50), 1)
    print(f"  ot_resample ({nb_ot},{m},2), 50 Sinkhorn iterations: {o_s * 1e3:.1f} ms")
    if args.accuracy:
        accuracy(args.accuracy, args.calibrate)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
