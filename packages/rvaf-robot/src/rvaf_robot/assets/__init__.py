"""Robot description files shipped inside the package (found by path, not downloaded)."""

from __future__ import annotations

from pathlib import Path

ROBOT_DESCRIPTION_FILE = "ur5e_gripper.xml"


def robot_description_path() -> Path:
    """Absolute path of the UR5e-like arm with its parallel gripper (MJCF).

    The one description of the robot: MuJoCo simulates it and Placo computes its kinematics
    from it, so the two cannot disagree. See the comment at the top of the file for its frames,
    names, and how to include it into a scene.
    """
    path = Path(__file__).resolve().parent / ROBOT_DESCRIPTION_FILE
    if not path.is_file():
        raise FileNotFoundError(f"robot description missing from the installed package: {path}")
    return path
