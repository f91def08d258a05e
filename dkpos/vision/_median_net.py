"""Private: the 5x5 median as two min/max programs (column sort, then window selection).

Stage 1 sorts every vertical run of 5 pixels once (an optimal 9-comparator
5-sorter); the sorted columns ``c_0 <= ... <= c_4`` are shared by the five
windows that contain them. Stage 2 takes, for a window at ``x``, the 25
values ``c_r[x + s]`` (rank ``r``, column offset ``s``): it sorts each rank's
row of 5 partially (only the ranks that can still be the median once rows and
columns are sorted: 2, 3, 3, 3 and 2 of them, 13 candidates), then selects
the median of the 13 with Batcher's 16-input odd-even merge network (3
missing inputs act as +inf).

Comparators whose outcome is already fixed by the sorted columns are removed
(or become wire swaps): each comparator is simulated on every 0-1 input with
sorted columns (6**5 = 7776 of them, one count of ones per column); by the
0-1 principle a min/max network is correct on all inputs exactly when it is
correct on all 0-1 inputs of the same structure, so the same simulation
proves the pruned program returns the median. Only the comparators the
median depends on are kept. The fixed wire orders below were found by a
random search over input placements (fewest min/max operations).
"""

from __future__ import annotations

import functools
import itertools

import numpy as np

from dkpos.vision._selection import Program, compile_program

__all__ = ["NET3", "NET5", "batcher_network", "build_median_programs", "median_programs"]

#: optimal 3- and 5-input sorting networks (3 and 9 compare-exchanges)
NET3: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (0, 1))
NET5: tuple[tuple[int, int], ...] = ((0, 1), (3, 4), (2, 4), (2, 3), (0, 3), (0, 2), (1, 4), (1, 3), (1, 2))
_NETS = {3: NET3, 5: NET5}


def _mirror(net: tuple[tuple[int, int], ...], k: int) -> tuple[tuple[int, int], ...]:
    """The network with wires reversed (ranks from the top): its low outputs are cheap where ``net``'s high ones are."""
    return tuple((k - 1 - j, k - 1 - i) for i, j in net)


def _keep(k: int) -> dict[int, list[int]]:
    """Ranks of each sorted row that can be the median of a ``k x k`` window with sorted rows and columns.

    Entry ``(r, c)`` has at least ``(r + 1)(c + 1) - 1`` entries below it and
    ``(k - r)(k - c) - 1`` above; the median has ``(k*k - 1) / 2`` on each side.
    """
    half = (k * k + 1) // 2
    return {r: [c for c in range(k) if (r + 1) * (c + 1) <= half and (k - r) * (k - c) <= half] for r in range(k)}


# input placements found by search (see the module docstring), per window size: the column offsets fed to the
# row network in each row, and, for each wire of the Batcher network, which candidate (in row order, then
# +inf) it gets
# (5x5: 98 min/max operations for the window stage, against 112 with the identity placements)
_ROW_ORDER = {
    3: ((0, 1, 2),) * 3,
    5: ((0, 1, 4, 2, 3), (3, 1, 4, 2, 0), (4, 1, 3, 2, 0), (0, 1, 3, 4, 2), (3, 2, 4, 0, 1)),
}
_WIRE_ORDER = {3: (0, 1, 2), 5: (14, 4, 7, 12, 1, 11, 10, 6, 2, 15, 5, 3, 0, 9, 13, 8)}


