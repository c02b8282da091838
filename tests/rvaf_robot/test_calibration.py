"""Checkerboard camera-to-robot calibration (``rvaf_robot.calibration``): the simulated front
camera is found where it is.

The views are test data from the simulator: the shared scene plus a board on the gripper
(``rvaf_sim.calibration_board``, tested in tests/rvaf_sim/test_calibration_board.py), the arm
posed through inverse kinematics, the front camera rendered at 640×480; ``calibrate_eye_to_hand``
must recover the camera's true extrinsics and the board's mount. Eye-in-hand is checked on
synthetic images (a board image warped by the exact homography of each view). Errors: blurred,
cropped, missing boards, too few or too alike views, bad intrinsics, and corrupted calibration
files.
"""

from __future__ import annotations

import json
import math
import os

import cv2
import numpy as np
import pytest

from rvaf_core.cameras import CameraParams, pinhole_intrinsics, project
from rvaf_core.geometry import invert_transform, make_transform
from rvaf_robot.calibration import (
    EYE_IN_HAND,
    EYE_TO_HAND,
    BoardBlurredError,
    BoardNotFoundError,
    BoardPartlyVisibleError,
    CalibrationFileError,
    CalibrationRejectedError,
    CameraCalibration,
    Checkerboard,
    TooFewViewsError,
)
from rvaf_robot.calibration import detection as detection_module
from rvaf_robot.calibration.detection import detect_board
from rvaf_robot.calibration.hand_eye import (
    calibrate_eye_in_hand,
    calibrate_eye_to_hand,
    rotation_spread_degrees,
)
from rvaf_robot.kinematics import pose_error
from rvaf_sim.calibration_board import (
    SIM_BOARD,
    simulated_calibration_views,
)

MAX_POSITION_ERROR = 0.003  # metres
MAX_ANGLE_ERROR = math.radians(0.3)


@pytest.fixture(scope="module")
def collected():
    views = simulated_calibration_views("front", 12, seed=0)
    assert len(views.views) >= 10, f"only {len(views.views)} usable views of {views.tried} tried"
    return views


@pytest.fixture(scope="module")
def pairs(collected):
    return [(view.T_base_tool, view.rgb) for view in collected.views]


@pytest.fixture(scope="module")
def result(collected, pairs):
    return calibrate_eye_to_hand(pairs, collected.board, collected.camera.intrinsics)


# ---------------------------------------------------------------------------- the board


def test_board_rules() -> None:
    board = Checkerboard((7, 6), 0.025)
    points = board.object_points()
    assert points.shape == (42, 3)
    np.testing.assert_allclose(points[1], [0.025, 0.0, 0.0])  # along a row first: x grows
    np.testing.assert_allclose(points[7], [0.0, 0.025, 0.0])
    assert board.square_is_black(0, 0)
    assert not board.square_is_black(1, 0)
    with pytest.raises(ValueError, match="cols \\+ rows must be odd"):
        Checkerboard((7, 5), 0.025)
    with pytest.raises(ValueError, match="metres"):
        Checkerboard((7, 6), 25)
    with pytest.raises(ValueError, match="two integers"):
        Checkerboard((7.0, 6), 0.025)


# ---------------------------------------------------------------------------- eye-to-hand


def test_eye_to_hand_recovers_the_front_camera(collected, result) -> None:
    position_error, angle_error = pose_error(result.T_base_cam, collected.camera.extrinsics)
    assert position_error <= MAX_POSITION_ERROR, f"{1000 * position_error:.2f} mm"
    assert angle_error <= MAX_ANGLE_ERROR, f"{math.degrees(angle_error):.3f}°"
    board_position, board_angle = pose_error(result.T_tool_board, collected.T_tool_board)
    assert board_position <= MAX_POSITION_ERROR, f"board {1000 * board_position:.2f} mm"
    assert board_angle <= MAX_ANGLE_ERROR, f"board {math.degrees(board_angle):.3f}°"
    assert result.rms_px <= 0.5
    assert result.initial_rms_px <= 1.0  # calibrateHandEye's closed form, before refinement
    assert result.max_px >= result.rms_px
    assert result.views == len(collected.views)
    assert result.mode == EYE_TO_HAND
    print(
        f"\neye-to-hand, {result.views} views: camera {1000 * position_error:.3f} mm "
        f"{math.degrees(angle_error):.4f}°, board {1000 * board_position:.3f} mm "
        f"{math.degrees(board_angle):.4f}°, reprojection RMS {result.rms_px:.3f} px max "
        f"{result.max_px:.3f} px (before refinement {result.initial_rms_px:.3f} px)"
    )


