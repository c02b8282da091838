"""The optional parts of rvaf-robot and the error that says which extra to install.

Each extra is one hardware or vision stack that only some machines need:

* ``can``: python-can, for the CAN gripper driver and its simulated device
  (``rvaf_robot.gripper``);
* ``calibration``: OpenCV, for finding the checkerboard and solving hand-eye calibration
  (``rvaf_robot.calibration.detection`` and ``.hand_eye``). Reading and writing a calibration
  file (``rvaf_robot.calibration.result``) needs no OpenCV, so a camera node does without it;
* ``rosbag``: rosbags, for reading ROS 1/2 bags (``rvaf_robot.rosbag_import``), imported when a
  bag is read, so the package imports without it;
* ``lerobot``: pyarrow and imageio-ffmpeg, for writing and reading LeRobotDataset v3 (parquet
  tables, mp4 videos; ``rvaf_robot.lerobot_format``).

A module that needs an extra imports it at its top inside ``try``, and turns the
``ImportError`` into ``MissingExtraError(extra, ...)``, which names the command to run.
"""

from __future__ import annotations

# extra -> the (distribution it installs, module that distribution provides) pairs
EXTRAS: dict[str, tuple[tuple[str, str], ...]] = {
    "can": (("python-can", "can"),),
    "calibration": (("opencv-python-headless", "cv2"),),
    "rosbag": (("rosbags", "rosbags"),),
    "lerobot": (("pyarrow", "pyarrow"), ("imageio-ffmpeg", "imageio_ffmpeg")),
}


class MissingExtraError(ImportError):
    """An optional dependency of rvaf-robot is not installed; the message says how to add it."""

    def __init__(self, extra: str, needed_by: str, cause: ImportError) -> None:
        pairs = EXTRAS[extra]
        missing = cause.name.split(".")[0] if cause.name else None
        distribution, module = next((p for p in pairs if p[1] == missing), pairs[0])
        super().__init__(
            f"{needed_by} needs {distribution} (module {module!r}), which is not installed: "
            f"pip install 'rvaf-robot[{extra}]' (cause: {cause})",
            name=module,
        )
        self.extra = extra
