"""``rvaf collect --robot ...``: demonstrations recorded from the bridge into the dataset format.

``--robot sim``: for each episode a simulated robot (``rvaf sim-robot``, a child process) is
served on loopback with its scripted expert as the teacher; the expert drives the arm through
the same deploy loop a policy would,
while a ``BridgeRecorder`` records what the bridge streams (cameras at 20 Hz, joint and gripper
state at 200 Hz). The episode is labelled from that recording alone (``rvaf_robot.recording``),
not from the simulator's internals, so this is the real-robot pipeline with the simulator as
the robot.

``--robot robot.json``: a person teaches the real arm; the keyboard starts, stops, keeps,
discards or re-records each episode. Every kept episode is written atomically at once, so an
interruption loses at most the episode in progress.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rvaf_cli.workflows.deploy_session import (
    SIM_START_TIMEOUT,
    connect_to_robot,
    simulated_robot_process,
)
from rvaf_core.dataset_writer import DatasetWriter
from rvaf_core.seeds import ATTEMPTS_PER_EPISODE, episode_seed
from rvaf_robot.arm.interface import ArmError
from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.observer import CameraObserver, SimStatusWatcher
from rvaf_robot.bridge.policy_service import RemotePolicy
from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint
from rvaf_robot.deploy import DeployConfig, run_deploy
from rvaf_robot.kinematics import ArmKinematics
from rvaf_robot.recording.bridge_recorder import BridgeRecorder
from rvaf_robot.recording.episode import RecordedEpisode, build_episode
from rvaf_robot.robot_config import RobotConfig, RobotConfigError

CREATOR = "rvaf collect --robot (bridge recorder)"
TAIL_S = 0.3  # seconds recorded after the last motion, so the final frames are at rest


@dataclass
class BridgeCollectReport:
    out: Path
    written: list[tuple[str, int, int]] = field(default_factory=list)  # task, index, keyframes
    skipped_existing: int = 0
    failed: list[tuple[str, int, str]] = field(default_factory=list)
    dropped_frames: int = 0  # frames without a state within the bound, over all episodes
    max_gap: float = 0.0  # seconds, largest frame-to-state gap kept


def _write(
    writer: DatasetWriter,
    task: str,
    index: int,
    episode: RecordedEpisode,
    *,
    instruction: str,
    variation: int,
    seed: int,
    source: str,
    extra: dict[str, object],
) -> None:
    writer.write_episode(
        task,
        index,
        instruction=instruction,
        variation=variation,
        seed=seed,
        source=source,
        success=True,
        frames=episode.frames,
        keyframe_indices=episode.keyframe_indices,
        keyframe_actions=episode.keyframe_actions,
        extra={
            "recorder": "bridge",
            "recorded_frames": episode.recorded_frames,
            "dropped_frames": episode.dropped_frames,
            "unsynced_frames": episode.unsynced_frames,
            "max_state_gap_s": episode.max_gap,
            "keyframe_times_s": episode.keyframe_times,
            "ignore_collisions": "unknown for taught demonstrations; stored as true",
            **extra,
        },
    )


def collect_sim_over_bridge(
    tasks: tuple[str, ...],
    episodes: int,
    out: Path,
    *,
    cameras: tuple[str, ...],
    seed_offset: int = 0,
    max_steps: int = 12,
    echo: Callable[[str], None] = print,
) -> BridgeCollectReport:
    from rvaf_sim.camera_rig import CameraRigConfig
    from rvaf_sim.scene import SCENE_BOUNDS
    from rvaf_sim.tasks.registry import get_task

    rig = CameraRigConfig(cameras=cameras)
    writer = DatasetWriter(
        out,
        creator=CREATOR,
        cameras=cameras,
        image_size=(rig.height, rig.width),
        scene_bounds=SCENE_BOUNDS,
        tasks={task: get_task(task).variation_count for task in tasks},
        config={"robot": "sim", "teacher": "scripted expert over the bridge"},
    )
    report = BridgeCollectReport(out)
    kinematics = ArmKinematics()
    keys = RobotKeys("sim")
    for task in tasks:
        for index in range(episodes):
            if writer.has_episode(task, index):
                report.skipped_existing += 1
                continue
            failure = ""
            for attempt in range(ATTEMPTS_PER_EPISODE):
                seed = episode_seed("train", index, attempt, offset=seed_offset)
                endpoint = free_loopback_endpoint()
                with simulated_robot_process(
                    task, seed, endpoint, expert=True, cameras=cameras
                ) as child:
                    arm = ZenohArm(keys, BridgeConfig.client(endpoint))
                    connect_to_robot(arm, child, SIM_START_TIMEOUT)
                    recorder = BridgeRecorder(arm.session, keys, cameras)
                    observer = CameraObserver(arm.session, keys, cameras)
                    status = SimStatusWatcher(arm.session, keys)
                    try:
                        latest = status.latest(timeout=5.0)
                        if latest is None:
                            raise TimeoutError("the simulated robot publishes no sim/status")
                        instruction, variation = latest.instruction, latest.variation
                        recorder.start()
                        try:
                            result = run_deploy(
                                arm,
                                observer,
                                RemotePolicy(arm.session, keys, node="controller"),
                                instruction,
                                kinematics=kinematics,
                                config=DeployConfig(max_steps=max_steps),
                                status=status,
                            )
                        except ArmError as error:
                            # The arm stopped mid-motion (its watchdog on a machine too busy to
                            # send heartbeats in time, say): this recording is cut short, so it
                            # is discarded and the episode recorded again.
                            result = None
                            failure = f"seed {seed}: the arm stopped ({error})"
                        time.sleep(TAIL_S)
                        recording = recorder.stop()
                    finally:
                        recorder.close()
                        observer.close()
                        status.close()
                        arm.disconnect()
                if result is None:
                    echo(f"{task} #{index}: {failure}; retrying")
                    continue
                if not result.success:
                    failure = f"seed {seed}: the expert did not solve it in {max_steps} steps"
                    echo(f"{task} #{index}: {failure}; retrying")
                    continue
                episode = build_episode(
                    recording, kinematics, time_origin=recording.camera_times[0]
                )
                _write(
                    writer,
                    task,
                    index,
                    episode,
                    instruction=instruction,
                    variation=variation,
                    seed=seed,
                    source="sim",
                    extra={"attempt": attempt},
                )
                report.written.append((task, index, len(episode.keyframe_actions)))
                report.dropped_frames += episode.dropped_frames
                report.max_gap = max(report.max_gap, episode.max_gap)
                echo(
                    f"{task} #{index}: {len(episode.keyframe_actions)} keyframes from "
                    f"{episode.recorded_frames} frames ({episode.dropped_frames} dropped, "
                    f"largest frame-state gap {episode.max_gap * 1000:.1f} ms)"
                )
                failure = ""
                break
            if failure:
                report.failed.append((task, index, failure))
    return report


def collect_real_over_bridge(
    robot_file: Path | RobotConfig,
    task: str,
    instruction: str,
    episodes: int,
    out: Path,
    *,
    scene_bounds: tuple[float, ...],
    ask: Callable[[str], str] = input,
    echo: Callable[[str], None] = print,
) -> BridgeCollectReport:
    """Teach ``episodes`` demonstrations by hand; keys: Enter = start/stop, then k(eep),
    d(iscard) or r(e-record); q quits (the episode in progress is not kept).

    ``robot_file``: the robot file, or the ``RobotConfig`` a caller already loaded from it (to
    refuse a bad file before asking anything else)."""
    robot = robot_file if isinstance(robot_file, RobotConfig) else RobotConfig.load(robot_file)
    if not robot.cameras:
        raise RobotConfigError(f"robot {robot.robot!r}: name the 'cameras' to record")
    report = BridgeCollectReport(out)
    kinematics = ArmKinematics()
    with ZenohArm(
        robot.keys, robot.bridge(), node=robot.controller, arm_node=robot.arm_node
    ) as arm:
        observer = CameraObserver(arm.session, robot.keys, robot.cameras)
        try:
            first = observer.frames_after(0.0, 5.0)
        finally:
            observer.close()
        any_frame = next(iter(first.values()))[0]
        writer = DatasetWriter(
            out,
            creator=CREATOR,
            cameras=robot.cameras,
            image_size=(any_frame.camera.height, any_frame.camera.width),
            scene_bounds=scene_bounds,
            tasks={task: 1},
            config={"robot": robot.robot, "teacher": "human"},
        )
        recorder = BridgeRecorder(arm.session, robot.keys, robot.cameras, arm_node=robot.arm_node)
        try:
            index = len(writer.episode_indices(task))
            while index < episodes:
                if ask(f"episode {index}: Enter to start recording, q to quit: ").strip() == "q":
                    break
                recorder.start()
                ask("recording… Enter to stop: ")
                recording = recorder.stop()
                choice = ask("k = keep, d = discard, r = record again [k]: ").strip() or "k"
                if choice != "k":
                    echo("discarded")
                    continue
                episode = build_episode(recording, kinematics)
                _write(
                    writer,
                    task,
                    index,
                    episode,
                    instruction=instruction,
                    variation=0,
                    seed=0,
                    source="real",
                    extra={"robot": robot.robot},
                )
                report.written.append((task, index, len(episode.keyframe_actions)))
                echo(f"episode {index}: {len(episode.keyframe_actions)} keyframes written")
                index += 1
        finally:
            recorder.close()
    return report
