"""The policy loop on a robot behind the bridge (``rvaf deploy``), importing no torch.

Each step: an observation from the bridge (cameras captured after the arm stopped, joints,
gripper) → the policy's keyframe → the workspace check → IK (Placo) → a jerk-limited trajectory
(ruckig) → executed by the arm node → the gripper set; until the policy's episode is solved (a
simulated robot says so on ``sim/status``; a real one has no such signal), or the step limit,
or Ctrl-C, which stops the arm before returning.

This is the same order as ``rvaf_sim.Simulation.execute`` (move, then gripper), so a policy
behaves the same in ``rvaf eval`` and behind the bridge.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rvaf_core.geometry import pose_to_transform
from rvaf_core.policy import Policy
from rvaf_core.types import KeyframeAction
from rvaf_robot.arm.interface import ArmError
from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.observer import CameraObserver, SimStatusWatcher
from rvaf_robot.errors import UnreachablePoseError
from rvaf_robot.kinematics import ArmKinematics
from rvaf_robot.safety import SafetyConfig, SafetyError
from rvaf_robot.trajectory import JointLimits, plan_joint_trajectory

logger = logging.getLogger(__name__)

GRIPPER_OPEN = 0.085  # metres: the project's gripper fully open


@dataclass(frozen=True)
class DeployConfig:
    max_steps: int = 25  # keyframe steps (RLBench's evaluation budget)
    max_joint_velocity: float = 1.5  # rad/s, as the simulator's executions
    max_joint_acceleration: float = 4.0  # rad/s²
    max_joint_jerk: float = 40.0  # rad/s³
    gripper_force: float = 40.0  # N
    frame_timeout: float = 3.0  # s to wait for fresh camera frames
    motion_margin: float = 5.0  # s allowed beyond a trajectory's duration
    arrival_settle: float = 0.15  # s held still after arriving, before the gripper (as the sim)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be ≥ 1, got {self.max_steps}")
        for name in ("max_joint_velocity", "max_joint_acceleration", "max_joint_jerk"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


@dataclass(frozen=True)
class StepRecord:
    step: int
    action: KeyframeAction
    executed: bool
    note: str  # why it was not executed, or ""
    seconds: float  # wall time of the whole step


@dataclass
class DeployResult:
    steps: list[StepRecord]
    success: bool | None  # None on a real robot (nothing says so)
    stopped_by_user: bool = False

    @property
    def refused_steps(self) -> int:
        return sum(not record.executed for record in self.steps)


def motion_limits(kinematics: ArmKinematics, config: DeployConfig) -> JointLimits:
    base = kinematics.joint_limits()
    count = base.dof
    return JointLimits(
        velocity=np.minimum(base.velocity, config.max_joint_velocity),
        acceleration=np.full(count, config.max_joint_acceleration),
        jerk=np.full(count, config.max_joint_jerk),
        lower=base.lower,
        upper=base.upper,
        joint_names=base.joint_names,
    )


def execute_keyframe(
    arm: ZenohArm,
    kinematics: ArmKinematics,
    limits: JointLimits,
    action: KeyframeAction,
    config: DeployConfig,
) -> str:
    """Move to the action's pose, then set the gripper; "" on success, else why not."""
    note = ""
    try:
        config.safety.workspace.check(action.position, "keyframe")
        start = arm.joint_state().positions
        goal = kinematics.solve_with_restarts(
            pose_to_transform(action.position, action.quaternion), start
        )
        trajectory = plan_joint_trajectory(start, goal, limits)
        if len(trajectory.times) >= 2:  # one sample: already there
            trajectory_id = arm.send_trajectory(trajectory)
            arm.wait_until_done(trajectory_id, trajectory.duration + config.motion_margin)
            time.sleep(config.arrival_settle)
    except (SafetyError, UnreachablePoseError, ValueError) as error:
        note = f"{type(error).__name__}: {error}"
    # As in the simulator, the gripper follows the action even when the motion was refused.
    want_open = action.gripper_open
    is_open = arm.gripper_state().opening > GRIPPER_OPEN / 2
    if want_open != is_open:
        arm.move_gripper(GRIPPER_OPEN if want_open else 0.0, config.gripper_force)
    return note


def run_deploy(
    arm: ZenohArm,
    observer: CameraObserver,
    policy: Policy,
    instruction: str,
    *,
    kinematics: ArmKinematics,
    config: DeployConfig,
    status: SimStatusWatcher | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
) -> DeployResult:
    limits = motion_limits(kinematics, config)
    records: list[StepRecord] = []
    policy.reset()
    settled_at = arm.joint_state().time
    try:
        for step in range(config.max_steps):
            started = time.monotonic()
            state = arm.joint_state()
            observation = observer.observation(
                state,
                arm.gripper_state(),
                kinematics,
                after=settled_at,
                timeout=config.frame_timeout,
            )
            action = policy.predict(observation, instruction)
            note = execute_keyframe(arm, kinematics, limits, action, config)
            settled_at = arm.joint_state().time
            record = StepRecord(step, action, not note, note, time.monotonic() - started)
            records.append(record)
            logger.info(
                "step %d: %s → %s",
                step,
                np.round(action.to_vector(), 3).tolist(),
                note or "executed",
            )
            if on_step is not None:
                on_step(record)
            if status is not None:
                latest = status.latest(after=settled_at, timeout=0.5)
                if latest is not None and latest.success:
                    return DeployResult(records, True)
    except KeyboardInterrupt:
        logger.warning("stopped by the user; stopping the arm")
        try:
            arm.stop()
        except ArmError as error:
            logger.error("could not stop the arm: %s", error)
        return DeployResult(records, None, stopped_by_user=True)
    success = None
    if status is not None:
        latest = status.latest(after=settled_at, timeout=0.5)
        success = None if latest is None else latest.success
    return DeployResult(records, success)
