"""The workspace's packages install, import, and depend on each other in one direction only."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {
    "ampattention": "ampattention",
    "rvaf-core": "rvaf_core",
    "rvaf-robot": "rvaf_robot",
    "rvaf-sim": "rvaf_sim",
    "rvaf-model": "rvaf_model",
    "rvaf-cli": "rvaf_cli",
}
# The allowed direction of dependencies between workspace packages (docs/ARCHITECTURE.md).
ALLOWED = {
    "ampattention": set(),
    "rvaf-core": set(),
    "rvaf-robot": {"rvaf-core"},
    "rvaf-sim": {"rvaf-core", "rvaf-robot"},
    "rvaf-model": {"ampattention", "rvaf-core"},
    "rvaf-cli": {"rvaf-core", "rvaf-robot", "rvaf-sim", "rvaf-model"},
}
# Heavy third-party stacks that must stay out of a package's import (and install) closure.
FORBIDDEN_IMPORTS = {
    "ampattention": {"mujoco", "zenoh", "can", "placo", "rvaf_core"},
    "rvaf_core": {"torch", "mujoco", "zenoh", "can", "placo"},
    "rvaf_robot": {"torch"},
    "rvaf_sim": {"torch"},
    "rvaf_model": {"zenoh", "can", "placo", "mujoco"},
}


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


@pytest.mark.parametrize("module", sorted(FORBIDDEN_IMPORTS))
def test_importing_a_package_keeps_heavy_stacks_out(module: str) -> None:
    code = (
        f"import sys, {module}; "
        f"print(','.join(sorted(m for m in {sorted(FORBIDDEN_IMPORTS[module])!r} "
        "if m in sys.modules)))"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert loaded == "", f"importing {module} pulled in {loaded}"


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
