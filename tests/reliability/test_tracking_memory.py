"""Memory safety of the particle filter's C frame (reliability probe, defect D1).

The fused frame (``dkpos.tracking._native``) reads and writes raw addresses, so every buffer
must be checked before the call: dtype, device, layout, exact size, no overlap. These tests
pass wrong buffers through the public API and the private guard, and run the kernel in child
processes with every buffer ending at a guard page (``mprotect(PROT_NONE)``), where reading or
writing one element past a buffer is a segfault rather than silent garbage.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from dkpos.tracking import ParticleFilterConfig, filter_step, initial_state, native_available
from dkpos.tracking._engines import _NATIVE_BUFFERS, _check_native_buffers

ROOT = Path(__file__).resolve().parents[2]
needs_native = pytest.mark.skipif(not native_available(), reason="the C extension is not built")


def _child(code: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter at the repository root; a signal shows as a negative rc."""
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def _state(cfg: ParticleFilterConfig, b: int = 2, dtype=torch.float32):
    y = torch.full((b, 2), 100.0, dtype=dtype)
    st = initial_state(cfg, b, y, None, generator=torch.Generator().manual_seed(0))
    return filter_step(st, y, None, cfg)


@pytest.mark.parametrize("resampling", ["systematic", "multinomial"])  # the C frame, the torch path
@pytest.mark.parametrize("shape", [(1, 4), (2, 5), (2, 99), (2, 101), (1, 100), (200,), (2, 100, 1)])
def test_a_wrong_size_log_weights_buffer_is_refused_by_name(resampling, shape):
    cfg = ParticleFilterConfig(resampling=resampling)
    st = _state(cfg)
    lw = torch.full(shape, -math.log(100.0))
    with pytest.raises(ValueError, match=r"state\.log_weights"):
        filter_step(dataclasses.replace(st, log_weights=lw), torch.full((2, 2), 100.0), None, cfg)


STATE_FIELDS = (
    "particles",
    "log_weights",
    "tracked",
    "center",
    "mean",
    "ess",
    "resampled",
    "observed",
    "log_likelihood",
    "rejected",
    "misses",
)


@pytest.mark.parametrize("name", STATE_FIELDS)
@pytest.mark.parametrize("resampling", ["systematic", "multinomial"])
def test_every_state_field_of_the_wrong_size_is_refused_by_name(name, resampling):
    cfg = ParticleFilterConfig(resampling=resampling)
    st = _state(cfg, b=3)
    old = getattr(st, name)
    for bad in (old[:-1].clone(), old[:, :-1].clone() if old.dim() > 1 else old[None].clone()):
        with pytest.raises(ValueError, match=rf"state\.{name}"):
            filter_step(dataclasses.replace(st, **{name: bad}), torch.full((3, 2), 100.0), None, cfg)


def _good_buffers(b=3, d=2, m=16, stratified=False, dtype=torch.float32):
    sizes = {"B": b, "D": d, "M": m, "U": m if stratified else 1, "2": 2}
    return [
        torch.zeros(tuple(sizes[c] for c in shape), dtype=dtype if want is None else want)
        for _, shape, want in _NATIVE_BUFFERS
    ]


@pytest.mark.parametrize("i", range(len(_NATIVE_BUFFERS)))
@pytest.mark.parametrize("stratified", [False, True])
def test_the_native_guard_checks_every_buffer(i, stratified):
    name = _NATIVE_BUFFERS[i][0]
    good = _good_buffers(stratified=stratified)
    _check_native_buffers(tuple(good), 3, 2, 16, stratified)  # the right ones pass
    t = good[i]
    short = torch.zeros(t.numel() - 1, dtype=t.dtype)  # one element short, flat
    for bad, exc in (
        (short, ValueError),
        (torch.zeros(t.shape[0] + 1, *t.shape[1:], dtype=t.dtype), ValueError),  # one row too many
        (  # the right shape, not contiguous
            torch.zeros(tuple(reversed(t.shape)), dtype=t.dtype).permute(*reversed(range(t.dim())))
            if t.dim() >= 2
            else torch.zeros(2 * t.numel(), dtype=t.dtype)[::2],
            ValueError,
        ),
        # the particles' dtype sets the others': a wrong one is an integer dtype there
        (t.to(torch.int32 if i == 0 else torch.float64 if t.dtype != torch.float64 else torch.float32), TypeError),
    ):
        if bad.shape == t.shape and bad.dtype == t.dtype and bad.is_contiguous():
            continue  # a 1-D buffer has no transposed layout
        buffers = list(good)
        buffers[i] = bad
        with pytest.raises(exc, match=rf"_step_native: {name}"):
            _check_native_buffers(tuple(buffers), 3, 2, 16, stratified)


