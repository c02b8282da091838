"""``rvaf calibrate``: calibrate a fixed camera to the robot base with a checkerboard."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    import numpy as np

    from rvaf_robot.calibration import Checkerboard
    from rvaf_robot.kinematics import ArmKinematics
    from rvaf_robot.robot_config import RobotConfig


def calibrate_command(
    robot: Annotated[
        str, typer.Option("--robot", help="'sim', or a robot JSON file (views taken by hand).")
    ] = "sim",
    camera: Annotated[
        str, typer.Option("--camera", help="Fixed camera to calibrate (eye-to-hand).")
    ] = "front",
    views: Annotated[int, typer.Option("--views", min=5, help="Board poses to use.")] = 12,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Calibration file to write (JSON).")
    ] = Path("calibration.json"),
    max_rms: Annotated[
        float,
        typer.Option("--max-rms", min=0.0, help="Refuse above this RMS reprojection error, px."),
    ] = 1.0,
    width: Annotated[int, typer.Option("--width", min=64, help="Sim only: image width.")] = 640,
    height: Annotated[int, typer.Option("--height", min=48, help="Sim only: image height.")] = 480,
    seed: Annotated[int, typer.Option("--seed", help="Sim only: seed of the board poses.")] = 0,
    board_corners: Annotated[
        tuple[int, int],
        typer.Option(
            "--board-corners",
            help="Inner corners of the board (cols rows; cols + rows odd); in simulation the "
            "board fixed to the gripper is made to this size.",
        ),
    ] = (7, 6),
    square: Annotated[
        float, typer.Option("--square", help="Side of one square, metres (sim: likewise).")
    ] = 0.025,
) -> None:
    """Calibrate a fixed camera to the robot base with a checkerboard held by the gripper.

    Prints the camera's pose and reprojection error and writes the calibration file. With
    --robot sim the simulator runs in this process, not over the bridge (the bridge's simulated
    robot has no board yet): the scene gets a checkerboard of --board-corners and --square
    fixed to the gripper, the arm is posed by inverse kinematics (joint positions set directly,
    no motion) so that the board faces the camera from varied angles, and the camera is
    rendered at --width × --height.
    With a robot file, the arm (board in the gripper) is moved by hand between views and each
    view is taken when you press Enter, over the bridge.
    """
    from rvaf_cli.errors import fail, refused
    from rvaf_cli.output_checks import OutputPathError, check_output_file
    from rvaf_robot.calibration import Checkerboard, InvalidBoardError

    # The board and --out are checked before anything runs (the simulated views take seconds,
    # the real ones a person's time), in both modes.
    try:
        board = Checkerboard(inner_corners=board_corners, square=square)
    except InvalidBoardError as error:
        fail(f"--board-corners {board_corners[0]} {board_corners[1]} --square {square}: {error}")
    with refused(OutputPathError):
        check_output_file(out, "--out")
    if robot != "sim":
        _calibrate_real(Path(robot), camera, views, out, max_rms, board)
        return
    import numpy as np

    from rvaf_core.geometry import matrix_to_euler_xyz, matrix_to_quat
    from rvaf_robot.calibration import CalibrationError
    from rvaf_robot.calibration.hand_eye import calibrate_eye_to_hand
    from rvaf_robot.kinematics import pose_error
    from rvaf_sim.calibration_board import simulated_calibration_views
    from rvaf_sim.camera_rig import FIXED_CAMERAS

    fixed = [c.name for c in FIXED_CAMERAS]
    if camera not in fixed:
        raise typer.BadParameter(
            f"the simulated rig's fixed cameras are {fixed}; the wrist camera needs eye-in-hand "
            "calibration with a board on the table, which the simulator does not offer yet",
            param_hint="--camera",
        )
    typer.echo(f"posing the simulated arm for {views} views of the board from {camera!r}…")
    collected = simulated_calibration_views(
        camera, views, width=width, height=height, seed=seed, board=board
    )
    if len(collected.views) < views:
        typer.echo(
            f"  only {len(collected.views)} of {views} poses were reachable with the board "
            f"fully in view ({collected.tried} tried)"
        )
    try:
        result = calibrate_eye_to_hand(
            [(view.T_base_tool, view.rgb) for view in collected.views],
            collected.board,
            collected.camera.intrinsics,  # what the camera's frames carry as K
            max_rms_px=max_rms,
        )
    except CalibrationError as error:
        typer.echo(f"calibration failed: {error}", err=True)
        raise typer.Exit(1) from None
    with refused():  # the file system's refusal, should --out have changed since the check
        path = result.to_calibration(camera).save(out)

    T = result.T_base_cam
    position = ", ".join(f"{v:.4f}" for v in T[:3, 3])
    quat = ", ".join(f"{v:.4f}" for v in matrix_to_quat(T[:3, :3]))
    euler = ", ".join(f"{v:.2f}" for v in np.degrees(matrix_to_euler_xyz(T[:3, :3])))
    typer.echo(f"camera {camera!r} in the robot base frame (T_base_cam, OpenCV camera axes):")
    typer.echo(f"  position    [{position}] m")
    typer.echo(f"  quaternion  [{quat}] (x, y, z, w); Euler xyz [{euler}]°")
    typer.echo(
        f"  reprojection RMS {result.rms_px:.3f} px, max {result.max_px:.3f} px over "
        f"{result.views} views (limit {max_rms} px)"
    )
    position_error, angle_error = pose_error(T, collected.camera.extrinsics)
    typer.echo(
        f"  against the simulator's true pose: {1000 * position_error:.2f} mm, "
        f"{np.degrees(angle_error):.3f}°"
    )
    typer.echo(f"saved to {path}")


def _calibrate_real(
    robot_file: Path,
    camera: str,
    views: int,
    out: Path,
    max_rms: float,
    board: Checkerboard,
) -> None:
    from rvaf_cli.errors import refused
    from rvaf_robot.arm.interface import ArmError
    from rvaf_robot.bridge.keys import check_name
    from rvaf_robot.calibration import CalibrationError
    from rvaf_robot.calibration.hand_eye import calibrate_eye_to_hand
    from rvaf_robot.kinematics import ArmKinematics
    from rvaf_robot.robot_config import RobotConfig, RobotConfigError

    with refused(RobotConfigError, ValueError):
        config = RobotConfig.load(robot_file)
        check_name(camera, "--camera")
    try:
        taken, intrinsics = _take_views(config, camera, views, ArmKinematics())
    except (ArmError, TimeoutError) as error:  # no robot there, or it stopped: not bad input
        typer.echo(f"calibration failed: {' '.join(str(error).split())}", err=True)
        raise typer.Exit(1) from None
    if intrinsics is None:
        raise typer.BadParameter("no view was taken")
    try:
        result = calibrate_eye_to_hand(taken, board, intrinsics, max_rms_px=max_rms)
    except CalibrationError as error:
        typer.echo(f"calibration failed: {error}", err=True)
        raise typer.Exit(1) from None
    with refused():
        path = result.to_calibration(camera).save(out)
    typer.echo(
        f"T_base_cam position {result.T_base_cam[:3, 3].round(4).tolist()} m, reprojection "
        f"RMS {result.rms_px:.3f} px over {result.views} views; saved to {path}"
    )


def _take_views(
    config: RobotConfig, camera: str, views: int, kinematics: ArmKinematics
) -> tuple[list[tuple], np.ndarray | None]:
    """The views taken by hand over the bridge (tool pose, RGB) and the camera's K."""
    from rvaf_robot.arm.zenoh_arm import ZenohArm
    from rvaf_robot.bridge.observer import CameraObserver
    from rvaf_robot.calibration.bridge_views import capture_view

    taken: list[tuple] = []
    intrinsics = None
    with ZenohArm(
        config.keys, config.bridge(), node=config.controller, arm_node=config.arm_node
    ) as arm:
        observer = CameraObserver(arm.session, config.keys, (camera,))
        try:
            while len(taken) < views:
                answer = typer.prompt(
                    f"view {len(taken) + 1}/{views}: move the board, hold still, Enter (q to stop)",
                    default="",
                    show_default=False,
                )
                if answer.strip() == "q":
                    break
                try:
                    T_base_tool, rgb, intrinsics = capture_view(arm, observer, kinematics, camera)
                except (ValueError, TimeoutError) as error:
                    typer.echo(f"  not taken: {error}")
                    continue
                taken.append((T_base_tool, rgb))
        finally:
            observer.close()
    return taken, intrinsics
