"""The pluggable protocol layer: how commands and reports map onto CAN frames.

The driver (:class:`~rvaf_robot.gripper.driver.CanGripper`) only needs the host side,
``encode_command`` and ``decode_report``. A protocol that also implements the device side
(``decode_command``, ``encode_status``, ``encode_fault``) can drive the simulated device too.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from rvaf_robot.gripper.messages import (
    CanFrame,
    CanGripperCommand,
    FaultReport,
    StatusReport,
)


class GripperProtocol(ABC):
    """Encoder and decoder of one gripper protocol; stateless, shared between threads."""

    @abstractmethod
    def check_node_id(self, node_id: int) -> int:
        """Return ``node_id`` if the protocol can address it, else raise ``ValueError``."""

    @abstractmethod
    def encode_command(self, node_id: int, command: CanGripperCommand) -> CanFrame:
        """The frame that sends ``command`` to gripper ``node_id``.

        Raises ``ValueError`` if a value does not fit the wire format.
        """

    @abstractmethod
    def decode_report(self, node_id: int, frame: CanFrame) -> StatusReport | FaultReport | None:
        """Decode a frame the host received.

        ``None`` when the frame is not a report of gripper ``node_id`` (another id: not ours);
        raises :class:`~rvaf_robot.gripper.errors.GripperProtocolError` when it is on one of its
        ids but malformed.
        """

    # Device side: optional, used by the simulated device.

    def decode_command(self, node_id: int, frame: CanFrame) -> CanGripperCommand | None:
        """Decode a frame the device received: ``None`` if it is not a command to ``node_id``,
        ``GripperProtocolError`` if it is one but malformed or out of range."""
        raise NotImplementedError(f"{type(self).__name__} does not implement the device side")

    def encode_status(self, node_id: int, report: StatusReport) -> CanFrame:
        """The status frame of gripper ``node_id``."""
        raise NotImplementedError(f"{type(self).__name__} does not implement the device side")

    def encode_fault(self, node_id: int, report: FaultReport) -> CanFrame:
        """The fault frame of gripper ``node_id``."""
        raise NotImplementedError(f"{type(self).__name__} does not implement the device side")
