"""Recording one scripted Meta-World demonstration: the dense stream, its keyframes, and the
frames and targets that the dataset stores (issue 20).

Meta-World's scripted policy (``metaworld.policies.ENV_POLICY_MAP``) drives a
``MetaWorldEpisode`` at the environment's own rate (one step = 5 MuJoCo steps of 2.5 ms,
80 Hz) until a few steps after ``info["success"]`` or the episode's 500 steps. Every step keeps
what keyframe extraction needs (the arm's joint velocities and the gripper's open state, read
from the sign of the action's effort: positive closes) and the MuJoCo state that brings the
step back (``mujoco_state``). Keyframes are found in that stream by the rule real and rvaf
recordings use (``rvaf_core.keyframes``, thresholds in ``KEYFRAMES``).

Pauses at sub-goals. Meta-World's experts are written as a sequence of sub-goals (above the
handle, down onto it, pull) and move on to the next the moment the hand is within a tolerance of
the current one, without stopping, so the stop rule sees none of them: replaying only what it
found solved 56 % of the MT10 demonstrations (button-press-topdown, door-open, window-open and
peg-insert-side none; ``suites/metaworld/probes/replay_dataset.py``). RLBench's demonstrations
stop at their waypoints by construction. So the recorder holds the arm still (a zero
displacement, the same finger effort) whenever the expert's target point (its policy's
``_desired_pos``) jumps by more than ``SUBGOAL_JUMP`` in one step after the hand has travelled
``SUBGOAL_TRAVEL`` since the previous pause, until every arm joint has been
below the stop rule's threshold for its buffer, or ``PAUSE_STEPS`` steps; then the expert goes
on. The stream stays dense and the same rule finds the keyframes; the pauses are part of the
demonstration (they count toward its 500 steps). A target that follows a moving object (a
drawer being pulled) moves millimetres per step and causes no pause. Only frame 0 (the
instance after reset) and the keyframes are rendered, from their restored states, as the rvaf
suite's recorder does (``rvaf_sim.recording``).

Keyframe targets, in the terms of ``rvaf_core.types.KeyframeAction``:

- position: the hand's **mocap** position at the keyframe, the point that Meta-World's action
  moves (``mocap_pos += 0.01 · action``) and that ``rvaf_sim.metaworld.execution`` servos. It is
  not the tool point (``tcp_center``, the observation's ``gripper_pose``): the hand follows the
  mocap through a soft weld, a few centimetres off and lagging when it pushes or pulls
  (5 cm at rest, and the offset changes while a drawer is pulled); replaying mocap points
  solved more instances than tool points in the probe (``suites/metaworld/probes``).
- quaternion: the hand's fixed orientation, the mocap's (Meta-World holds it constant; its
  action space has no rotation), x, y, z, w.
- gripper open: the expert's command at the keyframe, taking effect where the fingers settled
  (``settled_gripper_states``).
- ignore collisions: always true. Meta-World's motions are straight servo moves with no planner
  that could avoid contact, and most of its tasks are made of contact (pushing, pressing).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rvaf_core.geometry import quat_wxyz_to_xyzw
from rvaf_core.keyframe_merging import POSITION_TOLERANCE, merge_repeated_keyframes
from rvaf_core.keyframe_simplification import simplify_keyframe_path
from rvaf_core.keyframes import KeyframeConfig, extract_keyframes
from rvaf_core.types import KeyframeAction, Observation
from rvaf_sim.metaworld.environment import (
    DEFAULT_CAMERAS,
    EPISODE_STEPS,
    IMAGE_SIZE,
    MetaWorldEpisode,
)
from rvaf_sim.metaworld.execution import replay_keyframes
from rvaf_sim.metaworld.mujoco_state import MuJoCoState

logger = logging.getLogger(__name__)

# Measured by suites/metaworld/probes/keyframe_ceiling.py (MT10 × 6 instances, replaying the
# keyframes on the same instance by servoing the mocap): 1.0 rad/s solved 34 of 60, where
# PerAct's 0.1 rad/s (tuned on RLBench's 20 Hz, slower arm) finds too few stops in Meta-World's
# fast scripted motions. The stop buffer keeps PerAct's 4 frames (50 ms at 80 Hz), as measured.
KEYFRAMES = KeyframeConfig(velocity_threshold=1.0, stop_buffer=4)
# Steps the expert runs on after its first success, so that the last keyframe is the settled
# end of the motion rather than the instant the success check first held (the probe's 10).
STEPS_AFTER_SUCCESS = 10
# The expert's target point moving this far between two steps is a new sub-goal (metres). On
# MT10 (the first training seed) the experts' sub-goals jumped 6 to 40 cm; a target that
# follows a moving object moved at most 2.1 cm per step (the door handle as the door swings).
SUBGOAL_JUMP = 0.03
# Finger pads moving less than this in one step have settled (metres): closing at full effort
# they move 2 to 7 mm per step and stop within 1 mm (pick-place, peg-insert-side).
FINGERS_SETTLED = 0.001
FINGERS_SETTLE_STEPS = 20  # a command the fingers never move for takes effect after this
# A switch before the mocap has moved this far from the previous pause (or the reset) is not a
# sub-goal reached: window-open's target switches after its first step (metres).
SUBGOAL_TRAVEL = 0.02
PAUSE_STEPS = 40  # environment steps (0.5 s) the arm is held at most at a sub-goal
# Consecutive keyframes with one gripper state closer than this (metres) are one action: the
# run keeps its last (``rvaf_core.keyframe_merging``, whose 5 mm the rvaf suite's recorders use).
MERGE_TOLERANCE = POSITION_TOLERANCE
# Keyframes within this distance (metres) of the straight path between their neighbours are
# dropped after the merge (``rvaf_core.keyframe_simplification``); None keeps them all, as
# every dataset recorded before the setting existed.
PATH_TOLERANCE: float | None = None
# Frames between keyframes (``RecordConfig.between_frames``): taken only where the hand is still
# at least this fraction of the motion's length, and this many metres, from the keyframe it is
# moving to, so that a between frame never looks like the keyframe itself (whose own sample
# points at the keyframe after it).
BETWEEN_MIN_FRACTION = 0.5
BETWEEN_MIN_DISTANCE = 0.01


@dataclass(frozen=True)
class RecordConfig:
    """How a demonstration is recorded and rendered."""

    cameras: tuple[str, ...] = DEFAULT_CAMERAS  # Meta-World camera names, dataset order
    image_size: int = IMAGE_SIZE  # pixels, square
    keyframes: KeyframeConfig = KEYFRAMES  # the stop rule's thresholds (above)
    steps_after_success: int = STEPS_AFTER_SUCCESS  # environment steps
    step_limit: int = EPISODE_STEPS  # environment steps; Meta-World's episode is 500
    segmentation: bool = True  # store body-id segmentation with the frames (optional data)
    pause_at_subgoals: bool = True  # hold the arm still at the expert's sub-goals (above)
    merge_tolerance: float = MERGE_TOLERANCE  # metres, repeated keyframes (above)
    path_tolerance: float | None = PATH_TOLERANCE  # metres, keyframes on a straight path
    # With a path_tolerance: replay the simplified keyframes on the instance
    # (``execution.replay_keyframes``) and, where they no longer solve it, keep the keyframes
    # the merge alone leaves (``MetaWorldDemonstration.path_rule_kept``). The rule's straight
    # moves can slip off what the expert's short stops kept in contact (dial-turn).
    path_replay_check: bool = False
    between_frames: int = 0  # frames rendered per motion between keyframes (above)

    def __post_init__(self) -> None:
        if not 0.0 <= self.merge_tolerance < 0.1:
            raise ValueError(f"merge_tolerance must be in [0, 0.1) m, got {self.merge_tolerance}")
        if self.path_tolerance is not None and not 0.0 <= self.path_tolerance < 0.1:
            raise ValueError(
                f"path_tolerance must be None or in [0, 0.1) m, got {self.path_tolerance}"
            )
        if self.path_replay_check and self.path_tolerance is None:
            raise ValueError(
                "path_replay_check checks the path rule's keyframes: set a path_tolerance"
            )
        if not 0 <= self.between_frames <= 8:
            raise ValueError(f"between_frames must be in [0, 8], got {self.between_frames}")
        if isinstance(self.cameras, str) or not self.cameras:
            raise ValueError(f"cameras must be one or more camera names, got {self.cameras!r}")
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if not isinstance(self.image_size, int) or self.image_size < 1:
            raise ValueError(f"image_size must be a positive integer, got {self.image_size!r}")
        if self.steps_after_success < 0:
            raise ValueError(f"steps_after_success must be >= 0, got {self.steps_after_success}")
        if not 1 <= self.step_limit <= EPISODE_STEPS:
            raise ValueError(
                f"step_limit must be in [1, {EPISODE_STEPS}] (Meta-World's episode), "
                f"got {self.step_limit}"
            )


@dataclass(frozen=True)
class ExpertStep:
    """What one environment step of the expert leaves behind."""

    action: np.ndarray  # (4,) Meta-World action: xyz displacement in [-1, 1] cm, effort
    joint_velocities: np.ndarray  # (7,) arm joints after the step, rad/s
    gripper_open: bool  # the step's command: open unless its effort is positive
    finger_opening: float  # metres between the finger pads after the step
    mocap_position: np.ndarray  # (3,) metres, base frame, after the step
    tool_position: np.ndarray  # (3,) Meta-World's tcp_center after the step, metres
    success: bool  # info["success"] of this step
    state: MuJoCoState  # to render this step later


@dataclass(frozen=True)
class ExpertStream:
    """The dense stream of one scripted run: the state before step 1, then every step."""

    task: str
    seed: int
    initial: MuJoCoState  # the instance after reset (the dataset's frame 0)
    steps: tuple[ExpertStep, ...]
    success_step: int | None  # the first step (1-based) whose info said success, or None

    @property
    def success(self) -> bool:
        return self.success_step is not None


@dataclass(frozen=True)
class MetaWorldDemonstration:
    """One recorded demonstration, ready for ``DatasetWriter.write_episode``.

    An unsuccessful expert's demonstration is not rendered (no frames, no keyframes): it is
    never written."""

    stream: ExpertStream
    instruction: str
    keyframe_steps: tuple[int, ...] = ()  # environment steps (1-based) of the keyframes
    frames: tuple[Observation, ...] = ()  # frame 0, then per keyframe its between frames and it
    keyframe_indices: tuple[int, ...] = ()  # indices into ``frames`` (1 … K without between ones)
    keyframe_actions: tuple[KeyframeAction, ...] = ()
    # With ``path_replay_check``: whether the path rule's keyframes were kept (True) or, not
    # solving the instance when replayed, replaced by the merge's (False); None: not checked.
    path_rule_kept: bool | None = None

    @property
    def success(self) -> bool:
        return self.stream.success


def run_expert(episode: MetaWorldEpisode, config: RecordConfig) -> ExpertStream:
    """Drive a freshly built ``episode`` with its task's scripted policy (module docstring)."""
    from metaworld.policies import ENV_POLICY_MAP

    if episode.steps != 0:
        raise ValueError(f"the expert needs a fresh episode; this one ran {episode.steps} steps")
    policy = ENV_POLICY_MAP[episode.task.env_id]()
    data = episode.data
    initial = MuJoCoState.capture(data)
    steps: list[ExpertStep] = []
    success_step: int | None = None

    def take(action: np.ndarray) -> None:
        nonlocal success_step
        info = episode.step(action)
        succeeded = bool(info["success"])
        steps.append(
            ExpertStep(
                action=action.copy(),
                joint_velocities=episode.joint_velocities(),
                gripper_open=bool(action[3] <= 0.0),  # Meta-World: a positive effort closes
                finger_opening=episode.gripper_opening(),
                mocap_position=data.mocap_pos[0].copy(),
                tool_position=episode.tool_position(),
                success=succeeded,
                state=MuJoCoState.capture(data),
            )
        )
        if succeeded and success_step is None:
            success_step = len(steps)

    def finished() -> bool:
        return len(steps) >= config.step_limit or (
            success_step is not None and len(steps) >= success_step + config.steps_after_success
        )

    target = expert_target(policy, episode.last_obs)
    paused_at = data.mocap_pos[0].copy()
    while not finished():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the policies warn whenever a response is clipped
            action = np.asarray(policy.get_action(episode.last_obs), dtype=np.float64)
        take(action)
        if not config.pause_at_subgoals or finished():
            continue
        previous, target = target, expert_target(policy, episode.last_obs)
        if previous is None or target is None:
            continue
        travelled = np.linalg.norm(data.mocap_pos[0] - paused_at)
        if np.linalg.norm(target - previous) > SUBGOAL_JUMP and travelled > SUBGOAL_TRAVEL:
            hold_still(take, finished, steps, action[3], config.keyframes)
            target = expert_target(policy, episode.last_obs)
            paused_at = data.mocap_pos[0].copy()
    return ExpertStream(episode.task.name, episode.seed, initial, tuple(steps), success_step)


