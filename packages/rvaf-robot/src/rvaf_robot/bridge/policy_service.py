"""A policy behind the bridge: ``PolicyServer`` answers ``policy/predict`` queries with any
``rvaf_core.policy.Policy``; ``RemotePolicy`` is a ``Policy`` that asks such a server.

A query carries an ``observation`` frame (cameras, joints, gripper, the instruction) or a
``policy_reset`` frame; the reply is a ``keyframe_action`` frame, with ``meta["error"]`` set
when the policy raised. ``meta["policy"]`` names what answered (the RVAF checkpoint, or the
scripted expert of the simulator, labelled as such).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Collection

import zenoh

from rvaf_core.policy import Policy
from rvaf_core.types import KeyframeAction, Observation
from rvaf_core.wire import Message, WireError, decode_message, encode_message
from rvaf_robot.bridge.inbox import Inbox
from rvaf_robot.bridge.keys import RobotKeys, check_name
from rvaf_robot.bridge.messages import (
    MessageError,
    decode_action,
    decode_observation,
    encode_action,
    encode_observation,
)

logger = logging.getLogger(__name__)


def _decode_request(frame: Message) -> tuple[Observation, str] | None:
    """An observation request, or None for a reset."""
    if frame.kind == "policy_reset":
        return None
    return decode_observation(frame)


class PolicyServer:
    """Serve ``policy`` on ``keys.policy`` until ``close``; queries are answered one at a time.

    ``clients``: the node names whose observations and resets are obeyed; a request from anyone
    else is refused and counted (``unknown_sender``). There is no "anyone" default: a policy
    server moves an episode on (and the simulator's expert reads privileged state), so who may
    drive it is always the caller's explicit choice.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: RobotKeys,
        policy: Policy,
        *,
        label: str,
        clients: Collection[str],
        node: str = "policy",
    ) -> None:
        self.node = check_name(node, "node name")
        if isinstance(clients, str) or not clients:
            raise ValueError(
                f"clients must be a non-empty collection of node names, got {clients!r}"
            )
        self.clients = frozenset(check_name(c, "client name") for c in clients)
        self.policy = policy
        self.label = label
        self.inbox = Inbox()
        self.answered = 0
        self._lock = threading.Lock()
        self._queryable = session.declare_queryable(keys.policy, self._on_query)

    def _answer(self, query: zenoh.Query, payload: bytes) -> None:
        query.reply(query.key_expr, payload)

    def _on_query(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            received = self.inbox.check(payload, _decode_request, senders=self.clients)
        except (WireError, MessageError) as error:
            self._answer(
                query, encode_action(None, self.node, f"refused ({error.reason}): {error}")
            )
            return
        request, _ = received
        with self._lock:
            try:
                if request is None:
                    self.policy.reset()
                    self._answer(query, encode_message("policy_reset_done", {}, self._meta()))
                    return
                observation, instruction = request
                action = self.policy.predict(observation, instruction)
            except Exception as error:  # the policy's failure goes back to the caller
                logger.exception("policy failed")
                self._answer(
                    query, encode_action(None, self.node, f"{type(error).__name__}: {error}")
                )
                return
            self.answered += 1
        self._answer(query, encode_action(action, self.node))

    def _meta(self) -> dict[str, str]:
        return {"sender": self.node, "policy": self.label}

    def close(self) -> None:
        self._queryable.undeclare()


class RemotePolicy:
    """A ``Policy`` whose answers come from a ``PolicyServer`` over the bridge."""

    def __init__(
        self, session: zenoh.Session, keys: RobotKeys, *, node: str, timeout: float = 30.0
    ) -> None:
        self._session = session
        self._keys = keys
        self.node = check_name(node, "node name")
        self.timeout = timeout

    def _ask(self, payload: bytes) -> bytes:
        for reply in self._session.get(self._keys.policy, payload=payload, timeout=self.timeout):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        raise TimeoutError(f"no policy server answered on {self._keys.policy} in {self.timeout} s")

    def reset(self) -> None:
        answer = decode_message(
            self._ask(encode_message("policy_reset", {}, {"sender": self.node}))
        )
        if answer.kind != "policy_reset_done":
            raise RuntimeError(f"the policy server did not reset: {answer.meta.get('error', '')}")

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        payload = encode_observation(observation, instruction, self.node)
        try:
            return decode_action(decode_message(self._ask(payload)))
        except (WireError, MessageError) as error:
            raise RuntimeError(f"malformed answer from the policy server: {error}") from error
