"""Bus failures under the driver: safe state (STOP, disconnected), then bounded reconnects."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import can
import pytest

from rvaf_robot.gripper import (
    CanGripper,
    CommandCode,
    GripperConnectionError,
    SimulatedGripperDevice,
)

FAST = 0.15


class _FlakyBus(can.BusABC):
    """A virtual bus whose receiving or sending can be made to fail like a bus-off controller."""

    def __init__(self, channel: str) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel)
        self.fail_recv = threading.Event()
        self.fail_send = threading.Event()
        super().__init__(channel=channel)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.fail_recv.is_set():
            raise can.CanOperationError("controller went bus-off (simulated)")
        return self._inner.recv(timeout), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_send.is_set():
            raise can.CanOperationError("transmit failed (simulated)")
        self._inner.send(msg, timeout)

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()


@pytest.fixture
def flaky_bus(channel: str) -> Iterator[_FlakyBus]:
    bus = _FlakyBus(channel)
    yield bus
    bus.shutdown()


def test_reconnect_after_the_bus_is_shut_down_under_the_driver(
    gripper: CanGripper, device: SimulatedGripperDevice, wait_for: Callable[..., bool]
) -> None:
    gripper.move_to(0.05, speed_m_s=FAST)
    gripper.wait_until_still()
    old_bus = gripper.bus
    assert old_bus is not None
    old_bus.shutdown()  # pulled from under the driver: its reader gets a CanError
    assert wait_for(lambda: not gripper.connected)
    assert gripper.stats.bus_errors == 1
    with pytest.raises(GripperConnectionError, match="reconnect"):
        gripper.status()
    with pytest.raises(GripperConnectionError):
        gripper.wait_until_still()
    gripper.reconnect(attempts=3, initial_backoff_s=0.01)
    assert gripper.connected
    assert gripper.bus is not old_bus
    assert gripper.stats.reconnects == 1
    assert gripper.status().position_m == pytest.approx(0.05, abs=1e-4)
    gripper.move_to(0.07, speed_m_s=FAST)
    assert gripper.wait_until_still().position_m == pytest.approx(0.07, abs=1e-4)


def test_receive_error_sends_stop_and_disconnects(
    channel: str,
    device: SimulatedGripperDevice,
    flaky_bus: _FlakyBus,
    wait_for: Callable[..., bool],
) -> None:
    with CanGripper(bus=flaky_bus) as gripper:
        gripper.move_to(0.0, speed_m_s=0.01)  # a long, slow close
        flaky_bus.fail_recv.set()
        assert wait_for(lambda: not gripper.connected)
        # the bus still sends, so the driver stopped the fingers before letting go
        assert wait_for(lambda: device.received_commands[-1].code is CommandCode.STOP)
        assert wait_for(lambda: not device.moving)
        assert gripper.stats.bus_errors == 1
        with pytest.raises(GripperConnectionError):
            gripper.open()
        # a transient error: the caller's bus works again, reconnect reuses it
        flaky_bus.fail_recv.clear()
        gripper.reconnect(attempts=2, initial_backoff_s=0.01)
        assert gripper.status().moving is False
    # the driver leaves a bus it was given open
    flaky_bus.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))


def test_send_error_disconnects_with_a_connection_error(
    device: SimulatedGripperDevice, flaky_bus: _FlakyBus
) -> None:
    with CanGripper(bus=flaky_bus) as gripper:
        flaky_bus.fail_send.set()
        with pytest.raises(GripperConnectionError, match="sending failed") as caught:
            gripper.move_to(0.03)
        assert isinstance(caught.value.__cause__, can.CanError)
        assert not gripper.connected
        assert gripper.stats.bus_errors == 1


def test_reconnect_retries_with_backoff_until_the_bus_opens(
    channel: str, device: SimulatedGripperDevice
) -> None:
    calls: list[float] = []

    def factory() -> can.BusABC:
        calls.append(time.monotonic())
        if len(calls) in (2, 3):  # the first reconnect attempts fail
            raise can.CanInitializationError("interface is down (simulated)")
        return can.Bus(interface="virtual", channel=channel)

    with CanGripper(bus_factory=factory) as gripper:
        assert len(calls) == 1
        gripper.reconnect(attempts=5, initial_backoff_s=0.05, max_backoff_s=1.0)
        assert gripper.connected
        assert len(calls) == 4
        # slept 0.05 s, then 0.1 s between the attempts
        assert calls[2] - calls[1] >= 0.045
        assert calls[3] - calls[2] >= 0.095
        assert gripper.status().fault.name == "NONE"


def test_reconnect_gives_up_after_its_attempts(channel: str) -> None:
    calls = 0

    def factory() -> can.BusABC:
        nonlocal calls
        calls += 1
        raise can.CanInitializationError("no such interface (simulated)")

    gripper = CanGripper(bus_factory=factory)
    start = time.monotonic()
    with pytest.raises(GripperConnectionError, match="3 attempts") as caught:
        gripper.reconnect(attempts=3, initial_backoff_s=0.01, max_backoff_s=0.02)
    assert time.monotonic() - start < 20.0  # backoffs of at most 0.02 s, not a hang
    assert calls == 3
    assert isinstance(caught.value.__cause__, GripperConnectionError)
    assert not gripper.connected


def test_reconnect_to_a_silent_device_fails_with_bounded_time(
    channel: str, device: SimulatedGripperDevice
) -> None:
    with CanGripper(channel, "virtual", status_timeout=0.1) as gripper:
        device.silent = True
        start = time.monotonic()
        with pytest.raises(GripperConnectionError, match="2 attempts"):
            gripper.reconnect(attempts=2, initial_backoff_s=0.01)
        assert time.monotonic() - start < 20.0  # two status timeouts of 0.1 s, not a hang
        assert not gripper.connected
        assert gripper.bus is None
        device.silent = False
        gripper.reconnect()
        assert gripper.connected
