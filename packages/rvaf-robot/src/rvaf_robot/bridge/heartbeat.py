"""A node's heartbeat: ``heartbeat`` frames on ``health/<node>`` at a fixed rate.

The arm node watches the heartbeat of the controller it obeys: when it stops (the controller
crashed, hung or lost the network) for longer than the watchdog's timeout, the arm stops.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from rvaf_robot.bridge.messages import Heartbeat

HEARTBEAT_RATE_HZ = 50.0  # fast enough that a 100 ms watchdog sees several per period


class HeartbeatPublisher:
    """Publishes the node's heartbeat from a daemon thread until ``close``."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        node: str,
        counters: Callable[[], dict[str, int]] = dict,
        rate_hz: float = HEARTBEAT_RATE_HZ,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self._publisher = session.declare_publisher(key)
        self._node = node
        self._counters = counters
        self._period = 1.0 / rate_hz
        self._stop = threading.Event()
        self._sequence = 0
        self._thread = threading.Thread(target=self._run, name=f"heartbeat-{node}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_beat = time.monotonic()
        while not self._stop.is_set():
            beat = Heartbeat(self._node, self._sequence, time.time(), self._counters())
            self._publisher.put(beat.encode(self._node))
            self._sequence += 1
            next_beat += self._period
            self._stop.wait(max(0.0, next_beat - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._publisher.undeclare()


class Watchdog:
    """Trips when ``feed`` has not been called for ``timeout`` seconds (monotonic clock)."""

    def __init__(self, timeout: float) -> None:
        if not timeout > 0:
            raise ValueError(f"watchdog timeout must be positive, got {timeout}")
        self.timeout = timeout
        self._last = -float("inf")
        self._lock = threading.Lock()

    def feed(self) -> None:
        with self._lock:
            self._last = time.monotonic()

    def silence(self, now: float | None = None) -> float:
        """Seconds since the last feed (inf before the first), at ``now`` (a ``time.monotonic``
        reading; default: the current one)."""
        with self._lock:
            return (time.monotonic() if now is None else now) - self._last

    def expired(self) -> bool:
        return self.silence() > self.timeout
