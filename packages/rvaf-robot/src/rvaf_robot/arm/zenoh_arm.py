"""``ZenohArm``: the controller's side of an arm node on the bridge (real or simulated).

It keeps the latest ``arm/state`` and ``gripper/state``, publishes the controller's heartbeat
(the arm stops when it goes silent), and sends commands as queries, raising ``ArmError`` with
the arm's own reason when one is refused.

A trajectory carries ``expires_in`` = half the client's ``command_timeout``: the arm node
refuses it unless it can start within that time of its arrival, so a reply that comes back
arrives well before the client stops waiting. If no reply comes at all (a lost link, a node
far slower than that), the client cannot know whether the arm accepted it: it sends
``arm_stop`` and raises ``ArmTimeoutError`` saying so, so that nothing runs unknown to it.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from rvaf_core.wire import WireError, decode_message
from rvaf_robot.arm.interface import Arm, ArmError, ArmTimeoutError
from rvaf_robot.bridge.heartbeat import HeartbeatPublisher
from rvaf_robot.bridge.inbox import Inbox
from rvaf_robot.bridge.keys import RobotKeys, check_name
from rvaf_robot.bridge.messages import (
    ArmState,
    CommandReply,
    EStop,
    GripperCommand,
    GripperState,
    MessageError,
    SimpleCommand,
    TrajectoryCommand,
)
from rvaf_robot.bridge.session import BridgeConfig, open_session
from rvaf_robot.trajectory import JointTrajectory

STATE_STALE_S = 0.5  # a joint state older than this means the arm node is gone
GRIPPER_OPENING_TOLERANCE = 0.002  # metres: "arrived" for a gripper move


class ZenohArm(Arm):
    def __init__(
        self,
        keys: RobotKeys,
        bridge: BridgeConfig,
        *,
        node: str = "controller",
        arm_node: str = "arm",
        command_timeout: float = 2.0,
    ) -> None:
        self.keys = keys
        self.node = check_name(node, "node name")
        self.arm_node = check_name(arm_node, "arm node name")
        self.bridge = bridge
        self.command_timeout = command_timeout
        self.inbox = Inbox()
        self._session: zenoh.Session | None = None
        self._entities: list = []
        self._heartbeat: HeartbeatPublisher | None = None
        self._state: ArmState | None = None
        self._gripper: GripperState | None = None
        self._state_received = 0.0  # monotonic
        self._changed = threading.Condition()
        self._next_id = int(time.time() * 1000) % 1_000_000_000

    # ------------------------------------------------------------------ link

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise ArmError("not connected; call connect() or use `with ZenohArm(...) as arm`")
        return self._session

    def connect(self, timeout: float = 5.0) -> None:
        if self._session is not None:
            return
        self._session = open_session(self.bridge)
        senders = {self.arm_node}
        self._entities = [
            self._session.declare_subscriber(
                self.keys.arm_state, lambda s: self._on_state(s, senders)
            ),
            self._session.declare_subscriber(
                self.keys.gripper_state, lambda s: self._on_gripper(s, senders)
            ),
        ]
        self._heartbeat = HeartbeatPublisher(
            self._session, self.keys.health(self.node), self.node, self.inbox.counters
        )
        deadline = time.monotonic() + timeout
        with self._changed:
            while self._state is None or self._gripper is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.disconnect()
                    raise ArmTimeoutError(
                        f"no state from arm node {self.arm_node!r} on {self.keys.arm_state} "
                        f"within {timeout} s (is it running, and is {self.bridge} right?)"
                    )
                self._changed.wait(left)
        # Give the arm a moment to hear our heartbeat before the first command.
        time.sleep(0.05)

    def disconnect(self) -> None:
        if self._session is None:
            return
        if self._heartbeat is not None:
            self._heartbeat.close()
            self._heartbeat = None
        for entity in self._entities:
            entity.undeclare()
        self._entities = []
        self._session.close()
        self._session = None

    def _on_state(self, sample: zenoh.Sample, senders: set[str]) -> None:
        received = self.inbox.receive(sample.payload.to_bytes(), ArmState.decode, senders=senders)
        if received is not None:
            with self._changed:
                self._state = received[0]
                self._state_received = time.monotonic()
                self._changed.notify_all()

    def _on_gripper(self, sample: zenoh.Sample, senders: set[str]) -> None:
        received = self.inbox.receive(
            sample.payload.to_bytes(), GripperState.decode, senders=senders
        )
        if received is not None:
            with self._changed:
                self._gripper = received[0]
                self._changed.notify_all()

    # ------------------------------------------------------------------ state

    def joint_state(self) -> ArmState:
        with self._changed:
            state, age = self._state, time.monotonic() - self._state_received
        if state is None or age > STATE_STALE_S:
            raise ArmTimeoutError(
                f"the arm's joint state is {age:.2f} s old (node {self.arm_node!r} silent?)"
            )
        return state

    def gripper_state(self) -> GripperState:
        with self._changed:
            state = self._gripper
        if state is None:
            raise ArmTimeoutError("no gripper state received yet")
        return state

    # ------------------------------------------------------------------ commands

    def _query(self, key: str, payload: bytes) -> None:
        timeout = self.command_timeout
        replies = self.session.get(key, payload=payload, timeout=timeout)
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                answer = CommandReply.decode(decode_message(reply.ok.payload.to_bytes()))
            except (WireError, MessageError) as error:
                raise ArmError(f"malformed reply on {key}: {error}") from error
            if not answer.accepted:
                raise ArmError(f"the arm refused the command ({answer.error_type}): {answer.error}")
            return
        raise ArmTimeoutError(f"no answer on {key} within {timeout} s")

    def send_trajectory(self, trajectory: JointTrajectory) -> int:
        self._next_id += 1
        command = TrajectoryCommand(
            self._next_id,
            trajectory.times,
            trajectory.positions,
            trajectory.velocities,
            expires_in=self.command_timeout / 2,
        )
        try:
            self._query(self.keys.arm_command, command.encode(self.node))
        except ArmTimeoutError as error:
            raise ArmTimeoutError(
                f"{error}; the arm may have accepted trajectory {self._next_id}, so "
                f"{self._stop_after_silence()}"
            ) from error
        return self._next_id

    def _stop_after_silence(self) -> str:
        """Best effort ``arm_stop`` after an unanswered trajectory; says what happened."""
        try:
            self._query(self.keys.arm_command, SimpleCommand("arm_stop").encode(self.node))
        except ArmError as error:
            return f"arm_stop was sent and not confirmed ({error})"
        return "arm_stop was sent and confirmed: the arm is holding still"

    def wait_until_done(self, trajectory_id: int, timeout: float) -> ArmState:
        deadline = time.monotonic() + timeout
        while True:
            state = self.joint_state()
            if state.trajectory_id == trajectory_id and not state.moving:
                if state.fault or state.estopped:
                    raise ArmError(f"the arm stopped before the end: {state.fault or 'e-stop'}")
                return state
            if state.estopped:
                raise ArmError(f"the arm is e-stopped: {state.fault}")
            if time.monotonic() > deadline:
                raise ArmTimeoutError(f"trajectory {trajectory_id} not done within {timeout} s")
            with self._changed:
                self._changed.wait(0.05)

    def move_gripper(self, opening: float, force: float, timeout: float = 3.0) -> GripperState:
        if not (np.isfinite(opening) and opening >= 0 and np.isfinite(force) and force >= 0):
            raise ValueError(f"opening {opening} m and force {force} N must be finite and ≥ 0")
        self._query(self.keys.gripper_command, GripperCommand(opening, force).encode(self.node))
        deadline = time.monotonic() + timeout
        started = time.monotonic()
        while True:
            state = self.gripper_state()
            if state.fault:
                raise ArmError(f"gripper fault: {state.fault}")
            arrived = abs(state.opening - opening) <= GRIPPER_OPENING_TOLERANCE
            # Stopped on an object: no longer moving after having had time to start.
            if arrived or (not state.moving and time.monotonic() - started > 0.1):
                return state
            if time.monotonic() > deadline:
                raise ArmTimeoutError(f"gripper did not settle within {timeout} s")
            with self._changed:
                self._changed.wait(0.02)

    def stop(self) -> None:
        self._query(self.keys.arm_command, SimpleCommand("arm_stop").encode(self.node))

    def reset_estop(self) -> None:
        self._query(self.keys.arm_command, SimpleCommand("estop_reset").encode(self.node))

    def estop(self, reason: str = "operator") -> None:
        """Publish an e-stop (any node may)."""
        self.session.put(self.keys.estop, EStop(reason).encode(self.node))