def batcher_network(n: int) -> tuple[tuple[int, int], ...]:
    """Batcher's odd-even merge sorting network for ``n`` (a power of two) wires, as ``(lo_wire, hi_wire)``."""
    if n & (n - 1) or n < 1:
        raise ValueError(f"n: expected a power of two, got {n}")
    pairs: list[tuple[int, int]] = []

    def merge(start: int, length: int, stride: int) -> None:
        step = 2 * stride
        if step < length:
            merge(start, length, step)
            merge(start + stride, length, step)
            pairs.extend((i, i + stride) for i in range(start + stride, start + length - stride, step))
        else:
            pairs.append((start, start + stride))

    def sort(start: int, length: int) -> None:
        if length > 1:
            sort(start, length // 2)
            sort(start + length // 2, length // 2)
            merge(start, length, 1)

    sort(0, n)
    return tuple(pairs)


class _Builder:
    """SSA min/max ops over values simulated on all sorted-column 0-1 windows (value -1 is +inf)."""

    def __init__(self, n_inputs: int, zero_one: np.ndarray) -> None:
        self.bits = {v: zero_one[v] for v in range(n_inputs)}
        self.ops: list[tuple[bool, int, int, int]] = []
        self.next = n_inputs

    def ce(self, a: int, b: int) -> tuple[int, int]:
        if b == -1:
            return a, b
        if a == -1:
            return b, a
        va, vb = self.bits[a], self.bits[b]
        if not (va & ~vb).any():  # a <= b on every input: nothing to do
            return a, b
        if not (vb & ~va).any():  # a >= b on every input: a swap of wires
            return b, a
        lo, hi = self.next, self.next + 1
        self.next += 2
        self.bits[lo], self.bits[hi] = va & vb, va | vb
        self.ops += [(False, lo, a, b), (True, hi, a, b)]
        return lo, hi

    def network(self, wires: list[int], net) -> list[int]:
        wires = list(wires)
        for i, j in net:
            wires[i], wires[j] = self.ce(wires[i], wires[j])
        return wires


def sorted_column_windows(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(k*k, (k+1)**k)`` bools: wire ``k r + s`` (rank r of column s) over every 0-1 ``k x k`` window with
    sorted columns (one count of ones per column), and the median of each window."""
    ones = np.array(list(itertools.product(range(k + 1), repeat=k)))  # ones per column
    bits = np.stack([ones[:, s] >= k - r for r in range(k) for s in range(k)])
    return bits, ones.sum(1) >= (k * k + 1) // 2


@functools.cache
def median_programs(k: int) -> tuple[Program, Program]:
    """``(column_sort, window_median)`` for ``k`` in (3, 5), with the stored placements (cached)."""
    return build_median_programs(k, _ROW_ORDER[k], _WIRE_ORDER[k])


def build_median_programs(k: int, row_order, wire_order) -> tuple[Program, Program]:
    """``(column_sort, window_median)`` for ``k`` in (3, 5).

    ``column_sort``: ``k`` inputs (rows ``y .. y+k-1``) -> ``k`` sorted outputs; ``window_median``: ``k*k``
    inputs ``c_r[x + s]`` at ``k r + s`` -> the median. ``row_order[r]``: the column offsets fed to row
    ``r``'s network; ``wire_order[i]``: the candidate fed to wire ``i`` of the final network.
    """
    net = _NETS[k]
    col_ops: list[tuple[bool, int, int, int]] = []
    wires, nxt = list(range(k)), k
    for i, j in net:
        a, b = wires[i], wires[j]
        col_ops += [(False, nxt, a, b), (True, nxt + 1, a, b)]
        wires[i], wires[j] = nxt, nxt + 1
        nxt += 2
    column_sort = compile_program(k, col_ops, wires)

    bits, median = sorted_column_windows(k)
    bld = _Builder(k * k, bits)
    cand: list[int] = []
    keep = _keep(k)
    for r in range(k):
        row_net = net if r <= k // 2 else _mirror(net, k)  # rows below the middle keep their low ranks
        row = bld.network([k * r + s for s in row_order[r]], row_net)
        cand += [row[c] for c in keep[r]]
    width = len(wire_order)
    items = cand + [-1] * (width - len(cand))
    final = NET3 if width == 3 else batcher_network(width)  # the median of 3 candidates, or Batcher's network
    out = bld.network([items[i] for i in wire_order], final)
    hits = [v for v in out if v != -1 and np.array_equal(bld.bits[v], median)]
    if not hits:  # pragma: no cover - guarded by the tests
        raise RuntimeError(f"{k}x{k} median network: no wire holds the median")
    return column_sort, compile_program(k * k, bld.ops, [hits[0]])
