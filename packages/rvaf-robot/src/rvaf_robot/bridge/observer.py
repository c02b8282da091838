"""Assembling observations from the bridge: the latest frame of every camera, the arm's state.

``CameraObserver`` keeps the newest ``camera_frame`` per camera. ``observation`` waits until every
expected camera has a frame captured after a given time (so that the picture shows the arm
where it stopped, not where it was during the motion) and builds an ``Observation`` with the
joint and gripper state and the tool pose from forward kinematics.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import numpy as np
import zenoh

from rvaf_core.geometry import matrix_to_quat
from rvaf_core.types import CameraFrame, Observation
from rvaf_robot.bridge.inbox import Inbox
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import ArmState, CameraMessage, GripperState, SimStatus
from rvaf_robot.kinematics import ArmKinematics


class CameraObserver:
    def __init__(
        self,
        session: zenoh.Session,
        keys: RobotKeys,
        cameras: Sequence[str] | None = None,
    ) -> None:
        """``cameras``: the names to wait for; None = whichever cameras have published."""
        self.keys = keys
        self.cameras = tuple(cameras) if cameras is not None else None
        self.inbox = Inbox()
        self._frames: dict[str, tuple[CameraFrame, float]] = {}
        self._changed = threading.Condition()
        self._subscriber = session.declare_subscriber(keys.all_camera_frames, self._on_frame)

    def _on_frame(self, sample: zenoh.Sample) -> None:
        received = self.inbox.receive(sample.payload.to_bytes(), CameraMessage.decode)
        if received is None:
            return
        message, _ = received
        try:
            key_camera = self.keys.camera_name(str(sample.key_expr))
        except ValueError:
            self.inbox.refuse("bad_content")
            return
        if key_camera != message.frame.camera.name:  # a frame published under another's key
            self.inbox.refuse("bad_content")
            return
        with self._changed:
            self._frames[key_camera] = (message.frame, message.time)
            self._changed.notify_all()

    def frames_after(self, after: float, timeout: float) -> dict[str, tuple[CameraFrame, float]]:
        """Every expected camera's newest frame captured at or after ``after`` (epoch s)."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while True:
                names = self.cameras if self.cameras is not None else tuple(self._frames)
                fresh = {
                    name: self._frames[name]
                    for name in names
                    if name in self._frames and self._frames[name][1] >= after
                }
                if names and len(fresh) == len(names):
                    return fresh
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(set(names or ()) - set(fresh)) or ["(no camera at all)"]
                    raise TimeoutError(
                        f"no frame captured after the arm stopped from camera(s) {missing} "
                        f"within {timeout} s on {self.keys.all_camera_frames}"
                    )
                self._changed.wait(left)

    def observation(
        self,
        arm: ArmState,
        gripper: GripperState,
        kinematics: ArmKinematics,
        *,
        after: float,
        timeout: float = 2.0,
    ) -> Observation:
        frames = self.frames_after(after, timeout)
        tool = kinematics.forward(arm.positions)
        return Observation(
            cameras={name: frame for name, (frame, _) in frames.items()},
            joint_positions=arm.positions,
            gripper_opening=max(0.0, gripper.opening),
            gripper_pose=np.concatenate([tool[:3, 3], matrix_to_quat(tool[:3, :3])]),
            timestamp=min(stamp for _, stamp in frames.values()),
        )

    def close(self) -> None:
        self._subscriber.undeclare()


class SimStatusWatcher:
    """The latest ``sim/status`` of a simulated robot (absent on a real one)."""

    def __init__(self, session: zenoh.Session, keys: RobotKeys) -> None:
        self.inbox = Inbox()
        self._latest: SimStatus | None = None
        self._changed = threading.Condition()
        self._subscriber = session.declare_subscriber(keys.sim_status, self._on_status)

    def _on_status(self, sample: zenoh.Sample) -> None:
        received = self.inbox.receive(sample.payload.to_bytes(), SimStatus.decode)
        if received is not None:
            with self._changed:
                self._latest = received[0]
                self._changed.notify_all()

    def latest(self, *, after: float = -np.inf, timeout: float = 0.0) -> SimStatus | None:
        """The newest status, waiting up to ``timeout`` s for one stamped at or after ``after``;
        None if none has arrived at all."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while (self._latest is None or self._latest.time < after) and (
                left := deadline - time.monotonic()
            ) > 0:
                self._changed.wait(left)
            return self._latest

    def close(self) -> None:
        self._subscriber.undeclare()
