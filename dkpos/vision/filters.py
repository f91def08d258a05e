"""Median filter (paper, "Image preprocessing", second step).

``cv2.medianBlur`` semantics: a ``k x k`` window, replicated borders. The 3x3
case uses the sorted-columns scheme (sort each vertical triple once, shared
by three windows; the median is ``med3(max of lows, med of mids, min of
highs)``): 18 min/max ops on the whole batch, exact for every dtype. Other odd
sizes use forgetful selection over shifted views (no ``unfold`` copy).
"""

from __future__ import annotations

import torch
from torch import Tensor

from dkpos.vision._util import check_image, check_odd_ksize, pad_replicate

__all__ = ["median_blur"]


def _sort2(a: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    return torch.minimum(a, b), torch.maximum(a, b)


def _med3(a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    lo, hi = _sort2(a, b)
    return torch.maximum(lo, torch.minimum(hi, c))


def _median3x3(p: Tensor) -> Tensor:
    # p: replicate-padded by 1. Sort each vertical triple (shared by 3 windows).
    a, b, c = p[..., :-2, :], p[..., 1:-1, :], p[..., 2:, :]
    l1, h1 = _sort2(a, b)
    lo = torch.minimum(l1, c)
    t = torch.maximum(l1, c)
    mid = torch.minimum(h1, t)
    hi = torch.maximum(h1, t)
    w = p.shape[-1] - 2
    max_lo = torch.maximum(torch.maximum(lo[..., 0:w], lo[..., 1 : w + 1]), lo[..., 2 : w + 2])
    min_hi = torch.minimum(torch.minimum(hi[..., 0:w], hi[..., 1 : w + 1]), hi[..., 2 : w + 2])
    med_mid = _med3(mid[..., 0:w], mid[..., 1 : w + 1], mid[..., 2 : w + 2])
    return _med3(max_lo, med_mid, min_hi)


def _sort3(a: Tensor, b: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    l1, h1 = _sort2(a, b)
    lo, t = _sort2(l1, c)
    mid, hi = _sort2(h1, t)
    return lo, mid, hi


def _extract_min_max(vals: list[Tensor]) -> list[Tensor]:
    """Drop one minimum and one maximum from a list of same-shaped tensors (elementwise).

    Pairs are compare-exchanged so that every element is bounded below by a
    member of ``lows`` and above by a member of ``highs`` (an odd element joins
    the first pair as a sorted triple whose middle is neither); the minimum of
    ``lows`` and the maximum of ``highs`` are then bubbled out.
    """
    n = len(vals)
    half = n // 2
    lows, highs, neutral = [], [], []
    start = 0
    if n % 2:
        lo, md, hi = _sort3(vals[0], vals[n - 1], vals[half])
        lows.append(lo)
        highs.append(hi)
        neutral.append(md)
        start = 1
    for i in range(start, half):
        lo, hi = _sort2(vals[i], vals[n - 1 - i])
        lows.append(lo)
        highs.append(hi)
    for i in range(1, len(lows)):
        lows[0], lows[i] = _sort2(lows[0], lows[i])
        highs[i], highs[0] = _sort2(highs[0], highs[i])
    return lows[1:] + highs[1:] + neutral


def _median_forgetful(p: Tensor, k: int, h: int, w: int) -> Tensor:
    views = [p[..., i : i + h, j : j + w] for i in range(k) for j in range(k)]
    n = len(views)
    half = n // 2  # the median is the element of rank ``half`` (0-based)
    cur = views[: half + 2]
    nxt = half + 2
    while True:
        cur = _extract_min_max(cur)
        if nxt < n:
            cur.append(views[nxt])
            nxt += 1
        if len(cur) <= 3 and nxt >= n:
            break
    if len(cur) == 1:
        return cur[0]
    return _med3(*cur)


def median_blur(x: Tensor, ksize: int = 3) -> Tensor:
    """Median of each ``ksize x ksize`` window, borders replicated (``cv2.medianBlur``).

    Args:
        x: ``(B,C,H,W)``, any real dtype (uint8 for the fast exact hard path;
            floating works too and passes gradients to the selected pixels).
        ksize: odd window side (3 and 5 are the paper's sizes; any odd size works).

    Returns:
        ``(B,C,H,W)``, same dtype and device as ``x``.
    """
    x = check_image("x", x, None)
    k = check_odd_ksize("ksize", ksize)
    if x.dtype == torch.bool:
        raise TypeError("x: expected a numeric image, got bool")
    if k == 1:
        return x.clone()
    r = k // 2
    p = pad_replicate(x, r)
    if k == 3:
        return _median3x3(p)
    return _median_forgetful(p, k, x.shape[-2], x.shape[-1])
