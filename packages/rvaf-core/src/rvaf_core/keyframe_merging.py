"""Merging keyframes that repeat one action, after the PerAct heuristic.

A demonstrator that pauses at a pose (waiting for the servos to settle, or for the gripper to
close) makes the heuristic find one stop every ``stop_buffer + 1`` frames of the pause: several
keyframes with the same target. Training on them teaches "stay where you are", which the policy
then repeats forever at test time. This step keeps, of each run of consecutive keyframes with
the same gripper state and (within tolerance) the same tool pose, only the last one: the most
settled. It is a deviation from PerAct and RVT, which keep every keyframe; RLBench's own demos
rarely pause long, so there it seldom matters.
"""

from __future__ import annotations

import numpy as np

from rvaf_core.geometry import rotation_angle

# Two keyframes with one gripper state whose tool positions are this close (metres) repeat one
# action, unless a recorder says otherwise (Meta-World's ``RecordConfig.merge_tolerance``).
POSITION_TOLERANCE = 0.005


def repeated_keyframe_runs(
    keyframes: np.ndarray,
    positions: np.ndarray,
    quaternions: np.ndarray,
    gripper_open: np.ndarray,
    *,
    position_tolerance: float = POSITION_TOLERANCE,
    angle_tolerance: float = 0.05,
) -> list[tuple[int, int]]:
    """(first, last) keyframe of each run of consecutive keyframes that repeat one action.

    ``positions`` (F, 3) metres, ``quaternions`` (F, 4) x, y, z, w and ``gripper_open`` (F,)
    describe every frame; ``keyframes`` index into them. Two keyframes repeat one action when
    the gripper state is the same and the tool pose is within the tolerances (metres, radians).
    """
    keyframes = np.asarray(keyframes, dtype=np.int64)
    if position_tolerance < 0 or angle_tolerance < 0:
        raise ValueError(
            f"tolerances must be >= 0, got {position_tolerance} m and {angle_tolerance} rad"
        )
    runs: list[tuple[int, int]] = []
    for keyframe in (int(k) for k in keyframes):
        if runs:
            first, last = runs[-1]
            same = (
                bool(gripper_open[last]) == bool(gripper_open[keyframe])
                and np.linalg.norm(positions[last] - positions[keyframe]) <= position_tolerance
                and rotation_angle(quaternions[last], quaternions[keyframe]) <= angle_tolerance
            )
            if same:
                runs[-1] = (first, keyframe)
                continue
        runs.append((keyframe, keyframe))
    return runs


def settled_runs(
    runs: list[tuple[int, int]], velocities: np.ndarray, velocity_threshold: float
) -> list[tuple[int, int]]:
    """``runs`` with each run's last keyframe moved on over the frames where the arm stays
    still (every joint within ``velocity_threshold`` rad/s of zero), up to the frame before
    the next run's first keyframe. A gripper change is a keyframe at the frame its command
    starts, with the fingers still where they were; a policy's observation after the same
    action comes once the fingers have settled (the executor holds the arm meanwhile). The
    frame a run ends on is the one its training sample is taken from and the next sample sees,
    so it is taken where the hold ends. ``velocities`` (F, J) are the frames' joint
    velocities."""
    velocities = np.asarray(velocities, dtype=np.float64)
    still = np.all(np.abs(velocities) <= velocity_threshold, axis=1)
    settled: list[tuple[int, int]] = []
    for index, (first, last) in enumerate(runs):
        end = runs[index + 1][0] if index + 1 < len(runs) else len(still)
        while last + 1 < end and still[last + 1]:
            last += 1
        settled.append((first, last))
    return settled


def merge_repeated_keyframes(
    keyframes: np.ndarray,
    positions: np.ndarray,
    quaternions: np.ndarray,
    gripper_open: np.ndarray,
    *,
    position_tolerance: float = POSITION_TOLERANCE,
    angle_tolerance: float = 0.05,
) -> np.ndarray:
    """Keyframe indices with each run of repeated actions reduced to its last keyframe."""
    runs = repeated_keyframe_runs(
        keyframes,
        positions,
        quaternions,
        gripper_open,
        position_tolerance=position_tolerance,
        angle_tolerance=angle_tolerance,
    )
    return np.array([last for _, last in runs], dtype=np.int64)