def test_detected_corners_are_the_projected_board_corners(collected) -> None:
    """Corner 0 is the board frame's origin in every view (the ordering is not flipped)."""
    for view in collected.views[:4]:
        detection = detect_board(view.rgb, collected.board)
        T = view.T_base_tool @ collected.T_tool_board
        points = collected.board.object_points() @ T[:3, :3].T + T[:3, 3]
        uv, _ = project(points, collected.camera)
        distance = np.linalg.norm(detection.corners - uv, axis=-1)
        assert distance.max() < 2.0  # a flipped or shifted order is off by a square, ≈ 20 px
        assert np.sqrt(np.mean(distance**2)) < 0.3


def test_wrong_intrinsics_are_refused_with_the_numbers(collected, pairs) -> None:
    K = collected.camera.intrinsics.copy()
    K[0, 0] *= 1.1  # the pixel aspect wrong by 10 %: no camera pose can explain the corners
    with pytest.raises(CalibrationRejectedError, match=r"RMS reprojection error \d+\.\d+ px > 1"):
        calibrate_eye_to_hand(pairs, collected.board, K)


def test_a_view_with_a_wrong_arm_pose_is_refused(collected, pairs) -> None:
    bad = list(pairs)
    T = bad[3][0].copy()
    T[:3, 3] += [0.01, 0.0, 0.0]  # the picture was taken 1 cm from where the arm reports
    bad[3] = (T, bad[3][1])
    with pytest.raises(CalibrationRejectedError, match="worst view 3") as caught:
        calibrate_eye_to_hand(bad, collected.board, collected.camera.intrinsics)
    assert caught.value.result.rms_px > 1.0


def test_too_few_views_are_refused(collected, pairs) -> None:
    with pytest.raises(TooFewViewsError, match="4 view\\(s\\) given, at least 5"):
        calibrate_eye_to_hand(pairs[:4], collected.board, collected.camera.intrinsics)


def test_views_without_rotation_are_refused(collected, pairs) -> None:
    T0, image = pairs[0]
    shifted = []
    for k in range(6):  # the same orientation, moved: hand-eye is underdetermined
        T = T0.copy()
        T[:3, 3] += [0.01 * k, -0.01 * k, 0.005 * k]
        shifted.append((T, image))
    assert rotation_spread_degrees([T for T, _ in shifted]) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(TooFewViewsError, match="rotations between the 6 views are too alike"):
        calibrate_eye_to_hand(shifted, collected.board, collected.camera.intrinsics)


# ---------------------------------------------------------------------------- detection


def test_a_blurred_board_is_refused(collected, pairs) -> None:
    rgb = collected.views[0].rgb
    detect_board(rgb, collected.board)  # sharp: found
    blurred = cv2.GaussianBlur(rgb, (0, 0), 4.0)  # still found, edges too wide
    with pytest.raises(BoardBlurredError, match="mean edge width"):
        detect_board(blurred, collected.board)
    very_blurred = cv2.GaussianBlur(rgb, (0, 0), 12.0)  # no longer found at all
    with pytest.raises(BoardBlurredError, match="no 7×6 board found and the image is blurred"):
        detect_board(very_blurred, collected.board)
    views = list(pairs[:6])
    views[2] = (views[2][0], blurred)
    with pytest.raises(BoardBlurredError, match=r"^view 2: "):
        calibrate_eye_to_hand(views, collected.board, collected.camera.intrinsics)


