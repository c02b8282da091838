"""What ``rvaf export lerobot`` and ``rvaf import lerobot`` refuse, and why."""

from __future__ import annotations

from collections.abc import Mapping


class LeRobotFormatError(ValueError):
    """A LeRobot dataset (or an output directory) that cannot be written or read: the message
    names the file or feature and the problem."""


class MissingFeaturesError(LeRobotFormatError):
    """A LeRobot dataset without what this project's dataset needs (depth, camera parameters,
    the tool pose, the gripper). ``missing`` maps each absent or unusable feature to what it
    must be; the message lists them all, so one run tells the whole story."""

    def __init__(self, root: object, missing: Mapping[str, str]) -> None:
        self.missing = dict(missing)
        listed = "; ".join(f"{key}: {need}" for key, need in self.missing.items())
        super().__init__(
            f"{root}: cannot import: the dataset lacks {len(self.missing)} feature(s) this "
            f"project's dataset needs: {listed}"
        )
