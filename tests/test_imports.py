"""The import graph of ``dkpos`` follows the stage order, has no cycles and hides no edge in a function.

Every ``import`` / ``from ... import`` of every module is read with :mod:`ast`: at module level, inside
functions, under ``if TYPE_CHECKING:``, and relative ones. Nothing of ``dkpos`` is imported to build the
graph. ``tools/package_graph.py`` draws the same graph (``docs/packages.md``).

The stage order
---------------

A *unit* is a subpackage (``dkpos.vision``) or a top-level module (``dkpos.config``). :data:`RULES`
says which other units each unit may import. Read it bottom-up:

- **infrastructure**: ``_checks``, ``errors``, ``config``, ``paper`` (the paper's constants),
  ``outputs``, and the root ``dkpos/__init__.py``. It imports none of the stages.
- **vision**, **geometry**: only infrastructure; neither imports the other.
- **types** (``RGBDSequence``, which carries the camera model): geometry.
- **kinematics**: geometry; **tracking**, **io**: geometry, types.
- **recognition**: vision, geometry, kinematics.
- **sim**: geometry, kinematics, vision; io only from its command (``sim/commands*.py``).
- **viz**: any stage below pipeline.
- **pipeline**: any stage (the top of the chain).
- **studies**: experiments above the stages. They may import anything, and nothing but the tests
  imports them.
- **cli**, **bench**: the ``dkpos`` command. ``cli`` maps names to command modules with strings, so
  this graph shows no edge from it to the stages.

A function-level import is only for an optional heavy third-party dependency (open3d, matplotlib,
lightning), or for a lazy import that keeps ``dkpos --help`` fast. The lazy imports are allowed only
in ``cli.py``, ``bench.py`` and the command modules ``*/commands*.py``, and each one is listed in
:data:`LAZY_ALLOWED` with the reason for it.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "dkpos"

# ---------------------------------------------------------------------------------------- the rules

#: The shared infrastructure. ``"dkpos"`` is the root ``__init__`` (``__version__``).
INFRA = ("dkpos", "_checks", "errors", "config", "config_domains", "paper", "outputs")
#: The stages below the pipeline, which viz may draw.
BELOW_PIPELINE = ("vision", "geometry", "kinematics", "tracking", "recognition", "io", "sim")

#: unit -> the units it may import (besides itself). A unit missing here fails the tests: add a row.
RULES: dict[str, tuple[str, ...]] = {
    # infrastructure: imports none of the stages
    "dkpos": (),
    "errors": (),
    "paper": (),
    "_checks": ("errors",),
    "outputs": ("dkpos", "errors"),
    "config_domains": ("errors",),
    "config": ("dkpos", "errors", "_checks", "config_domains"),
    # the stages, bottom-up
    "vision": INFRA,
    "geometry": INFRA,
    # the data container (RGBDSequence) carries the camera model, so it sits just above geometry
    "types": INFRA + ("geometry",),
    "kinematics": INFRA + ("geometry",),
    "tracking": INFRA + ("geometry", "types"),
    "io": INFRA + ("geometry", "types"),
    "recognition": INFRA + ("vision", "geometry", "kinematics", "types"),
    "sim": INFRA + ("geometry", "kinematics", "vision", "types"),  # + io, from sim/commands*.py only
    "viz": INFRA + ("types",) + BELOW_PIPELINE,
    "pipeline": INFRA + ("types",) + BELOW_PIPELINE + ("viz",),
    # above the stages
    "studies": INFRA + ("types",) + BELOW_PIPELINE + ("viz", "pipeline"),
    "cli": INFRA + ("types",) + BELOW_PIPELINE + ("viz", "pipeline"),
    "bench": INFRA + ("types",) + BELOW_PIPELINE + ("viz", "pipeline"),
}

#: (unit, unit) edges allowed only from a command module (``*/commands*.py``).
COMMAND_ONLY: set[tuple[str, str]] = {("sim", "io")}  # `dkpos render` writes the native format

#: Function-level imports of another stage's module that keep ``dkpos --help`` and ``dkpos <command>
#: --help`` fast (the command's work loads torch, matplotlib, open3d or Lightning only when it runs). Only
#: cli.py, bench.py and */commands*.py may appear here, and never from ``add_arguments`` (it runs for
#: ``--help``). (file, imported module): what it keeps out of ``--help``.
LAZY_ALLOWED: dict[tuple[str, str], str] = {
    # dkpos run: the chain, the scene, the figures and the point-cloud outputs
    ("dkpos/pipeline/commands_run.py", "dkpos.kinematics"): "torch",
    ("dkpos/pipeline/commands_run.py", "dkpos.sim"): "torch",
    ("dkpos/pipeline/commands_run.py", "dkpos.geometry"): "torch, open3d",
    ("dkpos/pipeline/commands_run.py", "dkpos.viz.pipeline"): "matplotlib at figure time",
    ("dkpos/pipeline/commands_run.py", "dkpos.viz.tracking"): "matplotlib at figure time",
    ("dkpos/pipeline/commands_run.py", "dkpos.viz.clouds"): "matplotlib at figure time",
    # dkpos evaluate: the recording readers
    ("dkpos/pipeline/commands_evaluate.py", "dkpos.io.cli"): "torch (dkpos.types)",
    ("dkpos/pipeline/commands_evaluate.py", "dkpos.io.api"): "torch",
    ("dkpos/pipeline/commands_evaluate.py", "dkpos.viz.pipeline"): "matplotlib at figure time",
    ("dkpos/pipeline/commands_evaluate.py", "dkpos.types"): "torch (the class names of a recording's summary)",
    # dkpos train-classifier: the training data, the training and its figures
    ("dkpos/pipeline/commands_classifier.py", "dkpos.recognition.config"): "torch",
    ("dkpos/pipeline/commands_classifier.py", "dkpos.recognition.datamodule"): "torch, Lightning",
    ("dkpos/pipeline/commands_classifier.py", "dkpos.recognition.fingerprint"): "torch",
    ("dkpos/pipeline/commands_classifier.py", "dkpos.recognition.study"): "torch",
    ("dkpos/pipeline/commands_classifier.py", "dkpos.recognition.training"): "torch, Lightning",
    ("dkpos/pipeline/commands_classifier.py", "dkpos.sim.datasets"): "torch",
    ("dkpos/pipeline/commands_classifier.py", "dkpos.sim.views"): "torch",
    ("dkpos/pipeline/commands_classifier.py", "dkpos.viz.recognition"): "matplotlib at figure time",
    # dkpos render: the camera model and the native writer
    ("dkpos/sim/commands.py", "dkpos.geometry.camera"): "torch",
    ("dkpos/sim/commands.py", "dkpos.io.native"): "torch, Pillow",
}

# ---------------------------------------------------------------------------------------- the graph


@dataclass(frozen=True)
class Import:
    """One edge: ``importer`` runs ``target`` (a module of dkpos) at ``file:line``."""

    importer: str
    target: str
    file: str
    line: int
    function: str  # the enclosing def ("" at module level)
    type_only: bool  # under ``if TYPE_CHECKING:``
    implicit: bool = False  # the target is a package whose __init__ runs first

    @property
    def function_level(self) -> bool:
        return bool(self.function)

    def where(self) -> str:
        tags = [f"in {self.function}()"] if self.function else []
        tags += ["TYPE_CHECKING"] if self.type_only else []
        if self.implicit:
            tags.append("runs its __init__")
        return f"{self.file}:{self.line}  {self.importer} -> {self.target}" + (f"  ({', '.join(tags)})" if tags else "")


def module_files(package: Path = PACKAGE) -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its ``__init__.py``)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def extension_modules(package: Path = PACKAGE) -> set[str]:
    """The compiled modules (``tracking/_native.c``, or its built ``.so``): leaves, with no imports to read."""
    out = set()
    for path in package.rglob("*"):
        if path.suffix in (".c", ".so", ".pyd"):
            parts = path.relative_to(package.parent).parts
            out.add(".".join([*parts[:-1], parts[-1].split(".")[0]]))
    return out


def unit_of(module: str) -> str:
    """``dkpos.vision.motion`` -> ``vision``; ``dkpos.config`` -> ``config``; ``dkpos`` -> ``dkpos``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def is_command_module(path: str) -> bool:
    return Path(path).name.startswith("commands")


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _longest_known(name: str, known) -> str | None:
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in known:
            return ".".join(parts[:n])
    return None


