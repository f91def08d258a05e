"""Hard resampling of particle weights, batched over sequences.

Each function takes weights ``(...,M)`` (non-negative, one set of ``M``
particle weights per sequence; they need not sum to one, they are scaled by
their total) and returns ``(...,M)`` int64 indices of the particles to keep.
The uniform draws are taken explicitly (``u``) or from a ``torch.Generator``,
so the same draws give exactly ``filterpy.monte_carlo``'s indices:

- multinomial: ``searchsorted(cumsum(w), u)`` (left side), ``M`` draws;
- stratified: positions ``(u_i + i) / M``, ``M`` draws;
- systematic: positions ``(u + i) / M``, one draw per sequence;
- residual: ``floor(M w_i)`` deterministic copies, the rest drawn
  multinomially from the residual ``M w_i - floor(M w_i)``. Unlike
  filterpy's ``residual_resample`` (filterpy issue 290: it subtracts the
  copy counts from the weights rather than from ``M w``), the expected number
  of copies of particle ``i`` is exactly ``M w_i``.

Round-off guard: a position past the last cumulative sum (the total is
``1 - 1e-16`` rather than 1) selects the last particle of non-zero weight,
never a zero-weight one and never an index ``>= M``; a uniform draw of exactly
0 cannot select a leading zero-weight particle either.

Input rule (the tracking package's, see :mod:`dkpos.tracking`): weights are finite and
non-negative, and every row has a positive total; a NaN, ``+inf`` or negative weight, or a row
of all zeros (nothing to draw from), raises ``ValueError`` naming ``weights`` and, for a row, its
index. Log-weights may be ``-inf`` (a zero weight) but never NaN or ``+inf``, and a row of all
``-inf`` has no mass. Finite weights whose total overflows the dtype, or that are all subnormal,
are scaled by their row's largest weight first, which changes no index a representable total
would give.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_shape, check_tensor

__all__ = [
    "resample_multinomial",
    "resample_stratified",
    "resample_systematic",
    "resample_residual",
    "effective_sample_size",
    "normalize_log_weights",
    "RESAMPLERS",
]


def _row_name(name: str, lead: tuple[int, ...], flat_row: int) -> str:
    """``name[i, j]``: the leading index of row ``flat_row`` of a ``(...,M)`` tensor flattened to ``(N,M)``."""
    idx = []
    for size in reversed(lead):
        idx.append(flat_row % size)
        flat_row //= size
    return f"{name}[{', '.join(str(i) for i in reversed(idx))}]"


def _first_row(mask: Tensor) -> int:
    return int(mask.reshape(-1).nonzero()[0, 0])


def _refuse_weights(name: str, w: Tensor, log: bool, allow_empty: bool = False) -> None:
    """Raise the ``ValueError`` for the first row of ``w (...,M)`` that breaks the input rule.

    ``allow_empty``: a row with no mass is not a fault (:func:`effective_sample_size`).
    """
    w = w.detach()
    lo, hi = w.amin(dim=-1), w.amax(dim=-1)  # NaN where the row holds a NaN
    lead = tuple(w.shape[:-1])
    if bool(torch.isnan(hi).any()):
        raise ValueError(f"{name}: expected no NaN, got NaN in {_row_name(name, lead, _first_row(torch.isnan(hi)))}")
    if bool((hi == torch.inf).any()):
        row = _row_name(name, lead, _first_row(hi == torch.inf))
        raise ValueError(f"{name}: expected finite {'log-weights or -inf' if log else 'weights'}, got +inf in {row}")
    if not log and bool((lo < 0).any()):
        raise ValueError(
            f"{name}: expected non-negative weights, got {float(lo.min())} in "
            f"{_row_name(name, lead, _first_row(lo < 0))}"
        )
    empty = hi == -torch.inf if log else hi <= 0
    if not allow_empty and bool(empty.any()):
        what = "every log-weight is -inf" if log else "every weight is 0"
        raise ValueError(
            f"{name}: expected every row to have a particle of positive weight, but "
            f"{_row_name(name, lead, _first_row(empty))} has none ({what})"
        )


def _check_weights(weights: object, name: str = "weights") -> Tensor:
    """The checked weights ``(...,M)`` (see the module's input rule), rescaled where their total would not be normal."""
    w = check_shape(name, weights, ["...", "M"], expected="(...,M)")
    check_floating(name, w)
    if w.shape[-1] == 0:
        raise ValueError(f"{name}: expected at least one particle (M >= 1), got M = 0")
    if w.numel() == 0:
        return w
    wd = w.detach()
    lo, hi = wd.amin(), wd.amax(dim=-1)  # the smallest weight of all, the largest of each row
    total = wd.sum(dim=-1)
    tiny = torch.finfo(w.dtype).tiny
    # one sync: every row valid (NaN fails every comparison) and its total normal and finite
    flags = torch.stack([(lo >= 0) & ((hi > 0) & (hi < torch.inf)).all(), ((total < torch.inf) & (hi >= tiny)).all()])
    valid, normal = flags.tolist()
    if not valid:
        _refuse_weights(name, w, log=False)
    if not normal:  # a total that overflows (or rows of subnormals): scale by the row's largest weight
        keep = ((total < torch.inf) & (hi >= tiny))[..., None]
        w = torch.where(keep, w, w / hi[..., None])
    return w


def _safe_weights(w: Tensor) -> Tensor:
    """Replace rows with no positive finite mass by uniform weights (the residual's empty remainder)."""
    finite = torch.isfinite(w).all(dim=-1, keepdim=True)
    total = torch.where(finite, w, torch.zeros_like(w)).sum(dim=-1, keepdim=True)
    bad = ~finite | (total <= 0)
    return torch.where(bad, torch.ones_like(w), w)


def _uniform(name: str, u: Tensor | None, shape: tuple[int, ...], like: Tensor, generator: torch.Generator | None):
    if u is None:
        return torch.rand(shape, generator=generator, dtype=like.dtype, device=like.device)
    u = check_tensor(name, u)
    check_floating(name, u)
    if u.device != like.device:
        raise ValueError(f"{name}: expected the weights' device {like.device}, got {u.device}")
    if tuple(u.shape) != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(u.shape)}")
    if bool(((u < 0) | (u >= 1) | torch.isnan(u)).any()):
        raise ValueError(f"{name}: expected uniform draws in [0, 1)")
    return u.to(like.dtype)


