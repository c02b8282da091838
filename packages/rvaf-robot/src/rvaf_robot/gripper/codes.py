"""Command and fault codes of the gripper protocol (the values are on the wire and in the DBC)."""

from __future__ import annotations

from enum import IntEnum


class CommandCode(IntEnum):
    """Byte 0 of a command frame."""

    OPEN = 1  # move to the fully open position (85 mm) with the given force limit and speed
    CLOSE = 2  # move to 0 mm; stopping on an object at the force limit is a grasp
    MOVE = 3  # move to the target position
    STOP = 4  # stop where the fingers are, keep the force already applied
    CLEAR_FAULT = 5  # clear the active fault (re-enables motion after a latching fault)
    STATUS_REQUEST = 6  # answer with a status frame now

    @property
    def is_motion(self) -> bool:
        """Whether the command moves the fingers (and so carries a force limit and a speed)."""
        return self in _MOTION_COMMANDS


_MOTION_COMMANDS = frozenset({CommandCode.OPEN, CommandCode.CLOSE, CommandCode.MOVE})


class FaultCode(IntEnum):
    """The fault byte of the status and fault frames; ``NONE`` when all is well."""

    NONE = 0
    OVERCURRENT = 1  # motor current above its limit (latching)
    OVERTEMPERATURE = 2  # motor or driver too hot (latching)
    OBSTRUCTED = 3  # motion stopped by an object at the force limit: what a grasp looks like
    BAD_COMMAND = 4  # the last command frame was malformed or out of range; it was not executed
    UNDERVOLTAGE = 5  # supply voltage too low to move (latching)
    ENCODER = 6  # position sensor fault (latching)

    @property
    def is_latching(self) -> bool:
        """A latching fault disables motion until a ``CLEAR_FAULT`` command.

        The others (``OBSTRUCTED``, ``BAD_COMMAND``) are cleared by the next valid motion command
        as well.
        """
        return self in _LATCHING_FAULTS


_LATCHING_FAULTS = frozenset(
    {FaultCode.OVERCURRENT, FaultCode.OVERTEMPERATURE, FaultCode.UNDERVOLTAGE, FaultCode.ENCODER}
)
