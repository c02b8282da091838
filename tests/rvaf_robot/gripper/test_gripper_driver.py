"""CanGripper against the simulated device on a virtual bus: commands, motion, faults, garbage."""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable

import pytest

from rvaf_robot.gripper import (
    CanFrame,
    CanGripper,
    CanGripperCommand,
    CommandCode,
    FaultCode,
    FaultReport,
    GripperConnectionError,
    GripperFaultError,
    GripperStatus,
    GripperTimeoutError,
    RvafGripperProtocol,
    SimulatedGripperDevice,
    StatusReport,
)

FAST = 0.15  # m/s, the top speed: the full 85 mm in 0.57 s
WIRE = 1e-4  # the protocol's position resolution, 0.1 mm


def _last_command(device: SimulatedGripperDevice) -> CanGripperCommand:
    return device.received_commands[-1]


@pytest.mark.parametrize(
    ("call", "expected"),
    [
        (
            lambda g: g.open(force_n=20.0, speed_m_s=0.1),
            CanGripperCommand(CommandCode.OPEN, 0, 0.0, 20.0, 0.1),
        ),
        (
            lambda g: g.close_fingers(force_n=35.5, speed_m_s=0.02),
            CanGripperCommand(CommandCode.CLOSE, 0, 0.0, 35.5, 0.02),
        ),
        (
            lambda g: g.move_to(0.0421, 12.3, 0.0456),
            CanGripperCommand(CommandCode.MOVE, 0, 0.0421, 12.3, 0.0456),
        ),
        (lambda g: g.stop(), CanGripperCommand(CommandCode.STOP, 0)),
        (lambda g: g.clear_fault(), CanGripperCommand(CommandCode.CLEAR_FAULT, 0)),
        (lambda g: g.status(), CanGripperCommand(CommandCode.STATUS_REQUEST, 0)),
    ],
    ids=["open", "close_fingers", "move_to", "stop", "clear_fault", "status"],
)
def test_every_command_round_trips(
    gripper: CanGripper,
    device: SimulatedGripperDevice,
    call: Callable[[CanGripper], GripperStatus],
    expected: CanGripperCommand,
) -> None:
    before = len(device.received_commands)
    status = call(gripper)
    assert isinstance(status, GripperStatus)
    assert len(device.received_commands) == before + 1
    got = _last_command(device)
    assert got.code is expected.code
    assert got.sequence >= 1
    assert got.position_m == pytest.approx(expected.position_m, abs=1e-9)
    assert got.force_n == pytest.approx(expected.force_n, abs=1e-9)
    assert got.speed_m_s == pytest.approx(expected.speed_m_s, abs=1e-9)
    # the answer reflects the device after the command: moving iff it was told to move somewhere
    assert status.moving == (expected.code in (CommandCode.CLOSE, CommandCode.MOVE))
    assert status.fault is FaultCode.NONE
    assert status.timestamp == pytest.approx(time.time(), abs=60)


def test_sequence_numbers_advance_and_skip_zero(
    gripper: CanGripper, device: SimulatedGripperDevice
) -> None:
    for _ in range(260):
        gripper.status()
    sequences = [c.sequence for c in device.received_commands]
    assert len(sequences) == 260
    assert 0 not in sequences
    assert all(b == a % 255 + 1 for a, b in itertools.pairwise(sequences))


def test_open_close_and_move_reach_the_commanded_position(
    gripper: CanGripper, device: SimulatedGripperDevice
) -> None:
    assert gripper.status().position_m == pytest.approx(0.085)
    gripper.move_to(0.0423, speed_m_s=FAST)
    still = gripper.wait_until_still(timeout=5.0)
    assert not still.moving
    assert still.position_m == pytest.approx(0.0423, abs=WIRE)
    assert device.position_m == pytest.approx(0.0423, abs=1e-9)
    gripper.close_fingers(speed_m_s=FAST)
    closed = gripper.wait_until_still(timeout=5.0)
    assert closed.position_m == pytest.approx(0.0, abs=WIRE)
    assert closed.fault is FaultCode.NONE
    gripper.open(speed_m_s=FAST)
    opened = gripper.wait_until_still(timeout=5.0)
    assert opened.position_m == pytest.approx(0.085, abs=WIRE)
    assert gripper.last_status is not None
    assert gripper.last_status.position_m == pytest.approx(0.085, abs=WIRE)


