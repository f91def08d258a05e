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

A sequence whose weights are all zero (or not finite) is resampled as if its
weights were uniform, so a batch never produces out-of-range indices. Filters
should keep log-weights (see :func:`normalize_log_weights`) so this never
happens silently.
"""

from __future__ import annotations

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


def _check_weights(weights: object) -> Tensor:
    w = check_shape("weights", weights, ["...", "M"], expected="(...,M)")
    check_floating("weights", w)
    if w.shape[-1] == 0:
        raise ValueError("weights: expected at least one particle (M >= 1), got M = 0")
    if bool((w < 0).any()):
        raise ValueError("weights: expected non-negative weights")
    return w


def _safe_weights(w: Tensor) -> Tensor:
    """Replace rows with no positive finite mass by uniform weights."""
    finite = torch.isfinite(w).all(dim=-1, keepdim=True)
    total = torch.where(finite, w, torch.zeros_like(w)).sum(dim=-1, keepdim=True)
    bad = ~finite | (total <= 0)
    return torch.where(bad, torch.ones_like(w), w)


def _uniform(name: str, u: Tensor | None, shape: tuple[int, ...], like: Tensor, generator: torch.Generator | None):
    if u is None:
        return torch.rand(shape, generator=generator, dtype=like.dtype, device=like.device)
    u = check_tensor(name, u)
    check_floating(name, u)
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
    w2, lead = _flatten(_safe_weights(w))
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
    w2, lead = _flatten(_safe_weights(w))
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
    w2, lead = _flatten(_safe_weights(w))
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
    w2, lead = _flatten(_safe_weights(w))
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
        log: whether ``weights`` holds log-weights.

    Returns:
        ``(...)`` values in ``[1, M]`` (``M`` for uniform weights). A row with no
        mass (all zero, or all ``-inf`` log-weights) gives 0.
    """
    w = check_shape("weights", weights, ["...", "M"], expected="(...,M)")
    check_floating("weights", w)
    if log:
        lse = torch.logsumexp(w, dim=-1)
        lse2 = torch.logsumexp(2 * w, dim=-1)
        ess = torch.exp(2 * lse - lse2)
        return torch.where(torch.isfinite(lse), ess, torch.zeros_like(ess))
    s = w.sum(dim=-1)
    s2 = (w * w).sum(dim=-1)
    return torch.where(s2 > 0, s * s / torch.where(s2 > 0, s2, torch.ones_like(s2)), torch.zeros_like(s))


def normalize_log_weights(log_weights: Tensor) -> Tensor:
    """Log-weights ``(...,M)`` normalised to ``logsumexp = 0``, robust to total underflow.

    A row whose entries are all ``-inf`` or NaN (no particle explains the
    observation even in log space) becomes uniform (``-log M``), and NaN
    entries of an otherwise valid row get weight 0, so no NaN ever leaves.
    """
    lw = check_shape("log_weights", log_weights, ["...", "M"], expected="(...,M)")
    check_floating("log_weights", lw)
    m = lw.shape[-1]
    lw = torch.where(torch.isnan(lw), torch.full_like(lw, -torch.inf), lw)
    lse = torch.logsumexp(lw, dim=-1, keepdim=True)
    ok = torch.isfinite(lse)
    uniform = torch.full_like(lw, -float(torch.log(torch.tensor(float(m), dtype=torch.float64))))
    safe_lse = torch.where(ok, lse, torch.zeros_like(lse))
    return torch.where(ok, lw - safe_lse, uniform)


#: Name -> hard resampling function (the names used by ``ParticleFilterConfig.resampling``).
RESAMPLERS = {
    "multinomial": resample_multinomial,
    "stratified": resample_stratified,
    "systematic": resample_systematic,
    "residual": resample_residual,
}