def test_the_native_guard_refuses_overlapping_outputs():
    good = _good_buffers()
    names = [n for n, _, _ in _NATIVE_BUFFERS]
    # out_weights inside out_particles' storage; lw_out the state's own log-weights
    for a, b_ in (("out_weights", "out_particles"), ("lw_out", "lw_prev"), ("ess", "step_ll"), ("xs_prev", "mean")):
        buffers = list(good)
        ia, ib = names.index(a), names.index(b_)
        big = torch.zeros(buffers[ia].numel() + buffers[ib].numel(), dtype=buffers[ib].dtype)
        buffers[ib] = big[: buffers[ib].numel()].view(buffers[ib].shape)
        buffers[ia] = big[1 : 1 + buffers[ia].numel()].view(buffers[ia].shape)
        with pytest.raises(ValueError, match="overlaps"):
            _check_native_buffers(tuple(buffers), 3, 2, 16, False)
    # inputs may share memory: they are only read
    buffers = list(good)
    buffers[names.index("eps")] = buffers[names.index("xs_prev")]
    _check_native_buffers(tuple(buffers), 3, 2, 16, False)


@needs_native
def test_d1_guard_page_reproducer_gives_a_value_error_not_a_segfault():
    # the reproducer of the reliability probe's D1, verbatim but for the except clause
    out = _child(
        """
        import ctypes, mmap, dataclasses, numpy as np, torch
        from dkpos.tracking import ParticleFilterConfig, initial_state, filter_step
        libc = ctypes.CDLL(None); P = mmap.PAGESIZE; buf = mmap.mmap(-1, 2 * P)
        a = ctypes.addressof(ctypes.c_char.from_buffer(buf)); libc.mprotect(ctypes.c_void_p(a + P), P, 0)
        lw = torch.from_numpy(np.frombuffer(buf, np.float32, 4, P - 16)).view(1, 4)
        cfg = ParticleFilterConfig(); obs = torch.full((2, 2), 100.0)
        st = filter_step(initial_state(cfg, 2, obs, None), obs, None, cfg)
        try:
            filter_step(dataclasses.replace(st, log_weights=lw), obs, None, cfg)
        except ValueError as e:
            print("ValueError:", e)
        else:
            raise SystemExit("accepted a (1,4) log-weights buffer for B=2, M=100")
        del lw  # the mapping is closed by the interpreter at exit, after the tensor
        """
    )
    assert out.returncode == 0, f"rc {out.returncode} (a negative rc is a signal)\n{out.stdout}\n{out.stderr}"
    assert "ValueError: state.log_weights" in out.stdout


