"""Keyframe extraction (the PerAct heuristic): known answers, edge rules and random invariants."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.keyframes import KeyframeConfig, extract_keyframes

MOVING = (0.0, 0.5)  # one joint still, one moving: the arm has not stopped
STILL = (0.05, -0.1)  # every joint within 0.1 rad/s of zero, one exactly at the threshold


def _velocities(num_frames: int, still: list[int] | range) -> np.ndarray:
    """(T, 2) velocities, moving everywhere except at the frames in ``still``."""
    velocities = np.tile(np.array(MOVING), (num_frames, 1))
    velocities[list(still)] = STILL
    return velocities


def _open_until(num_frames: int, close_at: int) -> np.ndarray:
    """(T,) bool: open before frame ``close_at``, closed from it on."""
    return np.arange(num_frames) < close_at


def _gripper_changes(is_open: np.ndarray) -> np.ndarray:
    return np.flatnonzero(is_open[1:] != is_open[:-1]) + 1


def test_hand_built_trajectory() -> None:
    # move 0-4, rest 5-9 (one keyframe, at 5), move, slow around the close at 15 (the gripper
    # window keeps 14 and 16 from being stops), move to the end at 29.
    num_frames = 30
    velocities = _velocities(num_frames, still=[*range(5, 10), 14, 15, 16])
    is_open = _open_until(num_frames, close_at=15)
    keyframes = extract_keyframes(velocities, is_open)
    assert keyframes.dtype == np.int64
    np.testing.assert_array_equal(keyframes, [5, 15, 29])


def test_a_moving_arm_with_a_steady_gripper_has_only_the_last_frame() -> None:
    velocities = _velocities(20, still=[])
    np.testing.assert_array_equal(extract_keyframes(velocities, np.ones(20, bool)), [19])


def test_one_joint_above_the_threshold_is_not_a_stop() -> None:
    velocities = np.zeros((12, 3))
    velocities[:, 2] = 0.1 + 1e-9  # two joints still, the third just above the threshold
    np.testing.assert_array_equal(extract_keyframes(velocities, np.ones(12, bool)), [11])
    velocities[:, 2] = 0.1  # inclusive, as np.allclose(atol=0.1) in the reference
    velocities[0] = 1.0  # moving at frame 0, so the first still frame is a stop
    assert 1 in extract_keyframes(velocities, np.ones(12, bool))


def test_a_stop_within_the_buffer_is_not_counted_again() -> None:
    # rest 5-7, a one-frame move at 8, rest at 9: the stop at 9 falls in the buffer after 5.
    num_frames = 20
    velocities = _velocities(num_frames, still=[5, 6, 7, 9])
    is_open = np.ones(num_frames, bool)
    np.testing.assert_array_equal(extract_keyframes(velocities, is_open), [5, 19])
    # without a buffer every still frame is a stop
    no_buffer = KeyframeConfig(stop_buffer=0)
    np.testing.assert_array_equal(
        extract_keyframes(velocities, is_open, no_buffer), [5, 6, 7, 9, 19]
    )


@pytest.mark.parametrize("stop_buffer", [0, 1, 4, 7])
def test_a_long_rest_gives_one_stop_per_expired_buffer(stop_buffer: int) -> None:
    num_frames = 40
    velocities = _velocities(num_frames, still=range(5, 25))
    keyframes = extract_keyframes(
        velocities, np.ones(num_frames, bool), KeyframeConfig(stop_buffer=stop_buffer)
    )
    expected = [*range(5, 25, stop_buffer + 1), num_frames - 1]
    np.testing.assert_array_equal(keyframes, expected)


def test_an_arm_at_rest_at_the_start_starts_the_buffer() -> None:
    # frame 0 is never a keyframe, but its stop blocks 1-4 as in the reference
    num_frames = 15
    velocities = _velocities(num_frames, still=range(7))
    np.testing.assert_array_equal(extract_keyframes(velocities, np.ones(num_frames, bool)), [5, 14])


def test_no_stop_at_the_last_two_frames() -> None:
    num_frames = 12
    velocities = _velocities(num_frames, still=[10, 11])
    np.testing.assert_array_equal(extract_keyframes(velocities, np.ones(num_frames, bool)), [11])
    velocities = _velocities(num_frames, still=[9])
    np.testing.assert_array_equal(extract_keyframes(velocities, np.ones(num_frames, bool)), [9, 11])


def test_adjacent_last_two_keyframes_drop_the_earlier() -> None:
    num_frames = 10
    velocities = _velocities(num_frames, still=[])
    # a close at the second-to-last frame is adjacent to the last frame: dropped
    closes_late = _open_until(num_frames, close_at=8)
    np.testing.assert_array_equal(extract_keyframes(velocities, closes_late), [9])
    # one frame earlier it is kept
    closes_earlier = _open_until(num_frames, close_at=7)
    np.testing.assert_array_equal(extract_keyframes(velocities, closes_earlier), [7, 9])
    # only the last pair is thinned: adjacent changes earlier in the episode both stay
    toggles = np.ones(num_frames, bool)
    toggles[3] = False
    np.testing.assert_array_equal(extract_keyframes(velocities, toggles), [3, 4, 9])


def test_short_episodes() -> None:
    # a single frame is its own last frame, so the episode still has a target
    np.testing.assert_array_equal(extract_keyframes(np.zeros((1, 7)), np.ones(1, bool)), [0])
    np.testing.assert_array_equal(extract_keyframes(np.zeros((2, 7)), np.ones(2, bool)), [1])
    np.testing.assert_array_equal(extract_keyframes(np.zeros((2, 7)), np.array([True, False])), [1])
    np.testing.assert_array_equal(extract_keyframes(np.zeros((3, 7)), np.ones(3, bool)), [2])


def test_float_and_integer_gripper_states_equal_bool() -> None:
    rng = np.random.default_rng(7)
    num_frames = 60
    is_open = rng.random(num_frames) < 0.7
    velocities = np.where(rng.random((num_frames, 1)) < 0.5, 0.0, 1.0) * np.ones((1, 6))
    expected = extract_keyframes(velocities, is_open)
    assert len(expected) > 2  # the comparison below has something to compare
    for states in (
        is_open.astype(np.float64),
        is_open.astype(np.float32),
        is_open.astype(np.int64),
        np.where(is_open, 0.7, 0.3),  # thresholded at 0.5
        np.where(is_open, 0.5, 0.49),  # 0.5 itself is open
    ):
        np.testing.assert_array_equal(extract_keyframes(velocities, states), expected)


def test_the_velocity_threshold_is_configurable() -> None:
    num_frames = 20
    velocities = np.full((num_frames, 2), 0.3)
    velocities[:5] = 1.0
    is_open = np.ones(num_frames, bool)
    np.testing.assert_array_equal(extract_keyframes(velocities, is_open), [19])
    loose = KeyframeConfig(velocity_threshold=0.5)
    np.testing.assert_array_equal(extract_keyframes(velocities, is_open, loose), [5, 10, 15, 19])


def test_inputs_are_not_modified() -> None:
    velocities = _velocities(20, still=range(5, 10))
    states = np.where(_open_until(20, close_at=12), 1.0, 0.0)
    velocities_before, states_before = velocities.copy(), states.copy()
    extract_keyframes(velocities, states)
    np.testing.assert_array_equal(velocities, velocities_before)
    np.testing.assert_array_equal(states, states_before)


@pytest.mark.parametrize(
    ("velocities", "gripper", "message"),
    [
        (np.zeros(5), np.ones(5, bool), r"\(T, J\).*1 dimensions"),
        (np.zeros((5, 2, 1)), np.ones(5, bool), r"\(T, J\).*3 dimensions"),
        (np.zeros((0, 7)), np.ones(0, bool), "at least one frame"),
        (np.zeros((5, 0)), np.ones(5, bool), "at least one joint"),
        (np.array([["a", "b"]] * 5), np.ones(5, bool), "real numbers.*dtype"),
        (np.zeros((5, 2), bool), np.ones(5, bool), "real numbers.*dtype bool"),
        (np.zeros((5, 7)), np.ones((5, 1), bool), r"\(T,\).*2 dimensions"),
        (np.zeros((5, 7)), np.ones(4, bool), r"one state per frame.*\(5\).*got 4"),
        (np.zeros((5, 7)), np.array(["open"] * 5), "bool or numbers.*dtype"),
        (np.zeros((5, 7)), np.array([1.0, 1.0, np.nan, 0.0, 0.0]), "got nan at frame 2"),
        (np.zeros((5, 7)), np.array([1.0, 2.0, 1.0, 0.0, 0.0]), r"\[0, 1\].*got 2.0 at frame 1"),
    ],
)
def test_invalid_inputs_say_what_was_expected_and_what_came(
    velocities: np.ndarray, gripper: np.ndarray, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        extract_keyframes(velocities, gripper)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_velocities_are_rejected(bad: float) -> None:
    velocities = np.zeros((6, 3))
    velocities[4, 1] = bad
    with pytest.raises(ValueError, match=rf"finite.*{bad}.*frame 4, joint 1"):
        extract_keyframes(velocities, np.ones(6, bool))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"velocity_threshold": -0.1}, r"velocity_threshold.*>= 0.*-0\.1"),
        ({"velocity_threshold": float("nan")}, "velocity_threshold.*nan"),
        ({"velocity_threshold": "0.1"}, "velocity_threshold.*'0.1'"),
        ({"stop_buffer": -1}, r"stop_buffer.*>= 0.*-1"),
        ({"stop_buffer": 2.5}, "stop_buffer.*integer.*2.5"),
        ({"stop_buffer": True}, "stop_buffer.*integer.*True"),
    ],
)
def test_config_rejects_bad_values(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        KeyframeConfig(**kwargs)  # type: ignore[arg-type]


def test_config_defaults_are_the_reference_values() -> None:
    assert KeyframeConfig() == KeyframeConfig(velocity_threshold=0.1, stop_buffer=4)
    KeyframeConfig(velocity_threshold=0.0, stop_buffer=0)  # the limits themselves are allowed


def _reference_keyframes(
    velocities: np.ndarray, is_open: np.ndarray, config: KeyframeConfig
) -> list[int]:
    """The rule of reference-notes §4 spelt out frame by frame, to check the module against."""
    num_frames = len(is_open)
    keyframes: list[int] = []
    last_stop: int | None = None
    for i in range(num_frames):
        window = is_open[max(i - 2, 0) : i + 2]
        stopped = (
            bool(np.all(np.abs(velocities[i]) <= config.velocity_threshold))
            and i + 1 < num_frames  # the window reaches i + 1
            and i != num_frames - 2
            and len(set(window.tolist())) == 1
            and (last_stop is None or i - last_stop > config.stop_buffer)
        )
        if stopped:
            last_stop = i
        change = i > 0 and is_open[i] != is_open[i - 1]
        if i > 0 and (change or stopped or i == num_frames - 1):
            keyframes.append(i)
    if num_frames == 1:
        return [0]
    if len(keyframes) > 1 and keyframes[-1] == keyframes[-2] + 1:
        keyframes.pop(-2)
    return keyframes


@pytest.mark.parametrize("seed", range(12))
def test_random_episodes_keep_the_invariants(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(40):
        num_frames = int(rng.integers(1, 90))
        num_joints = int(rng.integers(1, 8))
        config = KeyframeConfig(
            velocity_threshold=float(rng.choice([0.0, 0.05, 0.1, 0.3])),
            stop_buffer=int(rng.integers(0, 7)),
        )
        # still frames come in runs, like an arm pausing at waypoints
        still = np.repeat(rng.random(num_frames) < 0.4, rng.integers(1, 6, num_frames))
        still = still[:num_frames]
        velocities = rng.uniform(-1, 1, (num_frames, num_joints)) * config.velocity_threshold
        moving_joint = rng.integers(0, num_joints, num_frames)
        rows = np.flatnonzero(~still)
        velocities[rows, moving_joint[rows]] = rng.choice([-1, 1], len(rows)) * rng.uniform(
            config.velocity_threshold + 0.01, 2.0, len(rows)
        )
        is_open = np.cumsum(rng.random(num_frames) < 0.12) % 2 == 0
        gripper = is_open.astype(np.float64) if rng.random() < 0.5 else is_open

        keyframes = extract_keyframes(velocities, gripper, config)

        assert keyframes.dtype == np.int64
        assert keyframes.ndim == 1
        assert np.all(np.diff(keyframes) > 0), "sorted and unique"
        assert keyframes[-1] == num_frames - 1, "the last frame is always a keyframe"
        assert keyframes[0] >= 0
        if num_frames > 1:
            assert keyframes[0] > 0, "frame 0 is a keyframe only in a one-frame episode"
        # every gripper change is kept, except one at the second-to-last frame, which the
        # adjacent-last-two rule drops in favour of the last frame
        kept = set(keyframes.tolist())
        for change in _gripper_changes(is_open):
            if change != num_frames - 2:
                assert change in kept, f"gripper change at {change} missing from {keyframes}"
        # every keyframe is explained: a change, the last frame, or a still frame
        for k in keyframes.tolist():
            assert k == num_frames - 1 or still[k] or is_open[k] != is_open[k - 1]
        np.testing.assert_array_equal(keyframes, _reference_keyframes(velocities, is_open, config))
