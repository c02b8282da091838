"""rvaf-robot's extras: what needs one says which to install, and what does not imports without.

Each case runs in a fresh interpreter in which the extra's module is made unimportable
(``sys.modules[name] = None``, as if the distribution were not installed).
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rvaf_robot.extras import EXTRAS

ROOT = Path(__file__).resolve().parents[2]


def _import_without(hidden: str, module: str) -> subprocess.CompletedProcess[str]:
    code = (
        f"import sys; sys.modules[{hidden!r}] = None\n"
        "try:\n"
        f"    import {module}\n"
        "except ImportError as error:\n"
        "    print(type(error).__name__, error.name, error, sep='|')\n"
        "else:\n"
        "    print('imported')\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)


@pytest.mark.parametrize(
    ("extra", "module"),
    [
        ("can", "rvaf_robot.gripper"),
        ("can", "rvaf_robot.gripper.simulated"),
        ("calibration", "rvaf_robot.calibration.detection"),
        ("calibration", "rvaf_robot.calibration.hand_eye"),
    ],
)
def test_a_missing_extra_is_named_with_its_install_command(extra: str, module: str) -> None:
    [(distribution, hidden)] = EXTRAS[extra]
    kind, name, message = _import_without(hidden, module).stdout.strip().split("|")
    assert (kind, name) == ("MissingExtraError", hidden)
    assert f"needs {distribution}" in message
    assert f"pip install 'rvaf-robot[{extra}]'" in message


@pytest.mark.parametrize(
    "module",
    [
        "rvaf_robot.calibration",  # the calibration file, read by a camera node
        "rvaf_robot.bridge.camera_publisher",
        "rvaf_robot.arm.server",
        "rvaf_robot.deploy",
        "rvaf_robot.recording",
        "rvaf_robot.rosbag_import",
        "rvaf_robot.lerobot_format",
    ],
)
def test_the_core_imports_without_any_extra(module: str) -> None:
    for _, hidden in [pair for pairs in EXTRAS.values() for pair in pairs]:
        assert _import_without(hidden, module).stdout.strip() == "imported", (module, hidden)


def test_the_extras_are_declared_as_the_code_names_them() -> None:
    meta = tomllib.loads((ROOT / "packages" / "rvaf-robot" / "pyproject.toml").read_text())
    declared = meta["project"]["optional-dependencies"]
    assert set(declared) == set(EXTRAS)
    for extra, pairs in EXTRAS.items():
        distributions = [distribution for distribution, _ in pairs]
        assert [spec.split(">")[0] for spec in declared[extra]] == distributions
        for distribution in distributions:
            assert not any(
                spec.startswith(distribution) for spec in meta["project"]["dependencies"]
            )