def expert_target(policy: object, observation: np.ndarray) -> np.ndarray | None:
    """The point the scripted ``policy`` is driving the hand toward now (its ``_desired_pos``),
    or None for a policy written without one (reach and drawer-open: one sub-goal each)."""
    parse, desired = getattr(policy, "_parse_obs", None), getattr(policy, "_desired_pos", None)
    if parse is None or desired is None:
        return None
    # a copy: some policies shift the parsed arrays in place, and they are views of the input
    return np.asarray(desired(parse(np.array(observation, dtype=np.float64))), dtype=np.float64)


def hold_still(
    take: Callable[[np.ndarray], None],
    finished: Callable[[], bool],
    steps: list[ExpertStep],
    effort: float,
    keyframes: KeyframeConfig,
) -> None:
    """Hold the mocap where it is (fingers at ``effort``) until the arm is still by the stop
    rule's threshold and the fingers have settled (a grasp the expert began on its way down
    closes here, at the sub-goal, before it lifts), ``PAUSE_STEPS`` steps, or the end of the
    demonstration. One stop, one keyframe: the stop buffer keeps the expert's next few, still
    slow steps from making a second."""
    for _ in range(PAUSE_STEPS):
        if finished():
            return
        take(np.array([0.0, 0.0, 0.0, effort]))
        still = np.all(np.abs(steps[-1].joint_velocities) <= keyframes.velocity_threshold)
        fingers = len(steps) < 2 or (
            abs(steps[-1].finger_opening - steps[-2].finger_opening) < FINGERS_SETTLED
        )
        if still and fingers:
            return


