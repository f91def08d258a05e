"""Hostile-input probes of ``dkpos.tracking``'s resampling: the hard resamplers and the differentiable ones.

The rows of section 3 of the reliability probe (``shared/notes/reliability-probe.md``: resampling
NaN/inf weights, ``normalize_log_weights(NaN)``, ``ot_resample`` NaN particles), and the rest of each
fault class: every resampler, NaN/inf/empty/wrong-dtype/wrong-device input. The rule they check is
the one stated in the ``dkpos.tracking`` package docstring.
"""

from __future__ import annotations

import torch

from tests.reliability._probe import register

AREA = "tracking"
NAN, INF = float("nan"), float("inf")
RESAMPLER_NAMES = ("systematic", "stratified", "multinomial", "residual")


# --------------------------------------------------------------------------- resampling


def _resampler(name: str):
    from dkpos.tracking import RESAMPLERS

    return RESAMPLERS[name]


def _indices_ok(w: torch.Tensor):
    """Indices in ``[0, M)`` that pick only particles of positive weight."""

    def ok(idx: torch.Tensor) -> bool:
        m = w.shape[-1]
        if idx.shape != w.shape or idx.dtype != torch.int64:
            return False
        if idx.numel() == 0:
            return True
        return bool(((idx >= 0) & (idx < m)).all()) and bool((w.gather(-1, idx) > 0).all())

    return ok


for _name in RESAMPLER_NAMES:
    for _label, _bad in (("NaN", NAN), ("+inf", INF)):

        def _probe(name=_name, bad=_bad):
            w = torch.rand(3, 6, generator=torch.Generator().manual_seed(0))
            w[1, 2] = bad
            return _resampler(name)(w)

        register(AREA, f"resample_{_name} with a {_label} weight", names="weights")(_probe)

    register(AREA, f"resample_{_name} with a row of all-zero weights", names="weights")(
        lambda name=_name: _resampler(name)(torch.tensor([[0.2, 0.8, 0.0], [0.0, 0.0, 0.0]]))
    )
    register(AREA, f"resample_{_name} with an empty batch (0,5)", ok=lambda i: i.shape == (0, 5))(
        lambda name=_name: _resampler(name)(torch.zeros(0, 5))
    )
    register(AREA, f"resample_{_name} with M = 1", ok=lambda i: i.tolist() == [[0], [0]])(
        lambda name=_name: _resampler(name)(torch.tensor([[0.3], [2.0]]))
    )
    register(AREA, f"resample_{_name} with int64 weights", names="weights")(
        lambda name=_name: _resampler(name)(torch.ones(2, 4, dtype=torch.int64))
    )
    _w_big = torch.tensor([[1e38, 3e38, 1e38, 0.0]], dtype=torch.float32)  # the total overflows float32
    register(AREA, f"resample_{_name} with finite weights whose total overflows", ok=_indices_ok(_w_big))(
        lambda name=_name, w=_w_big: _resampler(name)(w)
    )
    _w_tiny = torch.tensor([[1e-45, 0.0, 2e-45, 0.0]], dtype=torch.float32)  # subnormal weights
    register(AREA, f"resample_{_name} with subnormal weights", ok=_indices_ok(_w_tiny))(
        lambda name=_name, w=_w_tiny: _resampler(name)(w)
    )
    register(AREA, f"resample_{_name} with NaN uniforms", names="u")(
        lambda name=_name: _resampler(name)(
            torch.ones(2, 4), u=torch.full((2, 4) if name != "systematic" else (2,), NAN)
        )
    )


@register(AREA, "effective_sample_size with a NaN weight", names="weights")
def _():
    from dkpos.tracking import effective_sample_size

    return effective_sample_size(torch.tensor([[0.5, NAN, 0.5]]))


@register(AREA, "effective_sample_size with a +inf weight", names="weights")
def _():
    from dkpos.tracking import effective_sample_size

    return effective_sample_size(torch.tensor([[0.5, INF, 0.5]]))


@register(AREA, "effective_sample_size with a negative weight", names="weights")
def _():
    from dkpos.tracking import effective_sample_size

    return effective_sample_size(torch.tensor([[0.5, -1.0, 0.5]]))


@register(AREA, "effective_sample_size(log=True) with a NaN log-weight", names="weights")
def _():
    from dkpos.tracking import effective_sample_size

    return effective_sample_size(torch.tensor([[0.0, NAN, -1.0]]), log=True)


@register(AREA, "effective_sample_size(log=True) with a +inf log-weight", names="weights")
def _():
    from dkpos.tracking import effective_sample_size

    return effective_sample_size(torch.tensor([[0.0, INF, -1.0]]), log=True)


