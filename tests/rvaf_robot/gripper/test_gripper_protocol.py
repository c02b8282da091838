"""The RVAF gripper protocol on its own: ids, byte layout, round trips, edge values, garbage."""

from __future__ import annotations

import itertools
import struct

import pytest

from rvaf_robot.gripper import (
    CanFrame,
    CanGripperCommand,
    CommandCode,
    FaultCode,
    FaultReport,
    GripperProtocol,
    GripperProtocolError,
    RvafGripperProtocol,
    StatusReport,
)

PROTOCOL = RvafGripperProtocol()
NODE = 1

MOTION_EDGES = [
    # (position_m, force_n, speed_m_s)
    (0.0, 1.0, 0.001),
    (0.085, 250.0, 0.15),
    (0.0425, 40.0, 0.05),
    (0.0001, 0.1 * 11, 0.0011),
    (0.0849, 249.9, 0.1499),
]


def _commands() -> list[CanGripperCommand]:
    commands = []
    for sequence in (1, 128, 255):
        for position, force, speed in MOTION_EDGES:
            commands.append(CanGripperCommand(CommandCode.MOVE, sequence, position, force, speed))
            commands.append(CanGripperCommand(CommandCode.OPEN, sequence, 0.0, force, speed))
            commands.append(CanGripperCommand(CommandCode.CLOSE, sequence, 0.0, force, speed))
        for code in (CommandCode.STOP, CommandCode.CLEAR_FAULT, CommandCode.STATUS_REQUEST):
            commands.append(CanGripperCommand(code, sequence))
    return commands


def _statuses() -> list[StatusReport]:
    reports = []
    for position, force, moving, fault, ack, counter in itertools.product(
        (0.0, 0.0001, 0.0425, 0.085),
        (0.0, 0.1, 250.0),
        (False, True),
        list(FaultCode),
        (0, 255),
        (0, 1, 255),
    ):
        reports.append(StatusReport(position, force, moving, fault, ack, counter))
    return reports


def _faults() -> list[FaultReport]:
    return [
        FaultReport(fault, command, position, force)
        for fault in FaultCode
        if fault is not FaultCode.NONE
        for command in (None, *CommandCode)
        for position, force in ((0.0, 0.0), (0.085, 250.0), (0.0312, 17.3))
    ]


def _assert_same_command(decoded: CanGripperCommand | None, sent: CanGripperCommand) -> None:
    assert decoded is not None
    assert decoded.code is sent.code
    assert decoded.sequence == sent.sequence
    assert decoded.position_m == pytest.approx(sent.position_m, abs=1e-9)
    assert decoded.force_n == pytest.approx(sent.force_n, abs=1e-9)
    assert decoded.speed_m_s == pytest.approx(sent.speed_m_s, abs=1e-9)


def test_is_a_gripper_protocol() -> None:
    assert isinstance(PROTOCOL, GripperProtocol)


@pytest.mark.parametrize(
    ("node", "command_id", "status_id", "fault_id"),
    [(1, 0x201, 0x181, 0x081), (5, 0x205, 0x185, 0x085), (127, 0x27F, 0x1FF, 0x0FF)],
)
def test_ids_follow_the_node_id(node: int, command_id: int, status_id: int, fault_id: int) -> None:
    assert PROTOCOL.command_id(node) == command_id
    assert PROTOCOL.status_id(node) == status_id
    assert PROTOCOL.fault_id(node) == fault_id
    frame = PROTOCOL.encode_command(node, CanGripperCommand(CommandCode.STOP, 1))
    assert frame.arbitration_id == command_id
    assert not frame.is_extended_id


@pytest.mark.parametrize("node", [0, 128, -1, 0x800])
def test_node_ids_outside_1_to_127_are_refused(node: int) -> None:
    with pytest.raises(ValueError, match="node_id"):
        PROTOCOL.check_node_id(node)


def test_node_id_must_be_an_int() -> None:
    with pytest.raises(TypeError, match="node_id"):
        PROTOCOL.check_node_id(True)


def test_command_byte_layout() -> None:
    command = CanGripperCommand(
        CommandCode.MOVE, 7, position_m=0.0425, force_n=40.0, speed_m_s=0.05
    )
    frame = PROTOCOL.encode_command(NODE, command)
    # code, 425 × 0.1 mm, 400 × 0.1 N, 500 × 0.1 mm/s, sequence; little endian
    assert frame.data == bytes([3, 0xA9, 0x01, 0x90, 0x01, 0xF4, 0x01, 7])


