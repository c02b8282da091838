"""Forward and inverse kinematics of the arm, computed by Placo from the shipped MJCF.

Placo (pinocchio underneath) reads the same MuJoCo XML that the simulator runs
(``placo.Flags.mjcf``), so the kinematics here and MuJoCo's cannot drift apart; a test checks
them against each other. Frames: every pose is a 4×4 float64 transform ``T_base_tool`` of the
site ``tool_center`` (between the finger pads; z out of the flange, x along the fingers' travel)
in the robot base frame (z up, metres). Joint vectors are radians in the order of
``ArmKinematics.joint_names``. The finger slides are not part of the arm's joint vector.

Inverse kinematics is iterative (a Placo frame task, joint limits as hard constraints), so it
finds the solution nearest its seed; ``solve_with_restarts`` adds a few canonical seeds.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import placo

from rvaf_core.geometry import check_rigid_transform, matrix_to_quat
from rvaf_robot.assets import robot_description_path
from rvaf_robot.errors import UnreachablePoseError
from rvaf_robot.trajectory import JointLimits

logger = logging.getLogger(__name__)

ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
TOOL_FRAME = "tool_center"
VELOCITY_LIMITS_NUMERIC = "arm_velocity_limits"  # <custom><numeric> in the MJCF, rad/s
MAX_ITERATIONS = 100  # solver steps; from a seed 0.3 rad off, 3-6 steps (benchmark)
# With the joint velocity limits (≈π rad/s) enforced over this pseudo time step, one step moves a
# joint at most ≈0.31 rad: a trust region. Without it the full Gauss-Newton step jumps between
# IK branches and into the joint limits, and about 7% of solves from nearby seeds got stuck.
STEP_DT = 0.1  # s
STALL_STEP = 1e-9  # rad: a step this small without convergence means the solver is stuck
LIMIT_MARGIN = 1e-6  # rad: a joint this close to a limit counts as "at the limit"
CHAIN_TOLERANCE = 1e-9  # m: the vectorised forward kinematics against Placo's

# The arm's home posture: elbow up, tool pointing straight down (radians).
HOME_Q = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
HOME_Q.setflags(write=False)

# Deterministic extra seeds for solve_with_restarts: elbow-up postures with the tool pointing
# down (UR's usual home), the pan angle is replaced by the target's azimuth. Radians.
CANONICAL_SEEDS = (
    (0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0),
    (0.0, -np.pi / 3, np.pi / 3, -np.pi / 2, -np.pi / 2, 0.0),
    (0.0, -2 * np.pi / 3, 2 * np.pi / 3, -np.pi / 2, -np.pi / 2, 0.0),
    (0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, 0.0),
    (0.0, -np.pi / 4, np.pi / 2, -3 * np.pi / 4, -np.pi / 2, 0.0),
)


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    """Silence the C++ parser's banner on file descriptor 1 (library code does not print)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _velocity_limits_from_mjcf(path: Path, count: int) -> np.ndarray:
    """The arm's joint velocity limits (rad/s) stored as a custom numeric in the MJCF."""
    for numeric in ET.parse(path).getroot().iter("numeric"):
        if numeric.get("name") == VELOCITY_LIMITS_NUMERIC:
            values = np.array([float(v) for v in numeric.get("data", "").split()])
            if values.shape != (count,) or np.any(values <= 0):
                raise ValueError(
                    f"{path}: numeric {VELOCITY_LIMITS_NUMERIC!r} must hold {count} positive "
                    f"values, got {values}"
                )
            return values
    raise ValueError(f"{path}: no <numeric name={VELOCITY_LIMITS_NUMERIC!r}> with velocity limits")


