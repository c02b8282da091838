"""Keyframes on the straight path between their neighbours are dropped; turns, gripper
switches and the episode's ends are kept. Checked against a brute-force reading of the rule."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.keyframe_simplification import distance_to_segment, simplify_keyframe_path

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def _simplify(positions, gripper=None, tolerance=0.005, quaternions=None) -> list[int]:
    positions = np.asarray(positions, dtype=np.float64)
    count = len(positions)
    quats = np.tile(IDENTITY, (count, 1)) if quaternions is None else np.asarray(quaternions)
    gripper = np.ones(count, dtype=bool) if gripper is None else np.asarray(gripper)
    kept = simplify_keyframe_path(np.arange(count), positions, quats, gripper, tolerance=tolerance)
    return kept.tolist()


def test_a_slow_push_along_a_line_keeps_its_two_ends() -> None:
    # dial-turn's expert: ten stops of about 1.7 cm along x
    positions = [[-0.05 - 0.017 * i, 0.76, 0.09] for i in range(10)]
    assert _simplify(positions) == [0, 9]


def test_a_corner_is_kept() -> None:
    positions = [[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.1, 0.05, 0], [0.1, 0.1, 0]]
    assert _simplify(positions) == [0, 2, 4]


def test_small_wobbles_within_the_tolerance_are_dropped_larger_ones_kept() -> None:
    positions = [[0, 0, 0], [0.05, 0.003, 0], [0.1, 0, 0], [0.15, 0.02, 0], [0.2, 0, 0]]
    # (0.1, 0) is 13 mm off the segment from the start to the bump: kept
    assert _simplify(positions, tolerance=0.005) == [0, 2, 3, 4]
    assert _simplify(positions, tolerance=0.05) == [0, 4]


def test_every_gripper_switch_is_an_anchor() -> None:
    # a grasp in the middle of a straight line: the motion before it and after it differ
    positions = [[0.02 * i, 0, 0] for i in range(7)]
    gripper = [True, True, True, False, False, False, False]
    assert _simplify(positions, gripper) == [0, 3, 6]


def test_a_turn_on_the_line_is_kept() -> None:
    positions = [[0.02 * i, 0, 0] for i in range(5)]
    quats = np.tile(IDENTITY, (5, 1))
    quats[2] = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]  # 0.5 rad about z
    assert _simplify(positions, quaternions=quats) == [0, 2, 4]


def test_short_paths_are_unchanged() -> None:
    assert _simplify([[0, 0, 0], [0.001, 0, 0]]) == [0, 1]
    assert _simplify([[0, 0, 0]]) == [0]


def test_the_indices_are_frame_indices_not_positions_in_the_list() -> None:
    frames = np.array([[0.01 * i, 0, 0] for i in range(20)], dtype=np.float64)
    quats = np.tile(IDENTITY, (20, 1))
    kept = simplify_keyframe_path(
        np.array([3, 7, 11, 19]), frames, quats, np.ones(20, dtype=bool), tolerance=0.001
    )
    assert kept.tolist() == [3, 19]


def test_negative_tolerances_are_refused() -> None:
    with pytest.raises(ValueError, match="tolerances"):
        _simplify([[0, 0, 0]] * 3, tolerance=-0.01)


def test_the_distance_to_a_segment_clamps_to_its_ends() -> None:
    start, end = np.zeros(3), np.array([1.0, 0, 0])
    assert distance_to_segment(np.array([0.5, 0.2, 0]), start, end) == pytest.approx(0.2)
    assert distance_to_segment(np.array([-0.3, 0.4, 0]), start, end) == pytest.approx(0.5)
    assert distance_to_segment(np.array([0.0, 0.1, 0]), start, start) == pytest.approx(0.1)


def _brute_force_is_valid(positions: np.ndarray, gripper: np.ndarray, kept: list[int], tol: float):
    """What the rule promises, read directly: every anchor is kept, and every dropped keyframe
    lies within ``tol`` of the segment between the kept keyframes around it."""
    count = len(positions)
    anchors = {0, count - 1} | {i for i in range(1, count) if gripper[i] != gripper[i - 1]}
    assert anchors <= set(kept)
    for dropped in sorted(set(range(count)) - set(kept)):
        before = max(k for k in kept if k < dropped)
        after = min(k for k in kept if k > dropped)
        assert distance_to_segment(positions[dropped], positions[before], positions[after]) <= tol


@pytest.mark.parametrize("seed", range(20))
def test_random_paths_meet_the_rule(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count = int(rng.integers(3, 25))
    positions = np.cumsum(rng.normal(scale=0.02, size=(count, 3)), axis=0)
    gripper = rng.random(count) < 0.8
    kept = _simplify(positions, gripper, tolerance=0.01)
    assert kept == sorted(set(kept))
    _brute_force_is_valid(positions, gripper, kept, 0.01)