def test_a_cropped_board_is_partly_visible(collected) -> None:
    rgb = collected.views[0].rgb
    corners = detect_board(rgb, collected.board).corners
    u_min, u_max = corners[:, 0].min(), corners[:, 0].max()
    # Right of the last column of corners but through the outer squares.
    at_the_edge = np.ascontiguousarray(rgb[:, : int(u_max) + 8])
    with pytest.raises(BoardPartlyVisibleError, match="outer squares reach the image border"):
        detect_board(at_the_edge, collected.board)
    # About half the board cut away: only a smaller grid of corners is left.
    half = np.ascontiguousarray(rgb[:, : int(u_min + 0.6 * (u_max - u_min))])
    with pytest.raises(BoardPartlyVisibleError, match="only part of the 7×6 board"):
        detect_board(half, collected.board)


def test_no_board_is_not_found(collected) -> None:
    rgb = collected.views[0].rgb
    corners = detect_board(rgb, collected.board).corners
    right = int(corners[:, 0].max()) + 80  # everything right of the board
    with pytest.raises(BoardNotFoundError, match="no 7×6 checkerboard found") as caught:
        detect_board(np.ascontiguousarray(rgb[:, right:]), collected.board)
    assert type(caught.value) is BoardNotFoundError


def test_a_grid_shifted_onto_the_margin_is_refused(collected, monkeypatch) -> None:
    """A detector result one square off (a row of corners on the board's outer edge) does not
    match the board's colours: refused rather than used."""
    board = collected.board
    rgb = collected.views[0].rgb
    true = detect_board(rgb, board).corners
    H, _ = cv2.findHomography(board.object_points()[:, :2], true)
    shifted_xy = board.object_points()[:, :2] + [board.square, 0.0]
    shifted = cv2.perspectiveTransform(shifted_xy[None], H)[0]
    monkeypatch.setattr(detection_module, "_candidates", lambda gray, pattern: iter([shifted]))
    with pytest.raises(BoardNotFoundError, match="squares do not match the board"):
        detect_board(rgb, board)


# ---------------------------------------------------------------------------- eye-in-hand


def _board_texture(board: Checkerboard, margin: float, pixels_per_metre: float):
    """A gray image of the board (white margin) and its texture-pixel → board-metre matrix."""
    s = board.square
    x0, y0 = -s - margin, -s - margin
    width = round(((board.cols + 1) * s + 2 * margin) * pixels_per_metre)
    height = round(((board.rows + 1) * s + 2 * margin) * pixels_per_metre)
    v, u = np.mgrid[0:height, 0:width]
    x = x0 + (u + 0.5) / pixels_per_metre
    y = y0 + (v + 0.5) / pixels_per_metre
    a = np.floor(x / s).astype(int) + 1  # square index as in Checkerboard.square_is_black
    b = np.floor(y / s).astype(int) + 1
    inside = (a >= 0) & (a <= board.cols) & (b >= 0) & (b <= board.rows)
    texture = np.where(inside & ((a + b) % 2 == 0), 20, 235).astype(np.uint8)
    to_board = np.array(
        [
            [1 / pixels_per_metre, 0, x0 + 0.5 / pixels_per_metre],
            [0, 1 / pixels_per_metre, y0 + 0.5 / pixels_per_metre],
            [0, 0, 1],
        ]
    )
    return texture, to_board


def _synthetic_view(texture, to_board, K, T_cam_board, size) -> np.ndarray:
    """RGB image of the board seen from T_cam_board, rendered at 2× and area-averaged."""
    upsample = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]])  # big = 2·small + 0.5
    H_board = K @ T_cam_board[:3][:, [0, 1, 3]]  # board plane (x, y, 1) → pixels
    H = upsample @ H_board @ to_board
    big = cv2.warpPerspective(
        texture, H, (2 * size[0], 2 * size[1]), flags=cv2.INTER_LINEAR, borderValue=90
    )
    small = cv2.resize(big, size, interpolation=cv2.INTER_AREA)
    return np.repeat(small[:, :, None], 3, axis=2)