def keyframe_steps(
    stream: ExpertStream,
    config: KeyframeConfig = KEYFRAMES,
    merge_tolerance: float = MERGE_TOLERANCE,
    path_tolerance: float | None = PATH_TOLERANCE,
) -> tuple[int, ...]:
    """The environment steps (1-based) that are keyframes of ``stream``; consecutive ones with
    one gripper state within ``merge_tolerance`` metres of each other keep only the last, and
    with a ``path_tolerance``, those within it of the straight path between their neighbours
    are then dropped.

    The rule sees the steps' states only, not the state before step 1: that is the stream the
    probe measured ``KEYFRAMES`` on (an arm at rest at reset would also start the stop buffer
    one frame early)."""
    if not stream.steps:
        return ()
    velocities = np.array([s.joint_velocities for s in stream.steps])  # (T, 7) rad/s
    gripper = settled_gripper_states(stream, config)  # (T,)
    found = extract_keyframes(velocities, gripper, config)
    # As every recorder of this project: a run of keyframes that repeat one action (a pause at
    # a sub-goal while the fingers close makes one stop per buffer) keeps only its last, or the
    # policy learns "at X, go to X" and repeats it at test time.
    positions = np.array([s.mocap_position for s in stream.steps])  # (T, 3) metres
    quaternions = np.array([hand_orientation(s.state) for s in stream.steps])  # (T, 4)
    merged = merge_repeated_keyframes(
        found, positions, quaternions, gripper, position_tolerance=merge_tolerance
    )
    if path_tolerance is not None:
        merged = simplify_keyframe_path(
            merged, positions, quaternions, gripper, tolerance=path_tolerance
        )
    return tuple(int(i) + 1 for i in merged)


