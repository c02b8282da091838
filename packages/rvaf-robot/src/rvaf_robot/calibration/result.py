"""A camera's calibration to the robot, and its file.

File format ``rvaf-camera-calibration``, version 1: one UTF-8 JSON object, arrays as nested lists
of numbers (row-major), poses as 4×4 rigid transforms ``T_a_b`` (maps points in frame b to frame
a; metres; the camera frame has OpenCV axes: x right, y down, z forward)::

    {
      "format": "rvaf-camera-calibration",
      "version": 1,
      "camera": "front",                       # the camera's name on the bridge
      "width": 640, "height": 480,             # image size the intrinsics belong to, pixels
      "intrinsics": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],   # K, pixels
      "distortion": [k1, k2, p1, p2, k3],      # OpenCV coefficients used (zeros: none)
      "mode": "eye_to_hand",                   # or "eye_in_hand"
      "T_base_cam": [[...4×4...]],             # eye_to_hand: camera in the robot base frame
      "T_tool_board": [[...4×4...]],           # eye_to_hand: the board in the tool frame
      "board": {"inner_corners": [7, 6], "square": 0.025},   # (cols, rows), metres
      "rms_reprojection_px": 0.12,             # all corners of all views, pixels
      "max_reprojection_px": 0.41,
      "views": 12,                             # views the solution used
      "created": 1767225600.0                  # seconds since the epoch
    }

For ``"eye_in_hand"`` (camera on the wrist) ``T_tool_cam`` (camera in the tool frame) and
``T_base_board`` (the board in the base frame) take the places of ``T_base_cam`` and
``T_tool_board``. ``save`` writes a temporary file beside the target and renames it into place,
so a reader sees the old file or the new one, never half of one. ``load`` checks the format
name, the version, every field's type and shape, that K has fx, fy > 0 and last row (0, 0, 1),
that the poses are rigid (orthonormal rotation with determinant +1, last row (0, 0, 0, 1)) and
raises ``CalibrationFileError`` naming the file and the problem. Unknown extra keys are ignored.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rvaf_core.atomic_files import write_bytes_atomic
from rvaf_core.cameras import CameraParams
from rvaf_core.geometry import RigidTransformError, check_rigid_transform
from rvaf_robot.calibration.board import Checkerboard
from rvaf_robot.calibration.errors import CalibrationError, CalibrationFileError
from rvaf_robot.calibration.modes import EYE_IN_HAND, EYE_TO_HAND, MODES

FORMAT_NAME = "rvaf-camera-calibration"
FORMAT_VERSION = 1
# JSON keys of (camera_pose, board_pose) in each mode.
POSE_KEYS = {
    EYE_TO_HAND: ("T_base_cam", "T_tool_board"),
    EYE_IN_HAND: ("T_tool_cam", "T_base_board"),
}


def _matrix(value: object, shape: tuple[int, int], what: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{what} must be a {shape[0]}×{shape[1]} array of numbers") from None
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise CalibrationError(
            f"{what} must be a finite {shape[0]}×{shape[1]} array, got shape {array.shape}"
        )
    return array


def _rigid(value: object, what: str) -> np.ndarray:
    try:
        return check_rigid_transform(value, what)
    except RigidTransformError as error:
        raise CalibrationError(str(error)) from None


def _number(value: object, what: str, *, minimum: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CalibrationError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value) or value < minimum:
        raise CalibrationError(f"{what} must be finite and ≥ {minimum}, got {value}")
    return float(value)


def _count(value: object, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise CalibrationError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """One camera calibrated to the robot (see the module docstring for the fields' meaning)."""

    camera: str
    width: int  # pixels
    height: int  # pixels
    intrinsics: np.ndarray  # (3, 3) K
    distortion: np.ndarray  # OpenCV coefficients, (n,)
    mode: str  # "eye_to_hand" | "eye_in_hand"
    camera_pose: np.ndarray  # T_base_cam (eye_to_hand) | T_tool_cam (eye_in_hand)
    board_pose: np.ndarray  # T_tool_board (eye_to_hand) | T_base_board (eye_in_hand)
    board: Checkerboard
    rms_px: float
    max_px: float
    views: int
    created: float  # seconds since the epoch

    def __post_init__(self) -> None:
        if not isinstance(self.camera, str) or not self.camera:
            raise CalibrationError(f"camera must be a non-empty name, got {self.camera!r}")
        object.__setattr__(self, "width", _count(self.width, "width"))
        object.__setattr__(self, "height", _count(self.height, "height"))
        if self.mode not in MODES:
            raise CalibrationError(f"mode must be one of {MODES}, got {self.mode!r}")
        K = _matrix(self.intrinsics, (3, 3), "intrinsics")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise CalibrationError(
                f"intrinsics need fx, fy > 0 and last row (0, 0, 1), got {K.tolist()}"
            )
        try:
            distortion = np.array(self.distortion, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise CalibrationError("distortion must be a list of numbers") from None
        if distortion.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(distortion)):
            raise CalibrationError(
                f"distortion must hold 4, 5, 8, 12 or 14 finite numbers, got {distortion}"
            )
        camera_key, board_key = POSE_KEYS[self.mode]
        object.__setattr__(self, "intrinsics", K)
        object.__setattr__(self, "distortion", distortion)
        object.__setattr__(self, "camera_pose", _rigid(self.camera_pose, camera_key))
        object.__setattr__(self, "board_pose", _rigid(self.board_pose, board_key))
        if not isinstance(self.board, Checkerboard):
            raise CalibrationError(f"board must be a Checkerboard, got {self.board!r}")
        rms = _number(self.rms_px, "rms_reprojection_px")
        largest = _number(self.max_px, "max_reprojection_px")
        if rms > largest * (1 + 1e-9) + 1e-12:
            raise CalibrationError(f"RMS reprojection error {rms} exceeds the maximum {largest}")
        object.__setattr__(self, "rms_px", rms)
        object.__setattr__(self, "max_px", largest)
        object.__setattr__(self, "views", _count(self.views, "views"))
        object.__setattr__(self, "created", _number(self.created, "created"))

    # ------------------------------------------------------------------ poses

    @property
    def T_base_cam(self) -> np.ndarray:  # noqa: N802 (the T_a_b notation)
        """Camera-to-base transform of a fixed (eye-to-hand) camera."""
        if self.mode != EYE_TO_HAND:
            raise CalibrationError(
                f"camera {self.camera!r} rides on the wrist (eye_in_hand): its pose in the base "
                "frame depends on the arm; use camera_params(T_base_tool)"
            )
        return self.camera_pose

    @property
    def T_tool_cam(self) -> np.ndarray:  # noqa: N802 (the T_a_b notation)
        """Camera-to-tool transform of a wrist (eye-in-hand) camera."""
        if self.mode != EYE_IN_HAND:
            raise CalibrationError(f"camera {self.camera!r} is fixed (eye_to_hand): no T_tool_cam")
        return self.camera_pose

    def camera_params(self, T_base_tool: np.ndarray | None = None) -> CameraParams:
        """``rvaf_core`` CameraParams; a wrist camera needs the tool pose of the moment."""
        if self.mode == EYE_TO_HAND:
            extrinsics = self.camera_pose
        else:
            if T_base_tool is None:
                raise CalibrationError(
                    f"camera {self.camera!r} is a wrist camera: give T_base_tool for its pose"
                )
            extrinsics = _rigid(T_base_tool, "T_base_tool") @ self.camera_pose
        return CameraParams(self.camera, self.width, self.height, self.intrinsics, extrinsics)

    # ------------------------------------------------------------------ file

    def to_json(self) -> dict:
        camera_key, board_key = POSE_KEYS[self.mode]
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "camera": self.camera,
            "width": self.width,
            "height": self.height,
            "intrinsics": self.intrinsics.tolist(),
            "distortion": self.distortion.tolist(),
            "mode": self.mode,
            camera_key: self.camera_pose.tolist(),
            board_key: self.board_pose.tolist(),
            "board": self.board.to_json(),
            "rms_reprojection_px": self.rms_px,
            "max_reprojection_px": self.max_px,
            "views": self.views,
            "created": self.created,
        }

    @classmethod
    def from_json(cls, data: object) -> CameraCalibration:
        """Check and build from the parsed JSON; ``CalibrationError`` on any problem."""
        if not isinstance(data, dict):
            raise CalibrationError(f"expected a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT_NAME:
            raise CalibrationError(f"format must be {FORMAT_NAME!r}, got {data.get('format')!r}")
        version = data.get("version")
        if version != FORMAT_VERSION or isinstance(version, bool):
            raise CalibrationError(
                f"unsupported version {version!r}: this reader knows version {FORMAT_VERSION}"
            )
        mode = data.get("mode")
        if mode not in MODES:
            raise CalibrationError(f"mode must be one of {MODES}, got {mode!r}")
        camera_key, board_key = POSE_KEYS[mode]
        required = (
            "camera", "width", "height", "intrinsics", "distortion", camera_key, board_key,
            "board", "rms_reprojection_px", "max_reprojection_px", "views", "created",
        )  # fmt: skip
        missing = [key for key in required if key not in data]
        if missing:
            raise CalibrationError(f"missing field(s) {missing} for mode {mode!r}")
        board = data["board"]
        try:
            board = Checkerboard.from_json(board)
        except (KeyError, TypeError, ValueError) as error:
            raise CalibrationError(f"board: {error!s} (got {board!r})") from None
        return cls(
            camera=data["camera"],
            width=data["width"],
            height=data["height"],
            intrinsics=data["intrinsics"],
            distortion=data["distortion"],
            mode=mode,
            camera_pose=data[camera_key],
            board_pose=data[board_key],
            board=board,
            rms_px=data["rms_reprojection_px"],
            max_px=data["max_reprojection_px"],
            views=data["views"],
            created=data["created"],
        )

    def save(self, path: str | Path) -> Path:
        """Write the file atomically (temporary file + rename); return its path."""
        path = Path(path)
        text = json.dumps(self.to_json(), indent=2) + "\n"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, text.encode("utf-8"))
        return path

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        """Read and check a calibration file; ``CalibrationFileError`` names the problem."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as error:
            raise CalibrationFileError(f"{path}: cannot read the file: {error}") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise CalibrationFileError(
                f"{path}: not valid JSON ({error.msg} at line {error.lineno}, column "
                f"{error.colno}; truncated or corrupted?)"
            ) from None
        try:
            return cls.from_json(data)
        except CalibrationError as error:
            raise CalibrationFileError(f"{path}: {error}") from None
