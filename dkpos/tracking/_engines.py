"""The particle filter's fast frames: in place in torch, or one fused C pass (``_native.c``).

Both run the frame of :func:`~dkpos.tracking.particle_filter._step_general` without autograd and
with hard resampling, with the same random draws in the same order and the same arithmetic up to
round-off: the process noise scaled in place, the weights normalised once for the mean, the ESS and
the resampling, every row resampled and the few that should not be copied back by index. The
default systematic resampling is a histogram of closed-form counts rather than a binary search.
:func:`run_in_place` writes each frame's cloud and weights straight into a whole-sequence output
and, on a spare core, draws the next frames' random numbers in a background thread
(``benchmarks/bench_tracking.py`` measures it).
"""

from __future__ import annotations

import math
import os
import queue
import threading
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from dkpos.tracking._pf_core import (
    _WEIGHT_CUT,
    ParticleFilterConfig,
    ParticleFilterState,
    _cloud,
    _draw_cloud,
    _frame_draws,
    _gate,
)
from dkpos.tracking.resampling import _draw_indices


@dataclass
class _Hints:
    """What :func:`_step_fast` needs beyond the state, computed once per sequence by :func:`run_in_place`.

    ``all_tracked`` / ``all_valid``: ``True``/``False`` when known for the frame, ``None`` to test it.
    """

    sqrt_q: float
    sqrt_qv: float
    half_inv_r: float
    log_2pi_r: float
    all_tracked: bool | None = None
    all_valid: bool | None = None

    @staticmethod
    def of(q: Tensor, r: Tensor, qv: Tensor) -> _Hints:
        rf = float(r)
        return _Hints(math.sqrt(float(q)), math.sqrt(float(qv)), 0.5 / rf, math.log(2 * math.pi * rf))


try:  # the fused CPU frame (setup.py builds it; optional: without it every frame runs in torch)
    from dkpos.tracking import _native
except ImportError:  # pragma: no cover - depends on the install
    _native = None


def native_available() -> bool:
    """Whether the fused CPU frame (``dkpos.tracking._native``, a C extension) was built."""
    return _native is not None


def _native_applies(cfg: ParticleFilterConfig, y: Tensor, grad: bool) -> bool:
    """Whether :func:`_step_native` can run this filter's frames (once every sequence is tracked)."""
    return (
        _native is not None
        and not grad
        and y.device.type == "cpu"
        and y.dtype in (torch.float32, torch.float64)
        and cfg.gate is None
        and cfg.resampling in ("systematic", "stratified")
        and cfg.num_particles <= _NATIVE_MAX_M
    )


def step_in_place(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    q: Tensor,
    r: Tensor,
    qv: Tensor,
    out_particles: Tensor | None = None,
    out_weights: Tensor | None = None,
    hints: _Hints | None = None,
    draws: tuple[Tensor, Tensor | None] | None = None,
    native: bool | None = None,
    lw_out: Tensor | None = None,
) -> ParticleFilterState:
    """One frame without autograd and with hard resampling: :func:`_step_native` or :func:`_step_fast`.

    The fused C frame where it applies (:func:`_native_applies`, every sequence tracked;
    ``native=False`` turns it off), the in-place torch frame otherwise. ``y (B,2)``, ``v (B,)``
    checked and and-ed with finiteness; ``draws``: the frame's random numbers when drawn ahead
    (:func:`_frame_draws`); ``out_particles (B,D,M)`` / ``out_weights (B,M)``, when given,
    receive the new particles and their normalised weights; ``lw_out (B,M)``, the C frame's
    log-weights.
    """
    if (native is None or native) and _native_applies(cfg, state.particles, False):
        h = hints if hints is not None else _Hints.of(q, r, qv)
        all_tracked = h.all_tracked if h.all_tracked is not None else bool(state.tracked.all())
        if all_tracked:
            b, m, d = state.particles.shape
            like = state.particles
            if out_particles is None:
                out_particles = torch.empty((b, d, m), dtype=like.dtype)
            if out_weights is None:
                out_weights = torch.empty((b, m), dtype=like.dtype)
            if lw_out is None:
                lw_out = torch.empty((b, m), dtype=like.dtype)
            return _step_native(state, y, v, cfg, h, out_particles, out_weights, lw_out, draws)
    return _step_fast(state, y, v, cfg, q, r, qv, out_particles, out_weights, hints, draws)