def test_wait_until_still_waits_for_the_motion(gripper: CanGripper) -> None:
    start = time.monotonic()
    ack = gripper.move_to(0.055, speed_m_s=0.1)  # 30 mm at 100 mm/s: 0.3 s
    assert ack.moving
    assert ack.position_m > 0.08
    still = gripper.wait_until_still(timeout=5.0)
    assert time.monotonic() - start >= 0.25
    assert still.position_m == pytest.approx(0.055, abs=WIRE)


def test_grasp_stops_at_the_obstacle_with_the_force_at_its_limit(
    gripper: CanGripper, device: SimulatedGripperDevice
) -> None:
    device.obstacle_width_m = 0.031
    grasped = gripper.grasp(force_n=60.0, speed_m_s=FAST, timeout=5.0)
    assert grasped.fault is FaultCode.OBSTRUCTED
    assert grasped.position_m == pytest.approx(0.031, abs=WIRE)
    assert grasped.force_n == pytest.approx(60.0)
    assert not grasped.moving
    assert gripper.last_fault_report is not None
    assert gripper.last_fault_report.fault is FaultCode.OBSTRUCTED
    # opening releases the object and clears OBSTRUCTED
    gripper.open(speed_m_s=FAST)
    opened = gripper.wait_until_still()
    assert opened.fault is FaultCode.NONE
    assert opened.force_n == 0.0


def test_grasp_with_nothing_between_the_fingers_closes_fully(gripper: CanGripper) -> None:
    closed = gripper.grasp(speed_m_s=FAST)
    assert closed.fault is FaultCode.NONE
    assert closed.position_m == pytest.approx(0.0, abs=WIRE)


def test_a_move_blocked_by_an_object_is_a_fault(
    gripper: CanGripper, device: SimulatedGripperDevice
) -> None:
    device.obstacle_width_m = 0.05
    gripper.move_to(0.02, force_n=25.0, speed_m_s=FAST)
    with pytest.raises(GripperFaultError, match="OBSTRUCTED") as caught:
        gripper.wait_until_still()
    assert caught.value.fault is FaultCode.OBSTRUCTED
    assert caught.value.status is not None
    assert caught.value.status.position_m == pytest.approx(0.05, abs=WIRE)


def test_silent_device_gives_timeouts_quickly(channel: str, device: SimulatedGripperDevice) -> None:
    with CanGripper(channel, "virtual", response_timeout=0.2, status_timeout=0.2) as gripper:
        gripper.move_to(0.01, speed_m_s=0.01)  # slow: still moving when the device falls silent
        device.silent = True
        start = time.monotonic()
        with pytest.raises(GripperTimeoutError, match="no acknowledgement"):
            gripper.status()
        with pytest.raises(GripperTimeoutError, match="silent"):
            gripper.wait_until_still(timeout=30.0)
        with pytest.raises(GripperTimeoutError):
            gripper.open()
        # Three timeouts of 0.2 s, not the 30 s wait: a bound a busy machine cannot reach.
        assert time.monotonic() - start < 20.0
        assert gripper.connected  # silence is not a bus failure
        device.silent = False
        assert gripper.status().fault is FaultCode.NONE


def test_wait_until_still_times_out_on_a_slow_motion(gripper: CanGripper) -> None:
    gripper.move_to(0.0, speed_m_s=0.001)  # 85 s of travel
    start = time.monotonic()
    with pytest.raises(GripperTimeoutError, match="still moving"):
        gripper.wait_until_still(timeout=0.3)
    assert time.monotonic() - start < 20.0  # the 0.3 s timeout, not the 85 s of travel
    gripper.stop()


def test_connect_to_an_absent_device_times_out_and_leaks_nothing(channel: str) -> None:
    gripper = CanGripper(channel, "virtual", status_timeout=0.2)
    start = time.monotonic()
    with pytest.raises(GripperTimeoutError, match="no status frame"):
        gripper.connect()
    assert time.monotonic() - start < 20.0  # the 0.2 s status timeout, not a hang
    assert not gripper.connected
    assert gripper.bus is None
    gripper.close()  # idempotent


