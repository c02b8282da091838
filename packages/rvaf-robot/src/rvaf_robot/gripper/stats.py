"""Counters the driver keeps about the traffic, for logging and health reports."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GripperStats:
    """A snapshot of the driver's counters since it was created (reconnects do not reset them).

    ``garbage_frames`` counts frames on the gripper's ids that the protocol rejected (they are
    ignored); ``error_frames`` the CAN error frames seen; ``status_counter_gaps`` the times the
    status frames' rolling counter skipped (lost or repeated frames); ``bus_errors`` the CAN
    errors that disconnected the driver.
    """

    commands_sent: int = 0
    status_frames: int = 0
    fault_frames: int = 0
    garbage_frames: int = 0
    error_frames: int = 0
    status_counter_gaps: int = 0
    bus_errors: int = 0
    reconnects: int = 0
    last_garbage_reason: str | None = None
