"""Differentiable resampling and the mixture-likelihood training loss.

Hard resampling picks integer indices, so no gradient reaches the weights
through it. Two remedies, both batched over sequences:

- :func:`soft_resample` (Karkus, Hsu & Lee, "Particle filter networks",
  CoRL 2018): draw from the mixture ``q = a w + (1 - a)/M`` and carry the
  importance weight ``w/q``; the new weights depend smoothly on the old ones.
  ``a = 1`` is ordinary resampling (no gradient), ``a = 0`` keeps all
  weights (no resampling effect).
- :func:`ot_resample` (Corenflos, Thornton, Deligiannidis & Doucet,
  "Differentiable particle filtering via entropy-regularized optimal
  transport", ICML 2021): move the weighted cloud onto ``M`` equally weighted
  points by the entropy-regularised transport plan between the weighted and
  the uniform empirical measure (log-domain Sinkhorn, ``O(M^2)`` per sequence
  and iteration). Deterministic and smooth in particles and weights.

:func:`mixture_likelihood_loss` (Jonschkowski, Rastogi & Brock, "Differentiable
particle filters", RSS 2018) is the negative log-density of the truth under
the particle mixture, a training loss that does not need differentiable
resampling at all.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import torch
from torch import Tensor

from dkpos._checks import check_finite, check_floating, check_shape
from dkpos.tracking.resampling import RESAMPLERS, _check_log_weights, _normalize, _refuse_weights

__all__ = ["soft_resample", "ot_resample", "sinkhorn_plan", "mixture_likelihood_loss"]


def _check_cloud(particles: object, log_weights: object) -> tuple[Tensor, Tensor]:
    """Checked ``particles (B,M,D)`` and ``log_weights (B,M)`` (the tracking package's input rule).

    The particles are finite; the log-weights share their dtype and device, may be ``-inf``
    (zero weight) but not NaN or ``+inf``, and every row has a particle of positive weight.
    """
    x = check_shape("particles", particles, ["B", "M", "D"], expected="(B,M,D)")
    lw = check_shape("log_weights", log_weights, ["B", "M"], expected="(B,M)")
    check_floating("particles", x)
    check_floating("log_weights", lw)
    if x.shape[:2] != lw.shape:
        raise ValueError(
            f"log_weights: expected (B,M) = {tuple(x.shape[:2])} to match particles, got {tuple(lw.shape)}"
        )
    if x.shape[1] == 0:
        raise ValueError("particles: expected at least one particle (M >= 1)")
    if lw.dtype != x.dtype:
        raise TypeError(f"log_weights: expected the particles' dtype {x.dtype}, got {lw.dtype}")
    if lw.device != x.device:
        raise ValueError(f"log_weights: expected the particles' device {x.device}, got {lw.device}")
    check_finite("particles", x.detach())
    _check_log_weights(lw)
    return x, lw


def soft_resample(
    particles: Tensor,
    log_weights: Tensor,
    alpha: float = 0.5,
    method: str = "systematic",
    u: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Soft resampling (Karkus et al. 2018): sample from ``a w + (1-a)/M``, reweight by ``w/q``.

    Args:
        particles: ``(B,M,D)`` particle states.
        log_weights: ``(B,M)`` log-weights (any normalisation).
        alpha: mixing coefficient ``a`` in [0, 1].
        method: the hard sampler applied to ``q``: ``"multinomial"``,
            ``"stratified"``, ``"systematic"`` or ``"residual"``.
        u: the uniform draws of that sampler (see :mod:`dkpos.tracking.resampling`), or ``None``.
        generator: used when ``u`` is ``None``.

    Returns:
        ``(particles (B,M,D), log_weights (B,M))``: the selected particles
        (gathered, so gradients reach the old particles) and their normalised
        log-weights ``log w_i - log q_i`` (gradients reach the old weights
        unless ``alpha = 1``). A sequence whose draws all hit zero-weight particles
        (possible for ``alpha < 1``) gets uniform weights.

    Raises:
        ValueError: non-finite particles, NaN or ``+inf`` log-weights, a sequence with no
            particle of positive weight (the tracking package's input rule).
    """
    x, lw = _check_cloud(particles, log_weights)
    if isinstance(alpha, bool) or not isinstance(alpha, Real) or not 0.0 <= float(alpha) <= 1.0:
        raise ValueError(f"alpha: expected a value in [0, 1], got {alpha}")
    if method not in RESAMPLERS:
        raise ValueError(f"method: expected one of {sorted(RESAMPLERS)}, got {method!r}")
    m = x.shape[1]
    lw = _normalize(lw)
    log_uniform = -math.log(m)
    if alpha >= 1.0:
        log_q = lw
    elif alpha <= 0.0:
        log_q = torch.full_like(lw, log_uniform)
    else:
        log_q = torch.logaddexp(lw + math.log(alpha), torch.full_like(lw, log_uniform + math.log1p(-alpha)))
    idx = RESAMPLERS[method](torch.exp(log_q.detach()), u=u, generator=generator)
    new_x = torch.gather(x, 1, idx.unsqueeze(-1).expand(-1, -1, x.shape[2]))
    new_lw = torch.gather(lw, 1, idx) - torch.gather(log_q, 1, idx)
    if alpha >= 1.0:
        # w/q = 1 exactly: plain resampling, uniform weights, no gradient through weights
        new_lw = new_lw - new_lw.detach()
    # every drawn particle may have zero weight (a multinomial draw can miss the few that
    # carry it): a per-sequence outcome, reported as uniform weights rather than raised
    return new_x, _normalize(new_lw)


def sinkhorn_plan(
    particles: Tensor,
    log_weights: Tensor,
    epsilon: float = 0.5,
    iterations: int = 50,
    scale: Tensor | None = None,
) -> Tensor:
    """Log of the entropy-regularised transport plan from the weighted cloud to the uniform one.

    The cost is ``|x_i - x_j|^2 / s^2`` with ``s`` the largest per-dimension
    standard deviation of the cloud (differentiated through, so the whole map
    is one smooth function of the particles), so ``epsilon`` is dimensionless
    and the same setting works for any pixel scale.

    Args:
        particles: ``(B,M,D)``.
        log_weights: ``(B,M)`` (normalised inside).
        epsilon: entropic regularisation (> 0); smaller is closer to exact OT
            and needs more iterations.
        iterations: Sinkhorn iterations (fixed count, unrolled for autograd).
        scale: optional ``(B,)`` cost scale ``s`` (positive, finite) overriding the default.

    Returns:
        ``(B,M,M)`` log-plan ``log P_ij`` whose row sums are ``w_i`` and column
        sums ``1/M`` (the columns exactly, as the last half-step fixes them).

    Raises:
        ValueError: non-finite particles, NaN or ``+inf`` log-weights, a sequence with no
            particle of positive weight (the tracking package's input rule), a bad scale.

    The iterations are the log-domain updates; when every kernel entry
    ``exp(-cost/epsilon)`` is representable in float64 they are evaluated as
    batched kernel products (``bmm``, several times faster), otherwise as
    log-sum-exps over ``(B,M,M)``. Cost: ``O(B M^2)`` per iteration.
    """
    x, lw = _check_cloud(particles, log_weights)
    if isinstance(epsilon, bool) or not isinstance(epsilon, Real) or not math.isfinite(epsilon) or epsilon <= 0:
        raise ValueError(f"epsilon: expected a positive finite value, got {epsilon!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, Integral) or iterations < 1:
        raise ValueError(f"iterations: expected an int >= 1, got {iterations!r}")
    b, m, _ = x.shape
    if scale is not None:
        s = check_shape("scale", scale, [b], expected=f"(B,) = ({b},)")
        check_floating("scale", s)
        if s.device != x.device:
            raise ValueError(f"scale: expected the particles' device {x.device}, got {s.device}")
        s = s.to(x.dtype)
        if not bool(((s.detach() >= torch.finfo(x.dtype).tiny) & (s.detach() < torch.inf)).all()):
            raise ValueError(f"scale: expected positive finite cost scales, got {s.detach().tolist()}")
    if b == 0:
        return torch.zeros((0, m, m), dtype=x.dtype, device=x.device)
    log_a = _normalize(lw)
    log_b = torch.full_like(log_a, -math.log(m))
    if scale is None:
        s = x.std(dim=1, unbiased=False).amax(dim=-1) if m > 1 else torch.ones(b, dtype=x.dtype, device=x.device)
        good = torch.isfinite(s) & (s > 0)
        s = torch.where(good, s, torch.ones_like(s))
    xs = x / s[:, None, None]
    diff = xs[:, :, None, :] - xs[:, None, :, :]
    cost = (diff * diff).sum(dim=-1)  # (B,M,M)
    eps = float(epsilon)
    k = -cost / eps
    if bool(k.detach().amin() > -_KERNEL_LOG_MIN):
        f, g = _sinkhorn_kernel(k, log_a, log_b, eps, int(iterations))
    else:  # some kernel entries would underflow even in float64: the (slower) log-domain iterations
        f = torch.zeros_like(log_a)
        g = torch.zeros_like(log_b)
        for _ in range(int(iterations)):
            f = -eps * torch.logsumexp(log_b[:, None, :] + g[:, None, :] / eps + k, dim=2)
            g = -eps * torch.logsumexp(log_a[:, :, None] + f[:, :, None] / eps + k, dim=1)
    return log_a[:, :, None] + log_b[:, None, :] + (f[:, :, None] + g[:, None, :]) / eps + k


#: Kernel log-values down to -600 are representable in float64 (its smallest normal is e^-708).
_KERNEL_LOG_MIN = 600.0


def _sinkhorn_kernel(k: Tensor, log_a: Tensor, log_b: Tensor, eps: float, iterations: int) -> tuple[Tensor, Tensor]:
    """The log-domain Sinkhorn updates computed as kernel products (``bmm``), in float64.

    ``f_i = -eps log sum_j K_ij exp(h_j)`` with ``K = exp(k)`` formed once and the
    exponent shifted by its (detached) maximum, so each half-step is one batched
    matrix-vector product instead of a log-sum-exp over ``(B,M,M)``. Every row and
    column of ``K`` holds a 1 (the cost of a particle to itself is 0) and no entry
    is below ``e^-600``, so no sum underflows.
    """
    dt = log_a.dtype
    kd = torch.exp(k.to(torch.float64))
    kt = kd.transpose(1, 2)
    la, lb = log_a.to(torch.float64), log_b.to(torch.float64)
    f = torch.zeros_like(la)
    g = torch.zeros_like(lb)
    for _ in range(iterations):
        h = lb + g / eps
        hmax = h.detach().amax(dim=-1, keepdim=True)
        f = -eps * (torch.log(torch.bmm(kd, torch.exp(h - hmax)[..., None])[..., 0]) + hmax)
        h = la + f / eps
        hmax = h.detach().amax(dim=-1, keepdim=True)
        g = -eps * (torch.log(torch.bmm(kt, torch.exp(h - hmax)[..., None])[..., 0]) + hmax)
    return f.to(dt), g.to(dt)


def ot_resample(
    particles: Tensor,
    log_weights: Tensor,
    epsilon: float = 0.5,
    iterations: int = 50,
) -> tuple[Tensor, Tensor]:
    """Optimal-transport resampling (Corenflos et al. 2021), differentiable and deterministic.

    ``x~_j = M sum_i P_ij x_i`` with ``P`` the Sinkhorn plan of
    :func:`sinkhorn_plan`: each new particle is a convex combination of the
    old ones, and the new cloud, equally weighted, has the weighted mean of
    the old one exactly (up to the row-marginal error of the last iteration).

    Args:
        particles: ``(B,M,D)``.
        log_weights: ``(B,M)``.
        epsilon, iterations: see :func:`sinkhorn_plan`.

    Returns:
        ``(particles (B,M,D), log_weights (B,M))`` with uniform log-weights ``-log M``.

    Raises:
        ValueError: as :func:`sinkhorn_plan`.
    """
    x, lw = _check_cloud(particles, log_weights)
    m = x.shape[1]
    log_p = sinkhorn_plan(x, lw, epsilon=epsilon, iterations=iterations)
    # columns of P sum to 1/M: normalise each column to a convex combination
    coef = torch.softmax(log_p, dim=1)  # (B,M_i,M_j)
    new_x = torch.einsum("bij,bid->bjd", coef, x)
    return new_x, torch.full(lw.shape, -math.log(m), dtype=lw.dtype, device=lw.device)


def mixture_likelihood_loss(
    particles: Tensor,
    weights: Tensor,
    target: Tensor,
    bandwidth: float | Tensor = 1.0,
    valid: Tensor | None = None,
    log: bool = False,
) -> Tensor:
    """Negative log-likelihood of ``target`` under the particle mixture (Jonschkowski et al. 2018).

    ``-log sum_i w_i N(target; x_i[:K], bandwidth^2 I_K)`` with ``K`` the size of
    ``target``'s last dimension (so a position-velocity filter is scored on its
    position), averaged over the valid entries.

    Args:
        particles: ``(...,M,D)`` particles (e.g. ``(B,T,M,D)`` from ``TrackResult``), pixels.
        weights: ``(...,M)`` weights (or log-weights with ``log=True``).
        target: ``(...,K)`` true states, ``K <= D``, pixels.
        bandwidth: standard deviation of each mixture component, pixels (> 0).
        valid: optional ``(...)`` bool mask of the entries to average.
        log: whether ``weights`` holds log-weights.

    Returns:
        A scalar tensor (0 when no entry is valid, or there is none).

    Raises:
        ValueError: non-finite particles; in an entry that counts (``valid``, or every
            entry without it) a non-finite target or weights outside the tracking
            package's input rule (NaN, ``+inf``, negative, or no positive weight). The
            entries that do not count may hold anything.
    """
    x = check_shape("particles", particles, ["...", "M", "D"], expected="(...,M,D)")
    w = check_shape("weights", weights, ["...", "M"], expected="(...,M)")
    y = check_shape("target", target, ["...", "K"], expected="(...,K)")
    for name, t in (("particles", x), ("weights", w), ("target", y)):
        check_floating(name, t)
    lead = tuple(x.shape[:-2])
    if tuple(w.shape) != lead + (x.shape[-2],):
        raise ValueError(f"weights: expected {lead + (x.shape[-2],)} to match particles, got {tuple(w.shape)}")
    k = y.shape[-1]
    if tuple(y.shape[:-1]) != lead or k > x.shape[-1] or k < 1:
        raise ValueError(f"target: expected {lead + ('K',)} with 1 <= K <= {x.shape[-1]}, got {tuple(y.shape)}")
    if x.shape[-2] == 0:
        raise ValueError("particles: expected at least one particle (M >= 1)")
    if w.dtype != x.dtype:
        raise TypeError(f"weights: expected the particles' dtype {x.dtype}, got {w.dtype}")
    for name, t in (("weights", w), ("target", y)):
        if t.device != x.device:
            raise ValueError(f"{name}: expected the particles' device {x.device}, got {t.device}")
    y = y.to(x.dtype)
    if valid is None:
        v = torch.ones(lead, dtype=torch.bool, device=x.device)
    else:
        v = check_shape("valid", valid, list(lead), expected=str(lead))
        if v.dtype != torch.bool:
            raise TypeError(f"valid: expected a bool tensor, got {v.dtype}")
        if v.device != x.device:
            raise ValueError(f"valid: expected the particles' device {x.device}, got {v.device}")
    bw = torch.as_tensor(bandwidth, dtype=x.dtype, device=x.device)
    bwd = bw.detach()
    if not bool(((bwd > 0) & (bwd * bwd >= torch.finfo(x.dtype).tiny) & (bwd < torch.inf)).all()):
        raise ValueError(f"bandwidth: expected a positive finite value (squared, normal in {x.dtype}), got {bandwidth}")
    check_finite("particles", x.detach())
    # the entries that count must be valid mixtures at finite targets; the others may hold anything
    vm = v[..., None]
    if not bool(torch.isfinite(torch.where(vm, y.detach(), torch.zeros_like(y))).all()):
        raise ValueError("target: expected finite values where valid, got NaN or inf")
    wd = torch.where(vm, w.detach(), torch.zeros_like(w) if log else torch.ones_like(w))
    if wd.numel():
        hi = wd.amax(dim=-1)  # NaN where the row holds a NaN
        ok = torch.isfinite(hi).all() if log else (wd.amin() >= 0) & ((hi > 0) & (hi < torch.inf)).all()
        if not bool(ok):
            _refuse_weights("weights", wd, log=log)
    lw = w if log else torch.log(w)
    lw = _normalize(torch.where(vm, lw, torch.zeros_like(lw)))
    d = x[..., :k] - torch.where(vm, y, torch.zeros_like(y))[..., None, :]
    log_n = -0.5 * (d * d).sum(dim=-1) / bw**2 - k * torch.log(bw) - 0.5 * k * math.log(2 * math.pi)
    nll = -torch.logsumexp(lw + log_n, dim=-1)  # (...)
    if valid is None:
        return nll.mean() if nll.numel() else torch.zeros((), dtype=x.dtype, device=x.device)
    v = v & torch.isfinite(nll)
    n = v.sum()
    return torch.where(v, nll, torch.zeros_like(nll)).sum() / n.clamp_min(1).to(nll.dtype)