def test_garbage_frames_are_counted_and_ignored(
    gripper: CanGripper, device: SimulatedGripperDevice, wait_for: Callable[..., bool]
) -> None:
    gripper.move_to(0.06, speed_m_s=FAST)
    gripper.wait_until_still()
    frames_before = gripper.stats.status_frames
    device.inject_garbage(21)  # three rounds of every kind of garbage
    assert wait_for(lambda: gripper.stats.garbage_frames == 21)
    stats = gripper.stats
    assert stats.last_garbage_reason
    assert stats.status_counter_gaps == 0  # no garbage was taken for a status
    assert stats.fault_frames == 0
    # the driver keeps working and its state was not touched by the garbage
    status = gripper.status()
    assert status.position_m == pytest.approx(0.06, abs=WIRE)
    assert status.fault is FaultCode.NONE
    assert gripper.stats.status_frames > frames_before
    gripper.move_to(0.07, speed_m_s=FAST)
    assert gripper.wait_until_still().position_m == pytest.approx(0.07, abs=WIRE)


def test_error_frames_are_counted_and_logged(
    gripper: CanGripper,
    device: SimulatedGripperDevice,
    wait_for: Callable[..., bool],
    caplog: pytest.LogCaptureFixture,
) -> None:
    with caplog.at_level(logging.WARNING, logger="rvaf_robot.gripper.driver"):
        device.inject_error_frames(5)
        assert wait_for(lambda: gripper.stats.error_frames == 5)
    assert "CAN error frame" in caplog.text
    assert gripper.stats.garbage_frames == 0
    assert gripper.connected
    assert gripper.status().fault is FaultCode.NONE


def test_fault_raises_and_clear_fault_clears_it(
    gripper: CanGripper, device: SimulatedGripperDevice, wait_for: Callable[..., bool]
) -> None:
    gripper.move_to(0.0, speed_m_s=0.02)
    device.raise_fault(FaultCode.OVERTEMPERATURE)
    with pytest.raises(GripperFaultError, match="OVERTEMPERATURE") as caught:
        gripper.wait_until_still()
    assert caught.value.fault is FaultCode.OVERTEMPERATURE
    assert wait_for(lambda: gripper.stats.fault_frames >= 1)
    report = gripper.last_fault_report
    assert report is not None
    assert report.fault is FaultCode.OVERTEMPERATURE
    # while latched, motion is refused (the device acknowledges and does not move)
    stuck_at = device.position_m
    with pytest.raises(GripperFaultError) as refused:
        gripper.move_to(0.08, speed_m_s=FAST)
    assert refused.value.fault is FaultCode.OVERTEMPERATURE
    assert refused.value.status is not None
    assert gripper.status().fault is FaultCode.OVERTEMPERATURE
    assert device.position_m == stuck_at
    # stop is always allowed and does not raise
    assert gripper.stop().fault is FaultCode.OVERTEMPERATURE
    cleared = gripper.clear_fault()
    assert cleared.fault is FaultCode.NONE
    gripper.move_to(0.08, speed_m_s=FAST)
    assert gripper.wait_until_still().position_m == pytest.approx(0.08, abs=WIRE)


class _ForceZeroProtocol(RvafGripperProtocol):
    """A buggy protocol plug-in: sends MOVE with a force limit of 0, which the device rejects."""

    def encode_command(self, node_id: int, command: CanGripperCommand) -> CanFrame:
        frame = super().encode_command(node_id, command)
        if command.code is CommandCode.MOVE:
            data = bytearray(frame.data)
            data[3:5] = b"\x00\x00"
            frame = CanFrame(frame.arbitration_id, bytes(data))
        return frame


def test_bad_command_is_a_fault_not_a_timeout(channel: str, device: SimulatedGripperDevice) -> None:
    with CanGripper(channel, "virtual", protocol=_ForceZeroProtocol()) as gripper:
        # Answered by the fault frame: a timeout would raise GripperTimeoutError instead.
        with pytest.raises(GripperFaultError, match="bad command") as caught:
            gripper.move_to(0.04)
        assert caught.value.fault is FaultCode.BAD_COMMAND
        assert device.bad_commands == 1
        assert device.position_m == 0.085
        # BAD_COMMAND does not latch: a valid motion command clears it
        gripper.open(speed_m_s=FAST)
        assert gripper.wait_until_still().fault is FaultCode.NONE


def test_status_ignores_other_nodes(channel: str) -> None:
    with (
        SimulatedGripperDevice(channel, node_id=3) as third,
        SimulatedGripperDevice(channel, node_id=4, initial_position_m=0.01) as fourth,
        CanGripper(channel, "virtual", node_id=4) as gripper,
    ):
        assert gripper.status().position_m == pytest.approx(0.01)
        gripper.move_to(0.02, speed_m_s=FAST)
        gripper.wait_until_still()
        assert third.received_commands == ()
        assert [c.code for c in fourth.received_commands] == [
            CommandCode.STATUS_REQUEST,
            CommandCode.MOVE,
        ]
        assert gripper.stats.garbage_frames == 0


