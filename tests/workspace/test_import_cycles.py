"""No workspace package has an import cycle between its own modules.

Every module of every package under ``packages/*/src/*`` is parsed with ``ast`` (nothing is
imported), and every import statement in it counts: at module level, inside a function, or
under ``if TYPE_CHECKING``. A function-local import that breaks a cycle at run time still
means two modules that each need the other, which is the design problem this test is about.

An edge goes from a module to the module it names: ``from a.b import c`` names ``a.b.c`` when
that is a module, otherwise ``a.b``. Importing ``a.b.c`` also runs ``a/__init__.py`` and
``a/b/__init__.py``; those implicit edges are left out, since a package's ``__init__`` that
re-exports its submodules would otherwise be a "cycle" with each of them.
"""

from __future__ import annotations

import ast
from collections.abc import Container, Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE_DIRS = sorted(
    path.parent
    for path in ROOT.glob("packages/*/src/*/__init__.py")
    if path.parent.name.isidentifier()
)


def _module_name(path: Path, source_root: Path) -> str:
    parts = list(path.relative_to(source_root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules(package_dir: Path) -> dict[str, Path]:
    """Every module of a package by dotted name (a package's own name for its ``__init__``)."""
    source_root = package_dir.parent
    return {_module_name(path, source_root): path for path in sorted(package_dir.rglob("*.py"))}


def _imported_modules(
    tree: ast.Module, module: str, is_package: bool, modules: Container[str]
) -> Iterator[str]:
    """The modules that the tree's import statements name, relative imports resolved."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = module.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1 if is_package else node.level)]
                base = ".".join([*anchor, node.module] if node.module else anchor)
            else:
                base = node.module or ""
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                yield submodule if submodule in modules else base


def import_graph(package_dir: Path) -> dict[str, set[str]]:
    """Module -> the other modules of the same package that it imports."""
    modules = package_modules(package_dir)
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        named = _imported_modules(tree, module, path.name == "__init__.py", modules)
        graph[module] = {name for name in named if name in modules and name != module}
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(graph.get(node, ())):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def one_cycle(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """A closed path through the component's first module, for the failure message."""
    members = set(component)
    start = component[0]
    paths = {start: [start]}
    frontier = [start]
    while frontier:  # breadth first: the shortest way back to the start
        following = []
        for node in frontier:
            for successor in sorted(graph[node] & members):
                if successor == start:
                    return [*paths[node], start]
                if successor not in paths:
                    paths[successor] = [*paths[node], successor]
                    following.append(successor)
        frontier = following
    raise AssertionError(f"{component} is not strongly connected")


def test_every_package_is_found() -> None:
    names = {path.name for path in PACKAGE_DIRS}
    assert {"rvaf_core", "rvaf_robot", "rvaf_sim", "rvaf_model", "rvaf_cli"} <= names


@pytest.mark.parametrize("package_dir", PACKAGE_DIRS, ids=lambda path: path.name)
def test_no_import_cycle_inside_the_package(package_dir: Path) -> None:
    graph = import_graph(package_dir)
    components = strongly_connected(graph)
    assert not components, "import cycles:\n" + "\n".join(
        " -> ".join(one_cycle(graph, component)) for component in components
    )


def test_the_graph_sees_relative_function_local_and_from_imports(tmp_path: Path) -> None:
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from pkg.sub import b\n")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "b.py").write_text("def f():\n    from ..c import thing\n")
    (package / "c.py").write_text("from . import a\n")
    graph = import_graph(package)
    assert graph["pkg.a"] == {"pkg.sub.b"}
    assert graph["pkg.sub.b"] == {"pkg.c"}
    assert graph["pkg.c"] == {"pkg.a"}
    [component] = strongly_connected(graph)
    assert one_cycle(graph, component) == ["pkg.a", "pkg.sub.b", "pkg.c", "pkg.a"]