_GUARDED_KERNEL = """
import ctypes, mmap, math, numpy as np, torch
from dkpos.tracking import _native
from dkpos.tracking._engines import _NATIVE_BUFFERS, _check_native_buffers

libc = ctypes.CDLL(None)
P = mmap.PAGESIZE
keep = []

def guarded(t):
    # a copy of t whose last byte is the last byte before a PROT_NONE page
    nbytes = t.numel() * t.element_size()
    pages = -(-nbytes // P) + 1
    buf = mmap.mmap(-1, pages * P)
    base = ctypes.addressof(ctypes.c_char.from_buffer(buf))
    assert libc.mprotect(ctypes.c_void_p(base + (pages - 1) * P), P, 0) == 0
    npdt = {torch.float32: np.float32, torch.float64: np.float64, torch.bool: np.bool_}[t.dtype]
    arr = np.frombuffer(buf, npdt, t.numel(), (pages - 1) * P - nbytes)
    g = torch.from_numpy(arr).view(t.shape)
    g.copy_(t)
    keep.append((buf, arr, g))
    return g

def run(buffers, b, d, m, stratified, dtype, threshold):
    _check_native_buffers(tuple(buffers), b, d, m, stratified)
    return _native.step(dtype == torch.float64, b, d, m, stratified, tuple(t.data_ptr() for t in buffers),
                        math.sqrt(10.0), 1.0, 0.5, math.log(2 * math.pi), threshold)

def case(b, d, m, stratified, dtype, u_value=None, nan_weights=False):
    g = torch.Generator().manual_seed(b * 100 + m)
    sizes = {"B": b, "D": d, "M": m, "U": m if stratified else 1, "2": 2}
    bufs = [torch.zeros(tuple(sizes[c] for c in s), dtype=dtype if w is None else w) for _, s, w in _NATIVE_BUFFERS]
    xs = 100 + 3 * torch.randn(b, d, m, generator=g, dtype=dtype)
    xs[:, 1] += 1000  # v far from u: a u read from the v row would show
    bufs[0].copy_(xs)
    bufs[1].copy_(torch.randn(b, d, m, generator=g, dtype=dtype) * 0)
    bufs[2].copy_(torch.rand(bufs[2].shape, generator=g, dtype=dtype) if u_value is None else
                  torch.full(bufs[2].shape, u_value, dtype=dtype))
    lw = torch.log_softmax(torch.randn(b, m, generator=g, dtype=dtype) * 3, dim=-1)
    if nan_weights:
        lw[0] = float("nan")
    bufs[3].copy_(lw)
    bufs[4].copy_(torch.full((b, 2), 100.0, dtype=dtype))
    bufs[5].fill_(True)
    ref = [t.clone() for t in bufs]
    n_ref = run(ref, b, d, m, stratified, dtype, m + 1.0)  # resample every row
    grd = [guarded(t) for t in bufs]
    n_grd = run(grd, b, d, m, stratified, dtype, m + 1.0)
    assert n_ref == n_grd
    for (name, _, _), r, q in zip(_NATIVE_BUFFERS, ref, grd):
        assert torch.equal(r, q) or (r.isnan().any() and torch.equal(r.isnan(), q.isnan())), name
    # every copied particle is one of the predicted ones, component by component
    out = grd[6]
    pred = xs + 0  # eps is 0: prediction is the identity for positions (+ velocity for D = 4)
    if d == 4:
        pred[:, :2] += xs[:, 2:]
    for j in range(b):
        for c in range(d):
            assert bool(torch.isin(out[j, c], pred[j, c]).all()), ("out_particles", j, c)

for dtype in (torch.float32, torch.float64):
    for stratified in (False, True):
        for d in (2, 4):
            for b, m in ((1, 1), (3, 8), (2, 37), (5, 100)):
                case(b, d, m, stratified, dtype)
    # uniforms outside [0, 1) and NaN weights never reach the caller's checks, but the kernel
    # still indexes inside its buffers
    for u_value in (1.0, 5.0, 1e30, -3.0, float("nan")):
        for stratified in (False, True):
            case(3, 2, 16, stratified, dtype, u_value=u_value)
    case(3, 2, 16, False, dtype, nan_weights=True)
print("kernel ok")
"""


@needs_native
def test_the_kernel_stays_inside_guarded_buffers():
    out = _child(_GUARDED_KERNEL, timeout=300)
    assert out.returncode == 0, f"rc {out.returncode} (a negative rc is a signal)\n{out.stdout}\n{out.stderr}"
    assert "kernel ok" in out.stdout