def test_commands_from_two_threads_are_each_acknowledged(
    gripper: CanGripper, device: SimulatedGripperDevice
) -> None:
    errors: list[BaseException] = []

    def ask() -> None:
        try:
            for _ in range(20):
                gripper.status()
        except BaseException as exc:  # handed to the test thread
            errors.append(exc)

    threads = [threading.Thread(target=ask) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(30)
    assert not errors
    assert len(device.received_commands) == 40


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda g: g.move_to(-0.001), r"position_m must be within \[0, 0.085\] m"),
        (lambda g: g.move_to(0.0851), r"position_m must be within \[0, 0.085\] m, got 0.0851"),
        (lambda g: g.move_to(math.nan), "position_m must be finite"),
        (lambda g: g.move_to(math.inf), "position_m must be finite"),
        (lambda g: g.move_to(0.04, force_n=-1.0), r"force_n must be within \[1, 250\] N"),
        (lambda g: g.move_to(0.04, force_n=0.0), "force_n"),
        (lambda g: g.move_to(0.04, force_n=math.nan), "force_n must be finite"),
        (lambda g: g.open(force_n=300.0), "force_n"),
        (lambda g: g.close_fingers(speed_m_s=0.0), "speed_m_s"),
        (lambda g: g.close_fingers(speed_m_s=-0.01), "speed_m_s"),
        (lambda g: g.grasp(speed_m_s=math.nan), "speed_m_s"),
        (lambda g: g.grasp(timeout=0.0), "timeout"),
        (lambda g: g.wait_until_still(timeout=-1.0), "timeout"),
        (lambda g: g.reconnect(attempts=0), "attempts"),
    ],
)
def test_input_validation(call: Callable[[CanGripper], object], match: str) -> None:
    gripper = CanGripper("unused", "virtual")  # validation comes before any bus traffic
    with pytest.raises(ValueError, match=match):
        call(gripper)


@pytest.mark.parametrize("value", ["0.04", None, True])
def test_positions_must_be_numbers(value: object) -> None:
    with pytest.raises(TypeError, match="position_m"):
        CanGripper("unused", "virtual").move_to(value)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"node_id": 0}, "node_id"),
        ({"node_id": 128}, "node_id"),
        ({"response_timeout": 0.0}, "response_timeout"),
        ({"status_timeout": math.nan}, "status_timeout"),
        ({"bus": object(), "bus_factory": object}, "either bus or bus_factory"),
    ],
)
def test_constructor_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CanGripper("unused", "virtual", **kwargs)  # type: ignore[arg-type]


def test_commands_before_connect_or_after_close_raise(
    channel: str, device: SimulatedGripperDevice
) -> None:
    gripper = CanGripper(channel, "virtual")
    with pytest.raises(GripperConnectionError, match="not connected"):
        gripper.status()
    with gripper:
        assert gripper.connected
        gripper.status()
    assert not gripper.connected
    with pytest.raises(GripperConnectionError):
        gripper.open()
    with pytest.raises(GripperConnectionError):
        gripper.wait_until_still()


class _FaultFrameBugProtocol(RvafGripperProtocol):
    """A protocol plug-in with a bug: it crashes on fault frames."""

    def decode_report(self, node_id: int, frame: CanFrame) -> StatusReport | FaultReport | None:
        if frame.arbitration_id == self.fault_id(node_id):
            raise RuntimeError("plug-in bug")
        return super().decode_report(node_id, frame)


def test_a_crashing_protocol_does_not_kill_the_reader(
    channel: str,
    device: SimulatedGripperDevice,
    wait_for: Callable[..., bool],
    caplog: pytest.LogCaptureFixture,
) -> None:
    with (
        caplog.at_level(logging.ERROR, logger="rvaf_robot.gripper.driver"),
        CanGripper(channel, "virtual", protocol=_FaultFrameBugProtocol()) as gripper,
    ):
        device.raise_fault(FaultCode.ENCODER)
        assert wait_for(lambda: gripper.stats.garbage_frames == 1)
        assert gripper.stats.last_garbage_reason == "RuntimeError: plug-in bug"
        assert gripper.status().fault is FaultCode.ENCODER  # still reading
    assert "the protocol failed on a frame" in caplog.text