@register(
    AREA,
    "effective_sample_size of a row with no mass is 0, beside a healthy row",
    ok=lambda e: e.tolist() == [0.0, 2.0],
)
def _():
    from dkpos.tracking import effective_sample_size

    return effective_sample_size(torch.tensor([[-INF, -INF], [0.0, 0.0]]), log=True)


@register(AREA, "effective_sample_size with an empty batch", ok=lambda e: e.shape == (0,))
def _():
    from dkpos.tracking import effective_sample_size

    return effective_sample_size(torch.zeros(0, 4))


@register(AREA, "normalize_log_weights(NaN)", names="log_weights")
def _():
    from dkpos.tracking import normalize_log_weights

    return normalize_log_weights(torch.tensor([[0.0, NAN, -1.0]]))


@register(AREA, "normalize_log_weights with a +inf log-weight", names="log_weights")
def _():
    from dkpos.tracking import normalize_log_weights

    return normalize_log_weights(torch.tensor([[0.0, INF, -1.0]]))


@register(AREA, "normalize_log_weights with a row of all -inf names the row", names="log_weights[1]")
def _():
    from dkpos.tracking import normalize_log_weights

    return normalize_log_weights(torch.tensor([[0.0, -1.0, -INF], [-INF, -INF, -INF]]))


@register(AREA, "normalize_log_weights with M = 0", names="log_weights")
def _():
    from dkpos.tracking import normalize_log_weights

    return normalize_log_weights(torch.zeros(2, 0))


@register(
    AREA,
    "normalize_log_weights on log-weights that all underflow",
    ok=lambda o: bool(torch.isfinite(o).all()) and abs(float(torch.logsumexp(o, -1))) < 1e-9,
)
def _():
    from dkpos.tracking import normalize_log_weights

    return normalize_log_weights(torch.tensor([[-1e4, -1e4 - 1.0, -1e4 - 2.0]], dtype=torch.float64))


@register(AREA, "normalize_log_weights with an empty batch", ok=lambda o: o.shape == (0, 3))
def _():
    from dkpos.tracking import normalize_log_weights

    return normalize_log_weights(torch.zeros(0, 3))


# --------------------------------------------------------------------------- differentiable resampling


def _cloud(b=2, m=5, d=2, dtype=torch.float64):
    g = torch.Generator().manual_seed(0)
    return torch.randn(b, m, d, generator=g, dtype=dtype), torch.randn(b, m, generator=g, dtype=dtype)


@register(AREA, "ot_resample with NaN particles", names="particles")
def _():
    from dkpos.tracking import ot_resample

    x, lw = _cloud()
    x[1, 2, 0] = NAN
    return ot_resample(x, lw)


@register(AREA, "ot_resample with +inf particles", names="particles")
def _():
    from dkpos.tracking import ot_resample

    x, lw = _cloud()
    x[0, 0, 1] = INF
    return ot_resample(x, lw)


@register(AREA, "ot_resample with NaN log-weights", names="log_weights")
def _():
    from dkpos.tracking import ot_resample

    x, lw = _cloud()
    lw[0, 1] = NAN
    return ot_resample(x, lw)


@register(AREA, "ot_resample with a row of all -inf log-weights", names="log_weights[0]")
def _():
    from dkpos.tracking import ot_resample

    x, lw = _cloud()
    lw[0] = -INF
    return ot_resample(x, lw)


@register(AREA, "ot_resample with an empty batch", ok=lambda r: r[0].shape == (0, 5, 2) and r[1].shape == (0, 5))
def _():
    from dkpos.tracking import ot_resample

    return ot_resample(torch.zeros(0, 5, 2), torch.zeros(0, 5))


@register(AREA, "ot_resample with float64 log-weights and float32 particles", names="log_weights")
def _():
    from dkpos.tracking import ot_resample

    x, lw = _cloud()
    return ot_resample(x.float(), lw)


@register(AREA, "ot_resample with log-weights on another device", names="log_weights")
def _():
    from dkpos.tracking import ot_resample

    x, lw = _cloud()
    return ot_resample(x, lw.to("meta"))


@register(AREA, "sinkhorn_plan with a NaN scale", names="scale")
def _():
    from dkpos.tracking import sinkhorn_plan

    x, lw = _cloud()
    return sinkhorn_plan(x, lw, scale=torch.tensor([1.0, NAN], dtype=torch.float64))


@register(AREA, "sinkhorn_plan with a zero scale", names="scale")
def _():
    from dkpos.tracking import sinkhorn_plan

    x, lw = _cloud()
    return sinkhorn_plan(x, lw, scale=torch.tensor([1.0, 0.0], dtype=torch.float64))


@register(AREA, "sinkhorn_plan with NaN particles", names="particles")
def _():
    from dkpos.tracking import sinkhorn_plan

    x, lw = _cloud()
    x[0, 0, 0] = NAN
    return sinkhorn_plan(x, lw)