class _SerialChain:
    """Forward kinematics of a serial arm whose joints all turn about their own frame's z axis:
    ``T_base_tool(q) = T_base_joint0 · Rz(q0) · L1 · Rz(q1) · … · Rz(q5) · L_tool``."""

    def __init__(self, base_joint: np.ndarray, links: np.ndarray) -> None:
        self.base_joint = base_joint  # (4, 4) the first joint's frame at q = 0
        self.links = links  # (J, 4, 4): joint i → joint i+1, the last one joint → tool

    def tool_positions(self, q: np.ndarray) -> np.ndarray:
        n = q.shape[0]
        pose = np.repeat(self.base_joint[None], n, axis=0)  # (N, 4, 4)
        for joint, link in enumerate(self.links):
            # pose · Rz(q): only the first two columns change.
            cos, sin = np.cos(q[:, joint, None]), np.sin(q[:, joint, None])  # (N, 1)
            x, y = pose[:, :, 0].copy(), pose[:, :, 1].copy()  # (N, 4)
            pose[:, :, 0] = cos * x + sin * y
            pose[:, :, 1] = cos * y - sin * x
            pose = (pose.reshape(n * 4, 4) @ link).reshape(n, 4, 4)  # one product for all N
        return pose[:, :3, 3].copy()


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position distance in metres, rotation angle in radians) between two 4×4 poses."""
    position = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    R = T_a[:3, :3].T @ T_b[:3, :3]
    # 2·sin(θ)·axis and 2·cos(θ) from R; atan2 of the two stays accurate near 0 and π.
    sine = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return position, float(np.arctan2(sine, np.trace(R) - 1.0))


class ArmKinematics:
    """The 6-DoF arm's kinematics on a Placo model of the robot description.

    Not thread-safe: the Placo model holds one configuration; give each thread its own instance.
    """

    def __init__(self, description: Path | None = None, *, tool_frame: str = TOOL_FRAME) -> None:
        self.description = Path(description) if description else robot_description_path()
        flags = int(placo.Flags.mjcf) | int(placo.Flags.ignore_collisions)
        with _stdout_silenced():
            self._robot = placo.RobotWrapper(str(self.description), flags)
        missing = [j for j in ARM_JOINTS if j not in list(self._robot.joint_names())]
        if missing or tool_frame not in list(self._robot.frame_names()):
            raise ValueError(
                f"{self.description}: expected joints {ARM_JOINTS} and frame {tool_frame!r}; "
                f"missing joints {missing}"
            )
        self.tool_frame = tool_frame
        self.joint_names: tuple[str, ...] = ARM_JOINTS
        self._q_index = np.array([self._robot.get_joint_offset(j) for j in ARM_JOINTS])
        model = self._robot.model
        self.lower_limits = np.array(model.lowerPositionLimit)[self._q_index]  # rad
        self.upper_limits = np.array(model.upperPositionLimit)[self._q_index]  # rad
        self.velocity_limits = _velocity_limits_from_mjcf(self.description, len(ARM_JOINTS))
        for name, limit in zip(ARM_JOINTS, self.velocity_limits, strict=True):
            self._robot.set_velocity_limit(name, float(limit))
        for array in (self.lower_limits, self.upper_limits, self.velocity_limits):
            array.setflags(write=False)
        self._reach = self._reach_bound()
        self._chain = self._serial_chain()
        self._solver = self._make_solver()

    # ---------------------------------------------------------------- forward kinematics

    def forward(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """4×4 pose ``T_base_tool`` of the tool frame for joint positions ``q`` (radians)."""
        self._set_q(self._check_q(q, "q"))
        self._robot.update_kinematics()
        return np.array(self._robot.get_T_world_frame(self.tool_frame))

    def tool_positions(self, q: np.ndarray) -> np.ndarray:
        """(N, 3) tool positions (metres, base frame) for (N, J) joint positions, in one pass.

        The same function as ``forward`` (checked against it when the model is loaded), but
        vectorised over the samples: the arm node checks every sample of a trajectory inside
        its command callback, and one Placo call per sample (≈35 µs under the GIL) stalled the
        200 Hz control loop for long trajectories. Thread-safe: it only reads the fixed chain.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != len(self.joint_names):
            raise ValueError(
                f"q must be (N, {len(self.joint_names)}) joint positions (rad), got {q.shape}"
            )
        return self._chain.tool_positions(q)

    # ---------------------------------------------------------------- inverse kinematics

    def solve(
        self,
        target_pose: np.ndarray,
        seed_q: Sequence[float] | np.ndarray,
        *,
        position_tolerance: float = 1e-3,
        orientation_tolerance: float = 1e-2,
    ) -> np.ndarray:
        """Joint positions (radians, within limits) that put the tool at ``target_pose``.

        ``target_pose`` is a 4×4 ``T_base_tool``; tolerances are metres and radians. Iterates
        Placo's solver from ``seed_q`` until the pose error is inside both tolerances and
        raises ``UnreachablePoseError`` (with the residual reached and the likely reason)
        when it is not; the result is never clamped afterwards.
        """
        target = self._check_pose(target_pose)
        seed = self._check_q(seed_q, "seed_q")
        if position_tolerance <= 0 or orientation_tolerance <= 0:
            raise ValueError(
                f"tolerances must be positive, got position {position_tolerance} m, "
                f"orientation {orientation_tolerance} rad"
            )
        self._set_q(seed)
        self._robot.update_kinematics()
        self._task.T_world_frame = target
        errors = (np.inf, np.inf)
        for _ in range(MAX_ITERATIONS):
            errors = pose_error(self._tool_pose(), target)
            if errors[0] <= position_tolerance and errors[1] <= orientation_tolerance:
                return self._get_q()
            step = self._solver.solve(True)
            self._robot.update_kinematics()
            if float(np.max(np.abs(step))) < STALL_STEP:
                errors = pose_error(self._tool_pose(), target)
                break
        if errors[0] <= position_tolerance and errors[1] <= orientation_tolerance:
            return self._get_q()
        raise UnreachablePoseError(
            self._unreachable_message(target, errors),
            position_error=errors[0],
            orientation_error=errors[1],
        )

    def solve_with_restarts(
        self,
        target_pose: np.ndarray,
        seed_q: Sequence[float] | np.ndarray,
        *,
        position_tolerance: float = 1e-3,
        orientation_tolerance: float = 1e-2,
    ) -> np.ndarray:
        """``solve`` from the seed and from canonical elbow-up seeds; the solution nearest the seed.

        Deterministic: the seeds are always tried in the same order, and "nearest" is the
        largest absolute joint difference (radians), the move that takes the longest.
        """
        target = self._check_pose(target_pose)
        seed = self._check_q(seed_q, "seed_q")
        # At q = 0 the arm points along the base's -x axis, so pan = azimuth - π faces the target.
        pan = float(np.arctan2(target[1, 3], target[0, 3]) - np.pi)
        pan = (pan + np.pi) % (2 * np.pi) - np.pi
        # Canonical seeds are moved inside narrower limits (a seed, not a result, so no harm).
        seeds = [seed] + [
            np.clip((pan, *c[1:]), self.lower_limits, self.upper_limits) for c in CANONICAL_SEEDS
        ]
        best: np.ndarray | None = None
        last_error: UnreachablePoseError | None = None
        for start in seeds:
            try:
                q = self.solve(
                    target,
                    start,
                    position_tolerance=position_tolerance,
                    orientation_tolerance=orientation_tolerance,
                )
            except UnreachablePoseError as error:
                last_error = error
                continue
            if best is None or np.max(np.abs(q - seed)) < np.max(np.abs(best - seed)):
                best = q
        if best is None:
            assert last_error is not None
            raise UnreachablePoseError(
                f"from {len(seeds)} seeds: {last_error}",
                position_error=last_error.position_error,
                orientation_error=last_error.orientation_error,
            )
        return best

    def joint_limits(self, *, acceleration: float = 5.0, jerk: float = 50.0) -> JointLimits:
        """Trajectory limits of this arm: its velocity and position limits, the given
        acceleration (rad/s²) and jerk (rad/s³) for every joint."""
        count = len(self.joint_names)
        return JointLimits(
            velocity=self.velocity_limits.copy(),
            acceleration=np.full(count, acceleration),
            jerk=np.full(count, jerk),
            lower=self.lower_limits.copy(),
            upper=self.upper_limits.copy(),
            joint_names=self.joint_names,
        )

    # ---------------------------------------------------------------- internals

    def _make_solver(self) -> placo.KinematicsSolver:
        solver = placo.KinematicsSolver(self._robot)
        solver.mask_fbase(True)  # the base is bolted to the world
        for joint in self._robot.joint_names():
            if joint not in ARM_JOINTS:
                solver.mask_dof(joint)  # the fingers do not move the tool frame
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)  # a trust region, see STEP_DT
        solver.dt = STEP_DT
        self._task = solver.add_frame_task(self.tool_frame, np.eye(4))
        self._task.configure("tool", "soft", 1.0, 1.0)
        return solver

    def _reach_bound(self) -> float:
        """Upper bound (m) of the tool's distance from the shoulder_lift joint origin.

        The distance between consecutive joint origins is fixed whatever the joint angles (each
        pair lies on one rigid body), so their sum bounds the reach (triangle inequality).
        """
        self._set_q(np.zeros(len(ARM_JOINTS)))
        self._robot.update_kinematics()
        chain = [*ARM_JOINTS[1:], self.tool_frame]
        points = [self._robot.get_T_world_frame(f)[:3, 3] for f in chain]
        self._shoulder = np.array(points[0])
        return float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(points)))

    def _serial_chain(self) -> _SerialChain:
        """The arm as fixed transforms between its joints' frames, each joint a rotation about
        its frame's z axis (how the MJCF describes every joint); checked against Placo."""
        self._set_q(np.zeros(len(ARM_JOINTS)))
        self._robot.update_kinematics()
        frames = [np.array(self._robot.get_T_world_frame(j)) for j in ARM_JOINTS]
        frames.append(self._tool_pose())
        links = np.stack([np.linalg.inv(a) @ b for a, b in itertools.pairwise(frames)])
        chain = _SerialChain(frames[0], links)
        rng = np.random.default_rng(0)
        samples = rng.uniform(
            np.maximum(self.lower_limits, -np.pi),
            np.minimum(self.upper_limits, np.pi),
            (8, len(ARM_JOINTS)),
        )
        expected = np.stack([self.forward(q)[:3, 3] for q in samples])
        gap = float(np.max(np.abs(chain.tool_positions(samples) - expected)))
        if gap > CHAIN_TOLERANCE:
            raise ValueError(
                f"{self.description}: the arm is not a serial chain of joints turning about "
                f"their frames' z axes (vectorised forward kinematics is {gap:.3g} m off Placo's)"
            )
        return chain

    def _unreachable_message(self, target: np.ndarray, errors: tuple[float, float]) -> str:
        distance = float(np.linalg.norm(target[:3, 3] - self._shoulder))
        q = self._get_q()
        at_limit = [
            name
            for name, value, lo, hi in zip(
                self.joint_names, q, self.lower_limits, self.upper_limits, strict=True
            )
            if value - lo < LIMIT_MARGIN or hi - value < LIMIT_MARGIN
        ]
        if distance > self._reach:
            why = (
                f"the target is {distance:.3f} m from the shoulder, beyond the arm's reach of "
                f"{self._reach:.3f} m"
            )
        elif at_limit:
            why = f"the solver is held at the limits of {', '.join(at_limit)}: the pose needs them"
        else:
            why = "the solver stopped in a local minimum or singularity from this seed"
        return (
            f"no joint configuration within limits reaches tool position "
            f"{np.round(target[:3, 3], 4).tolist()} m, quaternion (x, y, z, w) "
            f"{np.round(matrix_to_quat(target[:3, :3]), 4).tolist()}: residual "
            f"{errors[0]:.4g} m, {errors[1]:.4g} rad; {why}"
        )

    def _tool_pose(self) -> np.ndarray:
        return np.array(self._robot.get_T_world_frame(self.tool_frame))

    def _set_q(self, q: np.ndarray) -> None:
        state = self._robot.state.q
        state[self._q_index] = q
        self._robot.state.q = state

    def _get_q(self) -> np.ndarray:
        return np.array(self._robot.state.q)[self._q_index]

    def _check_q(self, q: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (len(self.joint_names),) or not np.all(np.isfinite(q)):
            raise ValueError(
                f"{what} must be {len(self.joint_names)} finite joint positions (rad) in the "
                f"order {self.joint_names}, got {q!r}"
            )
        for name, value, lo, hi in zip(
            self.joint_names, q, self.lower_limits, self.upper_limits, strict=True
        ):
            if not lo - LIMIT_MARGIN <= value <= hi + LIMIT_MARGIN:
                raise ValueError(
                    f"{what}: joint {name} = {value:.6g} rad is outside its limits "
                    f"[{lo:.6g}, {hi:.6g}]"
                )
        return np.clip(q, self.lower_limits, self.upper_limits)

    @staticmethod
    def _check_pose(T: np.ndarray) -> np.ndarray:
        return check_rigid_transform(T, "target pose")
