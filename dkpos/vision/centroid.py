"""Centroids: of a mask (motion blobs, the tracker's observations) and the paper's grey-weighted target centroid.

The paper's TC equation (section "Target centroid") sums, over the bounding
rows ``ib..ie`` and columns ``jb..je`` of the target region, the pixel
coordinates weighted by their grey values ``p_ij`` above an adaptive
threshold ``T``. We use the usual thresholded grey-centroid form

    u = sum_ij j * w_ij / sum_ij w_ij,   v = sum_ij i * w_ij / sum_ij w_ij,
    w_ij = max(s * (p_ij - T), 0)

with ``T`` the Otsu threshold of the grey values inside the box (adaptive
per image; placed half a grey level above Otsu's last background level) and
``s = +1`` for a target brighter than its surroundings, ``-1`` for a darker
one (``polarity="auto"`` compares the region's mean with the rest of the box). The soft mode replaces ``max(., 0)`` by
``tau * softplus(. / tau)``, differentiable in the grey values.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from dkpos._checks import check_finite, check_number, check_same_device, check_same_shape, check_shape
from dkpos.vision._util import as_hard_mask, check_image, check_mask, check_temperature
from dkpos.vision.components import largest_component
from dkpos.vision.segment import otsu_from_histogram

__all__ = ["mask_centroid", "target_centroid", "bounding_box", "observations_from_masks"]


def _float_dtype(*xs: Tensor) -> torch.dtype:
    for x in xs:
        if x.is_floating_point():
            return x.dtype
    return torch.get_default_dtype()


def mask_centroid(mask: Tensor) -> tuple[Tensor, Tensor]:
    """Centroid of each mask, weighted by the mask values.

    Args:
        mask: ``(B,1,H,W)`` bool (hard) or floating weights >= 0 (soft; differentiable;
            a NaN or infinite weight counts as 0, with zero gradient).

    Returns:
        ``(uv, valid)``: ``uv`` ``(B,2)`` pixels, ``u`` = column, ``v`` = row
        (pixel centres at integer coordinates); ``valid`` ``(B,)`` bool, False
        for an empty mask, whose ``uv`` is 0 (never NaN).
    """
    mask = check_mask("mask", mask)
    dt = _float_dtype(mask)
    w = mask.to(dt)[:, 0]
    if mask.is_floating_point():
        w = torch.where(torch.isfinite(w), w, torch.zeros_like(w))  # zero gradient there: no NaN reaches the rest
    h, wd = w.shape[-2:]
    rows = torch.arange(h, dtype=dt, device=w.device)
    cols = torch.arange(wd, dtype=dt, device=w.device)
    total = w.sum(dim=(-2, -1))
    su = (w.sum(dim=-2) * cols).sum(-1)
    sv = (w.sum(dim=-1) * rows).sum(-1)
    valid = total > 0
    safe = torch.where(valid, total, torch.ones_like(total))
    uv = torch.stack([su / safe, sv / safe], dim=-1) * valid[:, None]
    return uv, valid


def bounding_box(mask: Tensor) -> tuple[Tensor, Tensor]:
    """Bounding rows and columns of each hard mask.

    Args:
        mask: ``(B,1,H,W)`` bool (floating: ``> 0.5``).

    Returns:
        ``(box, valid)``: ``box`` ``(B,4)`` int64 ``(row_min, row_max, col_min, col_max)``
        inclusive (the paper's ``ib, ie, jb, je``; zeros when empty); ``valid`` ``(B,)``.
    """
    mask = check_mask("mask", mask)
    m = as_hard_mask(mask)[:, 0]
    h, w = m.shape[-2:]
    rows_any = m.any(dim=-1)  # (B,H)
    cols_any = m.any(dim=-2)  # (B,W)
    valid = rows_any.any(dim=-1)
    ar_h = torch.arange(h, device=m.device)
    ar_w = torch.arange(w, device=m.device)
    big = max(h, w) + 1
    r0 = torch.where(rows_any, ar_h, big).amin(-1)
    r1 = torch.where(rows_any, ar_h, -1).amax(-1)
    c0 = torch.where(cols_any, ar_w, big).amin(-1)
    c1 = torch.where(cols_any, ar_w, -1).amax(-1)
    box = torch.stack([r0, r1, c0, c1], dim=-1) * valid[:, None]
    return box, valid


def target_centroid(
    gray: Tensor,
    mask: Tensor,
    threshold: float | Tensor | None = None,
    polarity: str = "auto",
    temperature: float | None = None,
) -> tuple[Tensor, Tensor]:
    """The paper's grey-weighted target centroid TC inside the region's bounding box.

    Args:
        gray: ``(B,1,H,W)`` grey image: uint8 in [0,255] or floating in [0,1]
            (floating input is differentiable).
        mask: ``(B,1,H,W)`` target region (bool, or floating taken as ``> 0.5``);
            only its bounding rows/columns are used, as in the paper.
        threshold: ``None`` (default) for the adaptive threshold T, the Otsu
            threshold of the grey values inside each box; or a fixed finite T
            (float or ``(B,)`` tensor) in the units of ``gray``.
        polarity: ``"bright"`` (weights ``p - T``), ``"dark"`` (``T - p``), or
            ``"auto"`` (bright iff the region's mean grey is at least the mean of
            the rest of its box).
        temperature: ``None`` for the hard weights ``max(., 0)``; otherwise the
            softplus temperature, in the units of ``gray``.

    A non-finite grey pixel (NaN: no reading) takes no part: it is left out of
    the Otsu histogram and of the polarity means and gets weight 0.

    Returns:
        ``(uv, valid)``: ``uv`` ``(B,2)`` pixels (u = column, v = row); ``valid``
        ``(B,)`` bool, False when the mask is empty or no pixel of the box has
        a positive weight (then ``uv`` is 0).
    """
    gray = check_image("gray", gray, 1)
    mask = check_mask("mask", mask)
    check_same_shape(expected="(B,1,H,W)", gray=gray, mask=mask)
    check_same_device("gray", gray, mask=mask)
    if polarity not in ("auto", "bright", "dark"):
        raise ValueError(f"polarity: expected 'auto', 'bright' or 'dark', got {polarity!r}")
    tau = check_temperature(temperature)
    if gray.dtype == torch.bool:
        raise TypeError("gray: expected a numeric image, got bool")
    if threshold is not None and not isinstance(threshold, Tensor):
        check_number("threshold", threshold)
    elif isinstance(threshold, Tensor):
        if threshold.dim() > 1 or (threshold.dim() == 1 and threshold.shape[0] != gray.shape[0]):
            check_shape("threshold", threshold, [gray.shape[0]], expected=f"a number or ({gray.shape[0]},)")
        check_same_device("gray", gray, threshold=threshold)
        check_finite("threshold", threshold)
    dt = _float_dtype(gray)
    g = gray.to(dt)[:, 0]
    b, h, w = g.shape
    reading = None  # (B,H,W) bool where the grey value is finite; None: all are
    if gray.is_floating_point():
        fin = torch.isfinite(g)
        if not bool(fin.all()):
            reading = fin
            g = torch.where(fin, g, torch.zeros_like(g))  # replaced before the arithmetic: no NaN in backward
    box, valid = bounding_box(mask)
    # only the rows and columns of some sample's box take part: cut the images to their union (whole pixels
    # only, so every sum below is the same as on the whole frame)
    r0, r1, c0, c1 = 0, h, 0, w
    if bool(valid.any()):
        vb = box[valid]
        r0, r1 = int(vb[:, 0].min()), int(vb[:, 1].max()) + 1
        c0, c1 = int(vb[:, 2].min()), int(vb[:, 3].max()) + 1
        g, mask = g[:, r0:r1, c0:c1], mask[..., r0:r1, c0:c1]
        reading = None if reading is None else reading[:, r0:r1, c0:c1]
        h, w = r1 - r0, c1 - c0
    rows = torch.arange(r0, r1, device=g.device)
    cols = torch.arange(c0, c1, device=g.device)
    in_r = (rows[None] >= box[:, 0:1]) & (rows[None] <= box[:, 1:2])
    in_c = (cols[None] >= box[:, 2:3]) & (cols[None] <= box[:, 3:4])
    inbox = (in_r[:, :, None] & in_c[:, None, :]) & valid[:, None, None]
    if reading is not None:
        inbox = inbox & reading
    scale = 255.0 if gray.is_floating_point() else 1.0
    if threshold is None:
        q = (g.detach() * scale).round().clamp(0, 255).long()
        hist = torch.zeros(b, 256, dtype=torch.float64, device=g.device)
        hist.scatter_add_(1, q.reshape(b, h * w), inbox.reshape(b, h * w).to(torch.float64))
        # half a level above Otsu's last background level: x > t <=> x > otsu on grey levels, and both
        # classes get non-zero weights (bright: p - t, dark: t - p)
        t = (otsu_from_histogram(hist).to(dt) + 0.5) / scale
    else:
        t = torch.as_tensor(threshold, dtype=dt, device=g.device).expand(b)
    m = as_hard_mask(mask)[:, 0] & inbox
    if polarity == "auto":
        n_in = m.sum((-2, -1)).clamp(min=1)
        rest = inbox & ~m
        n_out = rest.sum((-2, -1))
        mean_in = (g.detach() * m).sum((-2, -1)) / n_in
        mean_out = (g.detach() * rest).sum((-2, -1)) / n_out.clamp(min=1)
        sign = torch.where((n_out == 0) | (mean_in >= mean_out), 1.0, -1.0).to(dt)
    else:
        sign = torch.full((b,), 1.0 if polarity == "bright" else -1.0, dtype=dt, device=g.device)
    z = sign[:, None, None] * (g - t[:, None, None])
    wgt = torch.relu(z) if tau is None else tau * F.softplus(z / tau)
    wgt = wgt * inbox
    total = wgt.sum((-2, -1))
    su = (wgt.sum(-2) * cols.to(dt)).sum(-1)
    sv = (wgt.sum(-1) * rows.to(dt)).sum(-1)
    ok = valid & (total > 0)
    safe = torch.where(ok, total, torch.ones_like(total))
    uv = torch.stack([su / safe, sv / safe], -1) * ok[:, None]
    return uv, ok


def observations_from_masks(masks: Tensor, connectivity: int = 8) -> tuple[Tensor, Tensor]:
    """The particle filter's observation per frame: the centroid of the largest motion blob.

    Args:
        masks: ``(B,T,1,H,W)`` motion masks: bool (hard), or float in [0,1]
            (soft: the blob is the largest component of ``mask > 0.5`` and its
            centroid is weighted by the soft values, so it is differentiable).
        connectivity: 8 (default) or 4, for the components.

    Returns:
        ``(uv (B,T,2) float pixels (u = column, v = row), valid (B,T) bool)``;
        ``valid`` is False for frames without motion (their ``uv`` is 0), and for frames of
        0 pixels. A soft mask with values outside [0, 1] (NaN included) raises ``ValueError``.
    """
    mk = check_shape("masks", masks, ["B", "T", 1, "H", "W"], expected="(B,T,1,H,W)")
    if mk.dtype != torch.bool and not mk.is_floating_point():
        raise TypeError(f"masks: expected a bool or floating tensor, got {mk.dtype}")
    b, t, _, h, w = mk.shape
    if mk.is_floating_point() and mk.numel():
        lo, hi = torch.aminmax(mk.detach())
        if not bool((lo >= 0) & (hi <= 1)):  # NaN fails both
            raise ValueError(f"masks: expected soft values in [0, 1], got values in [{float(lo)}, {float(hi)}]")
    if b * t * h * w == 0:  # no frame, or frames without pixels: no motion anywhere
        dt = mk.dtype if mk.is_floating_point() else torch.get_default_dtype()
        return torch.zeros(b, t, 2, dtype=dt, device=mk.device), torch.zeros(b, t, dtype=torch.bool, device=mk.device)
    flat = mk.reshape(b * t, 1, h, w)
    uv, ok = mask_centroid(largest_component(flat, connectivity=connectivity))
    if mk.is_floating_point():
        uv = uv.to(mk.dtype)
    return uv.reshape(b, t, 2), ok.reshape(b, t)
