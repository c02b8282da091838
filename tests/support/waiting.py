"""Waiting on a condition instead of sleeping a fixed time: a busy machine only makes the wait
longer, never makes the test fail, unless the condition never comes within the (generous)
timeout."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(condition: Callable[[], object], what: str, timeout: float = 20.0) -> None:
    """Poll ``condition`` until it is true; fail naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout:.0f} s")
        time.sleep(0.005)


def wait_ticks(ticks: Callable[[], int], count: int, what: str = "control ticks") -> None:
    """Wait until the counter ``ticks`` has advanced by ``count`` from now."""
    start = ticks()
    wait_for(lambda: ticks() >= start + count, f"{count} {what}")
