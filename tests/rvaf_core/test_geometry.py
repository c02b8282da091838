"""Quaternion order, Euler convention and transforms, checked against MuJoCo and pinocchio."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio
import pytest

from rvaf_core.geometry import (
    RIGID_TOLERANCE,
    RigidTransformError,
    check_rigid_transform,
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


def _rigid_example() -> np.ndarray:
    return pose_to_transform(np.array([0.1, -0.2, 0.3]), QUATS[0])


def test_check_rigid_transform_returns_a_rigid_matrix_as_float64() -> None:
    T = _rigid_example()
    checked = check_rigid_transform(T.tolist(), "T_base_cam")
    assert checked.dtype == np.float64
    np.testing.assert_array_equal(checked, T)
    # Within the tolerance (a matrix written with 6 significant digits) is still rigid.
    np.testing.assert_array_equal(check_rigid_transform(np.round(T, 6), "rounded"), np.round(T, 6))


def _scaled(T: np.ndarray) -> np.ndarray:
    T[:3, :3] *= 1.001
    return T


def _reflected(T: np.ndarray) -> np.ndarray:
    T[:3, 0] *= -1.0
    return T


def _with_nan(T: np.ndarray) -> np.ndarray:
    T[0, 3] = np.nan
    return T


def _projective(T: np.ndarray) -> np.ndarray:
    T[3, 0] = 0.01
    return T


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (lambda T: T[:3], r"its shape is \(3, 4\)"),
        (lambda T: [["a"] * 4] * 4, "not an array of numbers"),
        (_with_nan, "NaN or inf"),
        (_scaled, r"not orthonormal \(max \|RᵀR − I\| = 2\.00e-03 > 1e-06\)"),
        (_reflected, r"det R = -1\.000000, not \+1"),
        (_projective, r"last row is \[0\.01, 0\.0, 0\.0, 1\.0\]"),
    ],
    ids=["shape", "not numbers", "non-finite", "scale", "reflection", "last row"],
)
def test_check_rigid_transform_names_what_and_the_problem(edit, problem: str) -> None:
    bad = edit(_rigid_example())
    with pytest.raises(
        RigidTransformError, match=rf"^pose 3 must be a rigid 4×4 transform: .*{problem}"
    ):
        check_rigid_transform(bad, "pose 3")
    assert issubclass(RigidTransformError, ValueError)  # callers that catch ValueError still do


def test_one_tolerance_for_the_rotation_and_the_last_row() -> None:
    T = _rigid_example()
    just_inside, just_outside = T.copy(), T.copy()
    just_inside[3, 2] = 0.9 * RIGID_TOLERANCE
    just_outside[3, 2] = 1.1 * RIGID_TOLERANCE
    check_rigid_transform(just_inside, "inside")
    with pytest.raises(RigidTransformError, match="last row"):
        check_rigid_transform(just_outside, "outside")
    R = quat_to_matrix(QUATS[1])
    # Scaling R by (1 + ε) moves RᵀR by about 2ε and det R by about 3ε.
    assert is_rotation(R * (1 + 0.3 * RIGID_TOLERANCE))
    assert not is_rotation(R * (1 + 0.6 * RIGID_TOLERANCE))
    assert not is_rotation(np.full((3, 3), np.nan))


def test_the_rotation_angle_between_two_quaternions() -> None:
    from rvaf_core.geometry import rotation_angle

    identity = np.array([0.0, 0.0, 0.0, 1.0])
    about_z = np.array([0.0, 0.0, np.sin(0.25), np.cos(0.25)])  # 0.5 rad
    assert rotation_angle(identity, about_z) == pytest.approx(0.5)
    assert rotation_angle(about_z, identity) == pytest.approx(0.5)
    assert rotation_angle(about_z, -about_z) == pytest.approx(0.0, abs=1e-6)  # one rotation