def _look_at(position: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """T_base_cam (OpenCV axes) of a camera at ``position`` looking at ``target``, rolled by
    ``roll`` radians about its optical axis."""
    z = (target - position) / np.linalg.norm(target - position)
    x = np.cross(z, [1.0, 0.0, 0.0])  # not parallel: the camera looks mostly down
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(roll), math.sin(roll)
    R = np.column_stack([x, y, z]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return make_transform(R, position)


def test_eye_in_hand_on_synthetic_views() -> None:
    board = SIM_BOARD
    size = (640, 480)
    K = pinhole_intrinsics(60.0, *size)
    camera = CameraParams("wrist", *size, K, np.eye(4))
    rotation = cv2.Rodrigues(np.array([0.03, -0.02, 0.05]))[0]
    T_tool_cam = make_transform(rotation, [0.01, -0.06, -0.10])  # a wrist mount, slightly off
    centre = np.array([(board.cols - 1) * board.square / 2, (board.rows - 1) * board.square / 2])
    T_base_board = make_transform(np.diag([1.0, -1.0, -1.0]), [0.5 - centre[0], centre[1], 0.0])
    target = np.array([0.5, 0.0, 0.0])
    texture, to_board = _board_texture(board, 0.02, 4000.0)
    rng = np.random.default_rng(5)
    views = []
    while len(views) < 8:
        position = target + np.array([*rng.uniform(-0.15, 0.15, 2), rng.uniform(0.3, 0.45)])
        aim = target + np.array([*rng.uniform(-0.02, 0.02, 2), 0.0])
        T_base_cam = _look_at(position, aim, roll=rng.uniform(-0.6, 0.6))
        T_cam_board = invert_transform(T_base_cam) @ T_base_board
        outline = board.outline() @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
        uv, _ = project(outline, camera)
        if uv.min() < 15 or uv[:, 0].max() > size[0] - 15 or uv[:, 1].max() > size[1] - 15:
            continue
        image = _synthetic_view(texture, to_board, K, T_cam_board, size)
        views.append((T_base_cam @ invert_transform(T_tool_cam), image))
    solved = calibrate_eye_in_hand(views, board, K)
    assert solved.mode == EYE_IN_HAND
    position_error, angle_error = pose_error(solved.T_tool_cam, T_tool_cam)
    assert position_error <= 0.001, f"{1000 * position_error:.3f} mm"
    assert angle_error <= math.radians(0.1), f"{math.degrees(angle_error):.4f}°"
    board_position, _ = pose_error(solved.T_base_board, T_base_board)
    assert board_position <= 0.001
    assert solved.rms_px <= 0.3
    assert solved.initial_rms_px <= 1.0
    with pytest.raises(AttributeError, match="eye_to_hand"):
        _ = solved.T_base_cam
    calibration = solved.to_calibration("wrist", created=0.0)
    T_base_tool = views[0][0]
    params = calibration.camera_params(T_base_tool)
    np.testing.assert_allclose(params.extrinsics, T_base_tool @ solved.T_tool_cam)
    print(
        f"\neye-in-hand (synthetic), {solved.views} views: {1000 * position_error:.3f} mm "
        f"{math.degrees(angle_error):.4f}°, RMS {solved.rms_px:.3f} px"
    )


# ---------------------------------------------------------------------------- the file


def test_result_file_round_trip(collected, result, tmp_path) -> None:
    calibration = result.to_calibration("front", created=1_767_225_600.0)
    path = calibration.save(tmp_path / "calibration.json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]  # no temp left
    data = json.loads(path.read_text())
    assert data["format"] == "rvaf-camera-calibration"
    assert data["version"] == 1
    assert np.array(data["T_base_cam"]).shape == (4, 4)
    loaded = CameraCalibration.load(path)
    np.testing.assert_array_equal(loaded.T_base_cam, result.T_base_cam)
    np.testing.assert_array_equal(loaded.board_pose, result.T_tool_board)
    np.testing.assert_array_equal(loaded.intrinsics, collected.camera.intrinsics)
    assert (loaded.camera, loaded.width, loaded.height) == ("front", 640, 480)
    assert loaded.rms_px == result.rms_px
    assert loaded.views == result.views
    assert loaded.board == collected.board
    params = loaded.camera_params()
    assert isinstance(params, CameraParams)
    np.testing.assert_array_equal(params.extrinsics, result.T_base_cam)


def test_a_failed_write_leaves_the_old_file(result, tmp_path, monkeypatch) -> None:
    path = result.to_calibration("front", created=1.0).save(tmp_path / "calibration.json")
    before = path.read_text()

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        result.to_calibration("front", created=2.0).save(path)
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda d: d.update(version=2), "unsupported version 2"),
        (lambda d: d.update(format="something-else"), "format must be"),
        (lambda d: d.pop("T_base_cam"), r"missing field\(s\) \['T_base_cam'\]"),
        (lambda d: d.update(mode="sideways"), "mode must be one of"),
        (
            lambda d: d["T_base_cam"][0].__setitem__(0, d["T_base_cam"][0][0] * 1.05),
            "T_base_cam must be a rigid 4×4 transform: its rotation is not orthonormal",
        ),
        (lambda d: d["T_base_cam"][3].__setitem__(0, 0.5), "T_base_cam .* its last row is"),
        (lambda d: d.update(T_base_cam=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]), "4×4"),
        (lambda d: d["intrinsics"][0].__setitem__(0, -1.0), "fx, fy > 0"),
        (lambda d: d.update(rms_reprojection_px=float("nan")), "rms_reprojection_px"),
        (lambda d: d.update(views=0), "views must be a positive integer"),
        (lambda d: d.update(board={"inner_corners": [7, 5], "square": 0.025}), "board: "),
    ],
)
def test_corrupted_files_are_refused_clearly(result, tmp_path, corrupt, message) -> None:
    data = result.to_calibration("front", created=1.0).to_json()
    corrupt(data)
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFileError, match=message) as caught:
        CameraCalibration.load(path)
    assert str(path) in str(caught.value)


