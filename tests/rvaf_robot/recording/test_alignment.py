"""Nearest-in-time matching of frames to state samples, with a bound on the gap."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_robot.recording.alignment import nearest_samples


def test_each_frame_gets_the_nearest_sample_within_the_bound() -> None:
    states = np.arange(0.0, 1.0, 0.005)  # 200 Hz
    frames = np.array([0.0, 0.051, 0.1024, 0.499, 0.9951])
    alignment = nearest_samples(frames, states, max_gap=0.01)
    np.testing.assert_array_equal(alignment.state_index, [0, 10, 20, 100, 199])
    assert alignment.dropped == 0
    assert np.all(alignment.gap <= 0.0025 + 1e-12)


def test_frames_without_a_near_sample_are_dropped_and_counted() -> None:
    states = np.array([0.0, 0.005, 0.010, 0.5, 0.505])  # a 490 ms hole in the state stream
    frames = np.array([0.0, 0.1, 0.2, 0.3, 0.5])
    alignment = nearest_samples(frames, states, max_gap=0.02)
    np.testing.assert_array_equal(alignment.kept, [True, False, False, False, True])
    assert alignment.dropped == 3
    np.testing.assert_array_equal(alignment.state_index[alignment.kept], [0, 3])


def test_edge_cases() -> None:
    assert nearest_samples(np.array([0.1]), np.array([]), 0.1).dropped == 1
    one = nearest_samples(np.array([0.0, 0.5]), np.array([0.01]), 0.05)
    np.testing.assert_array_equal(one.state_index, [0, -1])
    with pytest.raises(ValueError, match="non-decreasing"):
        nearest_samples(np.array([0.0]), np.array([0.2, 0.1]), 0.1)
    with pytest.raises(ValueError, match="max_gap"):
        nearest_samples(np.array([0.0]), np.array([0.0]), -1.0)
