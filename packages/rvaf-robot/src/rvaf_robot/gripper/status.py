"""The gripper state the driver hands to its callers."""

from __future__ import annotations

from dataclasses import dataclass

from rvaf_robot.gripper.codes import FaultCode


@dataclass(frozen=True)
class GripperStatus:
    """One status report of the gripper, in SI units.

    ``position_m`` is the finger opening (0 = closed, 0.085 = fully open); ``force_n`` the grip
    force; ``fault`` is ``FaultCode.NONE`` when all is well (``OBSTRUCTED`` with the force at its
    limit is a grasp); ``timestamp`` is in seconds since the epoch, the time the CAN interface
    received the frame (the closest to a capture time the protocol offers).
    """

    position_m: float
    force_n: float
    moving: bool
    fault: FaultCode
    timestamp: float
