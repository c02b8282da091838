"""From a ``Recording`` to a dataset episode, by the simulator's rules.

1. Every multi-camera frame takes the arm and gripper samples nearest its capture time (within
   ``max_state_gap``); frames without are dropped and counted.
2. Keyframes are found on the state stream itself, resampled to a regular ``record_rate_hz``
   grid (20 Hz, the rate the heuristic was tuned at and the simulator records at): for each
   grid time the nearest joint velocities and the commanded gripper state (open when the
   commanded opening is at least half the full opening), passed to
   ``rvaf_core.keyframes.extract_keyframes`` exactly as ``rvaf_sim.recording`` does. Working on
   the states rather than on the frames keeps the labels right when a camera drops frames.
   Runs of keyframes that repeat one action are merged the same way as in the simulator.
   The still stretch before the first motion is left out (the teacher getting ready).
3. The stored frames are the frame where the demonstration starts and, for each keyframe run,
   the frame nearest its last keyframe (within ``max_frame_gap``); the action is the tool pose
   at that keyframe, from forward kinematics of the recorded joints.

The collision flag of a taught demonstration is unknown; it is stored as ``ignore_collisions``
= True for every keyframe (noted in the episode's ``extra``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rvaf_core.geometry import matrix_to_quat
from rvaf_core.keyframe_merging import repeated_keyframe_runs, settled_runs
from rvaf_core.keyframes import KeyframeConfig, extract_keyframes
from rvaf_core.types import KeyframeAction, Observation
from rvaf_robot.kinematics import ArmKinematics
from rvaf_robot.recording.alignment import nearest_samples
from rvaf_robot.recording.bridge_recorder import Recording

FULL_OPENING = 0.085  # metres: the project's gripper


@dataclass
class RecordedEpisode:
    frames: list[Observation]  # the stored frames: the first, then one per keyframe run
    keyframe_indices: list[int]  # indices into ``frames``
    keyframe_actions: list[KeyframeAction]
    recorded_frames: int  # frames with a state sample within the bound
    dropped_frames: int  # frames without one
    unsynced_frames: int  # multi-camera frames missing a camera
    max_gap: float  # seconds: the largest frame-to-state gap kept
    keyframe_times: list[float]  # seconds from the first frame, one per keyframe


class EmptyRecordingError(ValueError):
    """Nothing usable was recorded, or a keyframe has no camera frame near it."""


def _tool_poses(kinematics: ArmKinematics, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tools = [kinematics.forward(q) for q in joints]
    return (
        np.array([T[:3, 3] for T in tools]),
        np.array([matrix_to_quat(T[:3, :3]) for T in tools]),
    )


# Tool poses at arm samples: sample indices (N,) → positions (N, 3) and quaternions (N, 4).
ToolPosesAt = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def build_episode(
    recording: Recording,
    kinematics: ArmKinematics | None,
    *,
    max_state_gap: float = 0.02,
    max_frame_gap: float = 0.1,
    record_rate_hz: float = 20.0,
    keyframe_config: KeyframeConfig | None = None,
    time_origin: float | None = None,
    full_opening: float = FULL_OPENING,
    tool_poses_at: ToolPosesAt | None = None,
) -> RecordedEpisode:
    """``time_origin``: subtracted from the stored timestamps (the sim stores its clock from 0).

    The tool pose of an arm sample is forward kinematics of its joints (``kinematics``), or,
    for another robot whose recording carries it (a bag's tf), ``tool_poses_at``.
    ``full_opening``: the gripper's full opening in metres; commanded openings of at least half
    of it count as open."""
    if tool_poses_at is None:
        if kinematics is None:
            raise ValueError("give the arm's kinematics or tool_poses_at")
        arm_kinematics = kinematics

        def tool_poses_at(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return _tool_poses(arm_kinematics, recording.joint_positions[samples])

    arm = nearest_samples(recording.camera_times, recording.arm_times, max_state_gap)
    grip = nearest_samples(recording.camera_times, recording.gripper_times, max_state_gap)
    keep = np.flatnonzero(arm.kept & grip.kept)
    if keep.size == 0:
        raise EmptyRecordingError(
            f"none of the {len(recording.frames)} frames had an arm and a gripper state within "
            f"{max_state_gap * 1000:.0f} ms"
        )
    frame_times = recording.camera_times[keep]

    # The keyframes, on a regular grid of the state stream over the recorded frames' span.
    grid = np.arange(frame_times[0], frame_times[-1] + 1e-9, 1.0 / record_rate_hz)
    grid_arm = nearest_samples(grid, recording.arm_times, max_state_gap)
    grid_grip = nearest_samples(grid, recording.gripper_times, max_state_gap)
    on_grid = grid_arm.kept & grid_grip.kept
    grid, arm_at, grip_at = (
        grid[on_grid],
        grid_arm.state_index[on_grid],
        grid_grip.state_index[on_grid],
    )
    velocities = recording.joint_velocities[arm_at]
    gripper_open = recording.gripper_target[grip_at] >= full_opening / 2
    # A demonstration starts where the arm starts: the still frames before the first motion
    # (the teacher getting ready) would otherwise end in a "stop" keyframe at the start pose.
    config = keyframe_config or KeyframeConfig()
    acting = np.any(np.abs(velocities) > config.velocity_threshold, axis=1)
    acting[1:] |= gripper_open[1:] != gripper_open[:-1]
    start = max(int(np.argmax(acting)) - 1, 0) if acting.any() else 0
    grid, arm_at, grip_at = grid[start:], arm_at[start:], grip_at[start:]
    velocities, gripper_open = velocities[start:], gripper_open[start:]
    positions, quaternions = tool_poses_at(arm_at)
    found = extract_keyframes(velocities, gripper_open, config)
    runs = repeated_keyframe_runs(found, positions, quaternions, gripper_open)
    runs = settled_runs(runs, velocities, config.velocity_threshold)

    # The stored frames: the first, and the frame nearest each run's last keyframe.
    keyframe_times = grid[[last for _, last in runs]]
    nearest = nearest_samples(keyframe_times, frame_times, max_frame_gap)
    if not np.all(nearest.kept):
        missing = keyframe_times[~nearest.kept] - frame_times[0]
        raise EmptyRecordingError(
            f"no camera frame within {max_frame_gap * 1000:.0f} ms of the keyframe(s) at "
            f"{np.round(missing, 2).tolist()} s: the cameras dropped too many frames"
        )
    first = nearest_samples(grid[:1], frame_times, max_frame_gap).state_index[0]
    stored = [max(int(first), 0), *nearest.state_index.tolist()]
    frame_samples = arm.state_index[keep]
    frame_joints = recording.joint_positions[frame_samples]
    frame_positions, frame_quaternions = tool_poses_at(frame_samples[stored])
    origin = 0.0 if time_origin is None else time_origin

    frames = [
        Observation(
            cameras=recording.frames[keep[f]],
            joint_positions=frame_joints[f],
            gripper_opening=max(0.0, float(recording.gripper_opening[grip.state_index[keep[f]]])),
            gripper_pose=np.concatenate([frame_positions[i], frame_quaternions[i]]),
            timestamp=float(frame_times[f] - origin),
        )
        for i, f in enumerate(stored)
    ]
    actions = [
        KeyframeAction(positions[last], quaternions[last], bool(gripper_open[last]), True)
        for _, last in runs
    ]
    kept_gaps = np.maximum(arm.gap[keep], grip.gap[keep])
    return RecordedEpisode(
        frames=frames,
        keyframe_indices=list(range(1, len(stored))),
        keyframe_actions=actions,
        recorded_frames=int(keep.size),
        dropped_frames=len(recording.frames) - int(keep.size),
        unsynced_frames=recording.unsynced_frames,
        max_gap=float(kept_gaps.max()),
        keyframe_times=(keyframe_times - frame_times[stored[0]]).tolist(),
    )
