"""A printed checkerboard held by the simulated gripper, and calibration views of it.

``add_calibration_board`` fixes a board rigidly to the body that carries the tool frame site
``tool_center`` (the gripper's base). The board stands ``standoff`` metres beyond the tool
centre along the approach axis (tool z), past the fingertips (which reach tool z ≈ +0.018 m),
its printed face turned away from the fingers, so a camera that the gripper points at sees the
whole board in front of the hand. Its pose in the tool frame (board frame as in
``rvaf_robot.calibration.board``: origin at inner corner 0, z into the board):

    R_tool_board = diag(1, −1, −1)    board x = tool x, board y = −tool y, board z = −tool z
    t_tool_board = (−(cols − 1)·s/2, (rows − 1)·s/2, standoff)

i.e. the centre of the inner-corner grid lies on the tool z axis. The board is a white box
(squares plus a white margin) with one thin black box per black square whose front faces lie
exactly in the plane z = 0 of the board frame (the white face sits 0.2 mm behind them). All of
it is visual only: contype = conaffinity = 0 and no mass, so the physics does not change.

``simulated_calibration_views`` poses the arm (joint positions set directly, through inverse
kinematics, no dynamics) so that the board faces one of the fixed cameras from varied
orientations, renders each pose and keeps those in which the board is fully visible: the input
of ``rvaf_robot.calibration.hand_eye.calibrate_eye_to_hand``. The camera's true pose is used
only to aim the board, as an operator would; the calibration itself sees images, joint angles and K.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from rvaf_core.cameras import CameraParams, project
from rvaf_core.geometry import (
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
)
from rvaf_robot.calibration.board import Checkerboard
from rvaf_robot.calibration.detection import detect_board
from rvaf_robot.calibration.errors import CalibrationError
from rvaf_robot.errors import UnreachablePoseError
from rvaf_robot.kinematics import ARM_JOINTS, ArmKinematics
from rvaf_sim.rendering import MultiCameraRenderer, mujoco_camera_params
from rvaf_sim.scene import TOOL_SITE, build_scene_spec

SIM_BOARD = Checkerboard(inner_corners=(7, 6), square=0.025)  # 8×7 squares, 200 × 175 mm
BOARD_MARGIN = 0.02  # metres of white around the squares (OpenCV wants about one square)
BOARD_STANDOFF = 0.03  # metres from the tool centre to the printed face, along tool z
BOARD_THICKNESS = 0.004  # metres
INK_DEPTH = 0.0002  # metres: the black squares stand this far proud of the white face
R_TOOL_BOARD = np.diag([1.0, -1.0, -1.0])
CALIBRATION_IMAGE_SIZE = (640, 480)  # (width, height): sharper corners than the rig's 128²


def board_pose_in_tool(
    board: Checkerboard = SIM_BOARD, standoff: float = BOARD_STANDOFF
) -> np.ndarray:
    """T_tool_board (4×4) of a board mounted as described in the module docstring."""
    centre = np.array([(board.cols - 1) * board.square / 2, (board.rows - 1) * board.square / 2])
    return make_transform(R_TOOL_BOARD, [-centre[0], centre[1], standoff])


def add_calibration_board(
    spec: mujoco.MjSpec,
    board: Checkerboard = SIM_BOARD,
    *,
    margin: float = BOARD_MARGIN,
    standoff: float = BOARD_STANDOFF,
    prefix: str = "calibration_board",
) -> np.ndarray:
    """Fix a checkerboard to the gripper in ``spec`` (before compiling); return T_tool_board."""
    if margin < 0 or standoff <= 0:
        raise ValueError(f"margin must be ≥ 0 and standoff > 0, got {margin}, {standoff}")
    site = spec.site(TOOL_SITE)
    if site is None:
        raise KeyError(f"the scene has no site {TOOL_SITE!r} to mount the board on")
    body = site.parent
    T_body_tool = make_transform(
        quat_to_matrix(quat_wxyz_to_xyzw(np.array(site.quat))), np.array(site.pos)
    )
    T_tool_board = board_pose_in_tool(board, standoff)
    T_body_board = T_body_tool @ T_tool_board
    quat = quat_xyzw_to_wxyz(matrix_to_quat(T_body_board[:3, :3])).tolist()

    colours = {"white": [0.95, 0.95, 0.95, 1.0], "black": [0.02, 0.02, 0.02, 1.0]}
    for colour, rgba in colours.items():  # matte: no highlight to wash out a corner
        material = spec.add_material(name=f"{prefix}_{colour}", rgba=rgba)
        material.specular = 0.0
        material.shininess = 0.0
        material.reflectance = 0.0

    def add_box(name: str, centre: np.ndarray, half: list[float], colour: str) -> None:
        # rgba repeated on the geom: the gripper body's childclass would otherwise paint it.
        body.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=(T_body_board[:3, :3] @ centre + T_body_board[:3, 3]).tolist(),
            quat=quat,
            size=half,
            material=f"{prefix}_{colour}",
            rgba=colours[colour],
            contype=0,
            conaffinity=0,
            density=0.0,
            group=0,
        )

    s = board.square
    outline = board.outline()
    low, high = outline[0, :2] - margin, outline[2, :2] + margin
    add_box(
        f"{prefix}_backing",
        np.array([*((low + high) / 2), INK_DEPTH + BOARD_THICKNESS / 2]),
        [*((high - low) / 2), BOARD_THICKNESS / 2],
        "white",
    )
    for b in range(board.rows + 1):
        for a in range(board.cols + 1):
            if board.square_is_black(a, b):
                add_box(
                    f"{prefix}_square_{a}_{b}",
                    np.array([(a - 0.5) * s, (b - 0.5) * s, INK_DEPTH]),
                    [s / 2, s / 2, INK_DEPTH],
                    "black",
                )
    return T_tool_board


@dataclass(frozen=True)
class SimulatedView:
    """One calibration view: the arm's joints, the tool pose from forward kinematics, the image."""

    joint_positions: np.ndarray  # (6,) radians
    T_base_tool: np.ndarray  # (4, 4) from ArmKinematics.forward, as a real robot reports it
    rgb: np.ndarray  # (H, W, 3) uint8


