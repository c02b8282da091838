"""Dropping keyframes that lie on the straight path between their neighbours.

A scripted expert that pushes or pulls something slowly (a dial, a lever, a button behind a
wall) stops many times on the way, and the keyframe heuristic turns each stop into a keyframe:
ten or more steps of 1–2 cm along one line. A keyframe policy then has to tell apart states
that differ by one such step, and a policy that gets one of them wrong repeats it (a fixed
point). The executor moves in straight lines between keyframes, so a keyframe that lies on
the segment between its neighbours adds nothing to the motion.

``simplify_keyframe_path`` removes those keyframes with the Ramer–Douglas–Peucker rule, within
runs of one gripper state: a keyframe is kept when its position is more than ``tolerance``
metres from the segment joining the kept keyframes around it, or its orientation is more than
``angle_tolerance`` from both of theirs. The first keyframe, the last, and every keyframe whose
gripper state differs from the one before it are anchors, always kept: between two anchors the
executor moves with one gripper state, so only the straight path between them is simplified.

A recipe choice of this project, off by default: the Meta-World recorder's
``RecordConfig.path_tolerance`` (``rvaf collect --suite metaworld --path-tolerance``), and
``suites/metaworld/probes/replay_dataset.py --path-tolerance`` for what it does to replayed
keyframes (``docs/results.md``). PerAct and RVT keep every keyframe.
"""

from __future__ import annotations

import itertools

import numpy as np

from rvaf_core.geometry import rotation_angle


def distance_to_segment(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> float:
    """Euclidean distance (metres) from ``point`` to the segment ``start``–``end`` (all (3,))."""
    direction = end - start
    length_squared = float(direction @ direction)
    if length_squared == 0.0:
        return float(np.linalg.norm(point - start))
    along = float(np.clip((point - start) @ direction / length_squared, 0.0, 1.0))
    return float(np.linalg.norm(point - (start + along * direction)))


def _keep_off_path(
    positions: np.ndarray,
    quaternions: np.ndarray,
    first: int,
    last: int,
    tolerance: float,
    angle_tolerance: float,
    kept: set[int],
) -> None:
    """Ramer–Douglas–Peucker between path points ``first`` and ``last`` (both kept): add to
    ``kept`` every point in between that the straight segment would not reproduce."""
    if last - first < 2:
        return
    worst, worst_distance = -1, tolerance
    for index in range(first + 1, last):
        distance = distance_to_segment(positions[index], positions[first], positions[last])
        turned = min(
            rotation_angle(quaternions[index], quaternions[first]),
            rotation_angle(quaternions[index], quaternions[last]),
        )
        if turned > angle_tolerance:
            distance = np.inf  # a turn the segment would not make: keep it
        if distance > worst_distance:
            worst, worst_distance = index, distance
    if worst < 0:
        return
    kept.add(worst)
    _keep_off_path(positions, quaternions, first, worst, tolerance, angle_tolerance, kept)
    _keep_off_path(positions, quaternions, worst, last, tolerance, angle_tolerance, kept)


def simplify_keyframe_path(
    keyframes: np.ndarray,
    positions: np.ndarray,
    quaternions: np.ndarray,
    gripper_open: np.ndarray,
    *,
    tolerance: float,
    angle_tolerance: float = 0.05,
) -> np.ndarray:
    """The keyframe indices that remain when keyframes on the straight path between their
    neighbours are dropped (module docstring).

    ``positions`` (F, 3) metres, ``quaternions`` (F, 4) x, y, z, w and ``gripper_open`` (F,)
    describe every frame; ``keyframes`` (K,) index into them, in order. ``tolerance`` 0 keeps
    every keyframe that is not exactly on its segment.
    """
    keyframes = np.asarray(keyframes, dtype=np.int64)
    if tolerance < 0 or angle_tolerance < 0:
        raise ValueError(f"tolerances must be >= 0, got {tolerance} m and {angle_tolerance} rad")
    if keyframes.ndim != 1:
        raise ValueError(f"keyframes must be one-dimensional, got shape {keyframes.shape}")
    if len(keyframes) < 3:
        return keyframes.copy()
    path_positions = np.asarray(positions, dtype=np.float64)[keyframes]
    path_quaternions = np.asarray(quaternions, dtype=np.float64)[keyframes]
    states = np.asarray(gripper_open, dtype=bool)[keyframes]
    # Anchors: the first and last keyframe and every keyframe whose gripper state differs from
    # the one before it. Between two anchors the executor moves with one gripper state (a
    # keyframe's switch happens after its motion), so only their straight path matters.
    switches = np.flatnonzero(states[1:] != states[:-1]) + 1
    anchors = sorted({0, len(keyframes) - 1, *(int(i) for i in switches)})
    kept = set(anchors)
    for first, last in itertools.pairwise(anchors):
        _keep_off_path(
            path_positions, path_quaternions, first, last, tolerance, angle_tolerance, kept
        )
    return keyframes[sorted(kept)]
