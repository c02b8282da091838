"""Failed episodes that end in a fixed point: the policy asks for the same place again and again.

A keyframe policy that predicts (nearly) where the hand already is makes no progress, and the
episode runs out of keyframes there. This is the commonest way Meta-World episodes fail here
(``docs/results.md``), so the seed table counts it. The rule, over the keyframes that
``results.json`` records per episode: a *fixed point* is a run of at least ``repeats``
consecutive predicted positions each within ``radius`` metres of the run's first one.

Needs nothing of Meta-World: it reads the recorded keyframes only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

FIXED_POINT_RADIUS_M = 0.01
FIXED_POINT_REPEATS = 4


def has_fixed_point(
    positions: Sequence[Sequence[float]],
    radius: float = FIXED_POINT_RADIUS_M,
    repeats: int = FIXED_POINT_REPEATS,
) -> bool:
    """Whether ``repeats`` or more consecutive positions stay within ``radius`` of the first."""
    if radius <= 0 or repeats < 2:
        raise ValueError(f"radius must be > 0 and repeats >= 2, got {radius}, {repeats}")
    start = 0
    for index in range(1, len(positions) + 1):
        if index < len(positions) and math.dist(positions[index], positions[start]) <= radius:
            continue
        if index - start >= repeats:
            return True
        start = index
    return False


def failure_counts(episodes: Sequence[dict[str, Any]]) -> tuple[int, int]:
    """(failed episodes, of them with a fixed point) over ``results.json``'s ``episodes``."""
    failed = [e for e in episodes if not e["success"]]
    stuck = sum(has_fixed_point([k["position"] for k in e["keyframes"]]) for e in failed)
    return len(failed), stuck