class _Walker(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool, file: str, known):
        self.module, self.file, self.known = module, file, known
        self.package = module if is_package else module.rpartition(".")[0]
        self.scope: list[str] = []  # the enclosing classes and defs
        self.depth = 0  # how many of them are defs
        self.type_only = 0
        self.found: list[tuple[str, int, str, bool]] = []  # (target, line, function, type_only)

    def _add(self, target: str | None, node: ast.stmt) -> None:
        if target is not None:
            self.found.append((target, node.lineno, ".".join(self.scope) if self.depth else "", self.type_only > 0))

    def visit_FunctionDef(self, node):
        self.scope.append(node.name)
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1
        self.scope.pop()

    def visit_ClassDef(self, node):
        self.scope.append(node.name)
        self.generic_visit(node)
        self.scope.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_If(self, node):
        if _is_type_checking(node.test):
            self.type_only += 1
            for stmt in node.body:
                self.visit(stmt)
            self.type_only -= 1
            for stmt in node.orelse:
                self.visit(stmt)
        else:
            self.generic_visit(node)

    def visit_Import(self, node):
        for alias in node.names:
            if alias.name.split(".")[0] == "dkpos":
                self._add(_longest_known(alias.name, self.known), node)

    def visit_ImportFrom(self, node):
        if node.level:
            base = self.package.split(".")
            base = base[: len(base) - node.level + 1]
            source = ".".join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ""
        if source.split(".")[0] != "dkpos":
            return
        for alias in node.names:  # `from pkg import mod` imports the module pkg.mod
            sub = f"{source}.{alias.name}"
            self._add(sub if sub in self.known else _longest_known(source, self.known), node)


