"""One version for the whole workspace: every package's pyproject, its installed metadata, its
`__version__` and CITATION.cff agree, and the version is written in pyproject files only."""

from __future__ import annotations

import importlib
import re
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
from workspace_packages import PACKAGES as DISTRIBUTIONS
from workspace_packages import ROOT


def _declared_version(pyproject: Path) -> str:
    return tomllib.loads(pyproject.read_text())["project"]["version"]


def _workspace_version() -> str:
    return _declared_version(ROOT / "pyproject.toml")


@pytest.mark.parametrize("dist", sorted(DISTRIBUTIONS))
def test_every_package_declares_the_workspace_version(dist: str) -> None:
    assert _declared_version(ROOT / "packages" / dist / "pyproject.toml") == _workspace_version()


@pytest.mark.parametrize("dist", sorted(DISTRIBUTIONS))
def test_dunder_version_is_read_from_the_installed_metadata(dist: str) -> None:
    module = importlib.import_module(DISTRIBUTIONS[dist])
    assert module.__version__ == version(dist) == _workspace_version()
    init = ROOT / "packages" / dist / "src" / DISTRIBUTIONS[dist] / "__init__.py"
    assert not re.search(r"__version__\s*=\s*['\"]", init.read_text()), (
        f"{init} writes its version as a literal: read it with importlib.metadata.version"
    )


def test_citation_names_the_workspace_version() -> None:
    citation = (ROOT / "CITATION.cff").read_text()
    match = re.search(r"^version:\s*(\S+)\s*$", citation, re.MULTILINE)
    assert match is not None, "CITATION.cff has no version line"
    assert match.group(1) == _workspace_version()
