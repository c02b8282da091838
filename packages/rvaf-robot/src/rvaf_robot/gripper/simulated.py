"""A simulated gripper that answers the CAN protocol like the real device would.

It runs on python-can's ``virtual`` interface (in-process: tests give every device a channel
name of its own) or on a SocketCAN ``vcan`` interface (``interface="socketcan",
channel="vcan0"``). A thread receives commands, moves the fingers
(:class:`~rvaf_robot.gripper.simulated_fingers.SimulatedFingers`), answers every valid command
with a status frame, and sends a status frame every ``status_period_s`` (100 Hz by default).

For tests it can be made silent, told to send garbage frames or CAN error frames (error
frames: ``virtual`` only, SocketCAN does not let a program send them), and to raise a fault.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from typing import Any

from rvaf_robot.extras import MissingExtraError

try:
    import can
except ImportError as error:
    raise MissingExtraError("can", "rvaf_robot.gripper.simulated", error) from error

from rvaf_robot.gripper.codes import CommandCode, FaultCode
from rvaf_robot.gripper.errors import GripperProtocolError
from rvaf_robot.gripper.limits import MAX_POSITION_M, check_timeout
from rvaf_robot.gripper.messages import CanFrame, CanGripperCommand, FaultReport, StatusReport
from rvaf_robot.gripper.protocol import GripperProtocol
from rvaf_robot.gripper.rvaf_protocol import FAULT_BASE_ID, STATUS_BASE_ID, RvafGripperProtocol
from rvaf_robot.gripper.simulated_fingers import SimulatedFingers

logger = logging.getLogger(__name__)

_POLL_S = 0.05  # longest the device thread blocks in recv, so that stop() is prompt
_JOIN_TIMEOUT_S = 5.0

# Payloads that break the RVAF protocol in different ways (offset: the id base of the frame).
_GARBAGE = (
    (STATUS_BASE_ID, bytes(5)),  # wrong length
    (STATUS_BASE_ID, b"\xff\xff\x00\x00\x00\x00\x00\x00"),  # position 6553.5 mm
    (STATUS_BASE_ID, b"\x00\x00\x00\x00\x02\xee\x00\x00"),  # unknown fault code 0xee
    (STATUS_BASE_ID, b"\x00\x00\x00\x00\x80\x00\x00\x00"),  # reserved flag bit
    (STATUS_BASE_ID, b"\x00\x00\x00\x00\x02\x00\x00\x00"),  # fault flag without a fault code
    (FAULT_BASE_ID, b"\x00\x00\x00\x00\x00\x00"),  # fault frame with fault NONE
    (FAULT_BASE_ID, b"\x03\x00"),  # fault frame too short
)


def _to_message(frame: CanFrame) -> can.Message:
    return can.Message(
        arbitration_id=frame.arbitration_id,
        data=frame.data,
        is_extended_id=frame.is_extended_id,
    )


def _command_code_or_none(value: int) -> CommandCode | None:
    try:
        return CommandCode(value)
    except ValueError:
        return None


class SimulatedGripperDevice:
    """A gripper on a CAN bus, simulated in a thread. Use as a context manager or start()/stop().

    ``bus`` may be an existing bus (the device then leaves it open on stop); otherwise the device
    opens ``can.Bus(channel=channel, interface=interface, **bus_kwargs)`` and shuts it down.
    """

    def __init__(
        self,
        channel: str | int | None = "rvaf-gripper",
        interface: str = "virtual",
        *,
        bus: can.BusABC | None = None,
        node_id: int = 1,
        protocol: GripperProtocol | None = None,
        status_period_s: float = 0.01,
        initial_position_m: float = MAX_POSITION_M,
        bus_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        self._protocol = protocol if protocol is not None else RvafGripperProtocol()
        self._node_id = self._protocol.check_node_id(node_id)
        self._status_period_s = check_timeout("status_period_s", status_period_s)
        self._channel = channel
        self._interface = interface
        self._bus_kwargs = dict(bus_kwargs or {})
        self._given_bus = bus
        self._bus: can.BusABC | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._fingers = SimulatedFingers(initial_position_m)
        self._silent = False
        self._ack_sequence = 0
        self._counter = 0
        self._pending: list[can.Message] = []
        self._received: list[CanGripperCommand] = []
        self._bad_commands = 0
        self._status_frames_sent = 0
        self._garbage_index = 0

    # lifecycle

    def start(self) -> SimulatedGripperDevice:
        """Open the bus (unless given one) and start answering. Idempotent."""
        if self._thread is not None:
            return self
        if self._given_bus is not None:
            self._bus = self._given_bus
        else:
            self._bus = can.Bus(
                channel=self._channel, interface=self._interface, **self._bus_kwargs
            )
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run,
            args=(self._bus,),
            name=f"SimulatedGripperDevice-node{self._node_id}",
            daemon=True,
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (joined) and shut down the bus the device opened. Idempotent."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(_JOIN_TIMEOUT_S)
            if thread.is_alive():
                logger.error("simulated gripper thread did not stop within %s s", _JOIN_TIMEOUT_S)
        bus, self._bus = self._bus, None
        if bus is not None and bus is not self._given_bus:
            bus.shutdown()

    def __enter__(self) -> SimulatedGripperDevice:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # state, read by tests

    @property
    def node_id(self) -> int:
        return self._node_id

    @property
    def position_m(self) -> float:
        with self._lock:
            return self._fingers.position_m

    @property
    def force_n(self) -> float:
        with self._lock:
            return self._fingers.force_n

    @property
    def moving(self) -> bool:
        with self._lock:
            return self._fingers.moving

    @property
    def fault(self) -> FaultCode:
        with self._lock:
            return self._fingers.fault

    @property
    def received_commands(self) -> tuple[CanGripperCommand, ...]:
        """Every valid command the device processed, in order (not those while silent)."""
        with self._lock:
            return tuple(self._received)

    @property
    def bad_commands(self) -> int:
        """Command frames to this node that failed to decode (answered with ``BAD_COMMAND``)."""
        with self._lock:
            return self._bad_commands

    @property
    def status_frames_sent(self) -> int:
        with self._lock:
            return self._status_frames_sent

    # behaviour, set by tests

    @property
    def obstacle_width_m(self) -> float | None:
        with self._lock:
            return self._fingers.obstacle_width_m

    @obstacle_width_m.setter
    def obstacle_width_m(self, width_m: float | None) -> None:
        with self._lock:
            self._fingers.obstacle_width_m = width_m

    @property
    def silent(self) -> bool:
        """A silent device receives but neither answers nor sends status; the fingers still move."""
        with self._lock:
            return self._silent

    @silent.setter
    def silent(self, silent: bool) -> None:
        with self._lock:
            self._silent = bool(silent)

    def raise_fault(self, fault: FaultCode) -> None:
        """Make ``fault`` active now (as if the motor overheated, ...) and send its fault frame."""
        with self._lock:
            self._fingers.raise_fault(fault)
            self._pending.append(self._fault_message(FaultCode(fault), None))

    def inject_garbage(self, count: int = 1) -> None:
        """Send ``count`` frames on this node's status and fault ids that break the RVAF protocol
        (wrong length, value out of range, unknown fault code, reserved bits), in turn."""
        with self._lock:
            for _ in range(count):
                base, data = _GARBAGE[self._garbage_index % len(_GARBAGE)]
                self._garbage_index += 1
                self._pending.append(_to_message(CanFrame(base + self._node_id, data)))

    def inject_error_frames(self, count: int = 1) -> None:
        """Send ``count`` CAN error frames (controller problem: rx error passive)."""
        with self._lock:
            for _ in range(count):
                self._pending.append(
                    can.Message(
                        arbitration_id=0x004,
                        is_extended_id=False,
                        is_error_frame=True,
                        data=b"\x00\x10\x00\x00\x00\x00\x00\x00",
                    )
                )

    # the device thread

    def _run(self, bus: can.BusABC) -> None:
        last_step = time.monotonic()
        next_status = last_step
        while not self._stop.is_set():
            timeout = min(_POLL_S, max(0.0, next_status - time.monotonic()))
            try:
                message = bus.recv(timeout=timeout)
            except (can.CanError, OSError) as exc:
                if not self._stop.is_set():
                    logger.warning("simulated gripper: bus failed, stopping: %s", exc)
                return
            now = time.monotonic()
            with self._lock:
                outgoing = self._advance(now - last_step)
                last_step = now
                if message is not None and not self._silent:
                    outgoing.extend(self._handle(message))
                outgoing.extend(self._pending)
                self._pending.clear()
                if now >= next_status:
                    if not self._silent:
                        outgoing.append(self._status_message())
                    next_status += self._status_period_s
                    if next_status < now:  # fell behind (a loaded machine): do not burst
                        next_status = now + self._status_period_s
            for out in outgoing:
                try:
                    bus.send(out, timeout=_POLL_S)
                except (can.CanError, OSError) as exc:
                    if not self._stop.is_set():
                        logger.warning("simulated gripper: send failed, stopping: %s", exc)
                    return

    def _advance(self, dt_s: float) -> list[can.Message]:
        fault = self._fingers.step(dt_s)
        if fault is None or self._silent:
            return []
        return [self._fault_message(fault, None)]

    def _handle(self, message: can.Message) -> list[can.Message]:
        if message.is_error_frame:
            return []
        frame = CanFrame(
            message.arbitration_id,
            b"" if message.is_remote_frame else bytes(message.data),
            message.is_extended_id,
        )
        try:
            command = self._protocol.decode_command(self._node_id, frame)
        except GripperProtocolError as exc:
            logger.info("simulated gripper: bad command frame: %s", exc)
            self._bad_commands += 1
            if not self._fingers.fault.is_latching:
                self._fingers.fault = FaultCode.BAD_COMMAND
            code = _command_code_or_none(frame.data[0] if frame.data else 0)
            return [self._fault_message(FaultCode.BAD_COMMAND, code), self._status_message()]
        if command is None:
            return []
        self._received.append(command)
        self._fingers.apply(command)
        self._ack_sequence = command.sequence
        return [self._status_message()]

    def _status_message(self) -> can.Message:
        fingers = self._fingers
        report = StatusReport(
            position_m=fingers.position_m,
            force_n=fingers.force_n,
            moving=fingers.moving,
            fault=fingers.fault,
            ack_sequence=self._ack_sequence,
            counter=self._counter,
        )
        self._counter = (self._counter + 1) % 256
        self._status_frames_sent += 1
        return _to_message(self._protocol.encode_status(self._node_id, report))

    def _fault_message(self, fault: FaultCode, command: CommandCode | None) -> can.Message:
        report = FaultReport(
            fault=fault,
            command=command,
            position_m=self._fingers.position_m,
            force_n=self._fingers.force_n,
        )
        return _to_message(self._protocol.encode_fault(self._node_id, report))
