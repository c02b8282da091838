"""Runs of keyframes that repeat one action collapse to their last keyframe."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.keyframe_merging import merge_repeated_keyframes, settled_runs

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def _frames(positions: list[list[float]], gripper: list[bool]):
    positions = np.array(positions, dtype=np.float64)
    quats = np.tile(IDENTITY, (len(positions), 1))
    return positions, quats, np.array(gripper)


def test_a_pause_collapses_to_its_last_keyframe() -> None:
    positions, quats, gripper = _frames(
        [[0, 0, 0], [0.1, 0, 0], [0.1, 0, 0.001], [0.1, 0, 0], [0.3, 0, 0]],
        [True, True, True, True, True],
    )
    kept = merge_repeated_keyframes(np.array([1, 2, 3, 4]), positions, quats, gripper)
    np.testing.assert_array_equal(kept, [3, 4])


def test_a_gripper_change_at_the_same_pose_is_kept() -> None:
    positions, quats, gripper = _frames([[0.1, 0, 0]] * 4, [True, True, False, False])
    kept = merge_repeated_keyframes(np.array([1, 2, 3]), positions, quats, gripper)
    np.testing.assert_array_equal(kept, [1, 3])


def test_a_turn_in_place_is_kept() -> None:
    positions, quats, gripper = _frames([[0.1, 0, 0]] * 3, [True] * 3)
    quats[2] = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]  # 0.5 rad about z
    kept = merge_repeated_keyframes(np.array([1, 2]), positions, quats, gripper)
    np.testing.assert_array_equal(kept, [1, 2])


def test_empty_and_bad_tolerances() -> None:
    positions, quats, gripper = _frames([[0, 0, 0]], [True])
    assert merge_repeated_keyframes(np.array([], dtype=int), positions, quats, gripper).size == 0
    with pytest.raises(ValueError, match="tolerances"):
        merge_repeated_keyframes(np.array([0]), positions, quats, gripper, position_tolerance=-1.0)


def test_runs_report_first_and_last() -> None:
    from rvaf_core.keyframe_merging import repeated_keyframe_runs

    positions, quats, gripper = _frames(
        [[0, 0, 0], [0.1, 0, 0], [0.1, 0, 0], [0.1, 0, 0], [0.3, 0, 0]], [True] * 5
    )
    assert repeated_keyframe_runs(np.array([1, 2, 3, 4]), positions, quats, gripper) == [
        (1, 3),
        (4, 4),
    ]


def test_a_run_ends_where_the_arm_starts_moving_again() -> None:
    moving, still = [0.5, 0.0], [0.0, 0.02]
    # frames 0-2 moving, 3-7 still (a gripper command at 3, fingers closing), 8-9 moving, 10-11
    # still (the last run, up to the final frame)
    velocities = np.array([moving] * 3 + [still] * 5 + [moving] * 2 + [still] * 2)
    runs = [(3, 3), (5, 5), (10, 10)]
    # the first run stops before the next run's first keyframe; the second goes on to 7
    assert settled_runs(runs, velocities, 0.1) == [(3, 4), (5, 7), (10, 11)]
    assert settled_runs(runs, velocities, 0.0) == [(3, 3), (5, 5), (10, 10)]  # 0.02 > 0
