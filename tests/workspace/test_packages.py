"""The workspace's packages install, import, and depend on each other in one direction only."""

from __future__ import annotations

import subprocess
import sys
import tomllib

import pytest
from workspace_packages import PACKAGES, ROOT

# The allowed direction of dependencies between workspace packages (docs/ARCHITECTURE.md).
ALLOWED = {
    "ampattention": set(),
    "rvaf-core": set(),
    "rvaf-robot": {"rvaf-core"},
    "rvaf-sim": {"rvaf-core", "rvaf-robot"},
    "rvaf-model": {"ampattention", "rvaf-core"},
    "rvaf-cli": {"rvaf-core", "rvaf-robot", "rvaf-sim", "rvaf-model"},
}
# Heavy third-party stacks (and workspace packages) that must stay out of every module of a
# package once imported: the run-time twin of the import-linter contracts in the root
# pyproject.toml, which read the source; this one also catches an import that a third-party
# library makes on the package's behalf.
FORBIDDEN_IMPORTS = {
    "ampattention": {
        "mujoco", "zenoh", "can", "placo", "cv2",
        "rvaf_core", "rvaf_robot", "rvaf_sim", "rvaf_model", "rvaf_cli",
    },
    "rvaf_core": {
        "torch", "mujoco", "zenoh", "can", "placo", "cv2",
        "ampattention", "rvaf_robot", "rvaf_sim", "rvaf_model", "rvaf_cli",
    },
    "rvaf_robot": {"torch", "mujoco", "ampattention", "rvaf_sim", "rvaf_model", "rvaf_cli"},
    "rvaf_sim": {"torch", "ampattention", "rvaf_model", "rvaf_cli"},
    "rvaf_model": {"zenoh", "can", "placo", "mujoco", "rvaf_sim", "rvaf_robot", "rvaf_cli"},
}  # fmt: skip
# Run in a fresh interpreter per package: import every module of the package (a `__main__`
# would run a command, so it is left out), then print how many it imported and the forbidden
# names that got loaded. pkgutil walks packages by their `__init__.py`, as import-linter does.
_IMPORT_EVERY_MODULE = """
import importlib, pkgutil, sys
package = importlib.import_module(sys.argv[1])
forbidden = set(sys.argv[2].split(","))
imported = 1
for info in pkgutil.walk_packages(package.__path__, prefix=sys.argv[1] + "."):
    if info.name.rsplit(".", 1)[-1] != "__main__":
        importlib.import_module(info.name)
        imported += 1
print(imported)
print(",".join(sorted(m for m in forbidden if m in sys.modules)))
"""


def _requirement_name(spec: str) -> str:
    for separator in ("=", ">", "<", "~", "!", "[", ";", " "):
        spec = spec.split(separator)[0]
    return spec.strip().lower()


def _dependencies(dist: str) -> set[str]:
    meta = tomllib.loads((ROOT / "packages" / dist / "pyproject.toml").read_text())
    return {_requirement_name(spec) for spec in meta["project"]["dependencies"]}


@pytest.mark.parametrize("dist", sorted(PACKAGES))
def test_package_layout(dist: str) -> None:
    package_dir = ROOT / "packages" / dist
    module = PACKAGES[dist]
    assert (package_dir / "README.md").is_file()
    assert (package_dir / "src" / module / "__init__.py").is_file()
    assert (package_dir / "src" / module / "py.typed").is_file()


@pytest.mark.parametrize("dist", sorted(PACKAGES))
def test_workspace_dependencies_point_one_way(dist: str) -> None:
    internal = _dependencies(dist) & set(PACKAGES)
    assert internal <= ALLOWED[dist], f"{dist} depends on {internal - ALLOWED[dist]}"


def test_ampattention_needs_torch_alone() -> None:
    assert _dependencies("ampattention") == {"torch"}


def test_placo_and_pin_are_pinned_together() -> None:
    meta = tomllib.loads((ROOT / "packages" / "rvaf-robot" / "pyproject.toml").read_text())
    specs = meta["project"]["dependencies"]
    assert "placo==0.10.2" in specs
    assert "pin==3.8.0" in specs


def _submodule_count(module: str) -> int:
    source = ROOT / "packages" / module.replace("_", "-") / "src" / module
    return sum(1 for path in source.rglob("*.py") if path.name != "__main__.py")


@pytest.mark.parametrize("module", sorted(FORBIDDEN_IMPORTS))
def test_importing_every_module_keeps_heavy_stacks_out(module: str) -> None:
    forbidden = ",".join(sorted(FORBIDDEN_IMPORTS[module]))
    result = subprocess.run(
        [sys.executable, "-c", _IMPORT_EVERY_MODULE, module, forbidden],
        capture_output=True,
        text=True,
        check=True,
    )
    imported, loaded = result.stdout.split("\n")[:2]
    # Every module file was imported: a walk that missed some (a folder without `__init__.py`
    # is skipped by pkgutil and by import-linter alike) would prove nothing about them.
    assert int(imported) == _submodule_count(module)
    assert loaded == "", f"importing every module of {module} pulled in {loaded}"


def test_declared_third_party_stacks_import() -> None:
    """The pinned robot stack resolves to versions that import (placo 0.9.3 would not)."""
    code = (
        "import placo, pinocchio, ruckig, zenoh, can, cv2, mujoco, torch; "
        "print(pinocchio.__version__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == "3.8.0"


def test_cli_prints_its_version() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "rvaf_cli", "--version"], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "rvaf 0.1.0"