def collect_imports(package: Path = PACKAGE) -> list[Import]:
    """Every import of a dkpos module by a dkpos module, with the package ``__init__`` s that it runs.

    ``import dkpos.a.b`` from outside ``dkpos.a`` runs ``dkpos/a/__init__.py`` first, so it is also an
    edge to ``dkpos.a`` (marked ``implicit``); from inside ``dkpos.a`` that ``__init__`` is already
    running and is no edge.
    """
    files = module_files(package)
    known = set(files) | extension_modules(package)
    edges = []
    for module, path in files.items():
        rel = path.relative_to(package.parent).as_posix()
        walker = _Walker(module, path.name == "__init__.py", rel, known)
        walker.visit(ast.parse(path.read_text(encoding="utf-8"), filename=rel))
        for target, line, function, type_only in walker.found:
            if target == module:
                continue
            edges.append(Import(module, target, rel, line, function, type_only))
            parts = target.split(".")
            for n in range(2, len(parts)):
                parent = ".".join(parts[:n])
                if parent in files and not (module + ".").startswith(parent + "."):
                    edges.append(Import(module, parent, rel, line, function, type_only, implicit=True))
    return edges


def layer_violations(edges: list[Import]) -> list[str]:
    """The edges that go against :data:`RULES`, one ``file:line  a -> b  [rule]`` each."""
    out = []
    for e in edges:
        a, b = unit_of(e.importer), unit_of(e.target)
        if a == b or e.implicit:
            continue
        if a not in RULES:
            out.append(f"{e.where()}  [{a} is not in RULES: add a row]")
        elif b not in RULES[a] and not ((a, b) in COMMAND_ONLY and is_command_module(e.file)):
            why = "only from a command module" if (a, b) in COMMAND_ONLY else f"{a} may import {_fmt(RULES[a])}"
            out.append(f"{e.where()}  [{a} -> {b}: {why}]")
    return sorted(set(out))


def _fmt(units: tuple[str, ...]) -> str:
    stages = [u for u in units if u not in INFRA]
    infra = [u for u in units if u in INFRA]
    if len(infra) == len(INFRA):
        return ", ".join(["infrastructure", *stages])
    return ", ".join(units) or "nothing of dkpos"


