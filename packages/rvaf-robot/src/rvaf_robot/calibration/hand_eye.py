"""Hand-eye calibration with a checkerboard: where a camera is relative to the robot.

Two set-ups, one machinery:

* eye-to-hand (``calibrate_eye_to_hand``): the camera is fixed in the cell and the gripper
  holds the board rigidly; unknowns T_base_cam and T_tool_board.
* eye-in-hand (``calibrate_eye_in_hand``): the camera rides on the wrist and the board lies
  fixed on the table; unknowns T_tool_cam and T_base_board.

A view is ``(T_base_tool, image)``: the tool pose from the arm's forward kinematics (4×4, base
frame, metres) when the image was taken, with the arm at rest. Per view the board's corners are
found (``detection.detect_board``) and its pose in the camera, T_cam_board, is solved by
``cv2.solvePnP`` (IPPE for planar targets, then Levenberg–Marquardt) with the camera's own
intrinsics K (a bridge camera frame carries K) and distortion. ``cv2.calibrateHandEye`` combines
the views into a first estimate; a joint least-squares refinement of both unknowns over the
reprojection error of every corner of every view gives the final estimate, and the same error,
RMS and maximum in pixels, validates it. Refused with ``CalibrationError`` subclasses, numbers
in the message: fewer than ``min_views`` views, arm rotations between views that do not span at
least two axes by ``min_rotation_degrees`` (hand-eye is degenerate for pure translations or a
single rotation axis), a board not found in some view, and an RMS reprojection error above
``max_rms_px`` (the rejected result rides on the exception as ``error.result``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

from rvaf_robot.extras import MissingExtraError

try:
    import cv2
except ImportError as error:
    raise MissingExtraError("calibration", "rvaf_robot.calibration.hand_eye", error) from error
import numpy as np

from rvaf_core.geometry import (
    RigidTransformError,
    check_rigid_transform,
    invert_transform,
    make_transform,
)
from rvaf_robot.calibration.board import Checkerboard
from rvaf_robot.calibration.detection import detect_board
from rvaf_robot.calibration.errors import (
    CalibrationError,
    CalibrationRejectedError,
    TooFewViewsError,
)
from rvaf_robot.calibration.modes import EYE_IN_HAND, EYE_TO_HAND
from rvaf_robot.calibration.result import CameraCalibration

MIN_VIEWS = 5
MAX_RMS_PX = 1.0  # pixels: refuse a calibration whose corners reproject worse than this (RMS)
MIN_ROTATION_DEGREES = 5.0  # spread of the arm's rotations about their second axis (below)
REFINE_ITERATIONS = 50


@dataclass(frozen=True)
class HandEyeResult:
    """The solved camera and board poses and how well they explain every corner."""

    mode: str  # "eye_to_hand" or "eye_in_hand"
    camera_pose: np.ndarray  # 4×4: T_base_cam (eye-to-hand) or T_tool_cam (eye-in-hand)
    board_pose: np.ndarray  # 4×4: T_tool_board (eye-to-hand) or T_base_board (eye-in-hand)
    board: Checkerboard
    intrinsics: np.ndarray  # (3, 3) K used, pixels
    distortion: np.ndarray  # OpenCV distortion coefficients used (zeros: none)
    image_size: tuple[int, int]  # (width, height)
    rms_px: float  # RMS reprojection error of all corners of all views, pixels
    max_px: float  # largest reprojection error of one corner, pixels
    view_rms_px: tuple[float, ...]  # RMS per view, pixels
    initial_rms_px: float  # the same RMS at calibrateHandEye's estimate, before refinement
    rotation_spread_degrees: float  # see rotation_spread_degrees()

    @property
    def views(self) -> int:
        return len(self.view_rms_px)

    def _pose(self, name: str, mode: str, value: np.ndarray) -> np.ndarray:
        if self.mode != mode:
            raise AttributeError(f"{name} is solved by {mode} calibration, this is {self.mode}")
        return value

    @property
    def T_base_cam(self) -> np.ndarray:  # noqa: N802 (the T_a_b notation)
        return self._pose("T_base_cam", EYE_TO_HAND, self.camera_pose)

    @property
    def T_tool_board(self) -> np.ndarray:  # noqa: N802 (the T_a_b notation)
        return self._pose("T_tool_board", EYE_TO_HAND, self.board_pose)

    @property
    def T_tool_cam(self) -> np.ndarray:  # noqa: N802 (the T_a_b notation)
        return self._pose("T_tool_cam", EYE_IN_HAND, self.camera_pose)

    @property
    def T_base_board(self) -> np.ndarray:  # noqa: N802 (the T_a_b notation)
        return self._pose("T_base_board", EYE_IN_HAND, self.board_pose)

    def to_calibration(self, camera: str, *, created: float | None = None) -> CameraCalibration:
        """The result as a ``CameraCalibration`` (the file format) for camera ``camera``."""
        return CameraCalibration(
            camera=camera,
            width=self.image_size[0],
            height=self.image_size[1],
            intrinsics=self.intrinsics,
            distortion=self.distortion,
            mode=self.mode,
            camera_pose=self.camera_pose,
            board_pose=self.board_pose,
            board=self.board,
            rms_px=self.rms_px,
            max_px=self.max_px,
            views=self.views,
            created=time.time() if created is None else created,
        )


def calibrate_eye_to_hand(
    views: Sequence[tuple[np.ndarray, np.ndarray]],
    board: Checkerboard,
    intrinsics: np.ndarray,
    distortion: np.ndarray | None = None,
    *,
    max_rms_px: float = MAX_RMS_PX,
    min_views: int = MIN_VIEWS,
    min_rotation_degrees: float = MIN_ROTATION_DEGREES,
) -> HandEyeResult:
    """Fixed camera, board held by the gripper: solve T_base_cam and T_tool_board.

    ``views``: (T_base_tool, RGB image) pairs; ``intrinsics``: K (3×3, pixels) of the images;
    ``distortion``: OpenCV coefficients (None: an ideal pinhole). Refusal thresholds as in the
    module docstring.
    """
    # The views satisfy, for every i (both unknowns constant):
    #     T_base_tool_i · T_tool_board = T_base_cam · T_cam_board_i
    # cv2.calibrateHandEye solves the eye-in-hand problem: given gripper→base poses G_i and
    # target→camera poses C_i it finds the constant X = T_gripper_cam such that
    #     G_i · X · C_i = T_base_target   (the same for all i).
    # Rearranged, ours reads  T_base_tool_i⁻¹ · T_base_cam · T_cam_board_i = T_tool_board,
    # which is that equation with G_i = T_base_tool_i⁻¹ (the base seen from the tool: the
    # "gripper" that moves is the robot base, in the frame of the board-holding tool), X =
    # T_base_cam and the constant right-hand side T_tool_board. So we feed the inverted
    # base→tool poses and read its "cam2gripper" output as T_base_cam.
    return _calibrate(
        EYE_TO_HAND,
        views,
        board,
        intrinsics,
        distortion,
        max_rms_px,
        min_views,
        min_rotation_degrees,
    )


def calibrate_eye_in_hand(
    views: Sequence[tuple[np.ndarray, np.ndarray]],
    board: Checkerboard,
    intrinsics: np.ndarray,
    distortion: np.ndarray | None = None,
    *,
    max_rms_px: float = MAX_RMS_PX,
    min_views: int = MIN_VIEWS,
    min_rotation_degrees: float = MIN_ROTATION_DEGREES,
) -> HandEyeResult:
    """Camera on the wrist, board fixed in the cell: solve T_tool_cam and T_base_board.

    The views satisfy T_base_tool_i · T_tool_cam · T_cam_board_i = T_base_board, which is
    ``cv2.calibrateHandEye``'s own equation with G_i = T_base_tool_i as given.
    """
    return _calibrate(
        EYE_IN_HAND,
        views,
        board,
        intrinsics,
        distortion,
        max_rms_px,
        min_views,
        min_rotation_degrees,
    )


def rotation_spread_degrees(poses: Sequence[np.ndarray]) -> float:
    """How well the rotations of ``poses`` (4×4 T_base_tool) excite two rotation axes, degrees.

    For every pair of views the relative rotation R_i⁻¹·R_j as a rotation vector ω_ij (degrees,
    in the tool frame); the result is √λ₂ of the mean of ω·ωᵀ, the RMS rotation about the
    second principal axis. It is 0 for pure translations or rotations about one axis only, the
    motions that leave the hand-eye problem underdetermined.
    """
    vectors = []
    for T_i, T_j in combinations(poses, 2):
        rvec, _ = cv2.Rodrigues(T_i[:3, :3].T @ T_j[:3, :3])
        vectors.append(np.degrees(rvec.ravel()))
    if len(vectors) < 2:
        return 0.0
    stacked = np.array(vectors)
    eigenvalues = np.linalg.eigvalsh(stacked.T @ stacked / len(stacked))  # ascending
    return float(np.sqrt(max(eigenvalues[1], 0.0)))


def _rigid(T: np.ndarray, what: str) -> np.ndarray:
    try:
        return check_rigid_transform(T, what)
    except RigidTransformError as error:
        raise CalibrationError(str(error)) from None


def _transform(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return make_transform(R, np.asarray(tvec, dtype=np.float64).ravel())


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1.0, 1.0, -1.0]) @ Vt
    return R


def _solve_board_pose(
    object_points: np.ndarray, corners: np.ndarray, K: np.ndarray, dist: np.ndarray
) -> np.ndarray:
    """T_cam_board of one view: IPPE (planar) then Levenberg–Marquardt on all corners."""
    ok, rvec, tvec = cv2.solvePnP(object_points, corners, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("solvePnP found no board pose")
    rvec, tvec = cv2.solvePnPRefineLM(object_points, corners, K, dist, rvec, tvec)
    return _transform(rvec, tvec)


class _Problem:
    """Corners of every view and the model T_cam_board_i = X⁻¹ · M_i · Y that predicts them."""

    def __init__(self, motions, object_points, corners, K, dist) -> None:
        self.motions = motions  # M_i: T_base_tool_i (eye-to-hand) or its inverse (eye-in-hand)
        self.object_points = object_points
        self.corners = corners  # (views, N, 2)
        self.K = K
        self.dist = dist

    def errors(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """(views, N, 2) projected minus detected corners, pixels."""
        X_inv = invert_transform(X)
        out = np.empty_like(self.corners)
        for i, M in enumerate(self.motions):
            C = X_inv @ M @ Y
            rvec, _ = cv2.Rodrigues(C[:3, :3])
            projected, _ = cv2.projectPoints(self.object_points, rvec, C[:3, 3], self.K, self.dist)
            out[i] = projected.reshape(-1, 2) - self.corners[i]
        return out

    @staticmethod
    def perturb(X: np.ndarray, Y: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both poses moved by a 12-vector (rotation vector, translation) each, in their own
        (right-hand) frame."""
        return X @ _transform(delta[0:3], delta[3:6]), Y @ _transform(delta[6:9], delta[9:12])

    def refine(self, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Levenberg–Marquardt on the squared reprojection error (central-difference Jacobian)."""
        residual = self.errors(X, Y).ravel()
        cost = float(residual @ residual)
        damping = 1e-3
        step = 1e-6  # radians and metres
        for _ in range(REFINE_ITERATIONS):
            jacobian = np.empty((residual.size, 12))
            for k in range(12):
                delta = np.zeros(12)
                delta[k] = step
                plus = self.errors(*self.perturb(X, Y, delta)).ravel()
                minus = self.errors(*self.perturb(X, Y, -delta)).ravel()
                jacobian[:, k] = (plus - minus) / (2 * step)
            normal = jacobian.T @ jacobian
            gradient = jacobian.T @ residual
            improved = done = False
            while damping < 1e8:
                lhs = normal + damping * np.diag(np.diag(normal) + 1e-12)
                delta = np.linalg.solve(lhs, -gradient)
                X_new, Y_new = self.perturb(X, Y, delta)
                new_residual = self.errors(X_new, Y_new).ravel()
                new_cost = float(new_residual @ new_residual)
                if new_cost < cost:
                    improved = True
                    done = cost - new_cost < 1e-12 * max(cost, 1e-12)
                    X, Y, residual, cost = X_new, Y_new, new_residual, new_cost
                    damping = max(damping / 3.0, 1e-9)
                    break
                damping *= 4.0
            if not improved or done:
                break
        X[:3, :3] = _nearest_rotation(X[:3, :3])
        Y[:3, :3] = _nearest_rotation(Y[:3, :3])
        return X, Y


def _calibrate(
    mode: str,
    views: Sequence[tuple[np.ndarray, np.ndarray]],
    board: Checkerboard,
    intrinsics: np.ndarray,
    distortion: np.ndarray | None,
    max_rms_px: float,
    min_views: int,
    min_rotation_degrees: float,
) -> HandEyeResult:
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f"intrinsics must be a finite 3×3 K with fx, fy > 0, got {K}")
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64).ravel()
    if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
        raise CalibrationError(f"distortion must hold 4, 5, 8, 12 or 14 finite values, got {dist}")
    views = list(views)
    if len(views) < min_views:
        raise TooFewViewsError(
            f"{len(views)} view(s) given, at least {min_views} are needed (more is better: "
            "10–15 with the board tilted differently in each)"
        )

    tool_poses = [_rigid(T, f"view {index}: T_base_tool") for index, (T, _) in enumerate(views)]
    spread = rotation_spread_degrees(tool_poses)
    if spread < min_rotation_degrees:
        raise TooFewViewsError(
            f"the arm's rotations between the {len(views)} views are too alike: spread about "
            f"the second rotation axis {spread:.1f}° < {min_rotation_degrees}° (tilt the board "
            "about different axes from view to view)"
        )

    corners, image_size = [], None
    for index, (_, image) in enumerate(views):
        try:
            detection = detect_board(image, board)
        except CalibrationError as error:
            raise type(error)(f"view {index}: {error}") from error
        if image_size is not None and detection.image_size != image_size:
            raise CalibrationError(
                f"view {index}: image size {detection.image_size} differs from view 0's "
                f"{image_size}; all views must come from the same camera stream"
            )
        image_size = detection.image_size
        corners.append(detection.corners)
    width, height = image_size
    if not (0.0 < K[0, 2] < width and 0.0 < K[1, 2] < height):
        raise CalibrationError(
            f"the principal point ({K[0, 2]:.1f}, {K[1, 2]:.1f}) px lies outside the "
            f"{width}×{height} images: K belongs to another resolution"
        )

    object_points = board.object_points()
    board_in_camera = [_solve_board_pose(object_points, c, K, dist) for c in corners]
    motions = [T if mode == EYE_TO_HAND else invert_transform(T) for T in tool_poses]
    # calibrateHandEye's G_i ("gripper to base") is M_i⁻¹: see calibrate_eye_to_hand.
    moving = [invert_transform(M) for M in motions]
    R_cam, t_cam = cv2.calibrateHandEye(
        [G[:3, :3] for G in moving],
        [G[:3, 3].reshape(3, 1) for G in moving],
        [C[:3, :3] for C in board_in_camera],
        [C[:3, 3].reshape(3, 1) for C in board_in_camera],
        method=cv2.CALIB_HAND_EYE_PARK,
    )
    X = make_transform(_nearest_rotation(R_cam), t_cam.ravel())
    # The board's pose from every view, Y_i = M_i⁻¹ · X · C_i, averaged.
    boards = [invert_transform(M) @ X @ C for M, C in zip(motions, board_in_camera, strict=True)]
    Y = make_transform(
        _nearest_rotation(np.mean([B[:3, :3] for B in boards], axis=0)),
        np.mean([B[:3, 3] for B in boards], axis=0),
    )

    problem = _Problem(motions, object_points, np.array(corners), K, dist)
    initial = np.linalg.norm(problem.errors(X, Y), axis=-1)
    X, Y = problem.refine(X, Y)
    errors = np.linalg.norm(problem.errors(X, Y), axis=-1)  # (views, N) pixels
    result = HandEyeResult(
        mode=mode,
        camera_pose=X,
        board_pose=Y,
        board=board,
        intrinsics=K,
        distortion=dist,
        image_size=image_size,
        rms_px=float(np.sqrt(np.mean(errors**2))),
        max_px=float(errors.max()),
        view_rms_px=tuple(float(v) for v in np.sqrt(np.mean(errors**2, axis=1))),
        initial_rms_px=float(np.sqrt(np.mean(initial**2))),
        rotation_spread_degrees=spread,
    )
    if not result.rms_px <= max_rms_px:
        worst = int(np.argmax(result.view_rms_px))
        raise CalibrationRejectedError(
            f"RMS reprojection error {result.rms_px:.3f} px > {max_rms_px} px (max "
            f"{result.max_px:.2f} px; worst view {worst} at {result.view_rms_px[worst]:.2f} px "
            f"RMS): check K, that the board is rigid in the gripper, and that every image was "
            "taken with the arm at rest",
            result,
        )
    return result