def _step_fast(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    q: Tensor,
    r: Tensor,
    qv: Tensor,
    out_particles: Tensor | None,
    out_weights: Tensor | None,
    hints: _Hints | None = None,
    draws: tuple[Tensor, Tensor | None] | None = None,
) -> ParticleFilterState:
    """:func:`~dkpos.tracking.particle_filter._step_general` without autograd and with hard resampling, in place.

    The same draws in the same order and the same arithmetic up to round-off: the
    process noise is scaled in place; the weights are normalised once and reused for
    the mean, the ESS and the resampling; every row is resampled and the few that
    should not be are copied back by index. ``hints`` (from :func:`run_in_place`) carry
    what is known for the whole sequence (the scalars, whether every row is tracked and
    observed) so that the common frame runs a short, fixed list of tensor operations
    with one host sync (whether any row resamples).
    """
    xs_prev = state.particles.transpose(1, 2)
    b, d, m = xs_prev.shape
    gen = state.generator
    tracked = state.tracked
    lw_prev = state.log_weights
    h = hints if hints is not None else _Hints.of(q, r, qv)
    all_tracked = h.all_tracked if h.all_tracked is not None else bool(tracked.all())
    all_valid = h.all_valid if h.all_valid is not None else bool(v.all())

    eps, u = draws if draws is not None else _frame_draws(cfg, b, gen, xs_prev.dtype, xs_prev.device)
    # predict: x + sqrt(q) eps, in the noise buffer itself unless a starting sequence needs its noise
    xs_pred = eps if all_tracked else torch.empty_like(eps)
    if d == 2:
        torch.add(xs_prev, eps, alpha=h.sqrt_q, out=xs_pred)
    else:
        torch.add(xs_prev[:, :2], eps[:, :2], alpha=h.sqrt_q, out=xs_pred[:, :2]).add_(xs_prev[:, 2:])
        torch.add(xs_prev[:, 2:], eps[:, 2:], alpha=h.sqrt_qv, out=xs_pred[:, 2:])
    if not all_tracked:  # untracked sequences stay put at the prior
        xs_pred = torch.where(tracked[:, None, None], xs_pred, xs_prev)
    pos_pred = xs_pred[:, :2]  # (B,2,M)

    if cfg.gate is None:
        use = v if all_tracked else v & tracked
        rejected, misses = state.rejected, state.misses  # all False / 0 without a gate
        all_use = all_valid and all_tracked
    else:
        use, rejected = _gate(cfg, pos_pred, lw_prev, y, v, v & tracked, r)
        misses = torch.where(rejected, state.misses + 1, torch.where(use, torch.zeros_like(state.misses), state.misses))
        all_use = bool(use.all())

    # update: joint = lw - |x - y|^2 / (2 r) (scale 0 where there is no observation)
    y_safe = y if all_use else torch.where(use[:, None], y, torch.zeros_like(y))
    diff = torch.sub(pos_pred, y_safe[:, :, None]).square_()
    sq = torch.add(diff[:, 0], diff[:, 1])  # (B,M)
    if all_use:
        joint = torch.add(lw_prev, sq, alpha=-h.half_inv_r)
    else:
        joint = torch.addcmul(lw_prev, sq, use.to(sq.dtype)[:, None], value=-h.half_inv_r)
    peak = joint.amax(dim=-1, keepdim=True)
    # one sync for "every peak finite": a sum of log-weights (all <= 0) is finite iff each one is,
    # unless it overflows, which only sends the frame down the guarded branch
    finite_peak = math.isfinite(float(peak.sum()))
    if not finite_peak:  # an observation so far that every log-likelihood is -inf: treated as missing
        bad = ~torch.isfinite(peak)
        use = use & ~bad[:, 0]
        joint = torch.where(bad, lw_prev, joint)
        peak = torch.where(bad, joint.amax(dim=-1, keepdim=True), peak)
    w = torch.sub(joint, peak, out=out_weights)  # the frame's weights, written where they are kept
    if w.dtype == torch.float32:  # relative weights below exp(_WEIGHT_CUT) are 0 (see there)
        low = w < _WEIGHT_CUT
        w.clamp_(min=_WEIGHT_CUT).exp_().masked_fill_(low, 0.0)
    else:
        w.exp_()
    total = w.sum(dim=-1, keepdim=True)
    log_norm = torch.log(total).add_(peak)
    w.div_(total)  # normalised weights
    lw = joint.sub_(log_norm)  # normalised log-weights (joint is a fresh tensor)
    step_ll = log_norm[:, 0].sub_(h.log_2pi_r)
    if not (all_use and finite_peak):
        step_ll = torch.where(use, step_ll, torch.zeros_like(step_ll))

    mean = torch.matmul(pos_pred, w[:, :, None])[..., 0]
    ess = torch.mul(w, w).sum(dim=-1).reciprocal_()

    # resample where the cloud has degenerated: every row is resampled, then the rows that
    # keep their particles (few, in the paper's setting) are copied back by index
    need = torch.lt(ess, cfg.resample_threshold * m)
    if not all_tracked:
        need &= tracked
    n_need = int(need.sum())
    if n_need:
        idx = _draw_indices(w, cfg.resampling, gen, u)
        xs_new = torch.gather(xs_pred, 2, idx[:, None, :].expand(-1, d, -1), out=out_particles)
        if n_need < b:
            keep = torch.logical_not(need).nonzero()[:, 0]
            lw_kept, w_kept = lw.index_select(0, keep), w.index_select(0, keep)
        lw.fill_(-math.log(m))
        w.fill_(1.0 / m)
        if n_need < b:
            xs_new.index_copy_(0, keep, xs_pred.index_select(0, keep))
            lw.index_copy_(0, keep, lw_kept)
            w.index_copy_(0, keep, w_kept)
    else:
        xs_new = xs_pred

    # (re)initialise sequences whose first valid observation is this one, or that lost the track
    if cfg.gate is None:
        lost, any_lost = None, False
    else:
        lost = rejected & (misses >= cfg.reinit_after)
        any_lost = bool(lost.any())
    if all_tracked and not any_lost:
        start, any_start = None, False
    else:
        start = v & ~tracked if lost is None else (v & ~tracked) | lost
        any_start = bool(start.any())
    if any_lost:
        misses = torch.where(lost, torch.zeros_like(misses), misses)
    if any_start:  # a new track's cloud comes from its unused process noise; a lost track's is drawn afresh
        y_start = torch.where(start[:, None], y, torch.zeros_like(y))
        cloud = _draw_cloud(y_start, cfg, gen) if any_lost else _cloud(y_start, eps, cfg)
        xs_new = torch.where(start[:, None, None], cloud, xs_new)
        lw.masked_fill_(start[:, None], -math.log(m))
        w.masked_fill_(start[:, None], 1.0 / m)
    if out_particles is not None and xs_new is not out_particles:
        xs_new = out_particles.copy_(xs_new)
    center = xs_new[:, :2].mean(dim=-1)
    if any_start:
        mean = torch.where(start[:, None], center, mean)
        ess = torch.where(start, torch.full_like(ess, float(m)), ess)
    return ParticleFilterState(
        particles=xs_new.transpose(1, 2),
        log_weights=lw,
        tracked=tracked if start is None else tracked | start,
        center=center,
        mean=mean,
        ess=ess,
        resampled=need,
        observed=use if start is None else use | start,
        log_likelihood=state.log_likelihood + step_ll,
        rejected=rejected if lost is None else rejected & ~lost,
        misses=misses,
        generator=gen,
    )


