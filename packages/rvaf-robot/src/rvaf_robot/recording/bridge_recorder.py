"""``BridgeRecorder``: everything the bridge streams during one demonstration, at its own rate.

Between ``start`` and ``stop`` it keeps every camera frame (20 Hz by default), every arm state
(200 Hz) and every gripper state, each with its capture time. ``stop`` returns a ``Recording``;
``discard`` drops the episode in progress. Frames of several cameras are grouped into one
multi-camera frame by the first camera's capture times (each other camera's nearest frame
within ``camera_sync`` seconds; groups missing a camera are dropped and counted).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import zenoh

from rvaf_core.types import CameraFrame
from rvaf_robot.bridge.inbox import Inbox
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import ArmState, CameraMessage, GripperState
from rvaf_robot.recording.alignment import nearest_samples


@dataclass
class Recording:
    camera_times: np.ndarray  # (F,) capture time of each multi-camera frame (first camera's)
    frames: list[dict[str, CameraFrame]]  # (F) camera name → frame
    arm_times: np.ndarray  # (S,)
    joint_positions: np.ndarray  # (S, J)
    joint_velocities: np.ndarray  # (S, J)
    gripper_times: np.ndarray  # (G,)
    gripper_opening: np.ndarray  # (G,) metres
    gripper_target: np.ndarray  # (G,) metres, the commanded opening
    unsynced_frames: int  # multi-camera frames dropped because a camera had no frame near


class BridgeRecorder:
    def __init__(
        self,
        session: zenoh.Session,
        keys: RobotKeys,
        cameras: Sequence[str],
        *,
        arm_node: str = "arm",
        camera_sync: float = 0.025,
    ) -> None:
        if not cameras:
            raise ValueError("name at least one camera to record")
        self.keys = keys
        self.cameras = tuple(cameras)
        self.camera_sync = camera_sync
        self.inbox = Inbox()
        self._lock = threading.Lock()
        self._recording = False
        self._clear()
        senders = {arm_node}
        self._subscribers = [
            session.declare_subscriber(keys.all_camera_frames, self._on_frame),
            session.declare_subscriber(
                keys.arm_state, lambda sample: self._on_state(sample, senders)
            ),
            session.declare_subscriber(
                keys.gripper_state, lambda sample: self._on_gripper(sample, senders)
            ),
        ]

    def _clear(self) -> None:
        self._frames: dict[str, list[tuple[float, CameraFrame]]] = {c: [] for c in self.cameras}
        self._arm: list[ArmState] = []
        self._gripper: list[GripperState] = []

    # ------------------------------------------------------------------ streams

    def _on_frame(self, sample: zenoh.Sample) -> None:
        if not self._recording:
            return
        received = self.inbox.receive(sample.payload.to_bytes(), CameraMessage.decode)
        if received is None:
            return
        message = received[0]
        name = message.frame.camera.name
        try:
            from_key = self.keys.camera_name(str(sample.key_expr))
        except ValueError:
            from_key = ""
        if from_key != name:
            self.inbox.refuse("bad_content")
            return
        with self._lock:
            if self._recording and name in self._frames:
                self._frames[name].append((message.time, message.frame))

    def _on_state(self, sample: zenoh.Sample, senders: set[str]) -> None:
        if not self._recording:
            return
        received = self.inbox.receive(sample.payload.to_bytes(), ArmState.decode, senders=senders)
        if received is not None:
            with self._lock:
                if self._recording:
                    self._arm.append(received[0])

    def _on_gripper(self, sample: zenoh.Sample, senders: set[str]) -> None:
        if not self._recording:
            return
        received = self.inbox.receive(
            sample.payload.to_bytes(), GripperState.decode, senders=senders
        )
        if received is not None:
            with self._lock:
                if self._recording:
                    self._gripper.append(received[0])

    # ------------------------------------------------------------------ episodes

    @property
    def recording(self) -> bool:
        return self._recording

    def start(self) -> None:
        with self._lock:
            self._clear()
            self._recording = True

    def discard(self) -> None:
        with self._lock:
            self._recording = False
            self._clear()

    def stop(self) -> Recording:
        with self._lock:
            self._recording = False
            frames, arm, gripper = self._frames, self._arm, self._gripper
            self._clear()
        if not arm or not gripper:
            raise RuntimeError(
                f"no arm or gripper state arrived while recording ({len(arm)} arm, "
                f"{len(gripper)} gripper samples): is the arm node publishing on "
                f"{self.keys.arm_state}?"
            )
        arm.sort(key=lambda s: s.time)
        gripper.sort(key=lambda s: s.time)
        groups, times, unsynced = self._group(frames)
        return Recording(
            camera_times=np.array(times, dtype=np.float64),
            frames=groups,
            arm_times=np.array([s.time for s in arm]),
            joint_positions=np.array([s.positions for s in arm]),
            joint_velocities=np.array([s.velocities for s in arm]),
            gripper_times=np.array([s.time for s in gripper]),
            gripper_opening=np.array([s.opening for s in gripper]),
            gripper_target=np.array([s.target for s in gripper]),
            unsynced_frames=unsynced,
        )

    def _group(
        self, frames: dict[str, list[tuple[float, CameraFrame]]]
    ) -> tuple[list[dict[str, CameraFrame]], list[float], int]:
        reference, *others = self.cameras
        for stream in frames.values():
            stream.sort(key=lambda item: item[0])
        base = frames[reference]
        base_times = np.array([t for t, _ in base])
        matches = {
            name: nearest_samples(
                base_times, np.array([t for t, _ in frames[name]]), self.camera_sync
            )
            for name in others
        }
        groups, times, unsynced = [], [], 0
        for i, (t, frame) in enumerate(base):
            if not all(matches[name].state_index[i] >= 0 for name in others):
                unsynced += 1
                continue
            group = {reference: frame}
            for name in others:
                group[name] = frames[name][int(matches[name].state_index[i])][1]
            groups.append(group)
            times.append(t)
        return groups, times, unsynced

    def close(self) -> None:
        self.discard()
        for subscriber in self._subscribers:
            subscriber.undeclare()
