"""Recording one expert demonstration: the dense state stream, its keyframes, and the frames
and targets that the dataset stores.

The arm is driven at the control rate (200 Hz); every ``control/record``-th tick is kept as a
recorded frame (20 Hz, RLBench's rate). Keyframes are found in that stream by the PerAct
heuristic (``rvaf_core.keyframes``, the same function real recordings use), not taken from the
expert's script; runs of keyframes that repeat one action (pauses) are merged
(``rvaf_core.keyframe_merging``), and each keyframe's frame is moved on to where the arm's
hold after it ends, so that a gripper change is stored with the fingers settled
(``settled_runs``). Only the first frame and the keyframes are rendered and
stored; the state of every recorded frame is kept, so any of them can be rendered later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvaf_core.geometry import matrix_to_quat
from rvaf_core.keyframe_merging import repeated_keyframe_runs, settled_runs
from rvaf_core.keyframes import KeyframeConfig, extract_keyframes
from rvaf_core.types import KeyframeAction, Observation
from rvaf_sim.expert import ExpertRun, run_expert
from rvaf_sim.simulation import SimConfig, Simulation
from rvaf_sim.tasks.base import Task
from rvaf_sim.tick_state import TickState


@dataclass(frozen=True)
class Demonstration:
    """One recorded demonstration, ready for the dataset writer."""

    run: ExpertRun  # task, seed, variation, instruction, success, per-keyframe results
    frames: list[Observation]  # stored frames: the first recorded frame, then each keyframe
    keyframe_indices: list[int]  # indices into ``frames`` (1 … K)
    keyframe_actions: list[KeyframeAction]  # the target at each keyframe
    recorded_frame_count: int  # frames in the 20 Hz stream
    keyframe_frames: list[int]  # the keyframes' indices in the 20 Hz stream
    video_frames: list[np.ndarray] | None  # front-camera RGB of every recorded frame


class StreamRecorder:
    """Keeps every n-th tick of the control loop."""

    def __init__(self, every: int) -> None:
        self.every = every
        self.ticks = 0
        self.states: list[TickState] = []

    def __call__(self, state: TickState) -> None:
        self.ticks += 1
        if self.ticks % self.every == 0:
            self.states.append(state)


def _initial_state(sim: Simulation) -> TickState:
    return TickState(
        time=float(sim.data.time),
        qpos=sim.data.qpos.copy(),
        qvel=sim.data.qvel.copy(),
        joint_velocities=sim.arm_joint_velocities(),
        gripper_open=sim.gripper_open,
        ignore_collisions=True,
    )


def _tool_poses(sim: Simulation, states: list[TickState]) -> tuple[np.ndarray, np.ndarray]:
    """Tool positions (F, 3) and quaternions (F, 4) of every recorded state."""
    positions, quaternions = [], []
    for state in states:
        sim.restore_state(state.qpos, state.qvel)
        tool = sim.tool_pose()
        positions.append(tool[:3, 3].copy())
        quaternions.append(matrix_to_quat(tool[:3, :3]))
    return np.array(positions), np.array(quaternions)


@dataclass(frozen=True)
class _ExpertKeyframes:
    """The expert's run on a simulation, its recorded stream and the keyframes found in it."""

    run: ExpertRun
    states: list[TickState]  # the 20 Hz stream
    frames: list[int]  # each keyframe's (settled) index in ``states``
    actions: list[KeyframeAction]  # the target at each keyframe


def _expert_keyframes(sim: Simulation, settings: KeyframeConfig) -> _ExpertKeyframes:
    """Run the expert on ``sim``, record the stream and find its keyframes (nothing rendered)."""
    every = round(sim.config.control_rate_hz / sim.config.record_rate_hz)
    recorder = StreamRecorder(every)
    recorder.states.append(_initial_state(sim))
    sim.add_tick_listener(recorder)
    run = run_expert(sim)
    states = recorder.states
    velocities = np.array([s.joint_velocities for s in states])  # (F, 6) rad/s
    gripper = np.array([s.gripper_open for s in states])  # (F,)
    positions, quaternions = _tool_poses(sim, states)
    found = extract_keyframes(velocities, gripper, settings)
    runs = repeated_keyframe_runs(found, positions, quaternions, gripper)
    runs = settled_runs(runs, velocities, settings.velocity_threshold)
    # A run's target is its last (settled) keyframe. As PerAct, the collision flag is that of
    # the motion arriving there: read one frame before the run's first keyframe, since the
    # next motion may have started by its last.
    actions = [
        KeyframeAction(
            positions[last],
            quaternions[last],
            gripper_open=bool(gripper[last]),
            ignore_collisions=states[max(first - 1, 0)].ignore_collisions,
        )
        for first, last in runs
    ]
    return _ExpertKeyframes(run, states, [last for _, last in runs], actions)


def demonstration_keyframes(
    task: str | type[Task],
    seed: int,
    *,
    variation: int | None = None,
    config: SimConfig | None = None,
    keyframe_config: KeyframeConfig | None = None,
) -> list[KeyframeAction]:
    """The keyframe targets that a demonstration of this episode records: what ``rvaf collect``
    stores and a policy is trained to reproduce (one per keyframe of the stream, so a stop
    where only the gripper changes is a step of its own), found without rendering a frame."""
    with Simulation(task, seed, variation=variation, config=config) as sim:
        return _expert_keyframes(sim, keyframe_config or KeyframeConfig()).actions


def record_demonstration(
    task: str,
    seed: int,
    *,
    config: SimConfig | None = None,
    keyframe_config: KeyframeConfig | None = None,
    video_camera: str | None = None,
) -> Demonstration:
    """Run the expert of ``task`` on ``seed`` and record it (see the module docstring)."""
    with Simulation(task, seed, config=config) as sim:
        found = _expert_keyframes(sim, keyframe_config or KeyframeConfig())
        states = found.states
        stored = [0, *found.frames]
        frames = [sim.observe_state(states[f].qpos, states[f].qvel) for f in stored]
        video = None
        if video_camera is not None:
            video = [sim.observe_state(s.qpos, s.qvel).cameras[video_camera].rgb for s in states]
    return Demonstration(
        run=found.run,
        frames=frames,
        keyframe_indices=list(range(1, len(stored))),
        keyframe_actions=found.actions,
        recorded_frame_count=len(states),
        keyframe_frames=found.frames,
        video_frames=video,
    )
