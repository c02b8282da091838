"""The hardware side of an arm node: what ``ArmServer`` drives at the control rate.

A real arm's driver implements this over its vendor SDK; ``rvaf_sim.sim_robot`` implements it
over MuJoCo. ``ArmServer`` does the safety checks, the watchdog and the bridge; the backend only
reads sensors and applies set-points.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from rvaf_robot.safety import GripperRange


class ArmBackend(Protocol):
    control_rate_hz: float  # how often ``apply`` is called
    gripper_range: GripperRange  # the gripper's description: commands outside it are refused

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions (rad) and velocities (rad/s), now."""

    def apply(self, positions: np.ndarray) -> None:
        """Command joint positions for the next control period (for a simulator: advance it one
        period)."""

    def brake(self) -> None:
        """Stop as fast as the hardware safely can and hold (the e-stop and the watchdog)."""

    def set_gripper(self, opening: float, force: float) -> None:
        """Start moving the fingers to ``opening`` metres with at most ``force`` newtons (both
        already checked against ``gripper_range`` by the server)."""

    def read_gripper(self) -> tuple[float, float, bool, str, float]:
        """Opening (m), force (N), moving, fault ("" when fine), commanded opening (m)."""
