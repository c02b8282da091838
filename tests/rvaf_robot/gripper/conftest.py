"""Fixtures of the gripper tests: a virtual CAN channel per test, a simulated device, a driver.

Every bus, device and driver is closed at teardown, and a test fails if it leaves a driver or
device thread running.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import pytest

from rvaf_robot.gripper import CanGripper, SimulatedGripperDevice

# Generous: these only expire when a test expects them to, and the machine is shared.
RESPONSE_TIMEOUT_S = 1.0
STATUS_TIMEOUT_S = 1.0
THREAD_PREFIXES = ("CanGripper", "SimulatedGripperDevice")


def _wait_for(predicate: Callable[[], bool], timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return predicate()
        time.sleep(0.005)
    return True


def _drain(bus: can.BusABC) -> list[can.Message]:
    messages = []
    while (message := bus.recv(timeout=0)) is not None:
        messages.append(message)
    return messages


@pytest.fixture
def wait_for() -> Callable[..., bool]:
    """``wait_for(predicate, timeout=3.0)``: poll until it holds or the time is up."""
    return _wait_for


@pytest.fixture
def drain() -> Callable[[can.BusABC], list[can.Message]]:
    """``drain(bus)``: every message queued on ``bus`` so far."""
    return _drain


@pytest.fixture(autouse=True)
def _no_leaked_threads() -> Iterator[None]:
    yield
    leaked = [t.name for t in threading.enumerate() if t.name.startswith(THREAD_PREFIXES)]
    assert not leaked, f"threads left running: {leaked}"


@pytest.fixture
def channel() -> str:
    """A virtual CAN channel that no other test shares."""
    return f"gripper-test-{uuid.uuid4().hex}"


@pytest.fixture
def capture(channel: str) -> Iterator[can.BusABC]:
    """A third bus on the channel, opened first: it sees every frame of both sides."""
    with can.Bus(interface="virtual", channel=channel) as bus:
        yield bus


@pytest.fixture
def device(channel: str, capture: can.BusABC) -> Iterator[SimulatedGripperDevice]:
    with SimulatedGripperDevice(channel, "virtual") as simulated:
        yield simulated


@pytest.fixture
def gripper(channel: str, device: SimulatedGripperDevice) -> Iterator[CanGripper]:
    with CanGripper(
        channel,
        "virtual",
        response_timeout=RESPONSE_TIMEOUT_S,
        status_timeout=STATUS_TIMEOUT_S,
    ) as driver:
        yield driver
