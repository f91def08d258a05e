"""Tracking: dkpos's batched particle filter against a filterpy-based per-sequence loop.

The issue's workload: 1000 sequences x 100 particles x 73 frames (the paper's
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
biased, issue 290; it is timed for reference only), and the differentiable
resampling schemes, which have no peer.

If the peer loop would take long, ``--peer-sequences N`` times it on the
first N sequences and extrapolates linearly to B (the output says so).

``--sim N`` adds an accuracy table on simulated Kinect sequences (``dkpos.sim``:
the paper's default scene and N-1 sampled ones, 73 frames of 640x480): the
motion masks of ``dkpos.vision.MotionDetector``, the largest blob's centroid
as the observation, and the EEC error (pixels, against the renderer's true
``eec_px``) of the raw observations and of the filter's particle centre, over
the frames where both exist. Rendering takes about a minute per sequence on 2 cores.

Run: ``python benchmarks/bench_tracking.py [--quick] [--sequences B] [--peer-sequences N] [--repeat R] [--sim N]``.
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
    ParticleFilter,
    ParticleFilterConfig,
    ot_resample,
    resample_multinomial,
    resample_residual,
    resample_stratified,
    resample_systematic,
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


def sim_observations(n: int, seed: int = 0) -> tuple[dict[str, tuple[torch.Tensor, torch.Tensor]], torch.Tensor]:
    """Render the default scene and ``n - 1`` sampled ones; per observation kind ``(uv (N,T-2,2), valid)`` and truth.

    Kinds: the paper's (the largest motion blob's centroid) and, when ``dkpos.pipeline`` is
    available, the pipeline's (the gripper-coloured blob the motion touches, its fitted sphere
    centre projected). Frames 1..T-2 (those with a three-frame difference).
    """
    from dkpos.geometry.camera import raw_to_depth
    from dkpos.sim import Renderer, SceneBatch, default_scene, sample_scenes
    from dkpos.tracking import observations_from_masks
    from dkpos.vision import MotionDetector

    try:
        from dkpos.pipeline.perception import EndEffectorConfig, observe_end_effector
    except ImportError:  # pragma: no cover - the pipeline is optional here
        observe_end_effector = None
    renderer = Renderer()
    scenes = [default_scene()]
    for s in range(seed, seed + 10) if n > 1 else ():  # a seed whose scenes all have a clear trajectory
        try:
            scenes += sample_scenes(n - 1, s)
            break
        except RuntimeError:
            continue
    kinds: dict[str, tuple[list, list]] = {"motion blob (paper)": ([], [])}
    if observe_end_effector is not None:
        kinds["gripper blob (pipeline)"] = ([], [])
    truth = []
    for scene in scenes:  # one at a time: a 73-frame 640x480 sequence is ~0.2 GB with its ground truth
        seq = renderer.render_sequence(SceneBatch.from_scenes([scene]), generator=torch.Generator().manual_seed(seed))
        masks = MotionDetector()(seq.rgb)  # (1,T-2,1,H,W): frames 1..T-2
        uv, valid = observations_from_masks(masks)
        kinds["motion blob (paper)"][0].append(uv.double())
        kinds["motion blob (paper)"][1].append(valid)
        if observe_end_effector is not None:
            _, t2, _, h, w = masks.shape
            depth = raw_to_depth(seq.raw_depth[:, 1:-1].reshape(t2, 1, h, w), seq.camera)
            frames = seq.rgb[:, 1:-1].reshape(t2, 3, h, w)
            o = observe_end_effector(masks.reshape(t2, 1, h, w), frames, depth, seq.camera, EndEffectorConfig())
            kinds["gripper blob (pipeline)"][0].append(o.uv.double().reshape(1, t2, 2))
            kinds["gripper blob (pipeline)"][1].append(o.valid.reshape(1, t2))
        truth.append(seq.ground_truth["eec_px"][:, 1:-1].double())
    return {k: (torch.cat(a), torch.cat(b)) for k, (a, b) in kinds.items()}, torch.cat(truth)


def sim_accuracy(n: int, seed: int = 0, jitter_px: float = 3.0, observations=None) -> list[tuple]:
    """EEC error (mean, 95th percentile, px) of raw observations and of filters on simulated sequences.

    Besides the rendered observations, the pipeline's is also scored with added Gaussian
    noise of ``jitter_px`` per axis (a stand-in for a real sensor's per-frame jitter, which
    the simulator's clean geometry lacks), filtered with the matching measurement variance.
    """
    kinds, truth = observations if observations is not None else sim_observations(n, seed)
    kinds = dict(kinds)
    base = "gripper blob (pipeline)"
    if base in kinds and jitter_px > 0:
        uv, ok = kinds[base]
        g = torch.Generator().manual_seed(seed + 1)
        kinds[f"{base} + {jitter_px:g} px noise"] = (
            uv + jitter_px * torch.randn(uv.shape, generator=g, dtype=uv.dtype),
            ok,
        )
    rows = []
    for kind, (obs, ok) in kinds.items():
        r = jitter_px**2 if "noise" in kind else 1.0
        filters = {
            "paper (q=10, r=1)": ParticleFilterConfig(),
            "paper + gate 4 sd": ParticleFilterConfig(gate=4.0),
            "pos-vel (q=1, qv=0.1) + gate 4 sd": ParticleFilterConfig(
                motion_model="position_velocity", process_noise_var=1.0, velocity_noise_var=0.1, gate=4.0
            ),
        }
        if r != 1.0:
            filters = {
                f"q=10, r={r:g}": ParticleFilterConfig(measurement_noise_var=r),
                f"pos-vel (q=1, qv=0.1, r={r:g}) + gate 4 sd": ParticleFilterConfig(
                    motion_model="position_velocity",
                    process_noise_var=1.0,
                    velocity_noise_var=0.1,
                    measurement_noise_var=r,
                    init_position_var=r,
                    gate=4.0,
                ),
            }
        raw_err = (obs - truth).norm(dim=-1)
        print(f"{kind}: {obs.shape[0]} sequences x {obs.shape[1]} frames, observed in {ok.float().mean().item():.0%}")
        for name, cfg in filters.items():
            res = ParticleFilter(cfg)(obs, ok, generator=torch.Generator().manual_seed(seed))
            both = ok & res.tracked
            err = (res.center - truth).norm(dim=-1)[both]
            raw = raw_err[both]
            rows.append(
                (kind, name, raw.mean().item(), raw.quantile(0.95).item(), err.mean().item(), err.quantile(0.95).item())
            )
    return rows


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
    p.add_argument("--sim", type=int, default=0, help="also report EEC accuracy on N simulated sequences")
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
    pf = ParticleFilter(cfg)
    obs32 = obs.float()
    with torch.no_grad():
        pf(obs32[:2], valid[:2])  # warm-up
        ours_s, res = best_of(lambda: pf(obs32, valid, generator=torch.Generator().manual_seed(0)), repeat)
    t0 = time.perf_counter()
    p_center, p_mean, _, _ = peer_filter(obs[:nb_peer].numpy(), valid[:nb_peer].numpy(), cfg)
    peer_s = (time.perf_counter() - t0) * b / nb_peer
    rows.append((f"particle filter {b}x{m}x{t}", "numpy loop + filterpy", ours_s, peer_s))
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
    print(f"particle filter speed-up {peer_s / ours_s:.1f}x (target >= 50x)")

    # differentiable resampling, no peer
    print("differentiable resampling (ours only):")
    x = torch.randn(b, m, 2, generator=g) * 10
    lw = torch.randn(b, m, generator=g)
    s_s, _ = best_of(lambda: soft_resample(x, lw, alpha=0.5, generator=g), repeat)
    print(f"  soft_resample ({b},{m},2): {s_s * 1e3:.1f} ms")
    nb_ot = min(b, 100)  # O(B M^2) per Sinkhorn iteration: slow on CPU at the full batch
    o_s, _ = best_of(lambda: ot_resample(x[:nb_ot], lw[:nb_ot], epsilon=0.5, iterations=50), 1)
    print(f"  ot_resample ({nb_ot},{m},2), 50 Sinkhorn iterations: {o_s * 1e3:.1f} ms")
    if args.sim:
        rows = sim_accuracy(args.sim)
        ok_ = max(len(r[0]) for r in rows)
        nk = max(len(r[1]) for r in rows)
        head = f"{'observation':<{ok_}}  {'filter':<{nk}}"
        print(f"{head}  {'raw mean':>8}  {'raw p95':>8}  {'ours mean':>9}  {'ours p95':>8}")
        for kind, name, rm, rp, om, op in rows:
            print(f"{kind:<{ok_}}  {name:<{nk}}  {rm:8.2f}  {rp:8.2f}  {om:9.2f}  {op:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