#: The fused frame's buffers, in the order ``_native.step`` takes their addresses, with their
#: shapes (in B, D, M; ``U``: 1 for systematic resampling, M for stratified) and dtypes
#: (``None``: the particles'). The first six are read, the rest written.
_NATIVE_BUFFERS = (
    ("xs_prev", "BDM", None),
    ("eps", "BDM", None),
    ("u", "BU", None),
    ("lw_prev", "BM", None),
    ("y", "B2", None),
    ("v", "B", torch.bool),
    ("out_particles", "BDM", None),
    ("out_weights", "BM", None),
    ("lw_out", "BM", None),
    ("mean", "B2", None),
    ("ess", "B", None),
    ("need", "B", torch.bool),
    ("center", "B2", None),
    ("step_ll", "B", None),
    ("used", "B", torch.bool),
)


_NATIVE_READ = 6


#: The kernel's histogram bins hold particle indices in int32.
_NATIVE_MAX_M = 2**31 - 2


def _check_native_buffers(buffers: tuple[Tensor, ...], b: int, d: int, m: int, stratified: bool) -> None:
    """Everything the C frame assumes of its buffers, which it reads and writes by raw address.

    Each is a contiguous CPU tensor of its dtype and exact shape (so of the size the kernel
    walks: ``B*D*M``, ``B*M``, ...), and no written buffer overlaps any other buffer. Raises
    ``TypeError`` (dtype) or ``ValueError`` naming the buffer; nothing that fails here reaches C.
    """
    if d not in (2, 4) or not 1 <= m <= _NATIVE_MAX_M or b < 0:
        raise ValueError(f"_step_native: expected D in (2, 4) and 1 <= M <= {_NATIVE_MAX_M}, got B={b}, D={d}, M={m}")
    dims = {"B": b, "D": d, "M": m, "U": m if stratified else 1, "2": 2}
    dt = buffers[0].dtype
    if dt not in (torch.float32, torch.float64):
        raise TypeError(f"_step_native: xs_prev: expected torch.float32 or torch.float64, got {dt}")
    spans = []
    for i, (t, (name, shape, want)) in enumerate(zip(buffers, _NATIVE_BUFFERS, strict=True)):
        want = dt if want is None else want
        expected = tuple(dims[c] for c in shape)
        if not isinstance(t, Tensor):
            raise TypeError(f"_step_native: {name}: expected a tensor, got {type(t).__name__}")
        if t.dtype != want:
            raise TypeError(f"_step_native: {name}: expected {want}, got {t.dtype} {tuple(t.shape)}")
        if t.device.type != "cpu" or not t.is_contiguous() or t.shape != expected:
            raise ValueError(
                f"_step_native: {name}: expected a contiguous CPU tensor of shape {expected}, got "
                f"{'a contiguous' if t.is_contiguous() else 'a non-contiguous'} {t.device} {tuple(t.shape)}"
            )
        if t.numel():
            start = t.data_ptr()
            spans.append((start, start + t.numel() * t.element_size(), i >= _NATIVE_READ, name))
    # sweep by start address: a buffer overlaps an earlier one iff it starts before that one's end;
    # read-only buffers may share memory, a written one may share it with nothing
    spans.sort()
    end_read = end_written = 0
    last_read = last_written = ""
    for start, end, written, name in spans:
        if start < end_written or (written and start < end_read):
            other = last_written if start < end_written else last_read
            raise ValueError(f"_step_native: {name} overlaps {other} in memory (the kernel writes one of them)")
        if written and end > end_written:
            end_written, last_written = end, name
        elif not written and end > end_read:
            end_read, last_read = end, name


