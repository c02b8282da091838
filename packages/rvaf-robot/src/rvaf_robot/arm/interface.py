"""What deploy code talks to: one abstract arm, whatever is behind it.

Implementations: ``rvaf_robot.arm.zenoh_arm.ZenohArm`` (any arm node on the bridge: a real
arm's driver node or the MuJoCo simulated arm, which deploy code cannot tell apart).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import TracebackType

from rvaf_robot.bridge.messages import ArmState, GripperState
from rvaf_robot.trajectory import JointTrajectory


class ArmError(RuntimeError):
    """The arm refused a command, or stopped while executing it."""


class ArmTimeoutError(ArmError, TimeoutError):
    """The arm did not answer, or no state arrived, in time."""


class Arm(ABC):
    @abstractmethod
    def connect(self) -> None:
        """Open the link; raise ``ArmTimeoutError`` if the arm does not show up."""

    @abstractmethod
    def disconnect(self) -> None:
        """Close the link. The arm side stops within its watchdog timeout."""

    def __enter__(self) -> Arm:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.disconnect()

    @abstractmethod
    def joint_state(self) -> ArmState:
        """The latest joint state (raises ``ArmTimeoutError`` when it is stale)."""

    @abstractmethod
    def gripper_state(self) -> GripperState:
        """The latest gripper state."""

    @abstractmethod
    def send_trajectory(self, trajectory: JointTrajectory) -> int:
        """Start executing ``trajectory``; returns its id; a refusal raises ``ArmError``."""

    @abstractmethod
    def wait_until_done(self, trajectory_id: int, timeout: float) -> ArmState:
        """Block until that trajectory has finished; ``ArmError`` if the arm stopped early."""

    @abstractmethod
    def move_gripper(self, opening: float, force: float, timeout: float) -> GripperState:
        """Move the fingers to ``opening`` metres (stopping on contact) and wait."""

    @abstractmethod
    def stop(self) -> None:
        """Decelerate to a stop now and hold."""