def _search(w: Tensor, positions: Tensor, right: bool) -> Tensor:
    """Indices of ``positions`` (in [0,1), scaled by the total) in ``cumsum(w)``, round-off guarded.

    Both ``w`` and ``positions`` are ``(N,M)``.
    """
    cumsum = torch.cumsum(w, dim=-1)
    total = cumsum[:, -1:]
    # Scale the positions, not the cumulative sum: for weights summing to 1 in
    # floating point this is the identity, so the comparisons are filterpy's.
    pos = positions * total
    if not right:
        # a draw of exactly 0 with a leading zero weight would pick that particle
        pos = torch.maximum(pos, torch.full_like(pos, torch.finfo(pos.dtype).tiny))
    idx = torch.searchsorted(cumsum.contiguous(), pos.contiguous(), right=right)
    m = w.shape[-1]
    ar = torch.arange(m, device=w.device)
    last_positive = torch.where(w > 0, ar, torch.zeros_like(ar)).amax(dim=-1, keepdim=True)
    return torch.minimum(idx, last_positive)


def _flatten(w: Tensor) -> tuple[Tensor, tuple[int, ...]]:
    lead = tuple(w.shape[:-1])
    return w.reshape(-1, w.shape[-1]), lead


def _systematic_fast(w: Tensor, u: Tensor) -> Tensor:
    """Systematic resampling of ``w (N,M)`` with draws ``u (N,1)`` without a binary search.

    Particle ``i`` is copied once per lattice position ``(u + k)/M`` in
    ``[C_{i-1}, C_i)``; the number of positions below ``C_i`` is
    ``ceil(M C_i / total - u) = M - floor(M (total - C_i) / total + u)``, so the
    indices come from a histogram of these counts (a scatter and a cumulative sum,
    ``O(M)`` per row, no comparisons). It equals :func:`resample_systematic` except
    where a position and a cumulative sum agree to the last bit (the two round
    differently there).

    Round-off guards, without a branch: ``total - C_i`` is exactly 0 for the last
    positive particle and the zero weights after it, so they count all ``M``
    positions and the trailing zero weights get no copies; ``(total - 0) / total`` is
    exactly 1, so a leading zero weight counts no position (the clamp stops
    ``floor(M + u)`` rounding up to ``M + 1``). Zero-weight particles are never
    selected and the indices stay below ``M``; the ratio ``C_i / total`` cannot
    overflow, whatever the scale of ``w``.
    """
    n_rows, m = w.shape
    cumsum = torch.cumsum(w, dim=-1)
    total = cumsum[:, -1:]
    ratio = torch.sub(total, cumsum).div_(total)  # in [0, 1]: exactly 1 at C = 0, exactly 0 at C = total
    above = torch.addcmul(u, ratio, torch.tensor(float(m), dtype=w.dtype, device=w.device)).floor_().clamp_(0, m)
    below = torch.rsub(above, m).to(torch.int64)  # positions below C_i, in [0, M]
    # the histogram counts at most M per bin: int32 is exact and faster to scatter
    hist = torch.zeros((n_rows, m + 1), dtype=torch.int32, device=w.device)
    hist.scatter_add_(1, below, torch.ones((1, 1), dtype=torch.int32, device=w.device).expand_as(below))
    return torch.cumsum(hist[:, :m], dim=-1, dtype=torch.int64)