def settled_gripper_states(stream: ExpertStream, config: KeyframeConfig = KEYFRAMES) -> np.ndarray:
    """(T,) bool, open: the expert's command, taking effect at the step the fingers have settled.

    Meta-World's experts close the fingers while the hand is still on its way down (peg-insert-
    side 7 cm above the peg); the fingers finish closing at the grasp. A keyframe at the command
    would close the gripper of a replay 7 cm above the peg. So a changed command counts from
    the first step whose finger opening moved less than ``FINGERS_SETTLED`` (after the change):
    the pose where the grasp or release happened, or from the first step the arm is still (by
    ``config``'s threshold; the recorder's pause at the sub-goal), whichever comes first: the
    grasp keyframe is then the pose where the hand stopped to close, as in RLBench's
    demonstrations. The first step's command is the initial state (experts that press with
    closed fingers close them at once)."""
    states = np.empty(len(stream.steps), dtype=bool)
    if not stream.steps:
        return states
    state = stream.steps[0].gripper_open
    pending_since: int | None = None  # the step the command last changed, while not in effect
    fingers_moved = False
    for t, step in enumerate(stream.steps):
        if step.gripper_open == state:
            pending_since, fingers_moved = None, False
        else:
            if pending_since is None:
                pending_since, fingers_moved = t, False
            moved = abs(step.finger_opening - stream.steps[t - 1].finger_opening) if t else 0.0
            still = bool(np.all(np.abs(step.joint_velocities) <= config.velocity_threshold))
            if moved >= FINGERS_SETTLED:
                fingers_moved = True
            if still or (moved < FINGERS_SETTLED and fingers_moved):
                state = step.gripper_open  # the hand stopped, or the fingers settled
            elif t - pending_since >= FINGERS_SETTLE_STEPS:
                state = step.gripper_open  # fingers that never moved (blocked from the start)
        states[t] = state
    return states


