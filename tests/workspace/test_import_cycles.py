"""No workspace package has an import cycle between its own modules.

Every module of every package under ``packages/*/src/*`` is parsed
(``tests/support/import_graph.py``), function-local and ``TYPE_CHECKING`` imports included: a
function-local import that breaks a cycle at run time still means two modules that each need
the other, which is the design problem this test is about.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from import_graph import import_graph, one_cycle, strongly_connected

ROOT = Path(__file__).resolve().parents[2]
PACKAGE_DIRS = sorted(
    path.parent
    for path in ROOT.glob("packages/*/src/*/__init__.py")
    if path.parent.name.isidentifier()
)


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
