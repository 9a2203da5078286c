"""The package layers (issue 26): no import cycle, no upward import, no private module used
from outside its package, and every package of logloc placed in a layer.

Every ``import`` of every module under ``logloc/`` counts: at module level, inside functions
and under ``TYPE_CHECKING``. Bottom to top (a module may import its own layer's package and
any layer below; siblings in one layer import each other only where SIBLINGS lists the pair
with its reason):

    errors, types, geometry, progress, options, distributed, schemas, logloc/__init__
    -> io, cameramap -> models -> descriptors
    -> mapdb, refine, localize, evaluation, synth, training -> stages
    -> fleet, report, export, info, pipeline, segment -> cli, cli_*, run, __main__

``distributed`` (the executor protocol and the local and Ray executors) imports nothing of
logloc but errors and is used by training (embedding a pool over worker processes) as well
as by the fleet, so it sits at the bottom, not beside the fleet. ``cameramap`` (pairing
query and map cameras by topic name) knows logs, not models. ``logloc/segment.py`` is the
public ``segment()`` function beside ``pipeline``, not the segmentation network (that lives
in ``models/segmentation``).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "logloc"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("logloc", "errors", "geometry", "types", "progress", "options", "distributed", "schemas"),
    ("io", "cameramap"),
    ("models",),
    ("descriptors",),
    ("mapdb", "refine", "localize", "evaluation", "synth", "training"),
    ("stages",),
    ("fleet", "report", "export", "info", "pipeline", "segment"),
    ("run", "cli_*", "cli", "__main__"),  # cli_*: every logloc/cli_<name>.py
)
# Layers of siblings: one of these imports another only where SIBLINGS lists the pair. In
# the other layers a name may import the names before it in its tuple (types uses geometry,
# distributed raises errors, cameramap opens logs, cli calls run and its cli_* commands).
SIBLING_LAYERS = (4, 6)

# (importer, imported) -> why the two siblings of one layer may import each other that way.
SIBLINGS: dict[tuple[str, str], str] = {
    ("mapdb", "refine"): "a map log stores refine's local features, 3-D points and camera "
                         "model; mapdb decodes them with refine's store and camera modules",
    ("training", "synth"): "the segmenter is trained on the synthetic world's classes and "
                           "palette (synth owns the class list)",
    ("segment", "pipeline"): "logloc.segment is the public segment() of pipeline, re-exported",
}


@dataclass(frozen=True)
class Import:
    """One import statement's target module, where it is and whether it is at module top."""

    source: str
    target: str
    line: int
    top: bool


def _module_name(path: Path) -> str:
    parts = ("logloc", *path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


MODULES = _modules()


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    return ".".join([*base, *([node.module] if node.module else [])])


def _imports() -> Iterator[Import]:
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        top_nodes = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            top = id(node) in top_nodes
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] == "logloc":
                        yield Import(module, alias.name, node.lineno, top)
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(module, path, node)
                if target.split(".")[0] != "logloc":
                    continue
                # `from logloc.io import _msg` imports the module logloc.io._msg.
                submodules = [f"{target}.{a.name}" for a in node.names
                              if f"{target}.{a.name}" in MODULES]
                for sub in submodules or [target]:
                    yield Import(module, sub, node.lineno, top)


IMPORTS = list(_imports())


