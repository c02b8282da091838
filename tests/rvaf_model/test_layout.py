"""rvaf_model's import graph has no cycles and its subpackages depend on each other one way.

The graph is read from the source with ``ast``, not from what an import happens to load: every
``import`` and ``from … import`` anywhere in a module counts, inside functions and under
``if TYPE_CHECKING:`` too, so a cycle cannot hide behind an import moved into a function.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = "rvaf_model"
SOURCE = Path(__file__).resolve().parents[2] / "packages" / "rvaf-model" / "src" / PACKAGE
README = SOURCE.parents[1] / "README.md"

# Lowest first: a module may import from its own layer or from one before it, never after.
LAYERS = (
    "rvaf_model.config",
    "rvaf_model.encoders",
    "rvaf_model.geometry",
    "rvaf_model.network",
    "rvaf_model.checkpoint",
    "rvaf_model.training",
    "rvaf_model.policy",
    "rvaf_model.analysis",
)


def module_files(root: Path, package: str) -> dict[str, Path]:
    """Every module of the package under ``root``, by dotted name (a package by its own)."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join([package, *parts])] = path
    return modules


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """module → the package's modules it imports, from every import statement in its source."""
    modules = module_files(root, package)

    def known(name: str) -> str | None:
        """The module ``name`` names, or the longest module it is inside of (an attribute)."""
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        targets: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets |= {known(a.name) for a in node.names if _inside(a.name, package)}
            elif isinstance(node, ast.ImportFrom):
                base = _absolute(node, name, is_package)
                if not _inside(base, package):
                    continue
                # ``from pkg import module`` imports that module; ``from module import name``
                # the module (``known`` falls back from the name to it)
                targets |= {known(f"{base}.{alias.name}") for alias in node.names}
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def _inside(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def _absolute(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    anchor = module.split(".") if is_package else module.split(".")[:-1]
    anchor = anchor[: len(anchor) - (node.level - 1)]
    return ".".join(anchor + ([node.module] if node.module else []))


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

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
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def layer_of(module: str) -> int:
    for position, layer in enumerate(LAYERS):
        if _inside(module, layer):
            return position
    raise AssertionError(f"{module} is in no layer of LAYERS: place it in one")


GRAPH = import_graph(SOURCE, PACKAGE)


def test_the_graph_sees_the_modules_and_their_imports():
    assert len(GRAPH) > 30
    assert "rvaf_model.checkpoint.files" in GRAPH["rvaf_model.checkpoint.adapter"]
    assert "rvaf_model.network.model" in GRAPH["rvaf_model.policy"]
    assert "rvaf_model.encoders.sam2_encoder" in GRAPH["rvaf_model.network.model"]
    assert GRAPH["rvaf_model.geometry.renderer"] == set()  # imports nothing of rvaf_model


def test_no_import_cycles():
    assert cycles(GRAPH) == []


def test_subpackages_import_only_their_own_layer_or_lower_ones():
    wrong = [
        f"{module} (layer {LAYERS[layer_of(module)]}) imports {target} "
        f"(layer {LAYERS[layer_of(target)]})"
        for module, targets in GRAPH.items()
        if module != PACKAGE
        for target in sorted(targets)
        if target == PACKAGE or layer_of(target) > layer_of(module)
    ]
    assert wrong == []


def test_every_module_has_a_layer_and_every_subpackage_says_what_it_holds():
    for module, path in module_files(SOURCE, PACKAGE).items():
        if module != PACKAGE:
            layer_of(module)
        if path.name == "__init__.py":
            docstring = ast.get_docstring(ast.parse(path.read_text()))
            assert docstring, f"{path}: no docstring saying what it holds"
            assert len(docstring) > 80, f"{path}: a docstring too short to say what it holds"


@pytest.mark.parametrize("document", [SOURCE / "__init__.py", README], ids=["__init__", "README"])
def test_the_documented_order_is_the_tested_one(document):
    listed = re.findall(r"^\d+\. ``?(rvaf_model[\w.]*)``?", document.read_text(), re.M)
    assert tuple(listed) == LAYERS


def test_the_checker_finds_a_cycle_through_a_function_local_import(tmp_path):
    package = tmp_path / "demo"
    (package / "low").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "low" / "__init__.py").write_text("")
    (package / "low" / "base.py").write_text("def f():\n    from demo.high import g\n")
    (package / "high.py").write_text("from .low import base\n\n\ndef g():\n    pass\n")
    graph = import_graph(package, "demo")
    assert graph["demo.high"] == {"demo.low.base"}
    assert graph["demo.low.base"] == {"demo.high"}
    assert cycles(graph) == [["demo.high", "demo.low.base"]]
