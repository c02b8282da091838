"""Where the DBC description of the gripper protocol is installed."""

from __future__ import annotations

from pathlib import Path

GRIPPER_DBC_FILE = "gripper.dbc"
DBC_NODE_ID = 1  # the DBC's frame ids are those of node 1; node n adds n - 1 to each


def gripper_dbc_path() -> Path:
    """Absolute path of ``rvaf_robot/assets/gripper.dbc`` (ids of node 1: 0x201, 0x181, 0x081).

    For CAN tools (cantools, SavvyCAN, a logger); the driver itself does not read it.
    """
    path = Path(__file__).resolve().parent.parent / "assets" / GRIPPER_DBC_FILE
    if not path.is_file():
        raise FileNotFoundError(f"gripper DBC missing from the installed package: {path}")
    return path
