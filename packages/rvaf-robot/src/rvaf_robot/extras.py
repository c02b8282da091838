"""The optional parts of rvaf-robot and the error that says which extra to install.

Each extra is one hardware or vision stack that only some machines need:

* ``can``: python-can, for the CAN gripper driver and its simulated device
  (``rvaf_robot.gripper``);
* ``calibration``: OpenCV, for finding the checkerboard and solving hand-eye calibration
  (``rvaf_robot.calibration.detection`` and ``.hand_eye``). Reading and writing a calibration
  file (``rvaf_robot.calibration.result``) needs no OpenCV, so a camera node does without it.

A module that needs an extra imports it at its top inside ``try``, and turns the
``ImportError`` into ``MissingExtraError(extra, ...)``, which names the command to run.
"""

from __future__ import annotations

# extra -> (the distribution it installs, the module it provides)
EXTRAS = {
    "can": ("python-can", "can"),
    "calibration": ("opencv-python-headless", "cv2"),
}


class MissingExtraError(ImportError):
    """An optional dependency of rvaf-robot is not installed; the message says how to add it."""

    def __init__(self, extra: str, needed_by: str, cause: ImportError) -> None:
        distribution, module = EXTRAS[extra]
        super().__init__(
            f"{needed_by} needs {distribution} (module {module!r}), which is not installed: "
            f"pip install 'rvaf-robot[{extra}]' (cause: {cause})",
            name=module,
        )
        self.extra = extra