def test_status_byte_layout() -> None:
    report = StatusReport(0.085, 250.0, True, FaultCode.OBSTRUCTED, 9, 200)
    frame = PROTOCOL.encode_status(NODE, report)
    assert frame.arbitration_id == 0x181
    assert frame.data == struct.pack("<HHBBBB", 850, 2500, 0b11, 3, 9, 200)


def test_fault_byte_layout() -> None:
    report = FaultReport(FaultCode.BAD_COMMAND, CommandCode.MOVE, 0.0123, 4.5)
    frame = PROTOCOL.encode_fault(NODE, report)
    assert frame.arbitration_id == 0x081
    assert frame.data == struct.pack("<BBHH", 4, 3, 123, 45)


@pytest.mark.parametrize("command", _commands(), ids=repr)
def test_command_round_trip(command: CanGripperCommand) -> None:
    frame = PROTOCOL.encode_command(NODE, command)
    assert len(frame.data) == 8
    _assert_same_command(PROTOCOL.decode_command(NODE, frame), command)


def test_status_round_trip_over_every_field_and_edge() -> None:
    for report in _statuses():
        decoded = PROTOCOL.decode_report(NODE, PROTOCOL.encode_status(NODE, report))
        assert isinstance(decoded, StatusReport)
        assert decoded.position_m == pytest.approx(report.position_m, abs=1e-9)
        assert decoded.force_n == pytest.approx(report.force_n, abs=1e-9)
        assert (decoded.moving, decoded.fault) == (report.moving, report.fault)
        assert (decoded.ack_sequence, decoded.counter) == (report.ack_sequence, report.counter)


def test_fault_round_trip_over_every_code() -> None:
    for report in _faults():
        decoded = PROTOCOL.decode_report(NODE, PROTOCOL.encode_fault(NODE, report))
        assert isinstance(decoded, FaultReport)
        assert (decoded.fault, decoded.command) == (report.fault, report.command)
        assert decoded.position_m == pytest.approx(report.position_m, abs=1e-9)
        assert decoded.force_n == pytest.approx(report.force_n, abs=1e-9)


def test_wire_resolution_is_a_tenth_of_a_millimetre_and_newton() -> None:
    command = CanGripperCommand(
        CommandCode.MOVE, 1, position_m=0.04236, force_n=12.34, speed_m_s=0.1
    )
    decoded = PROTOCOL.decode_command(NODE, PROTOCOL.encode_command(NODE, command))
    assert decoded is not None
    assert decoded.position_m == pytest.approx(0.0424, abs=1e-12)
    assert decoded.force_n == pytest.approx(12.3, abs=1e-12)


@pytest.mark.parametrize(
    ("command", "match"),
    [
        (CanGripperCommand(CommandCode.MOVE, 1, 0.08506, 40.0, 0.05), "position_m"),
        (CanGripperCommand(CommandCode.MOVE, 1, -0.001, 40.0, 0.05), "position_m"),
        (CanGripperCommand(CommandCode.MOVE, 1, float("nan"), 40.0, 0.05), "finite"),
        (CanGripperCommand(CommandCode.CLOSE, 1, 0.0, 0.0, 0.05), "force_n"),
        (CanGripperCommand(CommandCode.CLOSE, 1, 0.0, 250.1, 0.05), "force_n"),
        (CanGripperCommand(CommandCode.OPEN, 1, 0.0, 40.0, 0.2), "speed_m_s"),
        (CanGripperCommand(CommandCode.OPEN, 1, 0.0, 40.0, 0.0), "speed_m_s"),
        (CanGripperCommand(CommandCode.OPEN, 1, 0.05, 40.0, 0.05), "only used by MOVE"),
        (CanGripperCommand(CommandCode.STOP, 1, 0.0, 40.0, 0.0), "no force limit or speed"),
        (CanGripperCommand(CommandCode.STOP, 0), "sequence"),
        (CanGripperCommand(CommandCode.STOP, 256), "sequence"),
    ],
)
def test_encoder_refuses_values_outside_the_wire_format(
    command: CanGripperCommand, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        PROTOCOL.encode_command(NODE, command)


def test_frames_of_other_ids_and_extended_frames_are_not_ours() -> None:
    status = PROTOCOL.encode_status(NODE, StatusReport(0.01, 0.0, False, FaultCode.NONE, 0, 0))
    assert PROTOCOL.decode_report(2, status) is None  # another node's status
    assert PROTOCOL.decode_report(NODE, CanFrame(0x181, status.data, is_extended_id=True)) is None
    command = PROTOCOL.encode_command(NODE, CanGripperCommand(CommandCode.STOP, 1))
    assert PROTOCOL.decode_report(NODE, command) is None  # a command is not a report
    assert PROTOCOL.decode_command(2, command) is None
    assert PROTOCOL.decode_command(NODE, status) is None


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (CanFrame(0x181, bytes(7)), "7 bytes"),
        (CanFrame(0x181, bytes(9)), "9 bytes"),
        (CanFrame(0x181, b""), "0 bytes"),
        (CanFrame(0x181, struct.pack("<HHBBBB", 851, 0, 0, 0, 0, 0)), "position"),
        (CanFrame(0x181, struct.pack("<HHBBBB", 0, 2501, 0, 0, 0, 0)), "force"),
        (CanFrame(0x181, struct.pack("<HHBBBB", 0, 0, 0x04, 0, 0, 0)), "reserved flag"),
        (CanFrame(0x181, struct.pack("<HHBBBB", 0, 0, 0x02, 7, 0, 0)), "unknown fault code 7"),
        (CanFrame(0x181, struct.pack("<HHBBBB", 0, 0, 0x02, 0, 0, 0)), "contradicts"),
        (CanFrame(0x181, struct.pack("<HHBBBB", 0, 0, 0x00, 1, 0, 0)), "contradicts"),
        (CanFrame(0x081, bytes(5)), "5 bytes"),
        (CanFrame(0x081, struct.pack("<BBHH", 0, 0, 0, 0)), "NONE"),
        (CanFrame(0x081, struct.pack("<BBHH", 0xEE, 0, 0, 0)), "unknown fault code"),
        (CanFrame(0x081, struct.pack("<BBHH", 1, 0, 900, 0)), "position"),
    ],
)
def test_garbage_reports_raise_protocol_errors(frame: CanFrame, match: str) -> None:
    with pytest.raises(GripperProtocolError, match=match):
        PROTOCOL.decode_report(NODE, frame)


