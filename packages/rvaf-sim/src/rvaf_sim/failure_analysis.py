"""Why an evaluation episode failed, decided by the simulator, step by step.

Each keyframe step of an episode is recorded (``KeyframeStep``): the policy's action, the
keyframe that a demonstration of the same episode records for that step (the expert run on
a twin of the episode's scene, for diagnosis only: the policy never sees it; "the expert's"
below), the object nearest to each of the two positions, and what executing the policy's
action did. A failed episode gets the class of the first step where the policy's action
departs from the expert's, checked in this order:

========================  ==============================================================
``wrong_object``          the predicted position is nearest to another object than the
                          expert's position is (the object the step is about)
``off_target``            the right object, but farther from the expert's position than
                          the task's ``keyframe_tolerance``
``rotation``              the position within tolerance, the orientation more than
                          ``ROTATION_TOLERANCE`` from the expert's (a half turn about the
                          tool's axis counts as equal: the two fingers are symmetric; where
                          the task's ``keyframe_yaw_matters`` is False, only the tilt of
                          the tool's axis is compared)
``gripper``               the gripper's open/closed state differs from the expert's
``collision_flag``        the ignore-collisions flag differs from the expert's
``unreachable``           no joint configuration reaches the predicted pose
``contact``               every step matched the expert's and the task still failed: the
                          motion or the contact (a slip, a push) is what went wrong
``out_of_steps``          every step matched, the expert's plan was not finished, and the
                          episode's step budget ran out
``policy_error``          the policy raised
``sim_crash``             the simulation itself raised (the evaluation carries on)
========================  ==============================================================

Once a step departs, later steps start from a scene the expert never saw, so only the first
departure is a cause; later steps are still recorded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvaf_core.geometry import pose_to_transform
from rvaf_core.types import KeyframeAction
from rvaf_robot.kinematics import pose_error
from rvaf_sim.recording import demonstration_keyframes
from rvaf_sim.simulation import ExecutionResult, Simulation

FAILURE_CLASSES = (
    "wrong_object",
    "off_target",
    "rotation",
    "gripper",
    "collision_flag",
    "unreachable",
    "contact",
    "out_of_steps",
    "policy_error",
    "sim_crash",
)
ROTATION_TOLERANCE = np.radians(20.0)  # 4 of the policy's 5° rotation bins
HALF_TURN_ABOUT_TOOL_Z = np.diag([-1.0, -1.0, 1.0])


@dataclass(frozen=True)
class KeyframeStep:
    """One keyframe step of an evaluation episode, as recorded in ``results.json``."""

    position: tuple[float, float, float]  # predicted, base frame, metres
    quaternion: tuple[float, float, float, float]  # predicted, (x, y, z, w)
    gripper_open: bool
    ignore_collisions: bool
    nearest_object: str  # the object body nearest the predicted position
    reached: bool  # the tool got to the predicted pose
    unreachable: bool
    expert_position: tuple[float, float, float] | None  # None once the expert's plan is over
    expert_object: str  # the object nearest the expert's position ("" without one)
    position_error: float | None  # metres from the expert's position
    rotation_error: float | None  # radians from the expert's orientation
    gripper_matches: bool | None
    collision_flag_matches: bool | None


def tilt_distance(q_predicted: np.ndarray, q_expert: np.ndarray) -> float:
    """The angle between the two orientations' tool z axes: any turn about that axis is free."""
    z_predicted = pose_to_transform(np.zeros(3), q_predicted)[:3, 2]
    z_expert = pose_to_transform(np.zeros(3), q_expert)[:3, 2]
    return float(np.arccos(np.clip(np.dot(z_predicted, z_expert), -1.0, 1.0)))


def rotation_distance(q_predicted: np.ndarray, q_expert: np.ndarray) -> float:
    """The angle between two tool orientations, a half turn about the tool's z axis being
    the same grasp."""
    predicted = pose_to_transform(np.zeros(3), q_predicted)
    expert = pose_to_transform(np.zeros(3), q_expert)
    flipped = expert.copy()
    flipped[:3, :3] = expert[:3, :3] @ HALF_TURN_ABOUT_TOOL_Z
    return min(pose_error(predicted, expert)[1], pose_error(predicted, flipped)[1])