def hand_orientation(state: MuJoCoState) -> np.ndarray:
    """The hand's fixed orientation (its mocap's), unit quaternion x, y, z, w."""
    quat = quat_wxyz_to_xyzw(state.mocap_quat[0])
    return quat / np.linalg.norm(quat)  # Meta-World sets it to (1, 0, 1, 0), not unit


def render_state(
    episode: MetaWorldEpisode, state: MuJoCoState, *, segmentation: bool = True
) -> Observation:
    """The observation of ``episode`` in ``state`` (restored into the episode's data)."""
    state.restore(episode.model, episode.data)
    return episode.observe(segmentation=segmentation)


def between_steps(stream: ExpertStream, steps: Sequence[int], count: int) -> list[list[int]]:
    """For each keyframe step (1-based) of ``steps``, up to ``count`` environment steps of the
    motion toward it whose frames may stand for "on the way there": after the previous keyframe
    (or the reset), with the mocap still at least ``BETWEEN_MIN_FRACTION`` of the motion and
    ``BETWEEN_MIN_DISTANCE`` away from the keyframe's, evenly spread over those steps."""
    if count == 0:
        return [[] for _ in steps]
    chosen: list[list[int]] = []
    start_position = np.asarray(stream.initial.mocap_pos[0], dtype=np.float64)
    previous = 0
    for step in steps:
        goal = stream.steps[step - 1].mocap_position
        length = float(np.linalg.norm(goal - start_position))
        needed = max(BETWEEN_MIN_FRACTION * length, BETWEEN_MIN_DISTANCE)
        candidates = [
            t
            for t in range(previous + 1, step)
            if np.linalg.norm(stream.steps[t - 1].mocap_position - goal) >= needed
        ]
        if candidates:
            picks = np.linspace(0, len(candidates) - 1, min(count, len(candidates)))
            chosen.append(sorted({candidates[p] for p in picks.round().astype(int).tolist()}))
        else:
            chosen.append([])
        start_position, previous = goal, step
    return chosen