def _draw_indices(w: Tensor, method: str, generator: torch.Generator | None, u: Tensor | None = None) -> Tensor:
    """Unchecked fast path for filters: ``w (B,M)`` finite, non-negative, positive total.

    ``u``: the uniforms, ``(B,1)`` for systematic and ``(B,M)`` otherwise; drawn from
    ``generator`` when ``None``.
    """
    b, m = w.shape
    if u is None:
        u = torch.rand((b, 1 if method == "systematic" else m), generator=generator, dtype=w.dtype, device=w.device)
    if method == "systematic":
        return _systematic_fast(w, u)
    if method == "stratified":
        return _search(w, (u + torch.arange(m, device=w.device, dtype=w.dtype)) / m, right=True)
    if method == "multinomial":
        return _search(w, u, right=False)
    return resample_residual(w, u=u)


def resample_multinomial(weights: Tensor, u: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor:
    """Multinomial resampling: ``M`` independent draws from the weights.

    Equals ``filterpy.monte_carlo.multinomial_resample`` for the same draws
    (``searchsorted(cumsum(w), u)`` with the last sum set to one).

    Args:
        weights: ``(...,M)`` non-negative particle weights (scaled by their total).
        u: ``(...,M)`` uniform draws in [0,1), or ``None`` to draw them.
        generator: used when ``u`` is ``None``.

    Returns:
        ``(...,M)`` int64 indices into the particles, in the order of ``u``.
    """
    w = _check_weights(weights)
    u = _uniform("u", u, tuple(w.shape), w, generator)
    w2, lead = _flatten(w)
    return _search(w2, u.reshape(w2.shape), right=False).reshape(*lead, w.shape[-1])


def resample_stratified(weights: Tensor, u: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor:
    """Stratified resampling: one draw in each of the ``M`` strata ``[i/M, (i+1)/M)``.

    Equals ``filterpy.monte_carlo.stratified_resample`` for the same draws.

    Args:
        weights: ``(...,M)`` non-negative particle weights.
        u: ``(...,M)`` uniform draws in [0,1) (position ``i`` is ``(u_i + i)/M``), or ``None``.
        generator: used when ``u`` is ``None``.

    Returns:
        ``(...,M)`` int64 indices, non-decreasing along the last dimension.
    """
    w = _check_weights(weights)
    m = w.shape[-1]
    u = _uniform("u", u, tuple(w.shape), w, generator)
    w2, lead = _flatten(w)
    ar = torch.arange(m, device=w.device, dtype=w.dtype)
    positions = (u.reshape(w2.shape) + ar) / m
    return _search(w2, positions, right=True).reshape(*lead, m)


def resample_systematic(weights: Tensor, u: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor:
    """Systematic resampling: positions ``(u + i)/M`` from one draw per sequence.

    Equals ``filterpy.monte_carlo.systematic_resample`` for the same draw.

    Args:
        weights: ``(...,M)`` non-negative particle weights.
        u: ``(...)`` one uniform draw in [0,1) per sequence (a trailing
            dimension of size 1 is also accepted), or ``None``.
        generator: used when ``u`` is ``None``.

    Returns:
        ``(...,M)`` int64 indices, non-decreasing along the last dimension.
    """
    w = _check_weights(weights)
    m = w.shape[-1]
    lead_shape = tuple(w.shape[:-1])
    if u is not None and isinstance(u, Tensor) and tuple(u.shape) == lead_shape + (1,):
        u = u[..., 0]
    u = _uniform("u", u, lead_shape, w, generator)
    w2, lead = _flatten(w)
    ar = torch.arange(m, device=w.device, dtype=w.dtype)
    positions = (u.reshape(-1, 1) + ar) / m
    return _search(w2, positions, right=True).reshape(*lead, m)


def resample_residual(weights: Tensor, u: Tensor | None = None, generator: torch.Generator | None = None) -> Tensor:
    """Residual resampling (Liu & Chen 1998), unbiased.

    Particle ``i`` gets ``n_i = floor(M w_i)`` deterministic copies; the
    remaining ``R = M - sum(n_i)`` slots are filled by multinomial draws from
    the residual weights ``r_i = M w_i - n_i`` (normalised). The expected copy
    count is ``n_i + R r_i / sum(r) = M w_i`` exactly. (filterpy's version
    subtracts ``n_i`` from ``w_i`` instead, which is biased: filterpy issue 290.)

    Args:
        weights: ``(...,M)`` non-negative particle weights.
        u: ``(...,M)`` uniform draws in [0,1): slot ``k`` of the random part
            uses ``u[..., k]`` (only the last ``R`` slots use theirs), or ``None``.
        generator: used when ``u`` is ``None``.

    Returns:
        ``(...,M)`` int64 indices: the deterministic copies first (sorted),
        then the residual draws.
    """
    w = _check_weights(weights)
    m = w.shape[-1]
    u = _uniform("u", u, tuple(w.shape), w, generator)
    w2, lead = _flatten(w)
    # Work in float64 so that floor(M w) is not thrown off by float32 round-off.
    wd = w2.to(torch.float64)
    mw = m * wd / wd.sum(dim=-1, keepdim=True)
    copies = torch.floor(mw).to(torch.int64)
    # M w_i may exceed an integer by round-off only upward; never more than M copies in all
    copies = torch.minimum(copies, torch.full_like(copies, m))
    ccount = torch.cumsum(copies, dim=-1)  # (N,M)
    n_det = ccount[:, -1:]  # (N,1) number of deterministic slots
    slots = torch.arange(m, device=w.device).expand_as(copies).contiguous()
    # deterministic slot k belongs to the first particle whose cumulative count exceeds k
    det_idx = torch.searchsorted(ccount.contiguous(), slots, right=True).clamp_max(m - 1)
    residual = (mw - copies.to(torch.float64)).clamp_min(0.0)
    # when every M w_i is an integer the residual is empty and no random slot exists
    res_idx = _search(_safe_weights(residual), u.reshape(w2.shape).to(torch.float64), right=False)
    out = torch.where(slots < n_det, det_idx, res_idx)
    return out.reshape(*lead, m)


def effective_sample_size(weights: Tensor, log: bool = False) -> Tensor:
    """Effective sample size ``(sum w)^2 / sum w^2`` (``1/sum w^2`` for normalised weights).

    Args:
        weights: ``(...,M)`` weights, or log-weights when ``log=True`` (any
            normalisation; computed stably as ``exp(2 lse(lw) - lse(2 lw))``,
            so weights that would all underflow still give a finite value).
            NaN, ``+inf`` and negative weights raise ``ValueError`` (the module's input rule).
        log: whether ``weights`` holds log-weights.

    Returns:
        ``(...)`` values in ``[1, M]`` (``M`` for uniform weights). A row with no
        mass (all zero, or all ``-inf`` log-weights) gives 0: a diagnostic, so it
        reports the degenerate row rather than refusing it.
    """
    w = check_shape("weights", weights, ["...", "M"], expected="(...,M)")
    check_floating("weights", w)
    if w.shape[-1] == 0 or w.numel() == 0:
        return torch.zeros(w.shape[:-1], dtype=w.dtype, device=w.device)
    hi = w.detach().amax(dim=-1)  # NaN where the row holds a NaN
    if not bool((hi < torch.inf).all() & (log or (w.detach().amin() >= 0))):  # NaN fails the comparisons
        _refuse_weights("weights", w, log=log, allow_empty=True)
    peak = hi[..., None]
    if log:
        # shifted by the row's maximum so that 2 lw cannot overflow (the ESS ignores the shift)
        w = w - torch.where(peak > -torch.inf, peak, torch.zeros_like(peak))
        lse = torch.logsumexp(w, dim=-1)
        lse2 = torch.logsumexp(2 * w, dim=-1)
        ess = torch.exp(2 * lse - lse2)
        return torch.where(torch.isfinite(lse), ess, torch.zeros_like(ess))
    # scaled by the row's largest weight so that neither sum overflows nor underflows
    ws = w / torch.where(peak > 0, peak, torch.ones_like(peak))
    s = ws.sum(dim=-1)
    s2 = (ws * ws).sum(dim=-1)
    return torch.where(s2 > 0, s * s / torch.where(s2 > 0, s2, torch.ones_like(s2)), torch.zeros_like(s))


def _check_log_weights(log_weights: object, name: str = "log_weights") -> Tensor:
    """Checked log-weights ``(...,M)``: ``-inf`` allowed, NaN and ``+inf`` not, each row with a finite maximum."""
    lw = check_shape(name, log_weights, ["...", "M"], expected="(...,M)")
    check_floating(name, lw)
    if lw.shape[-1] == 0:
        raise ValueError(f"{name}: expected at least one particle (M >= 1), got M = 0")
    if lw.numel():
        hi = lw.detach().amax(dim=-1)  # NaN anywhere in a row makes its maximum NaN
        if not bool(torch.isfinite(hi).all()):
            _refuse_weights(name, lw, log=True)
    return lw


def _normalize(lw: Tensor) -> Tensor:
    """``lw (...,M)`` minus its ``logsumexp``; a row with no mass (all ``-inf``) becomes uniform. Unchecked."""
    m = lw.shape[-1]
    peak = lw.detach().amax(dim=-1, keepdim=True)
    ok = torch.isfinite(peak)
    z = lw - torch.where(ok, peak, torch.zeros_like(peak))  # shifted first: lse(lw) may round to lw at 3e38
    uniform = torch.full_like(lw, -math.log(m))
    lse = torch.logsumexp(z, dim=-1, keepdim=True)
    return torch.where(ok, z - torch.where(ok, lse, torch.zeros_like(lse)), uniform)


def normalize_log_weights(log_weights: Tensor) -> Tensor:
    """Log-weights ``(...,M)`` normalised to ``logsumexp = 0``, robust to total underflow.

    Log-weights far below 0 (every weight underflowing in linear form) normalise exactly.
    ``-inf`` entries are zero weights and stay ``-inf``. A NaN or ``+inf`` entry, a row of
    all ``-inf`` (no particle has positive weight: nothing to normalise) or ``M = 0`` raises
    ``ValueError`` naming ``log_weights`` and the row, so no NaN and no made-up distribution
    ever leaves.
    """
    lw = _check_log_weights(log_weights)
    z = lw - lw.detach().amax(dim=-1, keepdim=True)  # shifted first: lse(lw) may round to lw at 3e38
    return z - torch.logsumexp(z, dim=-1, keepdim=True)


#: Name -> hard resampling function (the names used by ``ParticleFilterConfig.resampling``).
RESAMPLERS = {
    "multinomial": resample_multinomial,
    "stratified": resample_stratified,
    "systematic": resample_systematic,
    "residual": resample_residual,
}
