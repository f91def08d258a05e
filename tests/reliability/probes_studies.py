"""Hostile-input probes of ``dkpos.studies``: the distal-tip measurement and tracker, the accuracy study.

The rule they check is ``dkpos.tracking``'s input rule (its package docstring), with the study's
own: a candidate blob that is not finite is no candidate (``track_distal``), and ``radial_correction``
takes a NaN point to NaN but refuses non-finite parameters (anchor, offsets).
"""

from __future__ import annotations

import torch

from tests.reliability._probe import register

AREA = "studies"
NAN = float("nan")


def _tips(b=2, t=4, k=3):
    g = torch.Generator().manual_seed(0)
    c = 300 + 10 * torch.randn(b, t, k, 2, generator=g)
    return c, torch.ones(b, t, k, dtype=torch.bool), torch.zeros(b, 2)


@register(AREA, "track_distal with a NaN anchor", names="anchor")
def _():
    from dkpos.studies.distal import track_distal

    c, ok, a = _tips()
    a[1, 0] = NAN
    return track_distal(c, ok, a)


@register(
    AREA,
    "track_distal with NaN candidates (missing ones)",
    ok=lambda r: bool(torch.isfinite(r.center).all()) and not r.observed[1].any(),
)
def _():
    from dkpos.studies.distal import track_distal

    c, ok, a = _tips()
    c[1] = NAN
    return track_distal(c, ok, a, generator=torch.Generator().manual_seed(0))


@register(
    AREA, "track_distal with no candidates (K = 0)", ok=lambda r: r.center.shape == (2, 4, 2) and not r.tracked.any()
)
def _():
    from dkpos.studies.distal import track_distal

    return track_distal(torch.zeros(2, 4, 0, 2), torch.zeros(2, 4, 0, dtype=torch.bool), torch.zeros(2, 2))


@register(AREA, "track_distal with an empty batch", ok=lambda r: r.center.shape == (0, 4, 2))
def _():
    from dkpos.studies.distal import track_distal

    return track_distal(torch.zeros(0, 4, 3, 2), torch.zeros(0, 4, 3, dtype=torch.bool), torch.zeros(0, 2))


@register(AREA, "track_distal with anchor on another device", names="anchor")
def _():
    from dkpos.studies.distal import track_distal

    c, ok, a = _tips()
    return track_distal(c, ok, a.to("meta"))


@register(AREA, "track_distal_masks with a NaN anchor", names="anchor")
def _():
    from dkpos.studies.distal import track_distal_masks

    return track_distal_masks(torch.zeros(1, 3, 1, 8, 8, dtype=torch.bool), torch.tensor([[NAN, 0.0]]))


@register(AREA, "radial_correction with a NaN offset", names="along")
def _():
    from dkpos.studies.distal import radial_correction

    return radial_correction(torch.ones(2, 3, 2), torch.zeros(2, 2), NAN, 0.0)


@register(AREA, "radial_correction with a NaN anchor", names="anchor")
def _():
    from dkpos.studies.distal import radial_correction

    return radial_correction(torch.ones(2, 3, 2), torch.tensor([[0.0, 0.0], [NAN, 0.0]]), 1.0, 0.0)


@register(
    AREA,
    "radial_correction maps a NaN point to NaN and leaves the others finite",
    ok=lambda p: bool(torch.isnan(p[0, 1]).all()) and bool(torch.isfinite(p[0, [0, 2]]).all()),
)
def _():
    from dkpos.studies.distal import radial_correction

    pts = torch.ones(1, 3, 2)
    pts[0, 1] = NAN
    return radial_correction(pts, torch.zeros(1, 2), 1.0, 2.0)


@register(AREA, "blob_tips with an empty batch", ok=lambda r: r[0].shape == (0, 3, 8, 2))
def _():
    from dkpos.studies.distal import blob_tips

    return blob_tips(torch.zeros(0, 3, 1, 8, 8, dtype=torch.bool), torch.zeros(0, 2), 2.0)


@register(AREA, "blob_tips with a NaN radius", names="radius")
def _():
    from dkpos.studies.distal import blob_tips

    return blob_tips(torch.zeros(1, 3, 1, 8, 8, dtype=torch.bool), torch.zeros(1, 2), NAN)


@register(AREA, "calibrate_tip_model with float valid", names="valid")
def _():
    from dkpos.studies.distal import calibrate_tip_model

    tips = torch.ones(1, 3, 2)
    return calibrate_tip_model(tips, torch.ones(1, 3), tips + 1, torch.zeros(1, 2))


@register(AREA, "calibrate_tip_model with a NaN anchor", names="anchor")
def _():
    from dkpos.studies.distal import calibrate_tip_model

    tips = torch.ones(1, 3, 2)
    return calibrate_tip_model(tips, torch.ones(1, 3, dtype=torch.bool), tips + 1, torch.tensor([[NAN, 0.0]]))


@register(
    AREA,
    "distal_blob with a NaN candidate marked valid picks a finite one",
    ok=lambda r: bool(torch.isfinite(r[0]).all()) and r[0][0, 0].tolist() == [5.0, 5.0],
)
def _():
    from dkpos.studies.tracking_accuracy import distal_blob

    c = torch.tensor([[[[NAN, 1.0], [5.0, 5.0]]]])
    return distal_blob(c, torch.ones(1, 1, 2, dtype=torch.bool), torch.zeros(1, 2))


@register(AREA, "distal_blob with no candidates (K = 0)", ok=lambda r: r[0].shape == (1, 3, 2) and not r[1].any())
def _():
    from dkpos.studies.tracking_accuracy import distal_blob

    return distal_blob(torch.zeros(1, 3, 0, 2), torch.zeros(1, 3, 0, dtype=torch.bool), torch.zeros(1, 2))


@register(AREA, "distal_blob with float candidate_valid", names="candidate_valid")
def _():
    from dkpos.studies.tracking_accuracy import distal_blob

    return distal_blob(torch.zeros(1, 3, 2, 2), torch.ones(1, 3, 2), torch.zeros(1, 2))