@register(
    AREA,
    "sinkhorn_plan with an all-identical cloud",
    ok=lambda p: p.shape == (2, 5, 5) and not bool(torch.isnan(p).any()),
)
def _():
    from dkpos.tracking import sinkhorn_plan

    _, lw = _cloud()
    return sinkhorn_plan(torch.ones(2, 5, 2, dtype=torch.float64), lw)


@register(AREA, "soft_resample with NaN particles", names="particles")
def _():
    from dkpos.tracking import soft_resample

    x, lw = _cloud()
    x[1, 0, 0] = NAN
    return soft_resample(x, lw)


@register(AREA, "soft_resample with NaN log-weights", names="log_weights")
def _():
    from dkpos.tracking import soft_resample

    x, lw = _cloud()
    lw[1, 0] = NAN
    return soft_resample(x, lw)


@register(AREA, "soft_resample with +inf log-weights", names="log_weights")
def _():
    from dkpos.tracking import soft_resample

    x, lw = _cloud()
    lw[1, 0] = INF
    return soft_resample(x, lw)


@register(AREA, "soft_resample with a NaN alpha", names="alpha")
def _():
    from dkpos.tracking import soft_resample

    x, lw = _cloud()
    return soft_resample(x, lw, alpha=NAN)


@register(
    AREA,
    "soft_resample with zero-weight particles and alpha 0.01",
    ok=lambda r: bool(torch.isfinite(r[0]).all()) and bool(torch.isfinite(r[1].amax(-1)).all()),
)
def _():
    from dkpos.tracking import soft_resample

    x, lw = _cloud(b=64, m=6)
    lw[:, 1:] = -INF  # one particle carries all the weight
    return soft_resample(x, lw, alpha=0.01, method="multinomial", generator=torch.Generator().manual_seed(0))


@register(AREA, "soft_resample with an empty batch", ok=lambda r: r[0].shape == (0, 4, 2))
def _():
    from dkpos.tracking import soft_resample

    return soft_resample(torch.zeros(0, 4, 2), torch.zeros(0, 4))


@register(AREA, "mixture_likelihood_loss with NaN particles", names="particles")
def _():
    from dkpos.tracking import mixture_likelihood_loss

    x, lw = _cloud()
    x[0, 1, 1] = NAN
    return mixture_likelihood_loss(x, lw.exp(), torch.zeros(2, 2, dtype=torch.float64))


@register(AREA, "mixture_likelihood_loss with NaN weights", names="weights")
def _():
    from dkpos.tracking import mixture_likelihood_loss

    x, lw = _cloud()
    w = lw.exp()
    w[1, 1] = NAN
    return mixture_likelihood_loss(x, w, torch.zeros(2, 2, dtype=torch.float64))


@register(AREA, "mixture_likelihood_loss with a row of zero weights where valid", names="weights[1]")
def _():
    from dkpos.tracking import mixture_likelihood_loss

    x, lw = _cloud()
    w = lw.exp()
    w[1] = 0.0
    return mixture_likelihood_loss(x, w, torch.zeros(2, 2, dtype=torch.float64))


@register(AREA, "mixture_likelihood_loss with a NaN target where valid", names="target")
def _():
    from dkpos.tracking import mixture_likelihood_loss

    x, lw = _cloud()
    return mixture_likelihood_loss(x, lw.exp(), torch.tensor([[0.0, 0.0], [NAN, 0.0]], dtype=torch.float64))


@register(
    AREA,
    "mixture_likelihood_loss ignores a NaN target and zero weights where not valid",
    ok=lambda v: bool(torch.isfinite(v)),
)
def _():
    from dkpos.tracking import mixture_likelihood_loss

    x, lw = _cloud()
    w = lw.exp()
    w[1] = 0.0
    y = torch.tensor([[0.0, 0.0], [NAN, 0.0]], dtype=torch.float64)
    return mixture_likelihood_loss(x, w, y, valid=torch.tensor([True, False]))


@register(AREA, "mixture_likelihood_loss with an infinite bandwidth", names="bandwidth")
def _():
    from dkpos.tracking import mixture_likelihood_loss

    x, lw = _cloud()
    return mixture_likelihood_loss(x, lw.exp(), torch.zeros(2, 2, dtype=torch.float64), bandwidth=INF)


@register(AREA, "mixture_likelihood_loss on an empty batch is 0", ok=lambda v: float(v) == 0.0)
def _():
    from dkpos.tracking import mixture_likelihood_loss

    return mixture_likelihood_loss(torch.zeros(0, 4, 2), torch.full((0, 4), 0.25), torch.zeros(0, 2))
