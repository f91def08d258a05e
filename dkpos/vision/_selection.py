"""Private: min/max selection programs run block by block in cache-sized scratch buffers.

A *program* is a straight-line list of ``min``/``max`` instructions over
same-shaped tensors: inputs (read-only views, e.g. shifted slices of one
padded block), intermediates and one output. :func:`compile_program` turns a
comparator network into such a list keeping only what the requested outputs
depend on, and assigns every intermediate a scratch *slot* by liveness: an
instruction writes over an operand at its last use (elementwise ops may alias
their output with an input), otherwise into a free slot. Run on blocks of
about 2**17 pixels, all passes but the first read and the last write stay in
a core's cache, and nothing is allocated per instruction.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["Program", "compile_program", "run_program"]


@dataclass(frozen=True)
class Program:
    """``n_inputs`` read-only inputs (ids ``0..n_inputs-1``), ``n_slots`` scratch slots, instructions and outputs.

    Each instruction is ``(is_max, dst_slot, a, b)`` with ``a``/``b`` refs: ``("in", i)`` or ``("slot", j)``.
    ``outputs`` are refs to the values that hold the results after the last instruction.
    """

    n_inputs: int
    n_slots: int
    instructions: tuple[tuple[bool, int, tuple[str, int], tuple[str, int]], ...]
    outputs: tuple[tuple[str, int], ...]


def compile_program(n_inputs: int, ops: list[tuple[bool, int, int, int]], outputs: list[int]) -> Program:
    """Slot-allocate an SSA list ``ops`` of ``(is_max, dst_value, a_value, b_value)``.

    Values ``0..n_inputs-1`` are the inputs; every ``dst_value`` is new. Only
    the instructions the ``outputs`` depend on are kept.
    """
    need = set(outputs)
    live_ops = []
    for op in reversed(ops):
        if op[1] in need:
            need |= {op[2], op[3]}
            live_ops.append(op)
    live_ops.reverse()
    last_use: dict[int, int] = {}
    for i, (_, _, a, b) in enumerate(live_ops):
        last_use[a] = i
        last_use[b] = i
    for v in outputs:
        last_use[v] = len(live_ops)  # outputs stay live to the end
    where: dict[int, tuple[str, int]] = {v: ("in", v) for v in range(n_inputs)}
    free: list[int] = []
    n_slots = 0
    out = []
    for i, (is_max, dst, a, b) in enumerate(live_ops):
        ra, rb = where[a], where[b]
        dying = [r[1] for v, r in ((a, ra), (b, rb)) if r[0] == "slot" and last_use[v] == i]
        # write over an operand at its last use (an elementwise op may alias its output with an input);
        # the other dying operand's slot is freed
        slot = dying[0] if dying else (free.pop() if free else None)
        free += [q for q in dying[1:] if q != slot]
        if slot is None:
            slot, n_slots = n_slots, n_slots + 1
        out.append((is_max, slot, ra, rb))
        where[dst] = ("slot", slot)
    return Program(n_inputs, n_slots, tuple(out), tuple(where[v] for v in outputs))


def run_program(prog: Program, inputs: list[Tensor], slots: list[Tensor], outputs: list[Tensor | None]) -> list[Tensor]:
    """Execute ``prog``; ``slots`` are scratch tensors shaped like the inputs.

    The last instruction writing an output goes straight into ``outputs[k]``
    when that is given (no copy); otherwise the result is the slot tensor.
    """
    final = {}
    redirected = set()
    for k, ref in enumerate(prog.outputs):
        if ref[0] == "slot" and outputs[k] is not None:
            # the last instruction that writes this slot produces the output value: write it to the output
            # directly, unless a later instruction reads it back from the slot
            ins = prog.instructions
            i = max(j for j, op in enumerate(ins) if op[1] == ref[1])
            if all(("slot", ref[1]) not in (op[2], op[3]) for op in ins[i + 1 :]):
                final[i] = outputs[k]
                redirected.add(k)
    minimum, maximum = torch.minimum, torch.maximum
    for i, (is_max, dst, ra, rb) in enumerate(prog.instructions):
        a = inputs[ra[1]] if ra[0] == "in" else slots[ra[1]]
        b = inputs[rb[1]] if rb[0] == "in" else slots[rb[1]]
        (maximum if is_max else minimum)(a, b, out=final.get(i, slots[dst]))
    res = []
    for k, ref in enumerate(prog.outputs):
        if outputs[k] is not None:
            if k not in redirected:
                outputs[k].copy_(inputs[ref[1]] if ref[0] == "in" else slots[ref[1]])
            res.append(outputs[k])
        else:
            res.append(inputs[ref[1]] if ref[0] == "in" else slots[ref[1]])
    return res
