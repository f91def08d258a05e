"""Pairing two unsynchronised streams (RGB and depth) by their timestamps.

The Kinect v1 delivers colour and depth frames at 30 Hz each but not at the
same instants. :func:`associate` pairs them the way the TUM RGB-D benchmark's
``associate.py`` does: among all pairs closer than ``max_difference``, take
the closest first, each frame at most once, and return the pairs in time
order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = ["associate", "pair_frames"]


def associate(
    first: Sequence[float] | np.ndarray | Tensor,
    second: Sequence[float] | np.ndarray | Tensor,
    max_difference: float = 0.02,
    offset: float = 0.0,
) -> Tensor:
    """Greedy nearest-time association of two timestamp lists (TUM ``associate.py`` semantics).

    Args:
        first: ``(N,)`` times (s), any order.
        second: ``(M,)`` times (s), any order.
        max_difference: pairs need ``|first - (second + offset)| < max_difference`` (s).
        offset: time offset added to ``second``.

    Returns:
        ``(P,2)`` int64 indices ``(i, j)`` into ``first`` and ``second``, each
        index used at most once, sorted by ``first[i]``. Candidate pairs are
        taken in order of increasing difference (ties: earlier ``first``, then
        earlier ``second``), as ``associate.py`` sorts its ``(diff, a, b)`` tuples.
    """
    a = np.asarray(first.detach().cpu() if isinstance(first, Tensor) else first, dtype=np.float64).reshape(-1)
    b = np.asarray(second.detach().cpu() if isinstance(second, Tensor) else second, dtype=np.float64).reshape(-1)
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("first, second: expected finite timestamps")
    if not (isinstance(max_difference, (int, float)) and max_difference > 0):
        raise ValueError(f"max_difference: expected a positive number, got {max_difference!r}")
    if a.size == 0 or b.size == 0:
        return torch.zeros((0, 2), dtype=torch.int64)
    b_shift = b + offset
    order_b = np.argsort(b_shift, kind="stable")
    bs = b_shift[order_b]
    # all candidates within the window, found by binary search (no N x M matrix)
    lo = np.searchsorted(bs, a - max_difference, side="left")
    hi = np.searchsorted(bs, a + max_difference, side="right")
    counts = hi - lo
    ii = np.repeat(np.arange(a.size), counts)
    first_slot = np.repeat(np.cumsum(counts) - counts, counts)
    jj_sorted = np.repeat(lo, counts) + (np.arange(ii.size) - first_slot)
    jj = order_b[jj_sorted]
    diff = np.abs(a[ii] - b_shift[jj])
    keep = diff < max_difference
    ii, jj, diff = ii[keep], jj[keep], diff[keep]
    # closest first; ties by the first time, then the second's (TUM sorts (diff, a, b) tuples)
    order = np.lexsort((b[jj], a[ii], diff))
    used_a = np.zeros(a.size, bool)
    used_b = np.zeros(b.size, bool)
    pairs = []
    for k in order:  # greedy matching is inherently sequential; O(candidates), not a hot path
        i, j = ii[k], jj[k]
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            pairs.append((i, j))
    pairs.sort(key=lambda p: (a[p[0]], p[0]))
    return torch.tensor(pairs, dtype=torch.int64).reshape(-1, 2)


def pair_frames(
    depth: list[tuple[float, str]], rgb: list[tuple[float, str]], max_difference: float
) -> tuple[list[tuple[str, str, float]], list[str]]:
    """Pair a recording's depth frames with its RGB frames by time (:func:`associate`, depth first).

    Args:
        depth, rgb: ``(time in s, file)`` per frame of each stream.
        max_difference: largest time gap paired (s).

    Returns:
        ``(rgb file, depth file, depth time)`` per pair, in time order (empty
        when no frames pair), and the files left unpaired (depth, then RGB).
    """
    pairs = associate([t for t, _ in depth], [t for t, _ in rgb], max_difference).tolist()
    used_d, used_r = {i for i, _ in pairs}, {j for _, j in pairs}
    unpaired = [n for i, (_, n) in enumerate(depth) if i not in used_d]
    unpaired += [n for j, (_, n) in enumerate(rgb) if j not in used_r]
    return [(rgb[j][1], depth[i][1], depth[i][0]) for i, j in pairs], unpaired
