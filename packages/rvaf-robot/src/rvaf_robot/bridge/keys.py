"""The bridge's key expressions: everything of one robot lives under ``rvaf/<robot>/``.

Key (after the prefix), message kind(s), how it travels, rate:

* ``camera/<name>/frame``: ``camera_frame``, put, 20 Hz;
* ``arm/state``: ``arm_state``, put, 200 Hz;
* ``arm/command``: ``arm_trajectory``, ``arm_stop``, ``estop_reset``; query, answered with a
  ``command_reply``; on demand;
* ``gripper/state``: ``gripper_state``, put, 200 Hz;
* ``gripper/command``: ``gripper_command``, query → ``command_reply``, on demand;
* ``estop``: ``estop``, put, on demand (any node may press it);
* ``health/<node>``: ``heartbeat``, put, 50 Hz;
* ``policy/predict``: ``observation`` or ``policy_reset`` → ``keyframe_action``, query;
* ``sim/status``: ``sim_status``, put, 10 Hz (simulated robots only).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "rvaf"
# A robot or node name is one key chunk: no '/', no wildcards, nothing Zenoh reserves.
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_name(name: str, what: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"{what} {name!r} must be a non-empty name of letters, digits, '_' or '-' "
            "(it becomes one chunk of a Zenoh key expression)"
        )
    return name


@dataclass(frozen=True)
class RobotKeys:
    """The key expressions of the robot called ``robot``."""

    robot: str

    def __post_init__(self) -> None:
        check_name(self.robot, "robot name")

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.robot}"

    def camera_frame(self, camera: str) -> str:
        return f"{self.root}/camera/{check_name(camera, 'camera name')}/frame"

    @property
    def all_camera_frames(self) -> str:
        return f"{self.root}/camera/*/frame"

    @property
    def arm_state(self) -> str:
        return f"{self.root}/arm/state"

    @property
    def arm_command(self) -> str:
        return f"{self.root}/arm/command"

    @property
    def gripper_state(self) -> str:
        return f"{self.root}/gripper/state"

    @property
    def gripper_command(self) -> str:
        return f"{self.root}/gripper/command"

    @property
    def estop(self) -> str:
        return f"{self.root}/estop"

    def health(self, node: str) -> str:
        return f"{self.root}/health/{check_name(node, 'node name')}"

    @property
    def all_health(self) -> str:
        return f"{self.root}/health/*"

    @property
    def policy(self) -> str:
        return f"{self.root}/policy/predict"

    @property
    def sim_status(self) -> str:
        return f"{self.root}/sim/status"

    def camera_name(self, key: str) -> str:
        """The camera chunk of a ``camera/<name>/frame`` key."""
        parts = str(key).split("/")
        if len(parts) != 5 or parts[:2] != [PREFIX, self.robot] or parts[2] != "camera":
            raise ValueError(f"{key!r} is not a camera frame key of robot {self.robot!r}")
        return parts[3]
