"""``python -m tests.reliability``: run every probe and print the counts per area and verdict."""

from __future__ import annotations

import collections
import importlib
import pkgutil
import sys
from pathlib import Path

from tests.reliability import _probe


def main() -> int:
    for m in pkgutil.iter_modules([str(Path(__file__).parent)]):
        if m.name.startswith("probes_"):
            importlib.import_module(f"tests.reliability.{m.name}")
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    failures = []
    for probe in _probe.REGISTRY:
        out = _probe.verdict(probe)
        counts[probe.area][out.verdict] += 1
        if out.verdict not in ("ok", "clear"):
            failures.append(f"{probe.id}: {out.verdict}: {out.detail}")
    cols = ("ok", "clear", "bad", "silent", "crash")
    print(f"| area | tried | {' | '.join(cols)} |")
    print("|---" * (len(cols) + 2) + "|")
    total = collections.Counter()
    for area, c in counts.items():
        total.update(c)
        print(f"| {area} | {sum(c.values())} | {' | '.join(str(c[k]) for k in cols)} |")
    print(f"| **total** | {sum(total.values())} | {' | '.join(str(total[k]) for k in cols)} |")
    for f in failures:
        print(f, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
