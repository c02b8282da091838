"""Quaternion order, Euler convention and transforms, checked against MuJoCo and pinocchio."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio
import pytest

from rvaf_core.geometry import (
    euler_xyz_to_matrix,
    invert_transform,
    is_rotation,
    matrix_to_euler_xyz,
    matrix_to_quat,
    normalize_quat,
    pose_to_transform,
    quat_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    transform_points,
    wrap_angle,
)

RNG = np.random.default_rng(0)
QUATS = [normalize_quat(q) for q in RNG.normal(size=(20, 4))] + [
    np.array([0.0, 0.0, 0.0, 1.0]),
    np.array([1.0, 0.0, 0.0, 0.0]),  # 180° about x: the hard case for the trace formula
    normalize_quat(np.array([0.0, 1.0, 0.0, 1.0])),  # 90° about y
]


@pytest.mark.parametrize("q", QUATS)
def test_matrix_round_trip(q: np.ndarray) -> None:
    R = quat_to_matrix(q)
    assert is_rotation(R)
    np.testing.assert_allclose(matrix_to_quat(R), q, atol=1e-9)


@pytest.mark.parametrize("q", QUATS)
def test_agrees_with_mujoco_scalar_first(q: np.ndarray) -> None:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat_xyzw_to_wxyz(q))
    np.testing.assert_allclose(quat_to_matrix(q), mat.reshape(3, 3), atol=1e-12)
    back = np.zeros(4)
    mujoco.mju_mat2Quat(back, mat)
    np.testing.assert_allclose(normalize_quat(quat_wxyz_to_xyzw(back)), q, atol=1e-9)


@pytest.mark.parametrize("q", QUATS)
def test_agrees_with_pinocchio(q: np.ndarray) -> None:
    x, y, z, w = q
    pin_q = pinocchio.Quaternion(w, x, y, z)  # Eigen's constructor is scalar first ...
    np.testing.assert_allclose(pin_q.coeffs(), q, atol=1e-12)  # ... its coeffs() scalar last
    np.testing.assert_allclose(quat_to_matrix(q), pin_q.matrix(), atol=1e-12)


def test_euler_is_extrinsic_xyz() -> None:
    angles = np.array([0.3, -0.5, 1.2])
    Rx = euler_xyz_to_matrix([0.3, 0, 0])
    Ry = euler_xyz_to_matrix([0, -0.5, 0])
    Rz = euler_xyz_to_matrix([0, 0, 1.2])
    np.testing.assert_allclose(euler_xyz_to_matrix(angles), Rz @ Ry @ Rx, atol=1e-12)
    np.testing.assert_allclose(matrix_to_euler_xyz(euler_xyz_to_matrix(angles)), angles, atol=1e-12)
    # A 90° turn about base z takes the base x axis to the base y axis.
    np.testing.assert_allclose(Rz @ [1, 0, 0], [np.cos(1.2), np.sin(1.2), 0], atol=1e-12)


def test_euler_round_trip_at_gimbal_lock() -> None:
    R = euler_xyz_to_matrix([0.4, np.pi / 2, -0.7])
    np.testing.assert_allclose(euler_xyz_to_matrix(matrix_to_euler_xyz(R)), R, atol=1e-9)


def test_wrap_angle_range() -> None:
    wrapped = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi + 0.1, -0.2]))
    np.testing.assert_allclose(wrapped, [-np.pi, -np.pi, -np.pi + 0.1, -0.2], atol=1e-12)


def test_transforms_invert_and_apply() -> None:
    T = pose_to_transform(np.array([0.1, -0.2, 0.3]), QUATS[0])
    points = RNG.normal(size=(5, 3))
    np.testing.assert_allclose(
        transform_points(invert_transform(T), transform_points(T, points)), points, atol=1e-12
    )
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)


def test_zero_quaternion_is_rejected() -> None:
    with pytest.raises(ValueError, match="non-zero"):
        normalize_quat(np.zeros(4))