@dataclass(frozen=True)
class SimulatedViews:
    """Views of the board from one fixed camera, and the ground truth to check a calibration."""

    views: list[SimulatedView]
    camera: CameraParams  # the camera's true intrinsics and extrinsics (T_base_cam)
    T_tool_board: np.ndarray  # the board's true mount
    board: Checkerboard
    tried: int  # poses tried (unreachable or board not fully visible: the rest)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def aim_pose(
    camera: CameraParams,
    distance: float,
    offset: tuple[float, float],
    tilt: tuple[float, float],
    roll: float,
    board: Checkerboard = SIM_BOARD,
    standoff: float = BOARD_STANDOFF,
) -> np.ndarray:
    """T_base_tool that puts the board's centre ``distance`` m in front of ``camera`` (shifted by
    ``offset`` metres along the camera's x and y), facing it, then tilted by ``tilt`` (radians
    about the camera's x and y axes) and rolled by ``roll`` (radians about its optical axis)."""
    T_cam = camera.extrinsics
    x_cam, y_cam, z_cam = T_cam[:3, 0], T_cam[:3, 1], T_cam[:3, 2]
    centre = T_cam[:3, 3] + distance * z_cam + offset[0] * x_cam + offset[1] * y_cam
    # Facing the camera: tool z (the board's printed face normal) points back at the camera;
    # board x along the image's x, board y down the image (R_tool_board turns y and z).
    R_facing = np.column_stack([x_cam, -y_cam, -z_cam])
    turn = _rotation(x_cam, tilt[0]) @ _rotation(y_cam, tilt[1]) @ _rotation(z_cam, roll)
    R_base_tool = turn @ R_facing
    T_tool_board = board_pose_in_tool(board, standoff)
    grid_centre = np.array(
        [(board.cols - 1) * board.square / 2, (board.rows - 1) * board.square / 2, 0]
    )
    centre_in_tool = T_tool_board[:3, :3] @ grid_centre + T_tool_board[:3, 3]
    return make_transform(R_base_tool, centre - R_base_tool @ centre_in_tool)


