"""rvaf_model's subpackages depend on each other one way, in the order its docs state.

The order has one source: the import-linter layers contract for ``rvaf_model`` in the root
``pyproject.toml`` (run by ``uv run lint-imports``). This test reads the import graph from the
source (``tests/support/import_graph.py``: every import statement counts, function-local ones
too), names each import that goes against that order, and holds the package's docstring and
README to the same order. Cycles are ``tests/workspace/test_import_cycles.py``'s business.
"""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import pytest
from import_graph import import_graph, package_modules

PACKAGE = "rvaf_model"
ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "packages" / "rvaf-model" / "src" / PACKAGE
README = SOURCE.parents[1] / "README.md"


def _contract_layers() -> tuple[str, ...]:
    """The rvaf_model layers contract's order, lowest first, as dotted module names."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    [contract] = [
        c for c in config["contracts"] if c["type"] == "layers" and c.get("containers") == [PACKAGE]
    ]
    return tuple(f"{PACKAGE}.{layer}" for layer in reversed(contract["layers"]))


LAYERS = _contract_layers()  # lowest first: import from your own layer or an earlier one
GRAPH = import_graph(SOURCE)


def _inside(module: str, layer: str) -> bool:
    return module == layer or module.startswith(layer + ".")


def layer_of(module: str) -> int:
    for position, layer in enumerate(LAYERS):
        if _inside(module, layer):
            return position
    raise AssertionError(f"{module} is in no layer of the contract: place it in one")


def test_the_graph_sees_the_modules_and_their_imports() -> None:
    assert len(GRAPH) > 30
    assert "rvaf_model.checkpoint.files" in GRAPH["rvaf_model.checkpoint.adapter"]
    assert "rvaf_model.network.model" in GRAPH["rvaf_model.policy"]
    assert "rvaf_model.encoders.sam2_encoder" in GRAPH["rvaf_model.network.model"]
    assert GRAPH["rvaf_model.geometry.renderer"] == set()  # imports nothing of rvaf_model


def test_subpackages_import_only_their_own_layer_or_lower_ones() -> None:
    wrong = [
        f"{module} (layer {LAYERS[layer_of(module)]}) imports {target}"
        for module, targets in GRAPH.items()
        if module != PACKAGE
        for target in sorted(targets)
        if target == PACKAGE or layer_of(target) > layer_of(module)
    ]
    assert wrong == []


def test_every_module_has_a_layer_and_every_subpackage_says_what_it_holds() -> None:
    for module, path in package_modules(SOURCE).items():
        if module != PACKAGE:
            layer_of(module)
        if path.name == "__init__.py":
            docstring = ast.get_docstring(ast.parse(path.read_text()))
            assert docstring, f"{path}: no docstring saying what it holds"
            assert len(docstring) > 80, f"{path}: a docstring too short to say what it holds"


@pytest.mark.parametrize("document", [SOURCE / "__init__.py", README], ids=["__init__", "README"])
def test_the_documented_order_is_the_contracts(document: Path) -> None:
    listed = re.findall(r"^\d+\. ``?(rvaf_model[\w.]*)``?", document.read_text(), re.M)
    assert tuple(listed) == LAYERS
