"""Every cross-reference in the docstrings of ``dkpos`` and in the comments of ``configs/*.yaml`` resolves.

- Docstrings (read with :mod:`ast`: the module's, each class's and def's, and the bare strings after
  attributes): ``:class:``, ``:func:``, ``:meth:``, ``:mod:``, ``:data:``, ``:attr:`` and ``:exc:``
  roles. A leading ``~`` or ``.`` is dropped, ``title <target>`` takes the target, and ``!target`` is
  skipped (Sphinx does not link it).
- YAML comments: every dotted ``dkpos.xxx.Name`` and every ``dkpos/.../file.py`` path.

A dotted name is resolved by importing its longest module prefix and taking the rest with
``getattr``. A name that does not start with a module resolves in the enclosing class (for a method's
docstring), then in the module where it appears, then in that module's package, then among the
builtins. A dataclass field or annotated attribute counts, even without a class-level default.
"""

from __future__ import annotations

import ast
import builtins
import functools
import importlib
import inspect
import re
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "dkpos"
CONFIGS = REPO / "configs"

ROLE = re.compile(r":(class|func|meth|mod|data|attr|exc):`([^`]+)`")
YAML_NAME = re.compile(r"\bdkpos(?:\.[A-Za-z_]\w*)+")
YAML_PATH = re.compile(r"\bdkpos(?:/[\w.-]+)+\.py\b")
#: ``dkpos.json`` in a comment is a file name, not a module
FILE_SUFFIXES = {"json", "yaml", "yml", "py", "txt", "csv", "png", "npz", "pt", "ckpt"}
_MISSING = object()


def module_files(package: Path = PACKAGE) -> dict[str, Path]:
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def role_target(text: str) -> str | None:
    """The name a role points at: ``~a.B`` -> ``a.B``, ``title <a.B>`` -> ``a.B``, ``!a.B`` -> None."""
    text = " ".join(text.split())
    m = re.fullmatch(r".*<([^<>]+)>", text)
    if m:
        text = m.group(1)
    if text.startswith("!"):
        return None
    text = text.lstrip("~.")
    return text.removesuffix("()")


@functools.cache
def _instance_attributes(klass: type) -> frozenset[str]:
    """The ``self.x = ...`` (and ``self.x: T = ...``) names assigned in the methods of ``klass``."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
    except (OSError, TypeError, SyntaxError):
        return frozenset()
    names = set()
    for node in ast.walk(tree):
        targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
        for t in targets:
            if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self":
                names.add(t.attr)
    return frozenset(names)


def _member(obj, name: str):
    """``getattr``, also finding a dataclass field, an annotation, a slot or an attribute set in a method.

    These have no class-level value, so the result is None: nothing below them can be checked.
    """
    value = getattr(obj, name, _MISSING)
    if value is not _MISSING or not isinstance(obj, type):
        return value
    for klass in obj.__mro__:
        if name in getattr(klass, "__dataclass_fields__", {}) or name in vars(klass).get("__annotations__", {}):
            return None
        if name in getattr(klass, "__slots__", ()) or name in getattr(klass, "_fields", ()):
            return None
        if klass is not object and name in _instance_attributes(klass):
            return None
    return _MISSING


def _walk(obj, parts: list[str]) -> bool:
    for part in parts:
        if obj is None:  # a field: nothing below it to look into
            return False
        obj = _member(obj, part)
        if obj is _MISSING:
            return False
    return True


@functools.cache
def _import(name: str):
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


def resolves_absolute(name: str) -> bool:
    """Import the longest module prefix of ``name`` and ``getattr`` the rest."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        module = _import(".".join(parts[:n]))
        if module is not None:
            return _walk(module, parts[n:])
    return False


def resolves(name: str, module_name: str, classes: list[str]) -> bool:
    """Resolve ``name`` as it appears in ``module_name``, inside the classes ``classes`` (outermost first)."""
    module = _import(module_name)
    parts = name.split(".")
    scopes = []
    if module is not None:
        obj = module
        chain = [module]
        for c in classes:
            obj = getattr(obj, c, None)
            if obj is None:
                break
            chain.append(obj)
        scopes = chain[::-1]  # innermost class first, the module last
    for scope in scopes:
        if _walk(scope, parts):
            return True
    is_package = module is not None and hasattr(module, "__path__")
    package = module_name if is_package else module_name.rpartition(".")[0]
    if package and resolves_absolute(f"{package}.{name}"):
        return True
    if resolves_absolute(name):
        return True
    return len(parts) == 1 and hasattr(builtins, name)


