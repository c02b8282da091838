"""Rotations and rigid transforms in the project's one convention.

Quaternions are unit (x, y, z, w), scalar last, everywhere in RVAF's own data (as scipy and
RLBench order them). MuJoCo stores (w, x, y, z); convert with the two functions here and nowhere
else. Euler angles are extrinsic x-y-z (rotate about the base x axis, then y, then z), which
scipy calls "xyz": R = Rz(γ)·Ry(β)·Rx(α). Transforms are 4×4 float64 matrices ``T_a_b`` that map
points in frame b to frame a.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

# MuJoCo cameras look along −z with +y up; OpenCV cameras look along +z with +y down. The same
# camera body, expressed in the OpenCV axes: flip y and z.
MUJOCO_TO_OPENCV_CAMERA = np.diag([1.0, -1.0, -1.0])


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(…, 4) scalar-first (MuJoCo) → scalar-last (RVAF)."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """(…, 4) scalar-last (RVAF) → scalar-first (MuJoCo)."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def normalize_quat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w ≥ 0 (q and −q are the same rotation; one canonical sign)."""
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be finite and non-zero, got {q}")
    q = q / norm
    return np.where(q[..., 3:4] < 0.0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(…, 4) quaternion (x, y, z, w) → (…, 3, 3) rotation matrix."""
    x, y, z, w = np.moveaxis(normalize_quat(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def rotation_angle(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """The angle (radians, in [0, π]) of the rotation between quaternions ``q_a`` and ``q_b``
    (x, y, z, w)."""
    relative = quat_to_matrix(q_a).T @ quat_to_matrix(q_b)
    return float(np.arccos(np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0)))


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix → quaternion (x, y, z, w) with w ≥ 0.

    Uses the largest of the four diagonal combinations (Shepperd's method), which stays accurate
    near 180° rotations where the trace-only formula loses precision.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"expected a (3, 3) rotation matrix, got shape {R.shape}")
    trace = np.trace(R)
    candidates = [trace, R[0, 0], R[1, 1], R[2, 2]]
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s]
    return normalize_quat(np.array(q))


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def euler_xyz_to_matrix(angles: npt.ArrayLike) -> np.ndarray:
    """Extrinsic x-y-z Euler angles (radians) → rotation matrix Rz(γ)·Ry(β)·Rx(α)."""
    alpha, beta, gamma = np.asarray(angles, dtype=np.float64)
    R: np.ndarray = _axis_rotation(2, gamma) @ _axis_rotation(1, beta) @ _axis_rotation(0, alpha)
    return R


def matrix_to_euler_xyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix → extrinsic x-y-z Euler angles in [−π, π) (β in [−π/2, π/2]).

    At gimbal lock (|β| = π/2) α is set to 0 and the whole rotation about z goes into γ.
    """
    R = np.asarray(R, dtype=np.float64)
    beta = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    if abs(R[2, 0]) < 1.0 - 1e-9:
        alpha = np.arctan2(R[2, 1], R[2, 2])
        gamma = np.arctan2(R[1, 0], R[0, 0])
    else:
        alpha = 0.0
        gamma = np.arctan2(-R[0, 1], R[1, 1])
    return wrap_angle(np.array([alpha, beta, gamma]))


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles (radians) wrapped into [−π, π)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


def make_transform(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> np.ndarray:
    """4×4 transform from a (3, 3) rotation and a (3,) translation in metres."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def pose_to_transform(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """4×4 transform of a pose given as position (3,) and quaternion (x, y, z, w)."""
    return make_transform(quat_to_matrix(quat_xyzw), position)


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform (transpose of the rotation, no general inverse)."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 transform to (…, 3) points."""
    points = np.asarray(points, dtype=np.float64)
    moved: np.ndarray = points @ T[:3, :3].T + T[:3, 3]
    return moved


# Tolerance of every rigid-transform check in RVAF, on each entry of RᵀR − I, on det R − 1 and
# on the last row: a float32 round trip (errors near 1e-7) passes, a 0.0001 % scale or shear
# does not. Everything RVAF itself writes (poses, extrinsics, calibrations) is float64.
RIGID_TOLERANCE = 1e-6


class RigidTransformError(ValueError):
    """A matrix that is not a rigid 4×4 transform; the message names it and what is wrong."""


def _rotation_problem(R: np.ndarray, atol: float) -> str | None:
    orthonormality = float(np.abs(R.T @ R - np.eye(3)).max())
    if not orthonormality <= atol:
        return (
            f"its rotation is not orthonormal (max |RᵀR − I| = {orthonormality:.2e} > {atol:.0e})"
        )
    det = float(np.linalg.det(R))
    if not abs(det - 1.0) <= atol:
        return f"its rotation has det R = {det:.6f}, not +1 (a reflection)"
    return None


def is_rotation(R: np.ndarray, atol: float = RIGID_TOLERANCE) -> bool:
    """Whether R is a finite 3×3 orthonormal matrix with determinant +1."""
    R = np.asarray(R, dtype=np.float64)
    return R.shape == (3, 3) and bool(np.all(np.isfinite(R))) and not _rotation_problem(R, atol)


def check_rigid_transform(matrix: object, what: str) -> np.ndarray:
    """``matrix`` as a float64 4×4 array, once it is a rigid transform within ``RIGID_TOLERANCE``.

    Raises ``RigidTransformError`` ("<what> must be a rigid 4×4 transform: <problem>") when it is
    not an array of numbers, not 4×4, not finite, its rotation is not orthonormal or has det −1,
    or its last row is not (0, 0, 0, 1).
    """
    try:
        T = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise RigidTransformError(
            f"{what} must be a rigid 4×4 transform: it is not an array of numbers"
        ) from None
    problem: str | None
    if T.shape != (4, 4):
        problem = f"its shape is {T.shape}"
    elif not np.all(np.isfinite(T)):
        problem = "it holds NaN or inf"
    else:
        problem = _rotation_problem(T[:3, :3], RIGID_TOLERANCE)
        if problem is None and not np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() <= RIGID_TOLERANCE:
            problem = f"its last row is {T[3].tolist()}, not [0, 0, 0, 1]"
    if problem is not None:
        raise RigidTransformError(f"{what} must be a rigid 4×4 transform: {problem}")
    return T
