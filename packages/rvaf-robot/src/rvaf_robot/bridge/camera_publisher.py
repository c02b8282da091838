"""A camera node's publishing side: frames stamped with the camera's calibration.

A driver for a real RGB-D camera reads its images and hands them here with their capture
time; the intrinsics and the camera-to-base extrinsics come from the calibration file that
``rvaf calibrate`` wrote (``rvaf_robot.calibration.CameraCalibration``), so every consumer (the
deploy loop, the recorder, the dataset) sees the same calibrated camera.
"""

from __future__ import annotations

import numpy as np
import zenoh

from rvaf_core.types import CameraFrame
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import CameraMessage
from rvaf_robot.calibration.result import CameraCalibration


class CameraPublisher:
    def __init__(
        self,
        session: zenoh.Session,
        keys: RobotKeys,
        calibration: CameraCalibration,
        *,
        node: str | None = None,
    ) -> None:
        self.calibration = calibration
        self.node = node or f"camera-{calibration.camera}"
        self._publisher = session.declare_publisher(keys.camera_frame(calibration.camera))

    def publish(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        capture_time: float,
        T_base_tool: np.ndarray | None = None,
    ) -> None:
        """``rgb`` (H, W, 3) uint8, ``depth`` (H, W) metres (0 = no reading; NaN is refused by
        ``CameraFrame``); ``T_base_tool`` only for a camera on the wrist."""
        frame = CameraFrame(self.calibration.camera_params(T_base_tool), rgb, depth)
        self._publisher.put(CameraMessage(frame, capture_time).encode(self.node))

    def close(self) -> None:
        self._publisher.undeclare()