def docstrings(tree: ast.Module):
    """Each docstring-like string of a module with its line and its enclosing classes."""

    def visit(body, classes):
        for node in body:
            if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
                if isinstance(node.value.value, str):
                    yield node.value.value, node.value.lineno, classes
            if isinstance(node, ast.ClassDef):
                yield from visit(node.body, [*classes, node.name])
                continue
            for field in ("body", "orelse", "finalbody", "handlers"):
                inner = getattr(node, field, None)
                if isinstance(inner, list) and inner and isinstance(inner[0], (ast.stmt, ast.excepthandler)):
                    yield from visit(inner, classes)

    yield from visit(tree.body, [])


def docstring_references(package: Path = PACKAGE):
    """``(file, line, role, target, module, classes)`` for every role in the package's docstrings."""
    for module, path in module_files(package).items():
        rel = path.relative_to(package.parent).as_posix()
        for text, line, classes in docstrings(ast.parse(path.read_text(encoding="utf-8"))):
            for m in ROLE.finditer(text):
                target = role_target(m.group(2))
                if target:
                    yield rel, line + text[: m.start()].count("\n"), m.group(1), target, module, classes


def yaml_comments(folder: Path = CONFIGS):
    """``(file, line, comment)`` for every comment of the YAML files."""
    for path in sorted(folder.glob("*.yaml")):
        rel = path.relative_to(folder.parent).as_posix()
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            m = re.search(r"(?:^|\s)#(.*)$", line)
            if m:
                yield rel, i, m.group(1)


def test_role_target():
    assert role_target("~dkpos.vision.motion_mask") == "dkpos.vision.motion_mask"
    assert role_target("the mask <dkpos.vision.motion_mask>") == "dkpos.vision.motion_mask"
    assert role_target(".motion_mask()") == "motion_mask"
    assert role_target("!motion_mask") is None


def test_resolution_rules():
    assert resolves("dkpos.config.load_config", "dkpos.errors", [])
    assert resolves("load_config", "dkpos.config", [])  # in its module
    assert resolves("config.load_config", "dkpos.errors", [])  # in its package
    assert resolves("ValueError", "dkpos.errors", [])
    assert resolves("torch.Tensor", "dkpos.errors", [])
    assert not resolves("dkpos.config.NoSuchName", "dkpos.errors", [])
    assert not resolves("NoSuchName", "dkpos.config", [])


def test_members_without_a_class_level_value_resolve():
    import dataclasses

    @dataclasses.dataclass
    class Cfg:
        field_without_default: int

        def __init__(self):
            self.set_in_init = 1

    assert _member(Cfg, "field_without_default") is None
    assert _member(Cfg, "set_in_init") is None
    assert _member(Cfg, "nothing") is _MISSING


def test_docstring_references_resolve():
    unresolved = []
    broken = set()
    for file, line, role, target, module, classes in docstring_references():
        if _import(module) is None:
            broken.add(module)
        if not resolves(target, module, classes):
            unresolved.append(f"{file}:{line}  :{role}:`{target}`")
    assert not broken, f"modules that do not import: {sorted(broken)}"
    assert not unresolved, f"{len(unresolved)} docstring reference(s) resolve to nothing:\n" + "\n".join(unresolved)


def test_yaml_references_resolve():
    unresolved = []
    for file, line, comment in yaml_comments():
        for name in YAML_NAME.findall(comment):
            if name.rpartition(".")[2] not in FILE_SUFFIXES and not resolves_absolute(name):
                unresolved.append(f"{file}:{line}  {name}")
        for path in YAML_PATH.findall(comment):
            if not (REPO / path).is_file():
                unresolved.append(f"{file}:{line}  {path} (no such file)")
    assert not unresolved, f"{len(unresolved)} reference(s) in configs/*.yaml resolve to nothing:\n" + "\n".join(
        unresolved
    )