def demonstration_from_stream(
    episode: MetaWorldEpisode, stream: ExpertStream, config: RecordConfig
) -> MetaWorldDemonstration:
    """Find the keyframes of a successful ``stream`` and render its stored frames in
    ``episode`` (the one it ran in; its live state is overwritten)."""
    instruction = episode.task.instruction
    if not stream.success:
        return MetaWorldDemonstration(stream, instruction)
    steps = keyframe_steps(stream, config.keyframes, config.merge_tolerance, config.path_tolerance)
    gripper = settled_gripper_states(stream, config.keyframes)
    path_rule_kept: bool | None = None
    if config.path_tolerance is not None and config.path_replay_check:
        replay = replay_keyframes(
            keyframe_actions(stream, steps, gripper),
            stream.task,
            stream.seed,
            cameras=config.cameras,
            image_size=config.image_size,
        )
        path_rule_kept = replay.success
        if not replay.success:
            logger.info(
                "%s seed %d: the path rule's %d keyframes do not solve it when replayed; "
                "keeping the merge's",
                stream.task,
                stream.seed,
                len(steps),
            )
            steps = keyframe_steps(stream, config.keyframes, config.merge_tolerance, None)
    by_step = [stream.steps[k - 1] for k in steps]
    states = [stream.initial]
    indices: list[int] = []
    for keyframe, on_the_way in zip(
        by_step, between_steps(stream, steps, config.between_frames), strict=True
    ):
        states += [stream.steps[t - 1].state for t in on_the_way]
        states.append(keyframe.state)
        indices.append(len(states) - 1)
    frames = tuple(
        render_state(episode, state, segmentation=config.segmentation) for state in states
    )
    actions = keyframe_actions(stream, steps, gripper)
    logger.debug("%s seed %d: keyframes at steps %s", stream.task, stream.seed, steps)
    return MetaWorldDemonstration(
        stream,
        instruction,
        keyframe_steps=steps,
        frames=frames,
        keyframe_indices=tuple(indices),
        keyframe_actions=actions,
        path_rule_kept=path_rule_kept,
    )


def keyframe_actions(
    stream: ExpertStream, steps: Sequence[int], gripper: np.ndarray
) -> tuple[KeyframeAction, ...]:
    """The targets of the keyframes at environment ``steps`` (1-based) of ``stream``, with
    ``gripper`` its ``settled_gripper_states`` (module docstring)."""
    return tuple(
        KeyframeAction(
            position=stream.steps[k - 1].mocap_position,
            quaternion=hand_orientation(stream.steps[k - 1].state),
            gripper_open=bool(gripper[k - 1]),
            ignore_collisions=True,  # see the module docstring
        )
        for k in steps
    )


def record_demonstration(
    task: str, seed: int, config: RecordConfig | None = None
) -> MetaWorldDemonstration:
    """Run the scripted expert of ``task`` on instance ``seed`` and record it."""
    config = config or RecordConfig()
    with MetaWorldEpisode(
        task, seed, cameras=config.cameras, image_size=config.image_size
    ) as episode:
        stream = run_expert(episode, config)
        return demonstration_from_stream(episode, stream, config)
