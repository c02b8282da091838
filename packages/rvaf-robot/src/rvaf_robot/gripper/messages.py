"""What travels between the driver and the device, in SI units, before and after the protocol.

A :class:`GripperProtocol` turns a :class:`CanGripperCommand` into a :class:`CanFrame` and a frame
from the device into a :class:`StatusReport` or a :class:`FaultReport`; the simulated device uses
the reverse direction. None of these depend on python-can.
"""

from __future__ import annotations

from dataclasses import dataclass

from rvaf_robot.gripper.codes import CommandCode, FaultCode


@dataclass(frozen=True)
class CanFrame:
    """One classic CAN data frame: identifier and 0–8 payload bytes."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False


@dataclass(frozen=True)
class CanGripperCommand:
    """A command to the gripper device, as one CAN command frame holds it.

    Not the bridge's ``rvaf_robot.bridge.messages.GripperCommand`` (a target opening and force
    sent to the arm node over Zenoh): this is the device-level command the driver encodes, with
    its code, sequence number and speed.

    ``position_m`` is used by ``MOVE`` only; ``force_n`` (force limit) and ``speed_m_s`` by the
    motion commands (``OPEN``, ``CLOSE``, ``MOVE``); unused fields are 0. ``sequence`` (1–255) is
    echoed by the device in the status frames once it has processed the command.
    """

    code: CommandCode
    sequence: int
    position_m: float = 0.0
    force_n: float = 0.0
    speed_m_s: float = 0.0


@dataclass(frozen=True)
class StatusReport:
    """A decoded status frame.

    ``ack_sequence`` is the sequence number of the last command the device processed (0 before
    the first one since power-up); ``counter`` rolls over 255 → 0 from one status frame to the next.
    """

    position_m: float
    force_n: float
    moving: bool
    fault: FaultCode
    ack_sequence: int
    counter: int


@dataclass(frozen=True)
class FaultReport:
    """A decoded fault frame, sent by the device when a fault becomes active.

    ``command`` is the command that caused it (``None`` when no command did, or the offending
    frame's code byte was not a known command).
    """

    fault: FaultCode
    command: CommandCode | None
    position_m: float
    force_n: float
