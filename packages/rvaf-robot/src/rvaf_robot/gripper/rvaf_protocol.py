"""The RVAF parallel-gripper CAN protocol, encoded with :mod:`struct` (no cantools at runtime).

Three classic frames, 11-bit ids offset by the node id (1–127), little-endian fields; the
layouts are also in ``rvaf_robot/assets/gripper.dbc`` and described in the package README
("CAN gripper protocol")::

    command  0x200 + node, host → gripper, 8 bytes  "<BHHHB"
             code, target position [0.1 mm], force limit [0.1 N], speed [0.1 mm/s], sequence
    status   0x180 + node, gripper → host, 8 bytes  "<HHBBBB"
             position [0.1 mm], force [0.1 N], flags (bit 0 moving, bit 1 fault active),
             fault code, acknowledged sequence, rolling counter
    fault    0x080 + node, gripper → host, 6 bytes  "<BBHH"
             fault code, offending command code (0: none), position [0.1 mm], force [0.1 N]
"""

from __future__ import annotations

import math
import struct

from rvaf_robot.gripper.codes import CommandCode, FaultCode
from rvaf_robot.gripper.errors import GripperProtocolError
from rvaf_robot.gripper.messages import CanFrame, CanGripperCommand, FaultReport, StatusReport
from rvaf_robot.gripper.protocol import GripperProtocol

COMMAND_BASE_ID = 0x200
STATUS_BASE_ID = 0x180
FAULT_BASE_ID = 0x080
MIN_NODE_ID = 1
MAX_NODE_ID = 127

POSITION_PER_M = 10_000  # wire units (0.1 mm) per metre
FORCE_PER_N = 10  # wire units (0.1 N) per newton
SPEED_PER_M_S = 10_000  # wire units (0.1 mm/s) per m/s

MAX_POSITION_RAW = 850  # 85.0 mm
MIN_FORCE_RAW, MAX_FORCE_RAW = 10, 2500  # 1.0–250.0 N (a force limit of a motion command)
MAX_FORCE_REPORTED_RAW = 2500  # the force in a status or fault frame: 0–250.0 N
MIN_SPEED_RAW, MAX_SPEED_RAW = 10, 1500  # 1.0–150.0 mm/s
MIN_SEQUENCE, MAX_SEQUENCE = 1, 255  # 0 is the "no command yet" acknowledgement

FLAG_MOVING = 0x01
FLAG_FAULT_ACTIVE = 0x02
_KNOWN_FLAGS = FLAG_MOVING | FLAG_FAULT_ACTIVE

_COMMAND = struct.Struct("<BHHHB")
_STATUS = struct.Struct("<HHBBBB")
_FAULT = struct.Struct("<BBHH")

_FAULT_CODES = frozenset(int(code) for code in FaultCode)
_COMMAND_CODES = frozenset(int(code) for code in CommandCode)


def _to_raw(name: str, value: float, per_unit: int, low: int, high: int, unit: str) -> int:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    raw = round(value * per_unit)
    if not low <= raw <= high:
        raise ValueError(
            f"{name} = {value:g} {unit} does not fit the wire range "
            f"[{low / per_unit:g}, {high / per_unit:g}] {unit}"
        )
    return raw


