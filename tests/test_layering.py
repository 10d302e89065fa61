"""Layering of the packages, read from the source with `ast` (nothing is imported).

Every `import` statement counts, at module level and inside functions:

* `pipelines` and `alignment` (data and alignment) never import `demojepa` or `cli`;
* `demojepa` (the library) never imports `cli`;
* `demojepa.evaluate` never imports `demojepa.train` (models reach evaluation through `demojepa.runs`);
* the import graph of the project's modules has no cycle. Two kinds of edge are left out of it: a
  package's `__init__` importing its own submodules (re-exporting or loading them), and imports
  under `if TYPE_CHECKING:` (annotations only, never executed; the layering rules above do count
  them);
* no source file is longer than `MAX_LINES`, apart from `LONG_FILES`.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipelines", "alignment", "demojepa", "cli")
MAX_LINES = 500
# Files still above MAX_LINES, with their length when they were listed; shorten them and drop them
# from here (the test fails when a listed file is no longer long, so the list stays honest).
LONG_FILES: dict[str, int] = {}


def _modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of PACKAGES."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _type_checking_imports(tree: ast.Module) -> set[int]:
    """ids of the import statements inside `if TYPE_CHECKING:` blocks."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING"):
            out |= {id(n) for stmt in node.body for n in ast.walk(stmt) if isinstance(n, (ast.Import, ast.ImportFrom))}
    return out


def _imports(name: str, runtime_only: bool = False) -> set[str]:
    """The project modules that module `name` imports anywhere in its source (`runtime_only`: not
    counting imports under `if TYPE_CHECKING:`)."""
    tree = ast.parse(MODULES[name].read_text(), filename=str(MODULES[name]))
    package = name if _is_package(name) else name.rpartition(".")[0]
    skip = _type_checking_imports(tree) if runtime_only else set()
    found: set[str] = set()

    def add(target: str) -> None:
        # the longest project module that `target` names (a.b.c -> a.b when c is a name in a.b)
        while target and target not in MODULES:
            target = target.rpartition(".")[0]
        if target:
            found.add(target)

    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                add(f"{module}.{alias.name}")
    found.discard(name)
    return found


GRAPH = {name: _imports(name) for name in MODULES}


def _in(name: str, pkg: str) -> bool:
    return name == pkg or name.startswith(pkg + ".")


def _violations(importers: tuple[str, ...], forbidden: tuple[str, ...]) -> list[str]:
    return sorted(f"{src} imports {dst}" for src, dsts in GRAPH.items() for dst in dsts
                  if any(_in(src, p) for p in importers) and any(_in(dst, f) for f in forbidden))


def test_data_layers_do_not_import_the_library_or_the_cli():
    assert _violations(("pipelines", "alignment"), ("demojepa", "cli")) == []


def test_library_does_not_import_the_cli():
    assert _violations(("demojepa",), ("cli",)) == []


def test_evaluation_does_not_import_training():
    assert _violations(("demojepa.evaluate",), ("demojepa.train",)) == []


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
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
                    out.append(sorted(component))
    return sorted(out)


def test_no_import_cycles():
    graph = {src: {dst for dst in _imports(src, runtime_only=True)
                   if not (_is_package(src) and dst.startswith(src + "."))}
             for src in MODULES}
    assert _cycles(graph) == []


def test_cycle_finder_sees_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_long_source_files():
    lengths = {str(p.relative_to(ROOT)): len(p.read_text().splitlines()) for p in MODULES.values()}
    too_long = sorted(f"{f}: {n} lines" for f, n in lengths.items() if n > MAX_LINES and f not in LONG_FILES)
    no_longer = sorted(f for f in LONG_FILES if lengths.get(f, 0) <= MAX_LINES)
    assert too_long == [] and no_longer == []