def _unit(module: str) -> str:
    """The layer unit of a module: its top package or top-level module under logloc."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "logloc"


def _place(unit: str) -> tuple[int, int] | None:
    """(layer, position in the layer's tuple) of a unit; None where it is not placed."""
    name = "cli_*" if unit.startswith("cli_") else unit
    for i, names in enumerate(LAYERS):
        if name in names:
            return i, names.index(name)
    return None


def _layer(unit: str) -> int | None:
    place = _place(unit)
    return None if place is None else place[0]


def _where(imp: Import) -> str:
    return f"{MODULES[imp.source].relative_to(ROOT.parent)}:{imp.line}"


def test_the_parser_sees_imports_everywhere() -> None:
    # The test itself must see what it is meant to: module-level, deferred and relative ones.
    assert len(MODULES) > 100
    assert any(not i.top for i in IMPORTS)
    assert any(i.source == "logloc.training.loop" and i.target == "logloc.training.embed"
               for i in IMPORTS)  # a relative import, resolved
    tree = ast.parse("from .base import X\nfrom .. import errors\n")
    path = ROOT / "io" / "log.py"
    nodes = [n for n in tree.body if isinstance(n, ast.ImportFrom)]
    assert _resolve("logloc.io.log", path, nodes[0]) == "logloc.io.base"
    assert _resolve("logloc.io.log", path, nodes[1]) == "logloc"


def test_every_package_is_placed_in_a_layer() -> None:
    units = {_unit(m) for m in MODULES}
    assert not sorted(u for u in units if _layer(u) is None), (
        "place these packages/modules of logloc in a layer of tests/test_layers.py")
    known = {u for names in LAYERS for u in names} - {"run", "cli_*"}  # run.py: a possible door
    assert not sorted(known - units), "LAYERS names a package that no longer exists"


def test_no_upward_import_and_siblings_only_where_listed() -> None:
    bad = []
    for imp in IMPORTS:
        src, dst = _unit(imp.source), _unit(imp.target)
        if src == dst:
            continue
        ps, pd = _place(src), _place(dst)
        assert ps is not None and pd is not None, (imp.source, imp.target)
        if pd[0] > ps[0]:
            bad.append(f"{_where(imp)}: {imp.source} imports {imp.target} from a higher layer")
        elif pd[0] == ps[0] and ps[0] in SIBLING_LAYERS and (src, dst) not in SIBLINGS:
            bad.append(f"{_where(imp)}: {imp.source} imports its sibling {imp.target} "
                       "(list the pair with its reason in SIBLINGS, or move the code)")
        elif pd[0] == ps[0] and ps[0] not in SIBLING_LAYERS and pd[1] > ps[1]:
            bad.append(f"{_where(imp)}: {imp.source} imports {imp.target}, listed after it "
                       "in its layer")
    assert not bad, "\n".join(bad)


def test_long_for_now_names_modules() -> None:
    assert set(MODULES) >= LONG_FOR_NOW


def test_sibling_pairs_are_one_way_and_used() -> None:
    used = {(_unit(i.source), _unit(i.target)) for i in IMPORTS}
    for a, b in SIBLINGS:
        assert (b, a) not in SIBLINGS, f"{a} and {b} may not import each other both ways"
        assert _layer(a) == _layer(b), f"{a} and {b} are not in one layer"
        assert _layer(a) in SIBLING_LAYERS, f"{a} and {b}: not a layer of siblings"
        assert (a, b) in used, f"SIBLINGS lists {a} -> {b}, which no module imports any more"


def test_no_private_module_used_from_outside_its_package() -> None:
    bad = []
    for imp in IMPORTS:
        parts = imp.target.split(".")
        for i, part in enumerate(parts):
            if part.startswith("_") and not part.startswith("__"):
                package = ".".join(parts[:i])
                if not (imp.source == package or imp.source.startswith(package + ".")):
                    bad.append(f"{_where(imp)}: {imp.source} imports the private {imp.target}")
                break
    assert not bad, "\n".join(bad)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_modules() -> None:
    edges: dict[str, set[str]] = {m: set() for m in MODULES}
    for imp in IMPORTS:
        if imp.target in MODULES and imp.target != imp.source:
            edges[imp.source].add(imp.target)
    # A package's __init__ that re-exports its submodules, imported back by one of them for
    # a name, is one module in two files, not a cycle between modules.
    for module in list(edges):
        if MODULES[module].name == "__init__.py":
            edges[module] = {t for t in edges[module] if not t.startswith(module + ".")}
    cycles = _cycles(edges)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


# An import inside a function is a deliberate deferral of a heavy or optional dependency
# (torch, pycolmap, ray, faiss, foxglove, ...), said where it is: a comment naming it
# ``deferred`` (and why) on the import's line or in the comment just above its run of
# imports. Everything else is imported at the top of its module (issue 26).
_DEFERRED = re.compile(r"#.*\bdeferred\b", re.IGNORECASE)


def _comment_above(lines: list[str], lineno: int) -> str:
    """The comment lines directly above line ``lineno`` (1-based), joined."""
    out, i = [], lineno - 2
    while i >= 0 and lines[i].lstrip().startswith("#"):
        out.append(lines[i])
        i -= 1
    return "\n".join(out)


def undeclared_deferrals(text: str) -> list[int]:
    """Lines of the imports inside a function or class body that say no ``deferred``."""
    lines = text.splitlines()
    bad: list[int] = []

    def visit(body: list[ast.stmt], nested: bool) -> None:
        covered = False  # a `deferred` comment above an import covers the rest of its run
        for i, node in enumerate(body):
            if isinstance(node, ast.Import | ast.ImportFrom):
                if i == 0 or not isinstance(body[i - 1], ast.Import | ast.ImportFrom):
                    covered = False
                covered = covered or bool(_DEFERRED.search(_comment_above(lines, node.lineno)))
                own = lines[node.lineno - 1: node.end_lineno or node.lineno]
                if nested and not covered and not any(_DEFERRED.search(line) for line in own):
                    bad.append(node.lineno)
            inner = nested or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)
            for field in ("body", "orelse", "finalbody"):
                child = getattr(node, field, None)
                if isinstance(child, list) and child and isinstance(child[0], ast.stmt):
                    visit(child, inner)
            for handler in getattr(node, "handlers", ()):
                visit(handler.body, inner)
            for case in getattr(node, "cases", ()):
                visit(case.body, inner)

    visit(ast.parse(text).body, False)
    return sorted(bad)