def test_fault_frame_with_unknown_command_byte_names_no_command() -> None:
    report = PROTOCOL.decode_report(NODE, CanFrame(0x081, struct.pack("<BBHH", 1, 99, 0, 0)))
    assert isinstance(report, FaultReport)
    assert report.command is None


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (bytes(7), "7 bytes"),
        (struct.pack("<BHHHB", 0, 0, 0, 0, 1), "unknown command code 0"),
        (struct.pack("<BHHHB", 9, 0, 0, 0, 1), "unknown command code 9"),
        (struct.pack("<BHHHB", 4, 0, 0, 0, 0), "sequence 0"),
        (struct.pack("<BHHHB", 3, 851, 400, 500, 1), "position"),
        (struct.pack("<BHHHB", 3, 100, 9, 500, 1), "force"),
        (struct.pack("<BHHHB", 1, 0, 2501, 500, 1), "force"),
        (struct.pack("<BHHHB", 2, 0, 400, 9, 1), "speed"),
        (struct.pack("<BHHHB", 2, 0, 400, 1501, 1), "speed"),
    ],
)
def test_garbage_commands_raise_protocol_errors(data: bytes, match: str) -> None:
    with pytest.raises(GripperProtocolError, match=match):
        PROTOCOL.decode_command(NODE, CanFrame(0x201, data))


def test_device_ignores_the_parameter_fields_it_does_not_use() -> None:
    stop = PROTOCOL.decode_command(NODE, CanFrame(0x201, struct.pack("<BHHHB", 4, 999, 1, 2, 3)))
    assert stop == CanGripperCommand(CommandCode.STOP, 3)
    opened = PROTOCOL.decode_command(
        NODE, CanFrame(0x201, struct.pack("<BHHHB", 1, 999, 400, 500, 3))
    )
    assert opened == CanGripperCommand(CommandCode.OPEN, 3, 0.0, 40.0, 0.05)


def test_status_encoder_refuses_out_of_range_fields() -> None:
    with pytest.raises(ValueError, match="position_m"):
        PROTOCOL.encode_status(NODE, StatusReport(0.09, 0.0, False, FaultCode.NONE, 0, 0))
    with pytest.raises(ValueError, match="counter"):
        PROTOCOL.encode_status(NODE, StatusReport(0.0, 0.0, False, FaultCode.NONE, 0, 256))
    with pytest.raises(ValueError, match="NONE"):
        PROTOCOL.encode_fault(NODE, FaultReport(FaultCode.NONE, None, 0.0, 0.0))


def test_latching_faults() -> None:
    latching = {code for code in FaultCode if code.is_latching}
    assert latching == {
        FaultCode.OVERCURRENT,
        FaultCode.OVERTEMPERATURE,
        FaultCode.UNDERVOLTAGE,
        FaultCode.ENCODER,
    }
    motion = {code for code in CommandCode if code.is_motion}
    assert motion == {CommandCode.OPEN, CommandCode.CLOSE, CommandCode.MOVE}
