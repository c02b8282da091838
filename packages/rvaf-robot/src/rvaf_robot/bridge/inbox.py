"""Receiving bridge frames: decode, check kind and sender, count every refusal.

A node hands every received payload to ``Inbox.receive``; it gets a decoded message back, or
``None`` with the refusal counted under its reason (the codec's, or ``wrong_kind``,
``bad_content``, ``unknown_sender``). A frame a node had to drop unread (a full queue) is
counted too (``Inbox.drop``), so accepted + rejected + dropped is every frame that arrived. The
counts go out in the node's heartbeat. Nothing a peer sends can raise out of here.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from collections.abc import Callable, Collection
from typing import TypeVar

from rvaf_core.wire import REASONS, WireError, decode_message
from rvaf_robot.bridge.message_fields import CONTENT_REASONS, MessageError, sender_of

logger = logging.getLogger(__name__)
T = TypeVar("T")

ALL_REASONS = (*REASONS, *CONTENT_REASONS)
DROP_REASONS = ("queue_full",)  # frames a node dropped before reading them


class Inbox:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()

    def check(
        self,
        payload: bytes | bytearray | memoryview,
        decode: Callable[..., T],
        *,
        senders: Collection[str] | None = None,
    ) -> tuple[T, str]:
        """``(message, sender)`` decoded with ``decode`` (e.g. ``ArmState.decode``); a refusal is
        counted and raised as ``WireError`` or ``MessageError`` (both ``ValueError``s with a
        ``reason``), for a node that answers the sender with the reason.

        ``senders``: the node names allowed to send this; others are ``unknown_sender``.
        """
        try:
            try:
                frame = decode_message(payload)
            except TypeError as error:  # not bytes at all
                raise WireError("truncated", str(error)) from error
            sender = sender_of(frame)
            if senders is not None and sender not in senders:
                raise MessageError("unknown_sender", f"sender {sender!r} is not allowed here")
            message = decode(frame)
        except (WireError, MessageError) as error:
            self._count(error.reason)
            logger.debug("refused a frame (%s): %s", error.reason, error)
            raise
        with self._lock:
            self.accepted += 1
        return message, sender

    def receive(
        self,
        payload: bytes | bytearray | memoryview,
        decode: Callable[..., T],
        *,
        senders: Collection[str] | None = None,
    ) -> tuple[T, str] | None:
        """As ``check``, but a refusal returns None (it is still counted)."""
        try:
            return self.check(payload, decode, senders=senders)
        except (WireError, MessageError):
            return None

    def refuse(self, reason: str) -> None:
        """Count a refusal decided by the caller."""
        self._count(reason)

    def drop(self, reason: str) -> None:
        """Count a frame dropped unread, e.g. the oldest of a full queue."""
        if reason not in DROP_REASONS:
            raise ValueError(f"unknown drop reason {reason!r}; expected one of {DROP_REASONS}")
        with self._lock:
            self.dropped[reason] += 1

    def _count(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] += 1

    def counters(self) -> dict[str, int]:
        with self._lock:
            return (
                {"accepted": self.accepted}
                | {f"rejected_{reason}": self.rejected[reason] for reason in ALL_REASONS}
                | {f"dropped_{reason}": self.dropped[reason] for reason in DROP_REASONS}
            )

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self.rejected.values())
