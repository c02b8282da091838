"""Executing keyframe actions in Meta-World, through Meta-World's own action space.

Meta-World's action is a displacement of the hand's mocap body (xyz in [-1, 1], × 1 cm per
step) and a finger effort in [-1, 1] (positive closes). A keyframe is executed as the probe
that measured the keyframe rule replayed them (``suites/metaworld/probes/keyframe_ceiling.py``):

1. servo the mocap toward the keyframe's position, ``clip(25 · error, -1, 1)`` per step, with
   the fingers held at their current command, until the mocap is within 5 mm of it and the tool
   has settled (moved less than 0.5 mm in the last step, after at least 4 steps), or 100 steps;
2. if the keyframe switches the gripper, command the new state and give the fingers 10 steps,
   still servoing the same position.

The keyframe's position is a mocap position, as the demonstrations store it
(``rvaf_sim.metaworld.demonstrations``). Its quaternion and collision flag are not executed:
Meta-World holds the hand's orientation fixed and moves it in straight lines, with no planner to
tell contact from free motion. Success is Meta-World's ``info["success"]`` at any step, and
execution stops as soon as it is seen; the episode ends at its 500 steps.

No torch here: ``run_keyframe_episode`` takes any ``policy_fn(observation, instruction)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rvaf_core.types import KeyframeAction, Observation
from rvaf_sim.metaworld.environment import DEFAULT_CAMERAS, IMAGE_SIZE, MetaWorldEpisode

SERVO_GAIN = 25.0  # action per metre of error (Meta-World's door and drawer policies use 25)
REACH_TOLERANCE = 0.005  # metres between the mocap and the keyframe position
SETTLED = 5e-4  # metres: the tool moving less than this in one step has settled
MIN_SERVO_STEPS = 4  # steps before "reached and settled" may end a motion (the probe's k > 2)
MAX_SERVO_STEPS = 100  # steps per keyframe's motion
GRIPPER_STEPS = 10  # steps given to the fingers after a gripper switch
# Steps the last keyframe is held after the policy's last one, so that a motion still under way
# (a drawer sliding, a puck rolling) can finish, as the probe did after the last keyframe.
FINAL_HOLD_STEPS = 30
OPEN_EFFORT, CLOSE_EFFORT = -1.0, 1.0  # Meta-World's finger effort: positive closes

PolicyFn = Callable[[Observation, str], KeyframeAction]


@dataclass(frozen=True)
class KeyframeResult:
    """What executing one keyframe did."""

    reached: bool  # the mocap ended the motion within REACH_TOLERANCE of the position
    steps: int  # environment steps used
    success: bool  # the task succeeded by the end of this keyframe (at any step so far)


@dataclass(frozen=True)
class KeyframeEpisodeResult:
    """One episode of a keyframe policy."""

    task: str
    seed: int
    success: bool
    steps: int  # environment steps used, at most 500
    keyframes: tuple[KeyframeResult, ...]


class KeyframeExecutor:
    """Executes keyframe actions on one episode, keeping the fingers' current command."""

    def __init__(self, episode: MetaWorldEpisode, *, gripper_open: bool = True) -> None:
        self.episode = episode
        self.gripper_open = gripper_open  # Meta-World resets with the fingers open

    def _mocap(self) -> np.ndarray:
        return np.asarray(self.episode.data.mocap_pos[0], dtype=np.float64)

    def _step_toward(self, goal: np.ndarray) -> None:
        move = np.clip((goal - self._mocap()) * SERVO_GAIN, -1.0, 1.0)
        effort = OPEN_EFFORT if self.gripper_open else CLOSE_EFFORT
        self.episode.step(np.append(move, effort))

    def _can_step(self) -> bool:
        return not (self.episode.done or self.episode.success)

    def hold(self, position: np.ndarray, steps: int) -> int:
        """Servo toward ``position`` for up to ``steps`` steps; the steps taken."""
        goal = np.asarray(position, dtype=np.float64)
        taken = 0
        while taken < steps and self._can_step():
            self._step_toward(goal)
            taken += 1
        return taken

    def execute(self, action: KeyframeAction) -> KeyframeResult:
        """Move to ``action.position`` and switch the gripper there (module docstring)."""
        goal = np.asarray(action.position, dtype=np.float64)
        taken = 0
        reached = bool(np.linalg.norm(goal - self._mocap()) < REACH_TOLERANCE)
        for k in range(MAX_SERVO_STEPS):
            if not self._can_step():
                break
            before = self.episode.tool_position()
            self._step_toward(goal)
            taken += 1
            settled = np.linalg.norm(self.episode.tool_position() - before) < SETTLED
            reached = bool(np.linalg.norm(goal - self._mocap()) < REACH_TOLERANCE)
            if k + 1 >= MIN_SERVO_STEPS and reached and settled:
                break
        if action.gripper_open != self.gripper_open and self._can_step():
            self.gripper_open = action.gripper_open
            taken += self.hold(goal, GRIPPER_STEPS)
        return KeyframeResult(reached=reached, steps=taken, success=self.episode.success)


def run_keyframe_episode(
    policy_fn: PolicyFn,
    task: str,
    seed: int,
    max_keyframes: int,
    *,
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    image_size: int = IMAGE_SIZE,
) -> KeyframeEpisodeResult:
    """Run ``policy_fn`` on instance ``seed`` of ``task``: observe, ask for a keyframe,
    execute it, until success, ``max_keyframes`` keyframes, or Meta-World's 500 steps; then
    hold the last keyframe for ``FINAL_HOLD_STEPS`` (unless solved or out of steps)."""

    def next_action(episode: MetaWorldEpisode) -> KeyframeAction:
        # The model reads RGB-D and camera parameters; segmentation costs a third more.
        action = policy_fn(episode.observe(segmentation=False), episode.task.instruction)
        if not isinstance(action, KeyframeAction):
            raise TypeError(f"policy_fn must return a KeyframeAction, got {type(action)}")
        return action

    return _run_episode(next_action, task, seed, max_keyframes, cameras, image_size)


def replay_keyframes(
    actions: Sequence[KeyframeAction],
    task: str,
    seed: int,
    *,
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    image_size: int = IMAGE_SIZE,
) -> KeyframeEpisodeResult:
    """Execute stored ``actions`` in order on instance ``seed`` of ``task``, as
    ``run_keyframe_episode`` executes a policy's (the same executor, stops and final hold),
    without rendering an observation: what a policy that reproduced them exactly would do."""
    if not actions:
        raise ValueError("replay_keyframes needs at least one keyframe action")
    queue = iter(actions)
    return _run_episode(lambda episode: next(queue), task, seed, len(actions), cameras, image_size)


def _run_episode(
    next_action: Callable[[MetaWorldEpisode], KeyframeAction],
    task: str,
    seed: int,
    max_keyframes: int,
    cameras: Sequence[str],
    image_size: int,
) -> KeyframeEpisodeResult:
    if max_keyframes < 1:
        raise ValueError(f"max_keyframes must be >= 1, got {max_keyframes}")
    with MetaWorldEpisode(task, seed, cameras=cameras, image_size=image_size) as episode:
        executor = KeyframeExecutor(episode)
        results: list[KeyframeResult] = []
        last: KeyframeAction | None = None
        while len(results) < max_keyframes and not (episode.done or episode.success):
            last = next_action(episode)
            results.append(executor.execute(last))
        if last is not None:
            executor.hold(last.position, FINAL_HOLD_STEPS)
        return KeyframeEpisodeResult(
            task=episode.task.name,
            seed=episode.seed,
            success=episode.success,
            steps=episode.steps,
            keyframes=tuple(results),
        )