def test_the_deferral_check_fails_on_an_undeclared_function_import(tmp_path: Path) -> None:
    planted = tmp_path / "planted.py"
    planted.write_text(
        "import os\n"
        "try:\n    import json\nexcept ImportError:\n    json = None\n"  # module scope: fine
        "def f():\n    import torch  # deferred: ~2 s\n"
        "    # deferred: optional\n    import ray\n\n    from logloc import errors\n"  # one run: covered
        "def g():\n    import numpy\n"  # line 13: said nothing
        "class C:\n    def m(self):\n        if True:\n            from logloc.io import log\n",
        encoding="utf-8")
    assert undeclared_deferrals(planted.read_text(encoding="utf-8")) == [13, 17]


# Modules whose function-level imports may stay as they are for now (their owners at work on
# them); a module leaves this list once it is clean, and the test fails if a listed one already is.
DEFERRALS_PENDING: set[str] = set()


def test_function_level_imports_are_deferrals_that_say_so() -> None:
    found = {str(path.relative_to(ROOT.parent)): undeclared_deferrals(path.read_text(encoding="utf-8"))
             for path in MODULES.values()}
    clean = sorted(m for m in DEFERRALS_PENDING if m in found and not found[m])
    assert not clean, f"take these off DEFERRALS_PENDING, they are clean now: {clean}"
    bad = [f"{name}:{line}" for name, lines in found.items() if name not in DEFERRALS_PENDING for line in lines]
    assert not bad, ("imports inside functions: move them to the module's top, or say on the line "
                     "(or just above) why the dependency is deferred ('# deferred: ...'):\n"
                     + "\n".join(bad))



def test_no_module_is_imported_by_its_name_as_a_string() -> None:
    # importlib.import_module("logloc.x") hides an import from the parser above (and so from
    # every layer check); a module is imported with an import statement, deferred if need be.
    pattern = re.compile(r"\bimportlib\.import_module\(|\b__import__\(")
    bad = [f"{path.relative_to(ROOT.parent)}:{i}" for path in MODULES.values()
           for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)
           if pattern.search(line)]
    assert not bad, "imports by name: " + ", ".join(bad)

MAX_LINES = 500
# Modules still over MAX_LINES while their owners split them (issue 26); a module leaves this
# list when it is split, and the test fails if a listed one is already short.
LONG_FOR_NOW: set[str] = set()  # io.log and io.mcap_reader were split (issue 31)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_is_short_and_says_what_it_owns(module: str) -> None:
    path = MODULES[module]
    text = path.read_text(encoding="utf-8")
    lines = text.count("\n")
    name = path.relative_to(ROOT.parent)
    if module in LONG_FOR_NOW:
        assert lines > MAX_LINES, f"{name} is short now: take it off LONG_FOR_NOW"
    else:
        assert lines <= MAX_LINES, f"{name}: {lines} lines (split it: <= {MAX_LINES})"
    doc = ast.get_docstring(ast.parse(text))
    assert doc and doc.strip(), f"{path.relative_to(ROOT.parent)}: no module docstring"


def test_readme_is_a_short_guide_whose_links_exist() -> None:
    readme = ROOT.parent / "README.md"
    text = readme.read_text(encoding="utf-8")
    assert text.count("\n") <= 300, "README.md is a user's guide of <= 300 lines (docs/ for the rest)"
    links = re.findall(r"\]\(((?:docs|experiments)/[^)#]+)", text)
    assert links, "README.md links its docs/ pages"
    missing = sorted({link for link in links if not (ROOT.parent / link).is_file()})
    assert not missing, f"README.md links pages that do not exist: {missing}"
