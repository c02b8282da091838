"""The finger mechanics of the simulated gripper, without threads or CAN (a plain state machine).

The fingers move toward their target at the commanded speed. With an obstacle of width ``w``
between them, closing past ``w`` is blocked: the opening stops at ``w``, the force rises to the
force limit and the fault becomes ``OBSTRUCTED``, which is what a grasp looks like on this
gripper.
"""

from __future__ import annotations

import math

from rvaf_robot.gripper.codes import CommandCode, FaultCode
from rvaf_robot.gripper.limits import MAX_POSITION_M, MIN_POSITION_M, check_position
from rvaf_robot.gripper.messages import CanGripperCommand


class SimulatedFingers:
    """Finger opening, force and fault of a simulated parallel gripper, advanced by ``step``."""

    def __init__(self, position_m: float = MAX_POSITION_M) -> None:
        self.position_m = check_position(position_m)
        self.target_m = self.position_m
        self.speed_m_s = 0.0
        self.force_limit_n = 0.0
        self.force_n = 0.0
        self.moving = False
        self.fault = FaultCode.NONE
        self._obstacle_width_m: float | None = None

    @property
    def obstacle_width_m(self) -> float | None:
        """Width of the object between the fingers, or ``None`` for none."""
        return self._obstacle_width_m

    @obstacle_width_m.setter
    def obstacle_width_m(self, width_m: float | None) -> None:
        if width_m is not None:
            width_m = check_position(width_m)
            if width_m <= MIN_POSITION_M:
                raise ValueError(f"an obstacle must be wider than 0 m, got {width_m}")
        self._obstacle_width_m = width_m

    def apply(self, command: CanGripperCommand) -> None:
        """Take a decoded command. Motion commands are ignored while a latching fault is active."""
        code = command.code
        if code is CommandCode.STOP:
            self.target_m = self.position_m
            self.moving = False
        elif code is CommandCode.CLEAR_FAULT:
            self.fault = FaultCode.NONE
        elif code.is_motion and not self.fault.is_latching:
            self.fault = FaultCode.NONE  # a new motion clears OBSTRUCTED and BAD_COMMAND
            if code is CommandCode.OPEN:
                self.target_m = MAX_POSITION_M
            elif code is CommandCode.CLOSE:
                self.target_m = MIN_POSITION_M
            else:
                self.target_m = command.position_m
            self.speed_m_s = command.speed_m_s
            self.force_limit_n = command.force_n
            self.moving = not math.isclose(self.target_m, self.position_m, abs_tol=1e-12)
            if not self.moving:
                self.position_m = self.target_m

    def raise_fault(self, fault: FaultCode) -> None:
        """Make ``fault`` active; a latching one stops the fingers where they are."""
        self.fault = FaultCode(fault)
        if self.fault.is_latching:
            self.target_m = self.position_m
            self.moving = False

    def step(self, dt_s: float) -> FaultCode | None:
        """Advance the fingers by ``dt_s`` seconds; return the fault this step raised, if any."""
        if not self.moving or dt_s <= 0:
            return None
        travel = self.speed_m_s * dt_s
        closing = self.target_m < self.position_m
        if closing:
            new_position = max(self.target_m, self.position_m - travel)
        else:
            new_position = min(self.target_m, self.position_m + travel)
        obstacle = self._obstacle_width_m
        if closing and obstacle is not None and self.position_m >= obstacle > new_position:
            self.position_m = obstacle
            self.target_m = obstacle
            self.force_n = self.force_limit_n
            self.moving = False
            self.fault = FaultCode.OBSTRUCTED
            return FaultCode.OBSTRUCTED
        self.position_m = new_position
        self.force_n = 0.0
        if self.position_m == self.target_m:
            self.moving = False
        return None
