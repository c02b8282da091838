"""The workspace's packages: distribution name → import name, and the repository root."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {
    "ampattention": "ampattention",
    "rvaf-core": "rvaf_core",
    "rvaf-robot": "rvaf_robot",
    "rvaf-sim": "rvaf_sim",
    "rvaf-model": "rvaf_model",
    "rvaf-cli": "rvaf_cli",
}
