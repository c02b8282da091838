"""Observation and keyframe-action types validate their fields and round-trip as vectors."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.cameras import CameraParams, DepthError, pinhole_intrinsics
from rvaf_core.geometry import euler_xyz_to_matrix, make_transform
from rvaf_core.types import CameraFrame, KeyframeAction, Observation

H, W = 6, 8


def _camera(name: str = "front") -> CameraParams:
    extrinsics = make_transform(euler_xyz_to_matrix([np.pi, 0.0, 0.0]), [0.0, 0.0, 1.0])
    return CameraParams(name, W, H, pinhole_intrinsics(60.0, W, H), extrinsics)


def _frame(name: str = "front", **changes: object) -> CameraFrame:
    fields: dict[str, object] = {
        "camera": _camera(name),
        "rgb": np.zeros((H, W, 3), np.uint8),
        "depth": np.ones((H, W), np.float32),
        "segmentation": None,
    }
    fields.update(changes)
    return CameraFrame(**fields)  # type: ignore[arg-type]


def _observation(**changes: object) -> Observation:
    fields: dict[str, object] = {
        "cameras": {"front": _frame()},
        "joint_positions": np.zeros(7),
        "gripper_opening": 0.04,
        "gripper_pose": np.array([0.3, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0]),
        "timestamp": 1.7e9,
    }
    fields.update(changes)
    return Observation(**fields)  # type: ignore[arg-type]


def test_a_valid_frame_keeps_its_arrays() -> None:
    seg = np.full((H, W), -1, np.int32)
    frame = _frame(depth=np.zeros((H, W), np.float64), segmentation=seg)
    assert frame.depth.dtype == np.float32  # float64 depth is converted, 0 = no reading
    assert frame.segmentation is seg


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        (
            {"rgb": np.zeros((H, W, 3), np.float32)},
            r"rgb must be \(6, 8, 3\) uint8, got .* float32",
        ),
        ({"rgb": np.zeros((W, H, 3), np.uint8)}, r"rgb must be \(6, 8, 3\) uint8, got \(8, 6, 3\)"),
        ({"segmentation": np.zeros((H, W), np.int64)}, r"segmentation must be .* int32"),
    ],
)
def test_a_frame_names_a_bad_array(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _frame(**changes)


@pytest.mark.parametrize(("value", "match"), [(np.nan, "NaN"), (-0.5, "negative")])
def test_a_frame_rejects_invalid_depth(value: float, match: str) -> None:
    depth = np.ones((H, W), np.float32)
    depth[2, 3] = value
    with pytest.raises(DepthError, match=match):
        _frame(depth=depth)


def test_an_observation_accepts_any_camera_names() -> None:
    names = ["front", "left_shoulder", "right_shoulder", "wrist"]
    obs = _observation(cameras={n: _frame(n) for n in names})
    assert list(obs.cameras) == names
    assert obs.joint_positions.dtype == np.float64


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"cameras": {}}, "non-empty dict"),
        ({"cameras": {"left": _frame("front")}}, "'left' does not match .* 'front'"),
        ({"joint_positions": np.array([0.0, np.nan])}, "joint_positions must be finite"),
        ({"joint_positions": np.zeros((2, 3))}, r"joint_positions must have shape \(n,\)"),
        ({"gripper_opening": -0.01}, "gripper_opening .* ≥ 0, got -0.01"),
        ({"gripper_pose": np.zeros(7)}, "quaternion .* must be unit"),
        ({"gripper_pose": np.zeros(6)}, r"gripper_pose must have shape \(7,\)"),
        ({"timestamp": float("inf")}, "timestamp must be finite"),
    ],
)
def test_an_observation_names_a_bad_field(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _observation(**changes)


def test_keyframe_action_vector_round_trip_is_exact() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        quat = rng.normal(size=4)
        action = KeyframeAction(rng.normal(size=3), quat, bool(rng.integers(2)), False)
        vector = action.to_vector()
        assert vector.shape == (9,)
        assert vector.dtype == np.float64
        again = KeyframeAction.from_vector(vector)
        assert np.array_equal(again.to_vector(), vector)
        assert again.gripper_open == action.gripper_open
        assert again.ignore_collisions is False


def test_keyframe_action_vector_order() -> None:
    action = KeyframeAction([0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 2.0], True, False)
    np.testing.assert_array_equal(action.to_vector(), [0.1, 0.2, 0.3, 0, 0, 0, 1, 1, 0])


def test_keyframe_action_quaternion_is_normalised_with_w_positive() -> None:
    action = KeyframeAction(np.zeros(3), [0.0, 0.0, 0.6, -0.8], False, True)
    np.testing.assert_allclose(action.quaternion, [0.0, 0.0, -0.6, 0.8])


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"position": [0.0, 0.0]}, r"position must have shape \(3,\)"),
        ({"quaternion": [0.0, 0.0, 0.0, 0.0]}, "non-zero"),
        ({"gripper_open": 1.0}, "gripper_open must be a bool, got 1.0"),
        ({"ignore_collisions": "False"}, "ignore_collisions must be a bool"),
    ],
)
def test_keyframe_action_names_a_bad_field(fields: dict, match: str) -> None:
    base: dict[str, object] = {
        "position": np.zeros(3),
        "quaternion": [0.0, 0.0, 0.0, 1.0],
        "gripper_open": True,
        "ignore_collisions": False,
    }
    with pytest.raises(ValueError, match=match):
        KeyframeAction(**{**base, **fields})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("vector", "match"),
    [
        (np.zeros(8), r"shape \(9,\)"),
        (np.array([0, 0, 0, 0, 0, 0, 1, 0.5, 0]), r"gripper_open \(element 7\) must be 0 or 1"),
        (np.array([0, 0, 0, 0, 0, 0, 1, 1, np.nan]), "finite"),
    ],
)
def test_from_vector_rejects_bad_vectors(vector: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        KeyframeAction.from_vector(vector)