class RvafGripperProtocol(GripperProtocol):
    """The protocol of ``gripper.dbc``; see the module docstring and the README for the layout."""

    def check_node_id(self, node_id: int) -> int:
        if isinstance(node_id, bool) or not isinstance(node_id, int):
            raise TypeError(f"node_id must be an int, got {node_id!r}")
        if not MIN_NODE_ID <= node_id <= MAX_NODE_ID:
            raise ValueError(
                f"node_id must be within [{MIN_NODE_ID}, {MAX_NODE_ID}], got {node_id}"
            )
        return node_id

    def command_id(self, node_id: int) -> int:
        return COMMAND_BASE_ID + self.check_node_id(node_id)

    def status_id(self, node_id: int) -> int:
        return STATUS_BASE_ID + self.check_node_id(node_id)

    def fault_id(self, node_id: int) -> int:
        return FAULT_BASE_ID + self.check_node_id(node_id)

    # host side

    def encode_command(self, node_id: int, command: CanGripperCommand) -> CanFrame:
        code = CommandCode(command.code)
        sequence = command.sequence
        if not MIN_SEQUENCE <= sequence <= MAX_SEQUENCE:
            raise ValueError(f"sequence must be within [1, 255], got {sequence}")
        position = force = speed = 0
        if code is CommandCode.MOVE:
            position = _to_raw(
                "position_m", command.position_m, POSITION_PER_M, 0, MAX_POSITION_RAW, "m"
            )
        elif command.position_m != 0:
            raise ValueError(
                f"position_m is only used by MOVE, got {command.position_m} for {code.name}"
            )
        if code.is_motion:
            force = _to_raw(
                "force_n", command.force_n, FORCE_PER_N, MIN_FORCE_RAW, MAX_FORCE_RAW, "N"
            )
            speed = _to_raw(
                "speed_m_s", command.speed_m_s, SPEED_PER_M_S, MIN_SPEED_RAW, MAX_SPEED_RAW, "m/s"
            )
        elif command.force_n != 0 or command.speed_m_s != 0:
            raise ValueError(f"{code.name} takes no force limit or speed")
        data = _COMMAND.pack(int(code), position, force, speed, sequence)
        return CanFrame(self.command_id(node_id), data)

    def decode_report(self, node_id: int, frame: CanFrame) -> StatusReport | FaultReport | None:
        if frame.is_extended_id:
            return None
        if frame.arbitration_id == self.status_id(node_id):
            return self._decode_status(frame.data)
        if frame.arbitration_id == self.fault_id(node_id):
            return self._decode_fault(frame.data)
        return None

    def _decode_status(self, data: bytes) -> StatusReport:
        if len(data) != _STATUS.size:
            raise GripperProtocolError(
                f"status frame has {len(data)} bytes, expected {_STATUS.size}"
            )
        position, force, flags, fault, ack, counter = _STATUS.unpack(data)
        _check_position_raw("status", position)
        _check_force_raw("status", force)
        if flags & ~_KNOWN_FLAGS:
            raise GripperProtocolError(f"status frame has reserved flag bits set: {flags:#04x}")
        fault_code = _fault_code("status", fault)
        fault_active = bool(flags & FLAG_FAULT_ACTIVE)
        if fault_active != (fault_code is not FaultCode.NONE):
            raise GripperProtocolError(
                f"status frame: fault-active flag {int(fault_active)} contradicts fault code "
                f"{fault}"
            )
        return StatusReport(
            position_m=position / POSITION_PER_M,
            force_n=force / FORCE_PER_N,
            moving=bool(flags & FLAG_MOVING),
            fault=fault_code,
            ack_sequence=ack,
            counter=counter,
        )

    def _decode_fault(self, data: bytes) -> FaultReport:
        if len(data) != _FAULT.size:
            raise GripperProtocolError(f"fault frame has {len(data)} bytes, expected {_FAULT.size}")
        fault, command, position, force = _FAULT.unpack(data)
        fault_code = _fault_code("fault", fault)
        if fault_code is FaultCode.NONE:
            raise GripperProtocolError("fault frame with fault code NONE")
        _check_position_raw("fault", position)
        _check_force_raw("fault", force)
        return FaultReport(
            fault=fault_code,
            command=CommandCode(command) if command in _COMMAND_CODES else None,
            position_m=position / POSITION_PER_M,
            force_n=force / FORCE_PER_N,
        )

    # device side

    def decode_command(self, node_id: int, frame: CanFrame) -> CanGripperCommand | None:
        if frame.is_extended_id or frame.arbitration_id != self.command_id(node_id):
            return None
        data = frame.data
        if len(data) != _COMMAND.size:
            raise GripperProtocolError(
                f"command frame has {len(data)} bytes, expected {_COMMAND.size}"
            )
        code_raw, position, force, speed, sequence = _COMMAND.unpack(data)
        if code_raw not in _COMMAND_CODES:
            raise GripperProtocolError(f"unknown command code {code_raw}")
        code = CommandCode(code_raw)
        if sequence < MIN_SEQUENCE:
            raise GripperProtocolError("command sequence 0 is reserved")
        if not code.is_motion:  # the parameter fields are ignored
            return CanGripperCommand(code, sequence)
        if not MIN_FORCE_RAW <= force <= MAX_FORCE_RAW:
            raise GripperProtocolError(
                f"{code.name}: force limit {force / FORCE_PER_N:g} N out of range"
            )
        if not MIN_SPEED_RAW <= speed <= MAX_SPEED_RAW:
            raise GripperProtocolError(
                f"{code.name}: speed {speed / SPEED_PER_M_S:g} m/s out of range"
            )
        position_m = 0.0
        if code is CommandCode.MOVE:
            _check_position_raw("command", position)
            position_m = position / POSITION_PER_M
        return CanGripperCommand(
            code,
            sequence,
            position_m=position_m,
            force_n=force / FORCE_PER_N,
            speed_m_s=speed / SPEED_PER_M_S,
        )

    def encode_status(self, node_id: int, report: StatusReport) -> CanFrame:
        position = _to_raw(
            "position_m", report.position_m, POSITION_PER_M, 0, MAX_POSITION_RAW, "m"
        )
        force = _to_raw("force_n", report.force_n, FORCE_PER_N, 0, MAX_FORCE_REPORTED_RAW, "N")
        for name, value in (("ack_sequence", report.ack_sequence), ("counter", report.counter)):
            if not 0 <= value <= 255:
                raise ValueError(f"{name} must be within [0, 255], got {value}")
        fault = FaultCode(report.fault)
        flags = (FLAG_MOVING if report.moving else 0) | (
            FLAG_FAULT_ACTIVE if fault is not FaultCode.NONE else 0
        )
        data = _STATUS.pack(position, force, flags, int(fault), report.ack_sequence, report.counter)
        return CanFrame(self.status_id(node_id), data)

    def encode_fault(self, node_id: int, report: FaultReport) -> CanFrame:
        fault = FaultCode(report.fault)
        if fault is FaultCode.NONE:
            raise ValueError("a fault frame needs a fault code other than NONE")
        position = _to_raw(
            "position_m", report.position_m, POSITION_PER_M, 0, MAX_POSITION_RAW, "m"
        )
        force = _to_raw("force_n", report.force_n, FORCE_PER_N, 0, MAX_FORCE_REPORTED_RAW, "N")
        command = 0 if report.command is None else int(CommandCode(report.command))
        data = _FAULT.pack(int(fault), command, position, force)
        return CanFrame(self.fault_id(node_id), data)


def _check_position_raw(frame: str, raw: int) -> None:
    if raw > MAX_POSITION_RAW:
        raise GripperProtocolError(f"{frame} frame: position {raw / 10:g} mm beyond 85 mm")


def _check_force_raw(frame: str, raw: int) -> None:
    if raw > MAX_FORCE_REPORTED_RAW:
        raise GripperProtocolError(f"{frame} frame: force {raw / FORCE_PER_N:g} N beyond 250 N")


def _fault_code(frame: str, raw: int) -> FaultCode:
    if raw not in _FAULT_CODES:
        raise GripperProtocolError(f"{frame} frame: unknown fault code {raw}")
    return FaultCode(raw)
