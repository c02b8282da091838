"""The arm node: an ``ArmBackend`` served over the bridge, with the safety layer in front.

One control thread runs at the backend's rate (200 Hz by default). Every tick it reads the
joints, advances the trajectory being executed (interpolating the commanded samples at the
tick's time), applies the set-point, and publishes ``arm/state`` and ``gripper/state``.

Commands arrive as queries on ``arm/command`` and ``gripper/command`` and are answered with a
``command_reply``; only the configured controller may command, and only while its heartbeat is
alive. Every trajectory is checked (``rvaf_robot.safety``) before it runs, every gripper command
against the gripper's range.

Stopping: an ``estop`` frame (from any node on the bridge) brakes at once and latches until the
controller sends ``estop_reset``; the watchdog brakes when the controller's heartbeat has been
silent for ``SafetyConfig.watchdog_timeout`` while the arm moves; ``close`` brakes and leaves the
arm holding still.

Why a stop always wins (docs/ARCHITECTURE.md, "The arm node and safety"): the check of a
trajectory runs outside the lock, and a trajectory is installed only under the lock, and only if
no stop of any kind (e-stop, ``arm_stop``, watchdog) happened since its check began, the arm is
not e-stopped, the arm is still where the trajectory starts, and the command has not expired. A
stop takes the same lock, so it either comes first (the trajectory is refused) or removes the
installed trajectory, at most one control tick later (the lock is held for one tick's
``apply``). Stops never wait for a check: a trajectory is checked on its own thread, without
the lock, so the callbacks that deliver e-stops and ``arm_stop`` run meanwhile, and the check is
vectorised and bounded in size (milliseconds), so it does not starve the control loop either.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import zenoh

from rvaf_core.wire import Message, WireError
from rvaf_robot.arm.backend import ArmBackend
from rvaf_robot.bridge.heartbeat import HeartbeatPublisher, Watchdog
from rvaf_robot.bridge.inbox import Inbox
from rvaf_robot.bridge.keys import RobotKeys, check_name
from rvaf_robot.bridge.messages import (
    ArmState,
    CommandReply,
    EStop,
    GripperCommand,
    GripperState,
    Heartbeat,
    MessageError,
    SimpleCommand,
    TrajectoryCommand,
)
from rvaf_robot.kinematics import ArmKinematics
from rvaf_robot.safety import (
    SafetyConfig,
    SafetyError,
    check_trajectory,
    check_trajectory_size,
)
from rvaf_robot.trajectory import JointLimits

logger = logging.getLogger(__name__)

SETTLED_POSITION = 2e-3  # rad from the final set-point: a trajectory has arrived
SETTLED_VELOCITY = 2e-2  # rad/s
SETTLE_TIMEOUT = 1.0  # s after the last sample after which "moving" ends regardless
BEAT_QUEUE = 64  # controller heartbeats held between two ticks (the oldest are dropped, counted)
PENDING_TRAJECTORIES = 4  # waiting for the checker; a controller sends one at a time


class CommandExpiredError(SafetyError):
    """A command that could not start within its expiry after it arrived."""


@dataclass(frozen=True)
class _Pending:
    query: zenoh.Query  # answered by the checker thread
    command: TrajectoryCommand
    arrived: float  # time.monotonic() when the query arrived


@dataclass
class _Execution:
    command: TrajectoryCommand
    ticks: int = 0  # control ticks executed: the trajectory's clock (never skips a sample)


class ArmServer:
    """Serve ``backend`` as robot ``keys.robot``, obeying only ``controller``."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: RobotKeys,
        backend: ArmBackend,
        *,
        controller: str,
        kinematics: ArmKinematics | None = None,
        limits: JointLimits | None = None,
        safety: SafetyConfig | None = None,
        node: str = "arm",
    ) -> None:
        self.keys = keys
        self.node = check_name(node, "node name")
        self.controller = check_name(controller, "controller name")
        self.backend = backend
        self.kinematics = kinematics or ArmKinematics()
        self.limits = limits or self.kinematics.joint_limits()
        self.safety = safety or SafetyConfig()
        self.inbox = Inbox()
        self._session = session
        self._lock = threading.Lock()
        self._execution: _Execution | None = None
        self._last_trajectory = -1
        self._estopped = False
        self._stops = 0  # brakes so far (any cause): a trajectory checked across one is void
        self._refused = 0  # commands refused by a safety rule
        self._fault = ""
        self._hold: np.ndarray | None = None  # set-point while not executing
        self._settling = False  # a trajectory's samples are done, the joints still catching up
        self._settle_ticks = 0
        self._controller_alive = Watchdog(self.safety.watchdog_timeout)
        self._stop = threading.Event()
        self.tick_periods: list[float] = []  # measured seconds between ticks (for benchmarks)
        # The loop's own count and clock, for checks that must not depend on a quiet machine:
        self.ticks = 0  # control ticks begun; tick_periods[t - 1] (while recorded) ends tick t
        self.watchdog_trip: tuple[int, float] | None = None  # (tick, silence in s) of the last
        self.max_recorded_periods = 100_000

        self._state_pub = session.declare_publisher(keys.arm_state)
        self._gripper_pub = session.declare_publisher(keys.gripper_state)
        # Heartbeats are queued as they arrive and drained by the control loop just before it
        # checks the watchdog, so that a control thread that was itself held up (a busy
        # machine, the GIL) does not take beats that did arrive for silence. The queue is
        # bounded (a flood must not grow it); what it drops is counted.
        self._beats: deque[bytes] = deque()
        self._beats_lock = threading.Lock()
        self._subscribers = [
            session.declare_subscriber(keys.estop, self._on_estop),
            session.declare_subscriber(keys.health(self.controller), self._on_heartbeat),
        ]
        self._queryables = [
            session.declare_queryable(keys.arm_command, self._on_arm_command),
            session.declare_queryable(keys.gripper_command, self._on_gripper_command),
        ]
        self._heartbeat = HeartbeatPublisher(
            session, keys.health(self.node), self.node, self._counters
        )
        self._pending: queue.Queue[_Pending | None] = queue.Queue(PENDING_TRAJECTORIES)
        self._checker = threading.Thread(target=self._check_pending, name="arm-checks", daemon=True)
        self._checker.start()
        self._thread = threading.Thread(target=self._run, name="arm-control", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ state

    @property
    def estopped(self) -> bool:
        return self._estopped

    @property
    def fault(self) -> str:
        return self._fault

    def _count_refusal(self) -> None:
        with self._beats_lock:  # a small lock that no tick waits on
            self._refused += 1

    def _counters(self) -> dict[str, int]:
        return self.inbox.counters() | {
            "estopped": int(self._estopped),
            "refused_commands": self._refused,
        }

    # ------------------------------------------------------------------ incoming

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._beats_lock:
            if len(self._beats) >= BEAT_QUEUE:
                self._beats.popleft()
                self.inbox.drop("queue_full")
            self._beats.append(payload)

    def _drain_heartbeats(self) -> None:
        while True:
            with self._beats_lock:
                if not self._beats:
                    return
                payload = self._beats.popleft()
            # The key already names the controller; the frame must say so too.
            received = self.inbox.receive(payload, Heartbeat.decode, senders={self.controller})
            if received is not None:
                self._controller_alive.feed()

    def _on_estop(self, sample: zenoh.Sample) -> None:
        received = self.inbox.receive(sample.payload.to_bytes(), EStop.decode)
        if received is None:
            return
        estop, sender = received
        self._brake(f"e-stop from {sender}: {estop.reason}", latch=True)

    def _reply(self, query: zenoh.Query, accepted: bool, error: Exception | str = "") -> None:
        text = str(error)
        kind = type(error).__name__ if isinstance(error, Exception) else ""
        query.reply(query.key_expr, CommandReply(accepted, text, kind).encode(self.node))

    def _decode_arm_command(self, frame: Message) -> TrajectoryCommand | SimpleCommand:
        if frame.kind == TrajectoryCommand.kind:
            # The size first, from the header: an oversized trajectory is refused before its
            # arrays are copied or checked.
            samples = TrajectoryCommand.sample_count(frame)
            last = float(frame.arrays["times"][-1]) if samples else 0.0
            # A non-finite time is bad content, refused by the decoder with that reason.
            check_trajectory_size(samples, last if np.isfinite(last) else 0.0, self.safety)
            return TrajectoryCommand.decode(frame)
        if frame.kind in SimpleCommand.kinds:
            return SimpleCommand(frame.kind)
        raise MessageError("wrong_kind", f"{frame.kind!r} is not an arm command")

    def _on_arm_command(self, query: zenoh.Query) -> None:
        arrived = time.monotonic()
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            command, _ = self.inbox.check(
                payload, self._decode_arm_command, senders={self.controller}
            )
            if isinstance(command, SimpleCommand):
                self._simple(command.command)
            else:
                # Checked on the checker thread: Zenoh runs one callback of a queryable at a
                # time, so a check done here would hold up an ``arm_stop`` sent behind it.
                self._pending.put_nowait(_Pending(query, command, arrived))
                return
        except (WireError, MessageError) as error:
            self._reply(query, False, error)
            return
        except SafetyError as error:
            self._refuse(query, error)
            return
        except queue.Full:
            self._refuse(
                query,
                SafetyError(
                    f"{PENDING_TRAJECTORIES} trajectories are already waiting to be checked; "
                    "send one at a time"
                ),
            )
            return
        self._reply(query, True)

    def _check_pending(self) -> None:
        """The checker thread: check, start and answer trajectories in arrival order."""
        while (pending := self._pending.get()) is not None:
            try:
                if self._stop.is_set():
                    raise SafetyError("the arm node is shutting down")
                self._start(pending.command, pending.arrived)
            except SafetyError as error:
                self._refuse(pending.query, error)
            except Exception as error:  # a bug must not kill the thread nor leave it unanswered
                logger.exception("checking trajectory %d failed", pending.command.trajectory_id)
                self._refuse(pending.query, SafetyError(f"internal error: {error}"))
            else:
                self._reply(pending.query, True)
            finally:
                pending.query.drop()  # a query held past its callback is finalised here

    def _refuse(self, query: zenoh.Query, error: SafetyError) -> None:
        self._count_refusal()
        logger.warning("refused a command: %s", error)
        self._reply(query, False, error)

    def _on_gripper_command(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            command, _ = self.inbox.check(payload, GripperCommand.decode, senders={self.controller})
        except (WireError, MessageError) as error:
            self._reply(query, False, error)
            return
        try:
            self._require_controller()
            self.backend.gripper_range.check(command.opening, command.force)
            with self._lock:
                if self._estopped:
                    raise SafetyError("the arm is e-stopped; send estop_reset first")
                self.backend.set_gripper(command.opening, command.force)
        except SafetyError as error:
            self._refuse(query, error)
            return
        self._reply(query, True)

    def _simple(self, command: str) -> None:
        if command == "arm_stop":
            self._brake("", latch=False)
        elif command == "estop_reset":
            with self._lock:
                self._estopped = False
                self._fault = ""

    def _require_controller(self) -> None:
        """Commands are obeyed only while the controller's heartbeat is alive."""
        self._drain_heartbeats()
        if self._controller_alive.silence() > self.safety.command_liveness:
            raise SafetyError(
                f"no heartbeat from controller {self.controller!r} in the last "
                f"{self.safety.command_liveness * 1000:.0f} ms; publish one on "
                f"{self.keys.health(self.controller)} before commanding"
            )

    def _start(self, command: TrajectoryCommand, arrived: float) -> None:
        with self._lock:
            if self._estopped:
                raise SafetyError("the arm is e-stopped; send estop_reset first")
            stops = self._stops
        self._require_controller()
        current, _ = self.backend.read()
        # The check runs outside the lock: a stop arriving meanwhile is never held up by it.
        check_trajectory(
            command.times,
            command.positions,
            command.velocities,
            current,
            self.limits,
            self.kinematics,
            self.safety,
        )
        expiry = self.safety.command_expiry
        if command.expires_in is not None:
            expiry = min(expiry, command.expires_in)
        with self._lock:
            if self._estopped or self._stops != stops:
                raise SafetyError(
                    f"the arm was stopped ({self._fault or 'arm_stop'}) while this trajectory "
                    "was being checked; it was not executed"
                )
            waited = time.monotonic() - arrived
            if waited > expiry:
                raise CommandExpiredError(
                    f"the trajectory could start only {waited * 1000:.0f} ms after it arrived, "
                    f"past its expiry of {expiry * 1000:.0f} ms; it was not executed"
                )
            # The arm may have moved during the check (a trajectory still running).
            now, _ = self.backend.read()
            gap = float(np.max(np.abs(command.positions[0] - now)))
            if gap > self.safety.start_tolerance:
                raise SafetyError(
                    f"the arm moved {gap:.3f} rad away from the trajectory's start while it was "
                    f"being checked (at most {self.safety.start_tolerance} rad); not executed"
                )
            self._execution = _Execution(command)
            self._settling = True
            self._settle_ticks = 0
            self._last_trajectory = command.trajectory_id
            self._fault = ""

    # ------------------------------------------------------------------ stopping

    def _brake(self, reason: str, *, latch: bool) -> None:
        with self._lock:
            was_moving = self._execution is not None
            self._execution = None
            self._stops += 1
            if latch:
                self._estopped = True
            if reason:
                self._fault = reason
            self._settling = False
            self.backend.brake()
            self._hold = self.backend.read()[0]
        if reason:
            logger.warning("arm stopped (%s)%s", reason, "" if was_moving else " while idle")

    # ------------------------------------------------------------------ control loop

    def _setpoint(self) -> np.ndarray | None:
        """This tick's set-point. Trajectory time counts ticks, so a late tick delays the motion
        instead of skipping samples (a jump in the set-point)."""
        execution = self._execution
        if execution is None:
            return self._hold
        command = execution.command
        t = execution.ticks / self.backend.control_rate_hz
        execution.ticks += 1
        if t >= command.times[-1]:
            self._execution = None
            self._hold = command.positions[-1].copy()
            return self._hold
        return np.array(
            [np.interp(t, command.times, command.positions[:, j]) for j in range(self.limits.dof)]
        )

    def _settled(self, positions: np.ndarray, velocities: np.ndarray) -> bool:
        assert self._hold is not None
        return bool(
            np.max(np.abs(positions - self._hold)) <= SETTLED_POSITION
            and np.max(np.abs(velocities)) <= SETTLED_VELOCITY
        )

    def _run(self) -> None:
        period = 1.0 / self.backend.control_rate_hz
        next_tick = time.monotonic()
        last = None
        while not self._stop.is_set():
            now = time.monotonic()
            tick = self.ticks
            self.ticks += 1
            if last is not None and len(self.tick_periods) < self.max_recorded_periods:
                self.tick_periods.append(now - last)
            last = now
            self._drain_heartbeats()
            with self._lock:
                # Silence at this tick's own clock reading, so that a trip can be checked
                # against the tick before it (tick_periods) without reading the clock again.
                silence = self._controller_alive.silence(now)
                if self._execution is not None and silence > self._controller_alive.timeout:
                    self.watchdog_trip = (tick, silence)
                    self._execution = None
                    self._stops += 1
                    self._fault = f"watchdog: controller silent for {silence * 1000:.0f} ms"
                    self._settling = False
                    self.backend.brake()
                    self._hold = self.backend.read()[0]
                    logger.warning("arm stopped (%s)", self._fault)
                if self._hold is None:
                    self._hold = self.backend.read()[0]
                setpoint = self._setpoint()
                self.backend.apply(setpoint)
                positions, velocities = self.backend.read()
                if self._execution is None and self._settling:
                    self._settle_ticks += 1
                    # Blocked by contact, a joint may never reach its set-point: give up waiting.
                    patience = SETTLE_TIMEOUT * self.backend.control_rate_hz
                    self._settling = (
                        not self._settled(positions, velocities) and self._settle_ticks < patience
                    )
                state = ArmState(
                    positions,
                    velocities,
                    time.time(),
                    self._execution is not None or self._settling,
                    self._estopped,
                    self._fault,
                    self._last_trajectory,
                )
            self._state_pub.put(state.encode(self.node))
            opening, force, moving, fault, target = self.backend.read_gripper()
            gripper = GripperState(opening, force, moving, fault, time.time(), target)
            self._gripper_pub.put(gripper.encode(self.node))
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < -period:  # fell behind by more than a period: do not try to catch up
                next_tick = time.monotonic()
            self._stop.wait(max(0.0, delay))

    def close(self) -> None:
        """Brake, stop the control loop, and withdraw from the bridge; the arm is left still."""
        if self._stop.is_set():
            return
        self._brake("", latch=False)
        self._stop.set()
        self._thread.join(timeout=2.0)
        for entity in (*self._queryables, *self._subscribers):
            entity.undeclare()
        self._pending.put(None)  # the checker refuses what is left, then ends
        self._checker.join(timeout=2.0)
        self._heartbeat.close()
        self._state_pub.undeclare()
        self._gripper_pub.undeclare()

    def __enter__(self) -> ArmServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