def _step_native(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    h: _Hints,
    out_particles: Tensor,
    out_weights: Tensor,
    lw_out: Tensor,
    draws: tuple[Tensor, Tensor | None] | None = None,
) -> ParticleFilterState:
    """:func:`_step_fast` for a frame where every sequence is tracked, in one fused C pass.

    The same draws (:func:`_frame_draws`) and the same arithmetic up to round-off (sums on
    8-wide vectors in a fixed lane order; systematic resampling in the torch path's
    histogram form, stratified by :func:`~dkpos.tracking.resample_stratified`'s search; the
    float32 weight cut of ``_WEIGHT_CUT``). Only for :func:`_native_applies` filters; ``y (B,2)``,
    ``v (B,)`` bool, ``out_particles (B,D,M)``, ``out_weights`` and ``lw_out (B,M)``
    contiguous, of the state's dtype; no written buffer may overlap another (so ``lw_out`` is
    not the state's log-weights). :func:`_check_native_buffers` checks all of it before the call.
    """
    xs_prev = state.particles.transpose(1, 2).contiguous()
    b, d, m = xs_prev.shape
    dt = xs_prev.dtype
    eps, u = draws if draws is not None else _frame_draws(cfg, b, state.generator, dt, xs_prev.device)
    lw_prev = state.log_weights.contiguous()
    y = y.contiguous()
    v = v.contiguous()
    mean = torch.empty((b, 2), dtype=dt)
    center = torch.empty((b, 2), dtype=dt)
    ess = torch.empty((b,), dtype=dt)
    step_ll = torch.empty((b,), dtype=dt)
    need = torch.empty((b,), dtype=torch.bool)
    used = torch.empty((b,), dtype=torch.bool)
    outputs = (out_particles, out_weights, lw_out, mean, ess, need, center, step_ll, used)
    buffers = (xs_prev, eps.contiguous(), u.contiguous(), lw_prev, y, v) + outputs
    _check_native_buffers(buffers, b, d, m, cfg.resampling == "stratified")
    _native.step(
        dt == torch.float64,
        b,
        d,
        m,
        cfg.resampling == "stratified",
        tuple(t.data_ptr() for t in buffers),
        h.sqrt_q,
        h.sqrt_qv,
        h.half_inv_r,
        h.log_2pi_r,
        cfg.resample_threshold * m,
    )
    return replace(
        state,
        particles=out_particles.transpose(1, 2),
        log_weights=lw_out,
        center=center,
        mean=mean,
        ess=ess,
        resampled=need,
        observed=used,
        log_likelihood=state.log_likelihood + step_ll,
    )