class EpisodeRecorder:
    """Records the steps of one episode on ``sim`` against the expert's plan for its seed."""

    def __init__(self, sim: Simulation, expert_plan: list[KeyframeAction]) -> None:
        self._sim = sim
        self._plan = expert_plan
        self._tolerance = sim.task.keyframe_tolerance
        self._rotation = rotation_distance if sim.task.keyframe_yaw_matters else tilt_distance
        self._pending: tuple[KeyframeAction, str, str] | None = None
        self.steps: list[KeyframeStep] = []

    @classmethod
    def for_episode(cls, sim: Simulation) -> EpisodeRecorder:
        """The recorder of ``sim``'s episode, compared step by step with the keyframes that a
        demonstration of the same episode records (``demonstration_keyframes``: the expert run
        on a twin of the scene, same task, seed and variation, so ``sim`` itself is left
        untouched). Those, not the expert's script, are what the policy was trained to
        reproduce: a stop where only the gripper changes is a keyframe of its own, so the
        script can be shorter than the demonstration by a step."""
        plan = demonstration_keyframes(
            type(sim.task), sim.seed, variation=sim.task.variation, config=sim.config
        )
        return cls(sim, plan)

    def before_execution(self, action: KeyframeAction) -> None:
        """Note the objects nearest the predicted and the expert's position for this step, in
        the scene as it is before ``action`` moves anything."""
        index = len(self.steps)
        expert_object = (
            self._sim.nearest_object(self._plan[index].position)[0]
            if index < len(self._plan)
            else ""
        )
        nearest = self._sim.nearest_object(np.asarray(action.position))[0]
        self._pending = (action, nearest, expert_object)

    def after_execution(self, result: ExecutionResult) -> None:
        """Record the step announced by ``before_execution``, which ran with ``result``."""
        if self._pending is None:
            raise RuntimeError("after_execution without before_execution")
        action, nearest, expert_object = self._pending
        self._pending = None
        index = len(self.steps)
        expert = self._plan[index] if index < len(self._plan) else None
        position = np.asarray(action.position, dtype=np.float64)
        quaternion = np.asarray(action.quaternion, dtype=np.float64)
        self.steps.append(
            KeyframeStep(
                position=_vector3(position),
                quaternion=_vector4(quaternion),
                gripper_open=bool(action.gripper_open),
                ignore_collisions=bool(action.ignore_collisions),
                nearest_object=nearest,
                reached=result.reached,
                unreachable=result.unreachable,
                expert_position=None if expert is None else _vector3(expert.position),
                expert_object=expert_object,
                position_error=None
                if expert is None
                else float(np.linalg.norm(position - expert.position)),
                rotation_error=None
                if expert is None
                else self._rotation(quaternion, expert.quaternion),
                gripper_matches=None
                if expert is None
                else bool(action.gripper_open) == bool(expert.gripper_open),
                collision_flag_matches=None
                if expert is None
                else bool(action.ignore_collisions) == bool(expert.ignore_collisions),
            )
        )

    def classify(self, *, success: bool, policy_raised: bool) -> str:
        """The failure class of the episode ("" when it succeeded)."""
        if success:
            return ""
        for step in self.steps:
            cause = self._departure(step)
            if cause:
                return cause
        if policy_raised:
            return "policy_error"
        if len(self.steps) < len(self._plan):
            return "out_of_steps"
        return "contact"

    def _departure(self, step: KeyframeStep) -> str:
        if step.position_error is None or step.rotation_error is None:
            return ""  # past the expert's plan: nothing to compare with
        if step.position_error > self._tolerance:
            return "wrong_object" if step.nearest_object != step.expert_object else "off_target"
        if step.rotation_error > ROTATION_TOLERANCE:
            return "rotation"
        if not step.gripper_matches:
            return "gripper"
        if not step.collision_flag_matches:
            return "collision_flag"
        if step.unreachable:
            return "unreachable"
        return ""


def _vector3(values: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in np.asarray(values, dtype=np.float64).reshape(3))
    return (x, y, z)


def _vector4(values: np.ndarray) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in np.asarray(values, dtype=np.float64).reshape(4))
    return (x, y, z, w)
