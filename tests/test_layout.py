"""The layout is the architecture: folders by job, no import circle, the core naming no built-in.

Imports are read from the source (every `import`, lazy ones inside functions and `TYPE_CHECKING` blocks included),
so a circle that only closes at run time, or only for a type checker, fails here too. `plugins/`, `stress/` and
`suites/` install as `harness.plugins`, `harness.stress` and `harness.suites` (setup.py) and are read as such.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# folder on disk -> its package name once installed
SOURCES = {"harness": "harness", "plugins": "harness.plugins", "stress": "harness.stress", "suites": "harness.suites"}
BUILT_INS = ("harness.plugins", "harness.stress", "harness.suites")
# The modules directly in harness/: the package, the command line, the one error type every room raises, and the
# import paths the README gives plugin authors (re-exports of harness/interfaces/).
ENTRY_POINTS = {"harness", "harness.cli", "harness.errors",
                "harness.backbone", "harness.hookspecs", "harness.params", "harness.stressor"}
# The folders of the core, each one job (docs/architecture.md draws them).
CORE_FOLDERS = {"interfaces", "layers", "pipeline", "api", "serving", "results", "report", "infra", "demos",
                "commands"}


def project_modules(root: Path = ROOT) -> dict[str, Path]:
    modules = {}
    for folder, package in SOURCES.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join([package, *parts])] = path
    return modules


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules `name` imports, anywhere in its source."""
    is_package = path.name == "__init__.py"
    found = set()

    def known(dotted: str) -> str | None:
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = name.split(".") if is_package else name.split(".")[:-1]
                package = package[: len(package) - node.level + 1]
                base = ".".join(package + ([node.module] if node.module else []))
            # `from pkg import sub` needs the module pkg.sub; `from mod import name` needs mod
            subs = [f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in modules]
            targets = subs if len(subs) == len(node.names) else [base, *subs]
        for target in targets:
            hit = known(target)
            if hit and hit != name:
                found.add(hit)
    return found


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    modules = project_modules(root)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def room(module: str, packages: set[str]) -> str:
    """The folder a module lives in (a package is its own folder; a module directly in harness/ is its own room)."""
    if module in packages:
        return module
    parent = module.rpartition(".")[0]
    return module if parent == "harness" else parent


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component with more than one node (Tarjan), each as a sorted list."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def room_graph(graph: dict[str, set[str]], level: int | None = None) -> dict[str, set[str]]:
    """The module graph folded onto folders (`level` = 2: onto harness/<folder>/ whatever lies below it)."""
    packages = {m for m, p in project_modules().items() if p.name == "__init__.py"} | {"harness"}

    def fold(m: str) -> str:
        r = room(m, packages)
        return ".".join(r.split(".")[:level]) if level else r

    rooms: dict[str, set[str]] = defaultdict(set)
    for m, targets in graph.items():
        rooms[fold(m)] |= {fold(t) for t in targets} - {fold(m)}
    return dict(rooms)


def describe(component: list[str], graph: dict[str, set[str]]) -> str:
    inside = set(component)
    return "; ".join(f"{a} -> {', '.join(sorted(graph[a] & inside))}" for a in component if graph[a] & inside)


GRAPH = import_graph()


def test_no_module_imports_itself_back():
    found = cycles(GRAPH)
    assert not found, "import circles: " + " | ".join(describe(c, GRAPH) for c in found)


@pytest.mark.parametrize("level", [None, 2], ids=["every-folder", "top-folders"])
def test_no_folder_imports_itself_back(level):
    rooms = room_graph(GRAPH, level)
    found = cycles(rooms)
    assert not found, "folder circles: " + " | ".join(describe(c, rooms) for c in found)


def test_a_circle_is_found_lazy_and_typing_only_imports_included(tmp_path):
    """The check can fail: a lazy import and a typing-only one that close a circle are both seen."""
    (tmp_path / "harness" / "a").mkdir(parents=True)
    (tmp_path / "harness" / "b").mkdir(parents=True)
    for folder in ("plugins", "stress", "suites"):
        (tmp_path / folder).mkdir()
    (tmp_path / "harness" / "__init__.py").write_text("")
    (tmp_path / "harness" / "a" / "__init__.py").write_text("")
    (tmp_path / "harness" / "b" / "__init__.py").write_text("")
    (tmp_path / "harness" / "a" / "one.py").write_text("def f():\n    from harness.b.two import g\n")
    (tmp_path / "harness" / "b" / "two.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from harness.a import one\n")
    graph = import_graph(tmp_path)
    assert cycles(graph) == [["harness.a.one", "harness.b.two"]]
    (tmp_path / "harness" / "b" / "two.py").write_text("from harness.a import three\n")
    (tmp_path / "harness" / "a" / "three.py").write_text("")
    graph = import_graph(tmp_path)
    assert cycles(graph) == []
    rooms = defaultdict(set)
    for m, targets in graph.items():
        rooms[m.rpartition(".")[0] or m] |= {t.rpartition(".")[0] or t for t in targets}
    rooms = {k: v - {k} for k, v in rooms.items()}
    assert cycles(rooms) == [["harness.a", "harness.b"]]  # folder a -> b -> a, though no module circle


def test_harness_holds_only_entry_points_and_folders_by_job():
    top = {p.stem for p in (ROOT / "harness").glob("*.py")}
    assert {f"harness.{m}" if m != "__init__" else "harness" for m in top} == ENTRY_POINTS
    folders = {p.name for p in (ROOT / "harness").iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders == CORE_FOLDERS


def test_the_core_imports_no_built_in():
    """The core reaches built-ins only through the entry-point group, as it reaches a third party's."""
    core = {m: t for m, t in GRAPH.items() if not m.startswith(BUILT_INS)}
    named = sorted(f"{m} -> {t}" for m, targets in core.items() for t in targets if t.startswith(BUILT_INS))
    assert not named, named
