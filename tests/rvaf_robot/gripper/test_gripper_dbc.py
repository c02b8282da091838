"""gripper.dbc and the struct codec agree: on edge values both ways, and on live bus traffic."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import can
import pytest

from rvaf_robot.gripper import (
    DBC_NODE_ID,
    CanFrame,
    CanGripper,
    CanGripperCommand,
    CommandCode,
    FaultCode,
    FaultReport,
    RvafGripperProtocol,
    SimulatedGripperDevice,
    StatusReport,
    gripper_dbc_path,
)

cantools = pytest.importorskip("cantools")

PROTOCOL = RvafGripperProtocol()
NODE = DBC_NODE_ID
FAST = 0.15


@pytest.fixture(scope="module")
def db() -> Any:
    return cantools.database.load_file(str(gripper_dbc_path()))


def _dbc_id(frame_id: int, node: int) -> int:
    """The DBC's id (node 1) of a frame of ``node``."""
    return frame_id - node + DBC_NODE_ID


def test_dbc_is_shipped_in_the_package_assets() -> None:
    path = gripper_dbc_path()
    assert path.parent.name == "assets"
    assert path.parent.parent.name == "rvaf_robot"
    assert (path.parent / "ur5e_gripper.xml").is_file()  # the directory the wheel already ships


def test_dbc_ids_lengths_and_timing_match_the_protocol(db: Any) -> None:
    command = db.get_message_by_name("GripperCommand")
    status = db.get_message_by_name("GripperStatus")
    fault = db.get_message_by_name("GripperFault")
    assert (command.frame_id, command.length) == (PROTOCOL.command_id(NODE), 8)
    assert (status.frame_id, status.length) == (PROTOCOL.status_id(NODE), 8)
    assert (fault.frame_id, fault.length) == (PROTOCOL.fault_id(NODE), 6)
    assert not any(m.is_extended_frame for m in db.messages)
    assert status.cycle_time == 10  # ms: the simulated device's default period


def test_dbc_value_tables_are_the_enums(db: Any) -> None:
    def table(message: str, signal: str) -> dict[int, str]:
        choices = db.get_message_by_name(message).get_signal_by_name(signal).choices
        return {int(value): str(name) for value, name in choices.items()}

    commands = {int(c): c.name for c in CommandCode}
    faults = {int(f): f.name for f in FaultCode}
    assert table("GripperCommand", "CommandCode") == commands
    assert table("GripperStatus", "FaultCode") == faults
    assert table("GripperFault", "FaultCode") == {k: v for k, v in faults.items() if k != 0}
    assert table("GripperFault", "FaultCommand") == {0: "NONE", **commands}


def _command_cases() -> list[CanGripperCommand]:
    cases = []
    for sequence, (position, force, speed) in itertools.product(
        (1, 255), ((0.0, 1.0, 0.001), (0.085, 250.0, 0.15), (0.0373, 42.7, 0.0333))
    ):
        cases += [
            CanGripperCommand(CommandCode.MOVE, sequence, position, force, speed),
            CanGripperCommand(CommandCode.OPEN, sequence, 0.0, force, speed),
            CanGripperCommand(CommandCode.CLOSE, sequence, 0.0, force, speed),
        ]
        cases += [
            CanGripperCommand(code, sequence)
            for code in (CommandCode.STOP, CommandCode.CLEAR_FAULT, CommandCode.STATUS_REQUEST)
        ]
    return cases


def _check_command_signals(signals: dict[str, float], command: CanGripperCommand) -> None:
    assert signals["CommandCode"] == int(command.code)
    assert signals["Sequence"] == command.sequence
    assert signals["TargetPosition"] == pytest.approx(command.position_m * 1000, abs=1e-6)
    assert signals["ForceLimit"] == pytest.approx(command.force_n, abs=1e-6)
    assert signals["Speed"] == pytest.approx(command.speed_m_s * 1000, abs=1e-6)


def _check_status_signals(signals: dict[str, float], report: StatusReport) -> None:
    assert signals["Position"] == pytest.approx(report.position_m * 1000, abs=1e-6)
    assert signals["Force"] == pytest.approx(report.force_n, abs=1e-6)
    assert signals["Moving"] == int(report.moving)
    assert signals["FaultActive"] == int(report.fault is not FaultCode.NONE)
    assert signals["FaultCode"] == int(report.fault)
    assert signals["CommandAck"] == report.ack_sequence
    assert signals["Counter"] == report.counter


def _check_fault_signals(signals: dict[str, float], report: FaultReport) -> None:
    assert signals["FaultCode"] == int(report.fault)
    assert signals["FaultCommand"] == (0 if report.command is None else int(report.command))
    assert signals["Position"] == pytest.approx(report.position_m * 1000, abs=1e-6)
    assert signals["Force"] == pytest.approx(report.force_n, abs=1e-6)


def test_commands_agree_both_ways(db: Any) -> None:
    for command in _command_cases():
        frame = PROTOCOL.encode_command(NODE, command)
        _check_command_signals(
            db.decode_message(frame.arbitration_id, frame.data, decode_choices=False), command
        )
        data = db.encode_message(
            "GripperCommand",
            {
                "CommandCode": int(command.code),
                "TargetPosition": command.position_m * 1000,
                "ForceLimit": command.force_n,
                "Speed": command.speed_m_s * 1000,
                "Sequence": command.sequence,
            },
        )
        assert bytes(data) == frame.data
        decoded = PROTOCOL.decode_command(NODE, CanFrame(frame.arbitration_id, bytes(data)))
        assert decoded is not None
        assert decoded.code is command.code
        assert decoded.sequence == command.sequence
        assert decoded.position_m == pytest.approx(command.position_m, abs=1e-9)


