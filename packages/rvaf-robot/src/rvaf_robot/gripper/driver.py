"""``CanGripper``: the host-side driver of a parallel gripper on a CAN bus (python-can).

Positions are in metres, forces in newtons, speeds in m/s; the protocol converts them to its wire
units. A reader thread keeps the latest status; every command waits for the status frame that
acknowledges it (its sequence number), so that a command the device did not get is an error and
not a silent no-op.

Failures, and what the driver does about them:

* no status within ``response_timeout`` after a command, or within ``status_timeout`` while
  waiting for the fingers (a silent device): :class:`GripperTimeoutError`;
* a fault in the acknowledging status, or when the fingers stop: :class:`GripperFaultError`;
* a garbage frame on the gripper's ids (wrong length, bad values): counted in ``stats`` and
  ignored; CAN error frames: counted and logged;
* a ``can.CanError`` from the bus: the driver sends ``STOP`` if the bus still lets it, marks
  itself disconnected and raises :class:`GripperConnectionError` from then on, until
  ``reconnect()`` re-opens the bus (bounded retries, exponential backoff).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from rvaf_robot.extras import MissingExtraError

try:
    import can
except ImportError as error:
    raise MissingExtraError("can", "rvaf_robot.gripper.driver", error) from error

from rvaf_robot.gripper.codes import CommandCode, FaultCode
from rvaf_robot.gripper.errors import (
    GripperConnectionError,
    GripperFaultError,
    GripperProtocolError,
    GripperTimeoutError,
)
from rvaf_robot.gripper.limits import (
    DEFAULT_FORCE_N,
    DEFAULT_SPEED_M_S,
    check_force,
    check_position,
    check_speed,
    check_timeout,
)
from rvaf_robot.gripper.messages import CanFrame, CanGripperCommand, FaultReport, StatusReport
from rvaf_robot.gripper.protocol import GripperProtocol
from rvaf_robot.gripper.rvaf_protocol import RvafGripperProtocol
from rvaf_robot.gripper.stats import GripperStats
from rvaf_robot.gripper.status import GripperStatus

logger = logging.getLogger(__name__)

_READ_POLL_S = 0.05  # longest the reader blocks in recv, so that close() is prompt
_JOIN_TIMEOUT_S = 5.0
_LOG_INTERVAL_S = 1.0  # at most one warning a second about error frames
_SAFE_STOP_TIMEOUT_S = 0.05


@dataclass
class _Link:
    """One opened bus and the reader thread on it; a reconnect makes a new one."""

    bus: can.BusABC
    owned: bool
    stop: threading.Event = field(default_factory=threading.Event)
    reader: threading.Thread | None = None


class CanGripper:
    """Driver of one gripper (``node_id``) on a CAN bus.

    The bus is, in order of precedence: ``bus`` (an open ``can.BusABC``; the driver reads from
    it, so nothing else may, and leaves it open on ``close()``), ``bus_factory`` (called on
    ``connect()`` and on every ``reconnect()`` attempt), or
    ``can.Bus(channel=channel, interface=interface, **bus_kwargs)``. The driver shuts down the
    buses it opened.

    ``response_timeout``: how long a command waits for its acknowledging status;
    ``status_timeout``: the longest gap between status frames (100 Hz nominal) before the device
    counts as silent. Use as a context manager, or ``connect()`` and ``close()``.
    """

    def __init__(
        self,
        channel: str | int | None = "can0",
        interface: str = "socketcan",
        *,
        bus: can.BusABC | None = None,
        bus_factory: Callable[[], can.BusABC] | None = None,
        node_id: int = 1,
        protocol: GripperProtocol | None = None,
        response_timeout: float = 0.25,
        status_timeout: float = 0.25,
        bus_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        if bus is not None and bus_factory is not None:
            raise ValueError("give either bus or bus_factory, not both")
        self._protocol = protocol if protocol is not None else RvafGripperProtocol()
        self._node_id = self._protocol.check_node_id(node_id)
        self.response_timeout = check_timeout("response_timeout", response_timeout)
        self.status_timeout = check_timeout("status_timeout", status_timeout)
        self._channel = channel
        self._interface = interface
        self._bus_kwargs = dict(bus_kwargs or {})
        self._given_bus = bus
        self._bus_factory = bus_factory

        self._link: _Link | None = None
        self._send_lock = threading.RLock()  # one command (send + acknowledgement) at a time
        self._cond = threading.Condition()  # guards everything below; notified on every report
        self._connected = False
        self._failure: BaseException | None = None
        self._sequence = 0  # of the last command sent; 1-255, 0 before the first
        self._latest: StatusReport | None = None
        self._latest_status: GripperStatus | None = None
        self._latest_at = 0.0  # time.monotonic() of the latest status
        self._status_serial = 0  # status frames accepted, to tell new ones from the latest
        self._last_fault: FaultReport | None = None
        self._fault_serial = 0
        self._last_counter: int | None = None
        self._last_error_log = -float("inf")
        self._counts = dict.fromkeys(_COUNTERS, 0)
        self._last_garbage_reason: str | None = None

    # connection

    @property
    def node_id(self) -> int:
        return self._node_id

    @property
    def protocol(self) -> GripperProtocol:
        return self._protocol

    @property
    def connected(self) -> bool:
        """True between a successful ``connect()`` and ``close()`` or a bus failure."""
        with self._cond:
            return self._connected

    @property
    def bus(self) -> can.BusABC | None:
        """The bus in use (``None`` when closed)."""
        link = self._link
        return None if link is None else link.bus

    def connect(self) -> CanGripper:
        """Open the bus, start the reader and wait for the first status frame.

        Raises :class:`GripperConnectionError` if the bus cannot be opened and
        :class:`GripperTimeoutError` if no status comes within ``status_timeout`` (the driver is
        then closed again). Does nothing if already connected.
        """
        with self._send_lock:
            if self.connected:
                return self
            self._teardown()
            link = self._open_link()
            with self._cond:
                self._link = link
                self._connected = True
                self._failure = None
                self._last_counter = None
                since = self._status_serial
            link.reader = threading.Thread(
                target=self._read_loop,
                args=(link,),
                name=f"CanGripper-node{self._node_id}-reader",
                daemon=True,
            )
            link.reader.start()
            try:
                report = self._wait_for_first_status(since)
            except BaseException:
                self._teardown()
                raise
            # continue after the device's acknowledgement, so a stale status cannot ack ours
            self._sequence = report.ack_sequence
            return self

    def close(self) -> None:
        """Stop the reader (joined) and shut down the bus if the driver opened it. Idempotent.

        Commands nothing: the fingers stay as they are.
        """
        with self._send_lock:
            self._teardown()

    def __enter__(self) -> CanGripper:
        return self.connect()

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def reconnect(
        self, attempts: int = 5, initial_backoff_s: float = 0.05, max_backoff_s: float = 1.0
    ) -> None:
        """Close whatever is left of the connection and connect again.

        Tries ``attempts`` times, sleeping ``initial_backoff_s`` after the first failure and twice
        as long after each next one (at most ``max_backoff_s``); raises
        :class:`GripperConnectionError` (from the last failure) when every attempt failed.
        """
        if attempts < 1:
            raise ValueError(f"attempts must be at least 1, got {attempts}")
        check_timeout("initial_backoff_s", initial_backoff_s)
        check_timeout("max_backoff_s", max_backoff_s)
        self.close()
        delay = initial_backoff_s
        last_error: Exception | None = None
        for attempt in range(1, attempts + 1):
            try:
                self.connect()
            except (GripperConnectionError, GripperTimeoutError) as exc:
                last_error = exc
                logger.warning(
                    "gripper node %d: reconnect attempt %d/%d failed: %s",
                    self._node_id,
                    attempt,
                    attempts,
                    exc,
                )
            else:
                with self._cond:
                    self._counts["reconnects"] += 1
                logger.info("gripper node %d: reconnected (attempt %d)", self._node_id, attempt)
                return
            if attempt < attempts:
                time.sleep(delay)
                delay = min(delay * 2, max_backoff_s)
        raise GripperConnectionError(
            f"gripper node {self._node_id}: could not reconnect in {attempts} attempts"
        ) from last_error

    # commands

    def open(
        self, force_n: float = DEFAULT_FORCE_N, speed_m_s: float = DEFAULT_SPEED_M_S
    ) -> GripperStatus:
        """Start opening fully (0.085 m); returns the acknowledging status (the fingers move on)."""
        force_n, speed_m_s = check_force(force_n), check_speed(speed_m_s)
        return self._command(
            CommandCode.OPEN, force_n=force_n, speed_m_s=speed_m_s, fault_is_error=True
        )

    def close_fingers(
        self, force_n: float = DEFAULT_FORCE_N, speed_m_s: float = DEFAULT_SPEED_M_S
    ) -> GripperStatus:
        """Start closing toward 0 m with the force limit ``force_n``; returns the acknowledgement.

        Stopping on an object is reported as fault ``OBSTRUCTED``: use :meth:`grasp` to close
        and wait for that.
        """
        force_n, speed_m_s = check_force(force_n), check_speed(speed_m_s)
        return self._command(
            CommandCode.CLOSE, force_n=force_n, speed_m_s=speed_m_s, fault_is_error=True
        )

    def grasp(
        self,
        force_n: float = DEFAULT_FORCE_N,
        speed_m_s: float = DEFAULT_SPEED_M_S,
        timeout: float = 5.0,
    ) -> GripperStatus:
        """Close and wait until the fingers stop, on an object or fully closed.

        Returns the final status: on an object, ``fault`` is ``OBSTRUCTED``, ``force_n`` the limit
        and ``position_m`` the object's width; with nothing between the fingers, ``fault`` is
        ``NONE`` and ``position_m`` 0.
        """
        timeout = check_timeout("timeout", timeout)
        self.close_fingers(force_n, speed_m_s)
        return self.wait_until_still(timeout, accept_obstruction=True)

    def move_to(
        self,
        position_m: float,
        force_n: float = DEFAULT_FORCE_N,
        speed_m_s: float = DEFAULT_SPEED_M_S,
    ) -> GripperStatus:
        """Start moving to the opening ``position_m`` (0–0.085 m); returns the acknowledgement."""
        position_m = check_position(position_m)
        force_n, speed_m_s = check_force(force_n), check_speed(speed_m_s)
        return self._command(
            CommandCode.MOVE,
            position_m=position_m,
            force_n=force_n,
            speed_m_s=speed_m_s,
            fault_is_error=True,
        )

    def stop(self) -> GripperStatus:
        """Stop the fingers where they are (the force already applied is kept). Never raises for
        a fault: stopping is always allowed."""
        return self._command(CommandCode.STOP, fault_is_error=False)

    def clear_fault(self) -> GripperStatus:
        """Clear the active fault; :class:`GripperFaultError` if the device still reports one."""
        status = self._command(CommandCode.CLEAR_FAULT, fault_is_error=False)
        if status.fault is not FaultCode.NONE:
            raise GripperFaultError(
                f"gripper node {self._node_id}: fault {status.fault.name} persists after "
                "CLEAR_FAULT",
                fault=status.fault,
                status=status,
            )
        return status

    def status(self) -> GripperStatus:
        """Ask the device for its status and return the answer (a fresh one, never cached)."""
        return self._command(CommandCode.STATUS_REQUEST, fault_is_error=False)

    @property
    def last_status(self) -> GripperStatus | None:
        """The latest status received (periodic or answer), without asking; ``None`` before any."""
        with self._cond:
            return self._latest_status

    def wait_until_still(
        self, timeout: float = 5.0, *, accept_obstruction: bool = False
    ) -> GripperStatus:
        """Wait for a status, newer than this call, that acknowledges the last command and reports
        the fingers not moving; return it.

        :class:`GripperFaultError` if it reports a fault (``OBSTRUCTED`` is accepted with
        ``accept_obstruction``, as :meth:`grasp` does); :class:`GripperTimeoutError` if the
        device goes silent for ``status_timeout`` or the fingers still move after ``timeout``.
        """
        timeout = check_timeout("timeout", timeout)
        deadline = time.monotonic() + timeout
        with self._cond:
            since = self._status_serial
            sequence = self._sequence
            while True:
                self._raise_if_disconnected()
                report = self._latest
                if self._status_serial > since and report is not None:
                    status = self._latest_status
                    assert status is not None
                    if report.fault.is_latching or (
                        not report.moving and report.ack_sequence == sequence
                    ):
                        if report.fault is FaultCode.NONE or (
                            accept_obstruction and report.fault is FaultCode.OBSTRUCTED
                        ):
                            return status
                        raise GripperFaultError(
                            f"gripper node {self._node_id} stopped with fault {report.fault.name}"
                            f" at {report.position_m * 1000:.1f} mm",
                            fault=report.fault,
                            status=status,
                        )
                now = time.monotonic()
                silent_since = self._latest_at + self.status_timeout
                if now >= silent_since:
                    raise GripperTimeoutError(
                        f"gripper node {self._node_id}: no status for "
                        f"{now - self._latest_at:.3f} s (status_timeout {self.status_timeout} s);"
                        " is the device silent?"
                    )
                if now >= deadline:
                    raise GripperTimeoutError(
                        f"gripper node {self._node_id}: still moving after {timeout} s"
                    )
                self._cond.wait(min(deadline, silent_since) - now)

    # diagnostics

    @property
    def stats(self) -> GripperStats:
        """A snapshot of the traffic counters."""
        with self._cond:
            return GripperStats(**self._counts, last_garbage_reason=self._last_garbage_reason)

    @property
    def last_fault_report(self) -> FaultReport | None:
        """The latest fault frame received, ``None`` before any."""
        with self._cond:
            return self._last_fault

    def __repr__(self) -> str:
        state = "connected" if self.connected else "disconnected"
        return f"CanGripper(node_id={self._node_id}, {state})"

    # internals

    def _open_link(self) -> _Link:
        if self._given_bus is not None:
            return _Link(self._given_bus, owned=False)
        try:
            if self._bus_factory is not None:
                bus = self._bus_factory()
            else:
                bus = can.Bus(channel=self._channel, interface=self._interface, **self._bus_kwargs)
        except (can.CanError, OSError) as exc:
            raise GripperConnectionError(
                f"gripper node {self._node_id}: cannot open the CAN bus: {exc}"
            ) from exc
        return _Link(bus, owned=True)

    def _teardown(self) -> None:
        with self._cond:
            link, self._link = self._link, None
            self._connected = False
            self._cond.notify_all()
        if link is None:
            return
        link.stop.set()
        reader = link.reader
        if reader is not None and reader is not threading.current_thread():
            reader.join(_JOIN_TIMEOUT_S)
            if reader.is_alive():
                logger.error("gripper node %d: reader did not stop", self._node_id)
        if link.owned:
            link.bus.shutdown()

    def _wait_for_first_status(self, since: int) -> StatusReport:
        deadline = time.monotonic() + self.status_timeout
        with self._cond:
            while True:
                self._raise_if_disconnected()
                if self._status_serial > since and self._latest is not None:
                    return self._latest
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise GripperTimeoutError(
                        f"gripper node {self._node_id}: no status frame within "
                        f"{self.status_timeout} s of connecting; is the device powered and on "
                        "this bus?"
                    )
                self._cond.wait(remaining)

    def _raise_if_disconnected(self) -> None:
        """Call with ``self._cond`` held."""
        if not self._connected:
            failure = self._failure
            detail = f" after a bus error ({failure}); call reconnect()" if failure else ""
            raise GripperConnectionError(
                f"gripper node {self._node_id} is not connected{detail}"
            ) from failure

    def _command(
        self,
        code: CommandCode,
        *,
        position_m: float = 0.0,
        force_n: float = 0.0,
        speed_m_s: float = 0.0,
        fault_is_error: bool,
    ) -> GripperStatus:
        with self._send_lock:
            with self._cond:
                self._raise_if_disconnected()
                link = self._link
                since = self._status_serial
                since_fault = self._fault_serial
            assert link is not None
            sequence = self._sequence % 255 + 1  # 1-255: 0 is the device's "nothing yet"
            command = CanGripperCommand(code, sequence, position_m, force_n, speed_m_s)
            frame = self._protocol.encode_command(self._node_id, command)
            self._send(link, frame)
            self._sequence = sequence
            status = self._wait_for_ack(code, sequence, since, since_fault)
        if fault_is_error and status.fault is not FaultCode.NONE:
            raise GripperFaultError(
                f"gripper node {self._node_id} did not execute {code.name}: fault "
                f"{status.fault.name} (clear_fault() clears it)",
                fault=status.fault,
                status=status,
            )
        return status

    def _send(self, link: _Link, frame: CanFrame) -> None:
        message = can.Message(
            arbitration_id=frame.arbitration_id,
            data=frame.data,
            is_extended_id=frame.is_extended_id,
        )
        try:
            link.bus.send(message, timeout=self.response_timeout)
        except (can.CanError, OSError) as exc:
            self._on_bus_failure(link, exc)
            raise GripperConnectionError(
                f"gripper node {self._node_id}: sending failed, driver disconnected: {exc}"
            ) from exc
        with self._cond:
            self._counts["commands_sent"] += 1

    def _wait_for_ack(
        self, code: CommandCode, sequence: int, since: int, since_fault: int
    ) -> GripperStatus:
        deadline = time.monotonic() + self.response_timeout
        with self._cond:
            while True:
                self._raise_if_disconnected()
                report = self._latest
                if (
                    self._status_serial > since
                    and report is not None
                    and report.ack_sequence == sequence
                ):
                    status = self._latest_status
                    assert status is not None
                    return status
                fault = self._last_fault
                if (
                    self._fault_serial > since_fault
                    and fault is not None
                    and fault.fault is FaultCode.BAD_COMMAND
                    and fault.command is code
                ):
                    raise GripperFaultError(
                        f"gripper node {self._node_id} rejected {code.name} as a bad command",
                        fault=FaultCode.BAD_COMMAND,
                        status=self._latest_status,
                    )
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise GripperTimeoutError(
                        f"gripper node {self._node_id}: no acknowledgement of {code.name} within "
                        f"{self.response_timeout} s; is the device silent?"
                    )
                self._cond.wait(remaining)

    def _read_loop(self, link: _Link) -> None:
        while not link.stop.is_set():
            try:
                message = link.bus.recv(timeout=_READ_POLL_S)
            except (can.CanError, OSError) as exc:
                if not link.stop.is_set():
                    self._on_bus_failure(link, exc)
                return
            if message is not None:
                self._on_message(message)

    def _on_message(self, message: can.Message) -> None:
        if message.is_error_frame:
            self._on_error_frame(message)
            return
        frame = CanFrame(
            message.arbitration_id,
            b"" if message.is_remote_frame else bytes(message.data),
            message.is_extended_id,
        )
        try:
            report = self._protocol.decode_report(self._node_id, frame)
        except GripperProtocolError as exc:
            self._count_garbage(str(exc))
            logger.debug("gripper node %d: ignored a garbage frame: %s", self._node_id, exc)
            return
        except Exception as exc:  # a protocol plug-in's bug must not kill the reader
            self._count_garbage(f"{type(exc).__name__}: {exc}")
            logger.exception("gripper node %d: the protocol failed on a frame", self._node_id)
            return
        if report is None:
            return
        received_at = time.monotonic()
        timestamp = message.timestamp if message.timestamp > 0 else time.time()
        with self._cond:
            if isinstance(report, StatusReport):
                self._on_status(report, received_at, timestamp)
            else:
                self._counts["fault_frames"] += 1
                self._last_fault = report
                self._fault_serial += 1
            self._cond.notify_all()
        if isinstance(report, FaultReport):
            logger.warning(
                "gripper node %d reports fault %s%s at %.1f mm",
                self._node_id,
                report.fault.name,
                f" (command {report.command.name})" if report.command else "",
                report.position_m * 1000,
            )

    def _count_garbage(self, reason: str) -> None:
        with self._cond:
            self._counts["garbage_frames"] += 1
            self._last_garbage_reason = reason

    def _on_status(self, report: StatusReport, received_at: float, timestamp: float) -> None:
        """Call with ``self._cond`` held."""
        previous = self._last_counter
        if previous is not None and report.counter != (previous + 1) % 256:
            self._counts["status_counter_gaps"] += 1
        self._last_counter = report.counter
        self._counts["status_frames"] += 1
        self._latest = report
        self._latest_status = GripperStatus(
            position_m=report.position_m,
            force_n=report.force_n,
            moving=report.moving,
            fault=report.fault,
            timestamp=timestamp,
        )
        self._latest_at = received_at
        self._status_serial += 1

    def _on_error_frame(self, message: can.Message) -> None:
        now = time.monotonic()
        with self._cond:
            self._counts["error_frames"] += 1
            count = self._counts["error_frames"]
            loud = now - self._last_error_log >= _LOG_INTERVAL_S
            if loud:
                self._last_error_log = now
        logger.log(
            logging.WARNING if loud else logging.DEBUG,
            "gripper node %d: CAN error frame (id %#x, data %s); %d so far",
            self._node_id,
            message.arbitration_id,
            bytes(message.data).hex(),
            count,
        )

    def _on_bus_failure(self, link: _Link, exc: BaseException) -> None:
        """The bus raised: disconnect (waiters wake up and raise), then try to send STOP."""
        with self._cond:
            if self._link is not link or not self._connected:
                return
            self._connected = False
            self._failure = exc
            self._counts["bus_errors"] += 1
            self._cond.notify_all()
        link.stop.set()
        logger.error("gripper node %d: CAN bus error, disconnected: %s", self._node_id, exc)
        self._send_safe_stop(link)

    def _send_safe_stop(self, link: _Link) -> None:
        sequence = self._sequence % 255 + 1
        try:
            frame = self._protocol.encode_command(
                self._node_id, CanGripperCommand(CommandCode.STOP, sequence)
            )
            link.bus.send(
                can.Message(
                    arbitration_id=frame.arbitration_id,
                    data=frame.data,
                    is_extended_id=frame.is_extended_id,
                ),
                timeout=_SAFE_STOP_TIMEOUT_S,
            )
        except (can.CanError, OSError) as exc:
            logger.error("gripper node %d: could not send STOP: %s", self._node_id, exc)
            return
        self._sequence = sequence
        with self._cond:
            self._counts["commands_sent"] += 1
        logger.warning("gripper node %d: sent STOP after the bus error", self._node_id)


_COUNTERS = (
    "commands_sent",
    "status_frames",
    "fault_frames",
    "garbage_frames",
    "error_frames",
    "status_counter_gaps",
    "bus_errors",
    "reconnects",
)
