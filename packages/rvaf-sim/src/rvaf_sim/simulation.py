"""One episode of one task in MuJoCo: build the scene, observe it, execute keyframe actions.

A keyframe action is executed the way a real arm would: inverse kinematics for the tool pose
(Placo, ``rvaf_robot.kinematics``), a jerk-limited joint trajectory (ruckig,
``rvaf_robot.trajectory``) streamed to the joint servos at the control rate (200 Hz), then the
gripper command, held until the fingers settle. Execution reports whether the pose was reached.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache

import mujoco
import numpy as np

from rvaf_core.geometry import matrix_to_quat, pose_to_transform
from rvaf_core.types import KeyframeAction, Observation
from rvaf_robot.errors import UnreachablePoseError
from rvaf_robot.kinematics import ARM_JOINTS, ArmKinematics, pose_error
from rvaf_robot.trajectory import JointLimits, plan_joint_trajectory
from rvaf_sim.camera_rig import CameraRigConfig
from rvaf_sim.rendering import MultiCameraRenderer
from rvaf_sim.scene import TOOL_SITE, build_scene_spec
from rvaf_sim.tasks.base import Task
from rvaf_sim.tasks.registry import get_task
from rvaf_sim.tick_state import TickState

GRIPPER_OPEN_WIDTH = 0.085  # metres between the pads, fully open
GRIPPER_ACTUATOR = "gripper"
GRIPPER_TENDON = "gripper_opening"
# Tool pointing straight down, fingers closing along the base y axis.
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
HOME_TOOL_POSITION = (0.35, 0.0, 0.40)  # metres: above the middle of the workspace


@dataclass(frozen=True)
class SimConfig:
    """How the simulated arm executes actions."""

    control_rate_hz: float = 200.0  # servo update rate, the paper's action rate
    record_rate_hz: float = 20.0  # rate of recorded frames (RLBench records at 20 Hz)
    max_joint_velocity: float = 1.5  # rad/s; below the arm's 3.14 for gentle contact
    max_joint_acceleration: float = 4.0  # rad/s²
    max_joint_jerk: float = 40.0  # rad/s³
    arrival_settle_s: float = 0.15  # hold after a trajectory so the servos catch up
    gripper_settle_s: float = 0.5  # hold after a gripper command
    reach_position_tolerance: float = 0.01  # metres
    reach_orientation_tolerance: float = 0.1  # radians
    rig: CameraRigConfig = field(default_factory=CameraRigConfig)

    def __post_init__(self) -> None:
        if self.control_rate_hz <= 0 or self.record_rate_hz <= 0:
            raise ValueError(
                f"rates must be positive, got control {self.control_rate_hz} Hz, "
                f"record {self.record_rate_hz} Hz"
            )
        ratio = self.control_rate_hz / self.record_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"record_rate_hz must divide control_rate_hz, got {self.record_rate_hz} and "
                f"{self.control_rate_hz}"
            )
        for name in ("max_joint_velocity", "max_joint_acceleration", "max_joint_jerk"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass(frozen=True)
class ExecutionResult:
    """What happened when a keyframe action was executed."""

    reached: bool  # the tool ended within the tolerances of the target pose
    position_error: float  # metres, at the end
    orientation_error: float  # radians, at the end
    collided: bool  # the arm touched the scene although the action forbade contact
    reason: str = ""  # why it was not reached ("" when reached)
    unreachable: bool = False  # no joint configuration reaches the pose (the arm did not move)


@cache
def _kinematics() -> ArmKinematics:
    return ArmKinematics()


@cache
def home_joint_positions() -> np.ndarray:
    """Joint positions of the home pose: tool pointing down above the workspace centre."""
    target = np.eye(4)
    target[:3, :3] = TOP_DOWN
    target[:3, 3] = HOME_TOOL_POSITION
    seed = np.array([-np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])
    q = _kinematics().solve_with_restarts(target, seed)
    q.setflags(write=False)
    return q


class Simulation:
    """One episode: the scene of ``task`` laid out from ``seed``, the arm at home."""

    def __init__(
        self,
        task: str | type[Task],
        seed: int,
        *,
        variation: int | None = None,
        config: SimConfig | None = None,
    ) -> None:
        self.config = config or SimConfig()
        task_class = get_task(task) if isinstance(task, str) else task
        rng = np.random.default_rng(seed)
        # The variation is drawn even when ``variation`` overrides it, so that everything drawn
        # after it (the layout, the colours) is the seed's own either way: a twin built with the
        # episode's variation is the same scene. (Skipping the draw shifted the later ones:
        # push_buttons, the slide and the peg came out laid out differently.)
        drawn = int(rng.integers(task_class.variation_count))
        if variation is None:
            variation = drawn
        self.seed = seed
        self.task = task_class(variation, rng)
        spec = build_scene_spec()
        self.task.add_to_scene(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.kinematics = _kinematics()
        self._substeps = round(1.0 / (self.config.control_rate_hz * self.model.opt.timestep))
        self._arm_qpos = np.array([self.model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._arm_qvel = np.array([self.model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._arm_ctrl = np.array([self.model.actuator(j).id for j in ARM_JOINTS])
        self._gripper_ctrl = self.model.actuator(GRIPPER_ACTUATOR).id
        self._gripper_tendon = self.model.tendon(GRIPPER_TENDON).id
        self._tool_site = self.model.site(TOOL_SITE).id
        self._robot_bodies = self._subtree_bodies(self.model.body("base_link").id)
        self._limits = self._trajectory_limits()
        self._listeners: list[Callable[[TickState], None]] = []
        self._renderer: MultiCameraRenderer | None = None
        self.gripper_open = True
        self._ignore_collisions = True
        self._collided = False

        home = home_joint_positions()
        self.data.qpos[self._arm_qpos] = home
        self.data.ctrl[self._arm_ctrl] = home
        self.data.ctrl[self._gripper_ctrl] = GRIPPER_OPEN_WIDTH
        mujoco.mj_forward(self.model, self.data)
        self._settle_objects()
        self.task.on_reset(self)

    # ------------------------------------------------------------------ state

    def instruction(self) -> str:
        return self.task.instruction()

    def is_success(self) -> bool:
        return self.task.is_success(self)

    def arm_joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._arm_qpos].copy()

    def arm_joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self._arm_qvel].copy()

    def gripper_opening(self) -> float:
        """Distance between the finger pads, metres (≥ 0: closed on nothing, the soft contact
        between the pads lets the slides overlap by a few millimetres, which no sensor reports)."""
        return max(0.0, float(self.data.ten_length[self._gripper_tendon]))

    def tool_pose(self) -> np.ndarray:
        """4×4 pose of the tool frame in the base frame."""
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self._tool_site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self._tool_site]
        return T

    def object_bodies(self) -> tuple[str, ...]:
        """Names of the bodies that are not the robot or the world: the task's objects."""
        return tuple(
            self.model.body(body).name
            for body in range(1, self.model.nbody)
            if body not in self._robot_bodies
        )

    def nearest_object(self, point: np.ndarray) -> tuple[str, float]:
        """The object body with a geom centre nearest ``point`` (base frame, metres), and that
        distance; ("", inf) in a scene without objects."""
        objects = [self.model.body(name).id for name in self.object_bodies()]
        geoms = np.flatnonzero(np.isin(self.model.geom_bodyid, objects))
        if geoms.size == 0:
            return "", float("inf")
        distances = np.linalg.norm(self.data.geom_xpos[geoms] - np.asarray(point), axis=1)
        nearest = int(np.argmin(distances))
        return self.model.body(int(self.model.geom_bodyid[geoms[nearest]])).name, float(
            distances[nearest]
        )

    def body_pose(self, name: str) -> np.ndarray:
        """4×4 pose of a body in the base frame."""
        body = self.model.body(name).id
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[body]
        return T

    def joint_value(self, name: str) -> float:
        """Position of a named 1-DoF joint (radians or metres)."""
        return float(self.data.qpos[self.model.joint(name).qposadr[0]])

    def body_id(self, name: str) -> int:
        return int(self.model.body(name).id)

    def gripper_holds(self, body_name: str) -> bool:
        """Whether both finger pads touch the body (it is grasped)."""
        body = self.body_id(body_name)
        touching = set()
        for contact in self.data.contact[: self.data.ncon]:
            for mine, other in ((contact.geom1, contact.geom2), (contact.geom2, contact.geom1)):
                if self.model.geom_bodyid[other] == body:
                    touching.add(self.model.body(self.model.geom_bodyid[mine]).name)
        return {"left_finger", "right_finger"} <= touching

    # ------------------------------------------------------------------ observation

    def observe(self) -> Observation:
        """The cameras' images and the proprioception, now."""
        if self._renderer is None:
            rig = self.config.rig
            self._renderer = MultiCameraRenderer(
                self.model, rig.cameras, rig.width, rig.height, shadows=rig.shadows
            )
        tool = self.tool_pose()
        return Observation(
            cameras=self._renderer.render(self.data),
            joint_positions=self.arm_joint_positions(),
            gripper_opening=self.gripper_opening(),
            gripper_pose=np.concatenate([tool[:3, 3], matrix_to_quat(tool[:3, :3])]),
            timestamp=float(self.data.time),
        )

    def restore_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put the simulation back into a recorded state (positions and velocities)."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    def observe_state(self, qpos: np.ndarray, qvel: np.ndarray) -> Observation:
        """Observation of a recorded state (restores it, renders, and keeps it restored)."""
        self.restore_state(qpos, qvel)
        return self.observe()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ acting

    def add_tick_listener(self, listener: Callable[[TickState], None]) -> None:
        """Call ``listener`` after every control tick (the recorder subscribes here)."""
        self._listeners.append(listener)

    def execute(self, action: KeyframeAction) -> ExecutionResult:
        """Move the tool to the action's pose, then set the gripper; report the outcome."""
        target = pose_to_transform(action.position, action.quaternion)
        self._ignore_collisions = bool(action.ignore_collisions)
        self._collided = False
        start = self.arm_joint_positions()
        try:
            goal = self.kinematics.solve_with_restarts(target, start)
        except UnreachablePoseError as error:
            position_error, orientation_error = pose_error(self.tool_pose(), target)
            self._set_gripper(action.gripper_open)
            return ExecutionResult(
                False, position_error, orientation_error, False, str(error), unreachable=True
            )
        trajectory = plan_joint_trajectory(
            start, goal, self._limits, control_rate_hz=self.config.control_rate_hz
        )
        for q in trajectory.positions[1:]:
            self._tick(q)
        self.hold(self.config.arrival_settle_s)
        position_error, orientation_error = pose_error(self.tool_pose(), target)
        self._set_gripper(action.gripper_open)
        reached = (
            position_error <= self.config.reach_position_tolerance
            and orientation_error <= self.config.reach_orientation_tolerance
        )
        reason = (
            ""
            if reached
            else (
                f"ended {position_error * 1000:.1f} mm and {np.degrees(orientation_error):.1f}° "
                "from the target (blocked by contact?)"
            )
        )
        return ExecutionResult(reached, position_error, orientation_error, self._collided, reason)

    @property
    def trajectory_limits(self) -> JointLimits:
        """The joint limits ``execute`` plans with (the arm's, slowed to this config's)."""
        return self._limits

    def servo_tick(self, q_target: np.ndarray) -> None:
        """One control period towards the joint set-point ``q_target`` (an outside controller,
        such as the arm node behind the bridge, drives the arm through this)."""
        self._tick(np.asarray(q_target, dtype=np.float64))

    def brake_arm(self) -> None:
        """Stop the arm where it is, as brakes would: joint velocities to zero, the servos'
        set-point at the current position."""
        self.data.qvel[self._arm_qvel] = 0.0
        self.data.ctrl[self._arm_ctrl] = self.data.qpos[self._arm_qpos]
        mujoco.mj_forward(self.model, self.data)

    def hold(self, seconds: float) -> None:
        """Keep the current servo targets for ``seconds`` of simulated time."""
        q = self.data.ctrl[self._arm_ctrl].copy()
        for _ in range(round(seconds * self.config.control_rate_hz)):
            self._tick(q)

    def _set_gripper(self, open_: bool) -> None:
        if bool(open_) == self.gripper_open:
            return
        self.gripper_open = bool(open_)
        self.data.ctrl[self._gripper_ctrl] = GRIPPER_OPEN_WIDTH if open_ else 0.0
        self.hold(self.config.gripper_settle_s)

    def _tick(self, q_target: np.ndarray) -> None:
        self.data.ctrl[self._arm_ctrl] = q_target
        mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        if not self._ignore_collisions and not self._collided:
            self._collided = self._robot_touches_scene()
        if self._listeners:
            state = TickState(
                time=float(self.data.time),
                qpos=self.data.qpos.copy(),
                qvel=self.data.qvel.copy(),
                joint_velocities=self.arm_joint_velocities(),
                gripper_open=self.gripper_open,
                ignore_collisions=self._ignore_collisions,
            )
            for listener in self._listeners:
                listener(state)

    # ------------------------------------------------------------------ internals

    def _settle_objects(self) -> None:
        """Let freshly placed objects come to rest before the episode starts (not recorded)."""
        q = self.data.ctrl[self._arm_ctrl].copy()
        for _ in range(round(0.3 * self.config.control_rate_hz)):
            self.data.ctrl[self._arm_ctrl] = q
            mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        self.data.time = 0.0

    def _subtree_bodies(self, root: int) -> frozenset[int]:
        bodies = {root}
        for body in range(self.model.nbody):
            parent = body
            while parent > 0:
                if parent == root:
                    bodies.add(body)
                    break
                parent = self.model.body_parentid[parent]
        return frozenset(bodies)

    def _robot_touches_scene(self) -> bool:
        for contact in self.data.contact[: self.data.ncon]:
            body1 = self.model.geom_bodyid[contact.geom1]
            body2 = self.model.geom_bodyid[contact.geom2]
            if (body1 in self._robot_bodies) != (body2 in self._robot_bodies):
                return True
        return False

    def _trajectory_limits(self) -> JointLimits:
        base = self.kinematics.joint_limits()
        count = len(ARM_JOINTS)
        return JointLimits(
            velocity=np.minimum(base.velocity, self.config.max_joint_velocity),
            acceleration=np.full(count, self.config.max_joint_acceleration),
            jerk=np.full(count, self.config.max_joint_jerk),
            lower=base.lower,
            upper=base.upper,
            joint_names=base.joint_names,
        )