def board_fully_in_view(
    T_base_tool: np.ndarray,
    camera: CameraParams,
    T_tool_board: np.ndarray,
    board: Checkerboard,
    *,
    margin_px: float = 12.0,
) -> bool:
    """Whether the board's squared area (plus ``margin_px``) projects inside the image, in front."""
    T_base_board = T_base_tool @ T_tool_board
    outline = board.outline() @ T_base_board[:3, :3].T + T_base_board[:3, 3]
    uv, z = project(outline, camera)
    return bool(
        np.all(z > 0)
        and np.all(uv >= margin_px)
        and np.all(uv[:, 0] <= camera.width - 1 - margin_px)
        and np.all(uv[:, 1] <= camera.height - 1 - margin_px)
    )


def build_calibration_scene(
    board: Checkerboard = SIM_BOARD,
) -> tuple[mujoco.MjModel, mujoco.MjData, np.ndarray]:
    """The shared scene (no task objects) with the board on the gripper: model, data and
    T_tool_board."""
    spec = build_scene_spec()
    T_tool_board = add_calibration_board(spec, board)
    model = spec.compile()
    return model, mujoco.MjData(model), T_tool_board


def simulated_calibration_views(
    camera: str = "front",
    count: int = 12,
    *,
    width: int = CALIBRATION_IMAGE_SIZE[0],
    height: int = CALIBRATION_IMAGE_SIZE[1],
    seed: int = 0,
    max_tilt_degrees: float = 25.0,
    max_roll_degrees: float = 30.0,
    distance_range: tuple[float, float] = (0.5, 0.7),
    board: Checkerboard = SIM_BOARD,
    kinematics: ArmKinematics | None = None,
    max_tries: int | None = None,
) -> SimulatedViews:
    """Up to ``count`` views of the board held in front of fixed ``camera`` (see the module
    docstring). Poses are random (``seed``) within the given ranges; unreachable poses and those
    where the board is not fully in the image or not detected are skipped."""
    if count < 1:
        raise ValueError(f"count must be positive, got {count}")
    if camera == "wrist":
        raise ValueError("the wrist camera rides on the gripper: it cannot see a board held there")
    kinematics = kinematics or ArmKinematics()
    model, data, T_tool_board = build_calibration_scene(board)
    arm_qpos = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
    mujoco.mj_forward(model, data)
    truth = mujoco_camera_params(model, data, camera, width, height)
    rng = np.random.default_rng(seed)
    tilt_max, roll_max = np.radians(max_tilt_degrees), np.radians(max_roll_degrees)
    # IK seed: elbow up over the table (solve_with_restarts adds its canonical seeds); each
    # solution seeds the next pose, so that the arm moves little between views.
    seed_q = np.array([np.pi, -2.0, 2.0, -np.pi / 2 + 0.3, -np.pi / 2, 0.0])
    views: list[SimulatedView] = []
    tried = 0
    max_tries = max_tries or 6 * count
    with MultiCameraRenderer(model, [camera], width, height) as renderer:
        while len(views) < count and tried < max_tries:
            tried += 1
            target = aim_pose(
                truth,
                distance=float(rng.uniform(*distance_range)),
                offset=tuple(rng.uniform(-0.05, 0.05, size=2)),
                tilt=tuple(rng.uniform(-tilt_max, tilt_max, size=2)),
                roll=float(rng.uniform(-roll_max, roll_max)),
                board=board,
            )
            if not board_fully_in_view(target, truth, T_tool_board, board):
                continue
            try:
                q = kinematics.solve_with_restarts(target, seed_q)
            except UnreachablePoseError:
                continue
            data.qpos[arm_qpos] = q
            mujoco.mj_forward(model, data)
            rgb = renderer.render(data)[camera].rgb
            try:
                detect_board(rgb, board)
            except CalibrationError:
                continue  # hidden behind the arm, or too oblique: a real operator would retry
            views.append(SimulatedView(q.copy(), kinematics.forward(q), rgb))
            seed_q = q
    return SimulatedViews(views, truth, T_tool_board, board, tried)
