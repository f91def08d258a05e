"""Draw the import graph between the subpackages of ``dkpos`` (``docs/packages.md``).

The graph is read from the code by ``tests/test_imports.py`` (every ``import``: module-level,
function-level, ``TYPE_CHECKING``), and the stage order is the ``RULES`` table at the top of that test.
The infrastructure modules (``_checks``, ``errors``, ``types``, ``config``, ``paper``, ``outputs``) are
one node. Arrows into them are left out, because every stage may use them.

    python tools/package_graph.py                          # print the mermaid text
    python tools/package_graph.py --write docs/packages.md  # replace the diagram between the markers
    python tools/package_graph.py --svg docs/images/packages.svg   # also draw it (matplotlib)

Arrows: ``-->`` a module-level import; ``-.->`` only inside functions (lazy: the command modules);
red and labelled ``not allowed`` where RULES does not allow the import.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.test_imports import (  # noqa: E402  (the test owns the walker and the rules)
    COMMAND_ONLY,
    INFRA,
    RULES,
    collect_imports,
    is_command_module,
    unit_of,
)

START, END = "<!-- package_graph:start -->", "<!-- package_graph:end -->"
INFRA_NODE = "infrastructure"


def node(unit: str) -> str:
    return INFRA_NODE if unit in INFRA else unit


def levels() -> dict[str, int]:
    """The stage of each unit: 0 for infrastructure, else one above the highest unit it may import."""
    allowed = {u: set(a) | {b for (x, b) in COMMAND_ONLY if x == u} for u, a in RULES.items()}
    out: dict[str, int] = {}

    def level(u: str) -> int:
        if u not in out:
            out[u] = 0 if u in INFRA else 1 + max((level(v) for v in allowed[u] if v not in INFRA), default=0)
        return out[u]

    for u in RULES:
        level(u)
    return {node(u): lv for u, lv in out.items()}


def unit_edges():
    """``{(a, b): {"module": bool, "allowed": bool}}`` between nodes, self-arrows and arrows into infra left out."""
    edges: dict[tuple[str, str], dict[str, bool]] = defaultdict(lambda: {"module": False, "allowed": True})
    for e in collect_imports():
        a, b = unit_of(e.importer), unit_of(e.target)
        if a == b or e.implicit:
            continue
        ok = b in RULES.get(a, ()) or ((a, b) in COMMAND_ONLY and is_command_module(e.file))
        if node(b) == INFRA_NODE and ok:
            continue
        if node(a) == node(b):
            continue
        info = edges[(node(a), node(b))]
        info["module"] |= not e.function_level
        info["allowed"] &= ok
    return dict(edges)


def mermaid() -> str:
    lv = levels()
    edges = unit_edges()
    nodes = sorted(set(lv), key=lambda n: (-lv[n], n))
    lines = ["graph TD"]
    for n in nodes:
        label = "infrastructure<br/>_checks, errors, types,<br/>config, paper, outputs" if n == INFRA_NODE else n
        lines.append(f'    {n}["{label}"]')
    red = []
    ordered = sorted(edges, key=lambda ab: (-lv[ab[0]], ab[0], -lv[ab[1]], ab[1]))
    for i, (a, b) in enumerate(ordered):
        info = edges[(a, b)]
        arrow = "-->" if info["module"] else "-.->"
        if not info["allowed"]:
            arrow += "|not allowed|"
            red.append(str(i))
        lines.append(f"    {a} {arrow} {b}")
    lines.append("    classDef infra fill:#eeeeee,stroke:#999999,color:#333333")
    lines.append(f"    class {INFRA_NODE} infra")
    if red:
        lines.append(f"    linkStyle {','.join(red)} stroke:#d62728,stroke-width:2px,color:#d62728")
    return "\n".join(lines) + "\n"


def write_doc(path: Path, text: str) -> None:
    doc = path.read_text(encoding="utf-8")
    head, _, rest = doc.partition(START)
    _, sep, tail = rest.partition(END)
    if not sep:
        raise SystemExit(f"{path}: no {START} ... {END} markers")
    path.write_text(f"{head}{START}\n```mermaid\n{text}```\n{END}{tail}", encoding="utf-8")


def draw_svg(path: Path) -> None:
    """The same graph with matplotlib: one row per stage, importers above what they import."""
    import matplotlib

    matplotlib.use("Agg")
    matplotlib.rcParams["svg.hashsalt"] = "dkpos-packages"  # the same file for the same graph
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    lv = levels()
    edges = unit_edges()
    rows: dict[int, list[str]] = defaultdict(list)
    for n in sorted(set(lv)):
        rows[lv[n]].append(n)
    width = max(len(r) for r in rows.values())
    neighbours = defaultdict(set)
    for a, b in edges:
        neighbours[a].add(b)
        neighbours[b].add(a)
    pos = {}

    def place():
        for level, names in rows.items():
            for i, n in enumerate(names):
                # rows of one or two boxes sit off centre by turns, so long arrows pass beside them
                shift = (0.6 if level % 2 else -0.6) if len(names) < width else 0.0
                pos[n] = ((i - (len(names) - 1) / 2) * 2.4 + shift, level * 1.6)

    place()
    for _ in range(4):  # order each row by the mean position of its neighbours (fewer crossings)
        for names in rows.values():
            names.sort(key=lambda n: sum(pos[m][0] for m in neighbours[n]) / len(neighbours[n]) if neighbours[n] else 0)
        place()
    fig = Figure(figsize=(1.9 * width + 1, 1.3 * len(rows) + 0.6))
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_axis_off()
    box_w, box_h = 1.7, 0.5
    for n, (x, y) in pos.items():
        infra = n == INFRA_NODE
        ax.add_patch(
            FancyBboxPatch(
                (x - box_w / 2, y - box_h / 2),
                box_w,
                box_h,
                boxstyle="round,pad=0.05",
                fc="#eeeeee" if infra else "#dbe9f6",
                ec="#999999" if infra else "#3b75af",
                zorder=1,
            )
        )
        ax.text(x, y, n, ha="center", va="center", fontsize=10, zorder=3)
    for (a, b), info in sorted(edges.items()):
        (xa, ya), (xb, yb) = pos[a], pos[b]
        color = "#3b75af" if info["allowed"] else "#d62728"
        gap = (box_h / 2 + 0.05) * (1 if ya > yb else -1)  # leave the bottom of a for the top of b
        ax.add_patch(
            FancyArrowPatch(
                (xa, ya - gap),
                (xb, yb + gap),
                arrowstyle="-|>",
                mutation_scale=10,
                lw=1.8 if not info["allowed"] else 0.9,
                ls="-" if info["module"] else "--",
                color=color,
                alpha=0.9 if not info["allowed"] else 0.55,
                connectionstyle="arc3,rad=0.08",
                zorder=2,  # over the boxes: an arrow that passes a box is not taken for one of its own
            )
        )
    xs = [p[0] for p in pos.values()]
    ys = [p[1] for p in pos.values()]
    ax.set_xlim(min(xs) - 1.2, max(xs) + 1.2)
    ax.set_ylim(min(ys) - 0.6, max(ys) + 0.6)
    ax.text(
        min(xs) - 1.1,
        min(ys) - 0.5,
        "solid: module-level import   dashed: only inside functions   red: against the stage order",
        fontsize=8,
        color="#555555",
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, metadata={"Date": None})


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--write", type=Path, help="replace the mermaid block of this markdown file")
    parser.add_argument("--svg", type=Path, help="also draw the graph to this SVG (or PNG) file")
    args = parser.parse_args(argv)
    text = mermaid()
    if args.write:
        write_doc(args.write, text)
    else:
        sys.stdout.write(text)
    if args.svg:
        draw_svg(args.svg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