def test_status_and_fault_frames_agree_both_ways(db: Any) -> None:
    for position, force, moving, fault, ack, counter in itertools.product(
        (0.0, 0.0001, 0.085), (0.0, 250.0), (False, True), FaultCode, (0, 255), (0, 255)
    ):
        report = StatusReport(position, force, moving, fault, ack, counter)
        frame = PROTOCOL.encode_status(NODE, report)
        _check_status_signals(
            db.decode_message(frame.arbitration_id, frame.data, decode_choices=False), report
        )
        data = db.encode_message(
            "GripperStatus",
            {
                "Position": position * 1000,
                "Force": force,
                "Moving": int(moving),
                "FaultActive": int(fault is not FaultCode.NONE),
                "FaultCode": int(fault),
                "CommandAck": ack,
                "Counter": counter,
            },
        )
        assert bytes(data) == frame.data
        assert PROTOCOL.decode_report(NODE, CanFrame(frame.arbitration_id, bytes(data))) == (
            PROTOCOL.decode_report(NODE, frame)
        )
    for fault, command in itertools.product(
        [f for f in FaultCode if f is not FaultCode.NONE], (None, *CommandCode)
    ):
        report = FaultReport(fault, command, 0.0427, 61.5)
        frame = PROTOCOL.encode_fault(NODE, report)
        _check_fault_signals(
            db.decode_message(frame.arbitration_id, frame.data, decode_choices=False), report
        )
        data = db.encode_message(
            "GripperFault",
            {
                "FaultCode": int(fault),
                "FaultCommand": 0 if command is None else int(command),
                "Position": 42.7,
                "Force": 61.5,
            },
        )
        assert bytes(data) == frame.data


@pytest.mark.parametrize("node", [1, 5])
def test_dbc_decodes_the_traffic_of_both_directions(
    db: Any,
    channel: str,
    capture: can.BusABC,
    drain: Callable[[can.BusABC], list[can.Message]],
    wait_for: Callable[..., bool],
    node: int,
) -> None:
    with (
        SimulatedGripperDevice(channel, node_id=node) as device,
        CanGripper(channel, "virtual", node_id=node, response_timeout=1.0) as gripper,
    ):
        gripper.status()
        gripper.move_to(0.0512, force_n=33.3, speed_m_s=FAST)
        gripper.wait_until_still()
        device.obstacle_width_m = 0.0207
        gripper.grasp(force_n=77.7, speed_m_s=FAST)
        gripper.open(force_n=10.0, speed_m_s=FAST)
        gripper.stop()
        device.raise_fault(FaultCode.UNDERVOLTAGE)
        assert wait_for(lambda: gripper.stats.fault_frames >= 2)
        gripper.clear_fault()
        sent = device.received_commands
    frames = drain(capture)

    commands, statuses, faults = [], [], []
    for message in frames:
        frame = CanFrame(message.arbitration_id, bytes(message.data), message.is_extended_id)
        signals = db.decode_message(
            _dbc_id(message.arbitration_id, node), message.data, decode_choices=False
        )
        if message.arbitration_id == PROTOCOL.command_id(node):
            command = PROTOCOL.decode_command(node, frame)
            assert command is not None
            _check_command_signals(signals, command)
            commands.append(command)
        elif message.arbitration_id == PROTOCOL.status_id(node):
            report = PROTOCOL.decode_report(node, frame)
            assert isinstance(report, StatusReport)
            _check_status_signals(signals, report)
            statuses.append(report)
        else:
            assert message.arbitration_id == PROTOCOL.fault_id(node)
            fault = PROTOCOL.decode_report(node, frame)
            assert isinstance(fault, FaultReport)
            _check_fault_signals(signals, fault)
            faults.append(fault)

    # every frame was one of the three, and the capture saw what the device got
    assert len(commands) + len(statuses) + len(faults) == len(frames)
    assert commands == list(sent)
    assert [c.code for c in commands] == [
        CommandCode.STATUS_REQUEST,
        CommandCode.MOVE,
        CommandCode.CLOSE,
        CommandCode.OPEN,
        CommandCode.STOP,
        CommandCode.CLEAR_FAULT,
    ]
    move = commands[1]
    dbc_move = db.decode_message(
        _dbc_id(PROTOCOL.command_id(node), node),
        PROTOCOL.encode_command(node, move).data,
    )
    assert dbc_move["CommandCode"] == "MOVE"
    assert dbc_move["TargetPosition"] == pytest.approx(51.2)
    assert dbc_move["ForceLimit"] == pytest.approx(33.3)
    assert dbc_move["Speed"] == pytest.approx(150.0)
    assert [f.fault for f in faults] == [FaultCode.OBSTRUCTED, FaultCode.UNDERVOLTAGE]
    grasped = [s for s in statuses if s.fault is FaultCode.OBSTRUCTED]
    assert grasped
    assert grasped[0].position_m == pytest.approx(0.0207)
    assert grasped[0].force_n == pytest.approx(77.7)
    # the rolling counter counts every status frame
    counters = [s.counter for s in statuses]
    assert all(b == (a + 1) % 256 for a, b in itertools.pairwise(counters))
