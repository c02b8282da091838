"""Exceptions of the CAN gripper driver, all under :class:`GripperError`."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rvaf_robot.gripper.codes import FaultCode
    from rvaf_robot.gripper.status import GripperStatus


class GripperError(Exception):
    """Base class of everything the gripper driver raises on purpose."""


class GripperTimeoutError(GripperError, TimeoutError):
    """No answer in time: the device is silent, or it did not finish a motion within the timeout."""


class GripperConnectionError(GripperError, ConnectionError):
    """The CAN bus failed or was never opened: the driver is disconnected until ``reconnect()``."""


class GripperProtocolError(GripperError, ValueError):
    """A frame on one of the gripper's ids that the protocol cannot decode.

    Wrong length, a value outside its range, an unknown code. The driver counts such frames and
    ignores them; the protocol layer raises this so that the reason can be logged.
    """


class GripperFaultError(GripperError):
    """The gripper reports a fault. ``fault`` is the code; ``status`` the report that carried it."""

    def __init__(
        self, message: str, *, fault: FaultCode, status: GripperStatus | None = None
    ) -> None:
        super().__init__(message)
        self.fault = fault
        self.status = status