def _output_buffer(shape: tuple[int, ...], like: Tensor) -> Tensor:
    """An uninitialised tensor for a whole sequence's clouds or weights (tens of MB at B = 1000).

    On CPU it comes from NumPy, which asks the kernel for transparent huge pages for large
    arrays (``madvise(MADV_HUGEPAGE)``; torch's allocator does so only with
    ``THP_MEM_ALLOC_ENABLE=1``): the first writes then fault in 2 MB pages rather than 4 kB
    ones, which takes a measurable share of the run otherwise.
    """
    if like.device.type == "cpu" and like.dtype in (torch.float32, torch.float64):
        import numpy as np

        npdt = np.float32 if like.dtype == torch.float32 else np.float64
        return torch.from_numpy(np.empty(shape, dtype=npdt))
    return torch.empty(shape, dtype=like.dtype, device=like.device)


class _Prefetch:
    """Draws the frames' random numbers ahead, in a background thread, in their fixed order.

    :func:`run_in_place` uses it on CPU when no step draws anything else (no gate): the
    generator then gives exactly the numbers the frame-by-frame form draws, while the
    Mersenne-Twister work (about a third of a step) overlaps the filter's arithmetic
    (torch releases the GIL inside its kernels).
    """

    def __init__(self, frames: int, draw) -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=4)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(frames, draw), daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        """Queue ``item`` unless the consumer has closed the stream; ``False`` once it has."""
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, frames: int, draw) -> None:
        try:
            for _ in range(frames):
                if not self._put(draw()):
                    return
        except BaseException as exc:  # handed to the consumer
            self._put(exc)

    def get(self) -> tuple[Tensor, Tensor | None]:
        item = self._queue.get()
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join()


def run_in_place(
    state: ParticleFilterState,
    y: Tensor,
    v: Tensor,
    cfg: ParticleFilterConfig,
    q: Tensor,
    r: Tensor,
    qv: Tensor,
    generator: torch.Generator | None,
    prefetch: bool | None,
    native: bool | None,
) -> tuple[list[ParticleFilterState], Tensor, Tensor]:
    """Frames ``1..T-1`` of :func:`~dkpos.tracking.run_filter` by :func:`step_in_place`, from frame 0's ``state``.

    ``y (B,T,2)``, ``v (B,T)`` checked; ``prefetch`` and ``native`` as in ``run_filter``. Each
    frame's cloud and weights are written straight into frame-major storage ``(T,B,D,M)`` /
    ``(T,B,M)``. Returns ``(the T states, particles (B,T,M,D), weights (B,T,M))``, the last two
    views of that storage.
    """
    b, t = y.shape[:2]
    m, d = cfg.num_particles, cfg.state_dim
    parts = _output_buffer((t, b, d, m), y)
    wbuf = _output_buffer((t, b, m), y)
    parts[0].copy_(state.particles.transpose(1, 2))
    wbuf[0].copy_(torch.exp(state.log_weights))
    base = _Hints.of(q, r, qv)
    frame_all_valid = v.all(dim=0).tolist()  # one sync for the whole sequence
    all_tracked = False  # once every sequence is tracked it stays so
    use_native = _native_applies(cfg, y, False) if native is None else bool(native)
    lw_pair = (torch.empty((b, m), dtype=y.dtype), torch.empty((b, m), dtype=y.dtype)) if use_native else None
    if prefetch is None:  # where a core is left over: by torch's own threads, or by the one-thread C frame
        spare = (os.cpu_count() or 1) > (1 if use_native else torch.get_num_threads())
        prefetch = y.device.type == "cpu" and t > 2 and spare
    # without a gate no step draws anything but its frame's numbers, so they can be drawn ahead
    pre = (
        _Prefetch(t - 1, lambda: _frame_draws(cfg, b, generator, y.dtype, y.device))
        if (prefetch and cfg.gate is None and t > 1)
        else None
    )
    states = [state]
    try:
        for k in range(1, t):
            all_tracked = all_tracked or bool(state.tracked.all())
            hints = replace(base, all_tracked=all_tracked, all_valid=frame_all_valid[k])
            draws = pre.get() if pre is not None else None
            # the native frames' log-weights ping-pong between two buffers, never the previous frame's
            lw_out = lw_pair[k % 2] if use_native else None
            state = step_in_place(
                state, y[:, k], v[:, k], cfg, q, r, qv, parts[k], wbuf[k], hints, draws, use_native, lw_out
            )
            states.append(state)
    finally:
        if pre is not None:
            pre.close()
    return states, parts.permute(1, 0, 3, 2), wbuf.transpose(0, 1)