def strongly_connected(nodes, edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one node, iteratively."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in sorted(nodes):
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return sorted(out)


def cycles(edges: list[Import]) -> list[str]:
    """One block per cycle: its modules, then every edge inside it as ``file:line  a -> b``."""
    graph: dict[str, set[str]] = defaultdict(set)
    for e in edges:
        graph[e.importer].add(e.target)
    nodes = set(graph) | {t for ts in graph.values() for t in ts}
    out = []
    for comp in strongly_connected(nodes, graph):
        members = set(comp)
        inner = sorted({e.where() for e in edges if e.importer in members and e.target in members})
        out.append(f"cycle of {len(comp)} modules: {', '.join(comp)}\n    " + "\n    ".join(inner))
    return out


def hidden_function_imports(edges: list[Import]) -> list[str]:
    """Function-level imports of a module of another stage that :data:`LAZY_ALLOWED` does not cover.

    Lazy imports of infrastructure (``dkpos.config``, ``dkpos.outputs``, ...) are not counted: they hide
    no edge between stages.
    """
    out = []
    for e in edges:
        a, b = unit_of(e.importer), unit_of(e.target)
        if not e.function_level or e.implicit or a == b or b in INFRA:
            continue
        if e.function.rpartition(".")[2] == "add_arguments":
            out.append(f"{e.where()}  [add_arguments runs for --help: import it at the top]")
        elif (e.file, e.target) not in LAZY_ALLOWED:
            out.append(e.where())
    return sorted(set(out))


# ---------------------------------------------------------------------------------------- the tests


def test_rules_are_a_dag_and_cover_every_unit():
    for unit, allowed in RULES.items():
        assert unit not in allowed, unit
        assert set(allowed) <= set(RULES), (unit, set(allowed) - set(RULES))
    assert not strongly_connected(RULES, {u: set(a) for u, a in RULES.items()}), "RULES has a cycle"
    units = {unit_of(m) for m in module_files()}
    assert units <= set(RULES), f"units with no row in RULES: {sorted(units - set(RULES))}"
    assert not any(a in RULES[u] for u in RULES for a in ("studies", "cli", "bench")), "only tests use these"
    for file, _ in LAZY_ALLOWED:
        assert Path(file).name in ("cli.py", "bench.py") or is_command_module(file), file


def test_the_walker_sees_every_kind_of_import(tmp_path):
    pkg = tmp_path / "dkpos"
    (pkg / "a").mkdir(parents=True)
    (pkg / "b").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("from .x import f\n")
    (pkg / "a" / "x.py").write_text(
        "from typing import TYPE_CHECKING\nfrom . import y\nif TYPE_CHECKING:\n    from dkpos.b import z\n"
        "def f():\n    from ..b.z import g\n    import dkpos.b.z\n"
    )
    (pkg / "a" / "y.py").write_text("from dkpos.a import f\n")
    (pkg / "b" / "__init__.py").write_text("")
    (pkg / "b" / "z.py").write_text("from dkpos.b import _ext\n")
    (pkg / "b" / "_ext.c").write_text("")  # a compiled module
    got = {(e.importer, e.target, e.line, e.function_level, e.type_only, e.implicit) for e in collect_imports(pkg)}
    assert got == {
        ("dkpos.a", "dkpos.a.x", 1, False, False, False),
        ("dkpos.a.x", "dkpos.a.y", 2, False, False, False),
        ("dkpos.a.x", "dkpos.b.z", 4, False, True, False),
        ("dkpos.a.x", "dkpos.b", 4, False, True, True),
        ("dkpos.a.x", "dkpos.b.z", 6, True, False, False),
        ("dkpos.a.x", "dkpos.b", 6, True, False, True),
        ("dkpos.a.x", "dkpos.b.z", 7, True, False, False),
        ("dkpos.a.x", "dkpos.b", 7, True, False, True),
        ("dkpos.a.y", "dkpos.a", 1, False, False, False),
        ("dkpos.b.z", "dkpos.b._ext", 1, False, False, False),
    }
    # y takes f from the package __init__, which imports x, which imports y: a cycle
    (found,) = cycles(collect_imports(pkg))
    assert found.startswith("cycle of 3 modules: dkpos.a, dkpos.a.x, dkpos.a.y")


def test_no_import_cycles():
    found = cycles(collect_imports())
    assert not found, f"{len(found)} import cycle(s) between modules:\n" + "\n".join(found)


def test_imports_follow_the_stage_order():
    found = layer_violations(collect_imports())
    assert not found, f"{len(found)} import(s) against the stage order (see RULES):\n" + "\n".join(found)


def test_no_function_level_imports_across_units():
    """A function-level ``dkpos`` import of another stage hides an edge; only LAZY_ALLOWED may do it."""
    edges = collect_imports()
    found = hidden_function_imports(edges)
    present = {(e.file, e.target) for e in edges if e.function_level}
    stale = sorted(f"{f}: {t}" for f, t in set(LAZY_ALLOWED) - present)
    message = []
    if found:
        message.append(
            f"{len(found)} function-level import(s) of another stage; move them to the top of the module "
            "(or, for a lazy import in cli.py/bench.py/commands*.py, list it in LAZY_ALLOWED):"
        )
        message += found
    if stale:
        message.append("LAZY_ALLOWED lists imports that are gone (remove them):")
        message += stale
    assert not message, "\n".join(message)


def test_import_viz_is_light_and_its_names_resolve():
    code = (
        "import sys, dkpos.viz as v; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'matplotlib', 'open3d'})); "
        "print(sorted(m for m in sys.modules if m.startswith('dkpos.viz.')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "[]", f"import dkpos.viz loaded {out[0]}"
    assert out[1] == "[]", f"import dkpos.viz loaded its submodules {out[1]}"

    import importlib

    import dkpos.viz

    names = dkpos.viz.__all__
    assert len(set(names)) == len(names)
    for name in names:
        assert callable(getattr(dkpos.viz, name)), name
        assert name in dir(dkpos.viz)
    exported = set()
    for sub in ("clouds", "pipeline", "recognition", "tracking"):
        mod = importlib.import_module(f"dkpos.viz.{sub}")
        exported |= set(mod.__all__)
        for name in mod.__all__:
            assert getattr(dkpos.viz, name) is getattr(mod, name), name
    assert set(names) == exported
    assert all(name in dkpos.viz.__doc__ for name in names), "the docstring lists every export"
