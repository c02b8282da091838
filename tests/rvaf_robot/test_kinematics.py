"""Placo kinematics of the shipped MJCF: agrees with MuJoCo, inverts itself, refuses the
unreachable, stays within joint limits, and keeps torch and MuJoCo out of the robot computer."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rvaf_core.geometry import euler_xyz_to_matrix, make_transform, matrix_to_quat
from rvaf_robot.assets import robot_description_path
from rvaf_robot.errors import UnreachablePoseError
from rvaf_robot.kinematics import HOME_Q, ArmKinematics, pose_error

TOOL_DOWN = np.diag([1.0, -1.0, -1.0])  # tool z along −z of the base: a top-down grasp


def _random_q(kinematics: ArmKinematics, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(kinematics.lower_limits, kinematics.upper_limits)


def test_limits_come_from_the_description(kinematics: ArmKinematics) -> None:
    assert kinematics.joint_names == (
        "shoulder_pan",
        "shoulder_lift",
        "elbow",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    )
    np.testing.assert_allclose(kinematics.lower_limits, -np.array([2, 2, 1, 2, 2, 2]) * np.pi)
    np.testing.assert_allclose(kinematics.upper_limits, np.array([2, 2, 1, 2, 2, 2]) * np.pi)
    np.testing.assert_allclose(kinematics.velocity_limits, 3.14159)


def test_forward_matches_mujoco(kinematics: ArmKinematics, rng: np.random.Generator) -> None:
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_path(str(robot_description_path()))
    data = mujoco.MjData(model)
    address = [model.joint(name).qposadr[0] for name in kinematics.joint_names]
    site = model.site("tool_center").id
    for _ in range(50):
        q = _random_q(kinematics, rng)
        data.qpos[address] = q
        mujoco.mj_kinematics(model, data)
        T = kinematics.forward(q)
        np.testing.assert_allclose(T[:3, 3], data.site_xpos[site], atol=1e-6)
        np.testing.assert_allclose(T[:3, :3], data.site_xmat[site].reshape(3, 3), atol=1e-5)


def test_vectorised_tool_positions_match_placo(
    kinematics: ArmKinematics, rng: np.random.Generator
) -> None:
    """The arm node checks trajectories with ``tool_positions``: it must be ``forward``."""
    q = np.stack([_random_q(kinematics, rng) for _ in range(200)])
    expected = np.stack([kinematics.forward(row)[:3, 3] for row in q])
    np.testing.assert_allclose(kinematics.tool_positions(q), expected, atol=1e-12)
    assert kinematics.tool_positions(q[:0]).shape == (0, 3)
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        kinematics.tool_positions(q[0])


def test_pose_error_is_distance_and_rotation_angle(rng: np.random.Generator) -> None:
    for angle in (0.0, 1e-7, 0.3, 2.0, np.pi - 1e-6):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K  # Rodrigues
        A = make_transform(euler_xyz_to_matrix(rng.uniform(-3, 3, 3)), [0.1, 0.2, 0.3])
        B = make_transform(A[:3, :3] @ R, [0.1, 0.2, 0.7])
        position, rotation = pose_error(A, B)
        assert position == pytest.approx(0.4)
        assert rotation == pytest.approx(angle, abs=1e-9)


def test_ik_round_trip_from_nearby_seeds(
    kinematics: ArmKinematics, rng: np.random.Generator
) -> None:
    for _ in range(50):
        q = _random_q(kinematics, rng)
        target = kinematics.forward(q)
        seed = np.clip(
            q + rng.normal(0.0, 0.3, 6), kinematics.lower_limits, kinematics.upper_limits
        )
        solution = kinematics.solve(target, seed)
        assert np.all(solution >= kinematics.lower_limits)
        assert np.all(solution <= kinematics.upper_limits)
        position, rotation = pose_error(kinematics.forward(solution), target)
        assert position <= 1e-3
        assert rotation <= 1e-2


def test_ik_meets_tight_tolerances(kinematics: ArmKinematics) -> None:
    target = make_transform(TOOL_DOWN, [-0.45, 0.15, 0.1])
    solution = kinematics.solve(target, HOME_Q, position_tolerance=1e-6, orientation_tolerance=1e-6)
    position, rotation = pose_error(kinematics.forward(solution), target)
    assert position <= 1e-6
    assert rotation <= 1e-6


def test_restarts_reach_tabletop_poses_from_home(kinematics: ArmKinematics) -> None:
    for x, y, z in [(-0.5, 0.1, 0.05), (-0.3, -0.4, 0.2), (0.4, 0.3, 0.1), (-0.2, 0.6, 0.3)]:
        target = make_transform(TOOL_DOWN, [x, y, z])
        first = kinematics.solve_with_restarts(target, HOME_Q)
        again = kinematics.solve_with_restarts(target, HOME_Q)
        np.testing.assert_array_equal(first, again)  # deterministic
        position, rotation = pose_error(kinematics.forward(first), target)
        assert position <= 1e-3
        assert rotation <= 1e-2


def test_restarts_prefer_the_seed_solution(kinematics: ArmKinematics) -> None:
    q = np.array([0.4, -1.2, 1.5, -1.9, -1.6, 0.3])
    solution = kinematics.solve_with_restarts(kinematics.forward(q), q)
    np.testing.assert_allclose(solution, q, atol=1e-9)


def test_far_pose_raises_with_target_residual_and_reason(kinematics: ArmKinematics) -> None:
    target = make_transform(TOOL_DOWN, [2.0, 0.0, 0.3])
    with pytest.raises(UnreachablePoseError, match="beyond the arm's reach") as caught:
        kinematics.solve(target, HOME_Q)
    message = str(caught.value)
    assert "[2.0, 0.0, 0.3]" in message
    assert "residual" in message
    assert caught.value.position_error > 0.5
    assert isinstance(caught.value, ValueError)
    with pytest.raises(UnreachablePoseError):
        kinematics.solve_with_restarts(target, HOME_Q)


def _tight_pan_description(tmp_path: Path) -> Path:
    text = robot_description_path().read_text()
    old = '<joint name="shoulder_pan" class="ur5e_big"/>'
    assert old in text
    path = tmp_path / "tight_pan.xml"
    path.write_text(text.replace(old, old.replace("/>", ' range="-0.3 0.3"/>')))
    return path


def test_pose_reachable_only_outside_limits_raises(
    kinematics: ArmKinematics, tmp_path: Path
) -> None:
    tight = ArmKinematics(_tight_pan_description(tmp_path))
    np.testing.assert_allclose(tight.upper_limits[0], 0.3)
    q = np.array([1.6, -1.2, 1.5, -1.9, -1.6, 0.3])  # pan 1.6 rad: outside [-0.3, 0.3]
    target = kinematics.forward(q)
    with pytest.raises(UnreachablePoseError, match="shoulder_pan"):
        tight.solve(target, np.clip(q, tight.lower_limits, tight.upper_limits))
    with pytest.raises(UnreachablePoseError):
        tight.solve_with_restarts(target, np.zeros(6))


def test_solution_never_leaves_the_limits(kinematics: ArmKinematics, tmp_path: Path) -> None:
    tight = ArmKinematics(_tight_pan_description(tmp_path))
    for pan in np.linspace(-0.29, 0.29, 5):
        q = np.array([pan, -1.2, 1.5, -1.9, -1.6, 0.3])
        solution = tight.solve(tight.forward(q), np.array([0.0, -1.0, 1.2, -1.5, -1.5, 0.0]))
        assert -0.3 <= solution[0] <= 0.3


def test_bad_inputs_are_rejected(kinematics: ArmKinematics) -> None:
    with pytest.raises(ValueError, match="6 finite joint positions"):
        kinematics.forward(np.zeros(5))
    with pytest.raises(ValueError, match="elbow"):
        kinematics.forward([0.0, 0.0, 4.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="rigid"):
        kinematics.solve(np.eye(4) * 2.0, HOME_Q)
    with pytest.raises(ValueError, match="tolerances"):
        kinematics.solve(kinematics.forward(HOME_Q), HOME_Q, position_tolerance=0.0)


def test_forward_quaternion_follows_the_convention(kinematics: ArmKinematics) -> None:
    """At home the tool points down with x along base +y (scalar-last quaternion)."""
    T = kinematics.forward(HOME_Q)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    q = matrix_to_quat(T[:3, :3])
    np.testing.assert_allclose(np.abs(q), [np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0], atol=1e-9)


def test_importing_the_motion_stack_keeps_torch_and_mujoco_out() -> None:
    code = (
        "import sys, rvaf_robot.kinematics, rvaf_robot.trajectory; "
        "bad = {'torch', 'mujoco'} & set(sys.modules); "
        "assert not bad, bad"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
