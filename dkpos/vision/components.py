"""Connected components of binary masks, batched (paper, "threshold segmentation" -> target region).

Algorithm: label equivalence over horizontal runs. Every row of every image
is cut into runs of foreground pixels (trivially connected); two runs in
neighbouring rows touch iff one of them has a start pixel whose upper or
lower neighbours (three of them for 8-connectivity, one for 4) hit the other,
so scanning the run starts enumerates every touching pair. Each run starts
as its own root (its raster index over the whole batch); each round hooks,
for every touching pair, the larger of the two roots onto the smaller
(``scatter_reduce`` amin) and compresses every pointer to its root (pointer
jumping until stable); rounds repeat until every pair shares a root. There is
no fixed iteration count, so long thin shapes (spirals, one-pixel lines) come
out whole; the rounds grow with the logarithm of a component's run count in
practice, not with its length.

The root of a component is its first run in raster order, so numbering the
roots of each image in raster order gives exactly ``scipy.ndimage.label``'s
labels (and ``cv2.connectedComponents``'s).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from dkpos._checks import check_floating, check_shape
from dkpos.vision._util import as_hard_mask, check_mask

__all__ = [
    "connected_components",
    "largest_component",
    "largest_runs",
    "component_runs",
    "paint_runs",
    "sparse_pixel_roots",
    "component_touching",
    "soft_component_weights",
    "Runs",
]


def _check_connectivity(connectivity: object) -> int:
    if connectivity not in (4, 8) or isinstance(connectivity, bool):
        raise ValueError(f"connectivity: expected 4 or 8, got {connectivity!r}")
    return int(connectivity)


class Runs(NamedTuple):
    """Runs of a batch of masks and their components (see :func:`component_runs`)."""

    start: Tensor  #: ``(R,)`` int64 flat index (into ``mask.reshape(-1)``) of each run's first pixel, raster order
    end: Tensor  #: ``(R,)`` int64 flat index of each run's last pixel
    image: Tensor  #: ``(R,)`` int64 image of each run
    root: Tensor  #: ``(R,)`` int64 first run of each run's component

    @property
    def length(self) -> Tensor:
        """``(R,)`` int64 pixels per run."""
        return self.end - self.start + 1


def paint_runs(runs: Runs, values: Tensor, numel: int) -> Tensor:
    """Dense ``(numel,)`` tensor holding ``values[k]`` on the pixels of run ``k`` and 0 elsewhere.

    Difference painting: ``+v`` at each run start, ``-v`` after each run end, then one cumulative sum.
    """
    d = torch.zeros(numel + 1, dtype=values.dtype, device=values.device)
    d.index_put_((runs.start,), values, accumulate=True)
    d.index_put_((runs.end + 1,), -values, accumulate=True)
    return torch.cumsum(d[:numel], 0, dtype=values.dtype)


def _union_find(parent: Tensor, u: Tensor, v: Tensor) -> Tensor:
    while u.numel():
        pu, pv = parent[u], parent[v]
        differ = pu != pv
        if not bool(differ.any()):
            break
        pu, pv = pu[differ], pv[differ]
        u, v = u[differ], v[differ]  # pairs already joined stay joined: drop them
        parent.scatter_reduce_(0, torch.maximum(pu, pv), torch.minimum(pu, pv), reduce="amin")
        while True:  # pointer jumping to the roots
            gp = parent[parent]
            if torch.equal(gp, parent):
                break
            parent = gp
    return parent


def component_runs(mask: Tensor, connectivity: int = 8) -> Runs:
    """Horizontal runs of a batch of hard masks and the component root of each run.

    Args:
        mask: ``(B,1,H,W)`` bool (a floating mask is taken as ``> 0.5``).
        connectivity: 8 (default) or 4.

    Returns:
        :class:`Runs` over ``mask.reshape(-1)``.
    """
    mask = check_mask("mask", mask)
    conn = _check_connectivity(connectivity)
    m = as_hard_mask(mask)
    b, _, h, w = m.shape
    rows = m.reshape(b * h, w)
    # transitions of each row padded with background on both sides: start, end + 1, start, end + 1, ...
    padded = torch.zeros((b * h, w + 2), dtype=torch.bool, device=m.device)
    padded[:, 1 : w + 1] = rows
    trans = torch.ne(padded[:, 1:], padded[:, :-1]).reshape(-1).nonzero().squeeze(1)  # in (B*H, W+1) coordinates
    trans = (trans // (w + 1)) * w + trans % (w + 1)  # -> flat pixel index (end + 1 may sit at column w)
    sp = trans[0::2].contiguous()
    ep = trans[1::2] - 1  # contiguous (a new tensor)
    flat_m = rows.reshape(-1)
    r = sp.numel()
    image = sp // (h * w)
    col = sp % w
    y = (sp // w) % h
    ds = (-1, 0, 1) if conn == 8 else (0,)
    us, qs = [], []
    for d in ds:
        okc = (col + d >= 0) & (col + d < w)
        for dy, ok_row in ((w, y < h - 1), (-w, y > 0)):
            q = (sp + (dy + d)).clamp_(0, max(flat_m.numel() - 1, 0))
            k = (okc & ok_row & flat_m[q]).nonzero().squeeze(1)
            us.append(k)
            qs.append(q[k])
    parent = torch.arange(r, device=m.device)
    if r:
        q = torch.cat(qs)
        v = torch.searchsorted(sp, q, right=True) - 1  # the run holding pixel q
        parent = _union_find(parent, torch.cat(us), v)
    return Runs(start=sp, end=ep, image=image, root=parent)


def connected_components(
    mask: Tensor, connectivity: int = 8, return_num: bool = False
) -> Tensor | tuple[Tensor, Tensor]:
    """Label the connected components of each mask of a batch.

    Args:
        mask: ``(B,1,H,W)`` bool (hard) or floating (soft, taken as ``> 0.5``).
        connectivity: 8 (default, the paper's contour connectivity) or 4.
        return_num: also return the number of components per image.

    Returns:
        ``labels`` ``(B,1,H,W)`` int64, 0 on the background and ``1..K_b`` on the
        components of image ``b``, numbered in raster order of their first
        pixel (identical to ``scipy.ndimage.label``); with ``return_num``,
        ``(labels, num)`` with ``num`` ``(B,)`` int64.
    """
    runs = component_runs(mask, connectivity)
    b, _, h, w = mask.shape
    num = torch.zeros(b, dtype=torch.int64, device=mask.device)
    r = runs.start.numel()
    if r == 0:
        labels = torch.zeros((b, 1, h, w), dtype=torch.int64, device=mask.device)
        return (labels, num) if return_num else labels
    is_root = runs.root == torch.arange(r, device=mask.device)
    rank = torch.cumsum(is_root, 0)  # 1-based global rank of each root
    num = torch.bincount(runs.image[is_root], minlength=b)
    before = torch.cumsum(num, 0) - num  # roots in earlier images
    run_label = rank[runs.root] - before[runs.image]
    labels = paint_runs(runs, run_label, b * h * w).view(b, 1, h, w)
    return (labels, num) if return_num else labels


def largest_component(mask: Tensor, connectivity: int = 8) -> Tensor:
    """Keep only the largest connected component of each mask.

    Ties go to the component that comes first in raster order. An empty mask
    stays empty.

    Args:
        mask: ``(B,1,H,W)`` bool (hard) or floating (soft: components of
            ``mask > 0.5``, NaN never foreground; the soft values are kept on the
            chosen component and zeroed elsewhere, so gradients flow through them).
        connectivity: 8 (default) or 4.

    Returns:
        ``(B,1,H,W)`` of the dtype of ``mask``.
    """
    runs = component_runs(mask, connectivity)
    b, _, h, w = mask.shape
    r = runs.start.numel()
    if r == 0:
        keep = torch.zeros(b * h * w, dtype=torch.bool, device=mask.device)
    else:
        run_keep = largest_runs(runs, b)
        keep = paint_runs(runs, run_keep.to(torch.uint8), b * h * w).view(torch.bool)
    keep = keep.view(b, 1, h, w)
    if mask.dtype == torch.bool:
        return keep
    # where, not a product: a NaN soft value (never foreground) outside the kept component becomes 0
    return torch.where(keep, mask, torch.zeros_like(mask))


def largest_runs(runs: Runs, batch: int) -> Tensor:
    """``(R,)`` bool: the runs of each image's largest component (ties: the first in raster order)."""
    r = runs.start.numel()
    dev = runs.start.device
    if r == 0:
        return torch.zeros(0, dtype=torch.bool, device=dev)
    size = torch.zeros(r, dtype=torch.int64, device=dev)
    size.scatter_add_(0, runs.root, runs.length)  # nonzero only at roots
    pos = torch.arange(r, device=dev)
    # key: larger size first, then earlier root; only roots compete
    key = torch.where(size > 0, size * (r + 1) + (r - pos), torch.zeros_like(size))
    best = torch.zeros(batch, dtype=torch.int64, device=dev)
    best.scatter_reduce_(0, runs.image, key, reduce="amax")
    best_root = r - (best % (r + 1))
    return runs.root == best_root[runs.image]


def sparse_pixel_roots(flat: Tensor, h: int, w: int, connectivity: int = 8) -> Tensor:
    """Components of a sparse pixel set given by its sorted flat indices into a ``(N,H,W)`` batch.

    For masks with few foreground pixels (edge maps): the neighbours are found
    by binary search in ``flat`` instead of scanning dense images.

    Args:
        flat: ``(P,)`` int64, sorted, unique flat indices (image-major, then rows, then columns).
        h, w: image size.
        connectivity: 8 (default) or 4.

    Returns:
        ``(P,)`` int64: for each pixel the position (into ``flat``) of the first
        pixel of its component in raster order.
    """
    conn = _check_connectivity(connectivity)
    n = flat.numel()
    parent = torch.arange(n, device=flat.device)
    if n == 0:
        return parent
    col = flat % w
    row = (flat // w) % h
    us, vs = [], []
    right = ((flat[1:] == flat[:-1] + 1) & (col[:-1] != w - 1)).nonzero().squeeze(1)
    us.append(right)
    vs.append(right + 1)
    last_row = row == h - 1
    offsets = [(w, ~last_row)]
    if conn == 8:
        offsets += [(w + 1, ~last_row & (col != w - 1)), (w - 1, ~last_row & (col != 0))]
    for off, ok in offsets:
        target = flat + off
        pos = torch.searchsorted(flat, target).clamp_(max=n - 1)
        i = (ok & (flat[pos] == target)).nonzero().squeeze(1)
        us.append(i)
        vs.append(pos[i])
    return _union_find(parent, torch.cat(us), torch.cat(vs))


def component_touching(labels: Tensor, touch: Tensor) -> Tensor:
    """The largest labelled component of each image that intersects ``touch``.

    Args:
        labels: ``(N,1,H,W)`` int64 component labels (0 = background), e.g. :func:`connected_components`.
        touch: ``(N,1,H,W)`` bool.

    Returns:
        ``(N,1,H,W)`` bool, empty where no component meets ``touch`` (ties: the lowest label).
    """
    N = labels.shape[0]
    flat = labels.reshape(N, -1)
    L = int(flat.max()) + 1 if flat.numel() else 1
    area = torch.zeros(N, L, dtype=torch.int64, device=labels.device).scatter_add_(1, flat, torch.ones_like(flat))
    hit = torch.zeros(N, L, dtype=torch.int64, device=labels.device).scatter_add_(
        1, flat, touch.reshape(N, -1).to(torch.int64)
    )
    area[:, 0] = 0
    score = torch.where(hit > 0, area, torch.zeros_like(area))
    best = score.argmax(1)
    has = score.gather(1, best[:, None])[:, 0] > 0
    return (labels == best[:, None, None, None]) & has[:, None, None, None]


def soft_component_weights(labels: Tensor, soft: Tensor, temperature: float) -> Tensor:
    """Per-pixel weights of a soft choice of the largest labelled component.

    Component ``k`` of image ``b`` gets ``s_k = A_k^(1/t) / sum_j A_j^(1/t)``, ``A_k`` the sum of the
    soft mask over it, so ``t -> 0`` picks the largest component and the choice is differentiable in
    the soft mask.

    Args:
        labels: ``(B,1,H,W)`` int64 component labels (0 = background), e.g. ``connected_components``.
        soft: ``(B,1,H,W)`` floating soft mask in [0,1].
        temperature: ``t`` > 0.

    Returns:
        ``(B,1,H,W)`` ``s_{label(p)}`` (0 on the background).
    """
    check_shape("labels", labels, ["B", 1, "H", "W"], expected="(B,1,H,W)")
    check_shape("soft", soft, [labels.shape[0], 1, labels.shape[2], labels.shape[3]], expected="(B,1,H,W)")
    check_floating("soft", soft)
    if not temperature > 0:
        raise ValueError(f"temperature: expected > 0, got {temperature}")
    B = labels.shape[0]
    flat = labels.reshape(B, -1)
    L = int(flat.max()) + 1 if flat.numel() else 1
    area = torch.zeros(B, L, dtype=soft.dtype, device=soft.device).scatter_add(1, flat, soft.reshape(B, -1))
    present = torch.zeros(B, L, dtype=torch.bool, device=soft.device)
    present.scatter_(1, flat, torch.ones_like(flat, dtype=torch.bool))
    present[:, 0] = False
    logit = torch.where(present, area.clamp_min(1e-12).log() / temperature, torch.full_like(area, -math.inf))
    none = ~present.any(1, keepdim=True)
    logit = torch.where(none, torch.zeros_like(logit), logit)  # no component: softmax of zeros, masked below
    s = torch.softmax(logit, dim=1) * present
    return s.gather(1, flat).reshape(labels.shape)