def test_a_truncated_file_is_refused(result, tmp_path) -> None:
    path = result.to_calibration("front", created=1.0).save(tmp_path / "calibration.json")
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(CalibrationFileError, match=r"not valid JSON .*truncated"):
        CameraCalibration.load(path)
    with pytest.raises(CalibrationFileError, match="cannot read"):
        CameraCalibration.load(tmp_path / "missing.json")


def test_a_camera_node_stamps_its_frames_with_the_calibration(result, tmp_path) -> None:
    """The calibration file is what the bridge carries: a camera node publishing through
    CameraPublisher delivers frames whose K and T_base_cam are the file's."""
    import time

    from rvaf_robot.bridge.camera_publisher import CameraPublisher
    from rvaf_robot.bridge.keys import RobotKeys
    from rvaf_robot.bridge.observer import CameraObserver
    from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session

    calibration = CameraCalibration.load(result.to_calibration("front").save(tmp_path / "c.json"))
    keys, endpoint = RobotKeys("lab"), free_loopback_endpoint()
    node, client = open_session(BridgeConfig.server(endpoint)), None
    try:
        client = open_session(BridgeConfig.client(endpoint))
        observer = CameraObserver(client, keys, ("front",))
        publisher = CameraPublisher(node, keys, calibration)
        time.sleep(0.3)
        h, w = calibration.height, calibration.width
        rgb = np.zeros((h, w, 3), np.uint8)
        depth = np.full((h, w), 0.8, np.float32)
        publisher.publish(rgb, depth, time.time())
        frame, _ = observer.frames_after(0.0, 2.0)["front"]
        np.testing.assert_allclose(frame.camera.extrinsics, result.T_base_cam)
        np.testing.assert_allclose(frame.camera.intrinsics, calibration.intrinsics)
        with pytest.raises(ValueError, match="NaN"):
            publisher.publish(rgb, np.full((h, w), np.nan, np.float32), time.time())
        publisher.close()
        observer.close()
    finally:
        if client is not None:
            client.close()
        node.close()
