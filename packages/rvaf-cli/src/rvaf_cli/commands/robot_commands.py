"""``rvaf sim-robot``, ``rvaf deploy`` and ``rvaf serve``: the robot side of the command line."""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

# rvaf_robot.bridge.session's default (not imported here, so that --help stays fast)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_POLICY_ENDPOINT = "tcp/127.0.0.1:7449"
# The node name `rvaf deploy` queries the policy as: RobotConfig's default controller (a robot
# file may name another; serve then needs --client with that name).
DEFAULT_POLICY_CLIENT = "controller"

ZENOH_CONFIG_HELP = "Zenoh JSON5 configuration (TLS, access control); see docs/examples/zenoh-tls."


def _logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("OpenGL").setLevel(logging.WARNING)


def _wait_for_signal() -> None:
    """Block until SIGINT or SIGTERM."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()


def sim_robot_command(
    task: Annotated[str, typer.Option("--task", "-t", help="Task to simulate.")] = "reach_target",
    seed: Annotated[int, typer.Option("--seed", help="Episode seed.")] = 1_000_000,
    endpoint: Annotated[
        str, typer.Option("--endpoint", help="Where to listen.")
    ] = DEFAULT_ENDPOINT,
    robot: Annotated[str, typer.Option("--robot-name")] = "sim",
    controller: Annotated[str, typer.Option("--controller", help="Node allowed to command.")] = (
        "controller"
    ),
    serve_expert: Annotated[
        bool, typer.Option("--serve-expert", help="Answer policy/predict with the scripted expert.")
    ] = False,
    zenoh_config: Annotated[Path | None, typer.Option("--zenoh-config", help=ZENOH_CONFIG_HELP)] = (
        None
    ),
    cameras: Annotated[
        list[str] | None, typer.Option("--cameras", help="Cameras to serve (default: all four).")
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Serve a MuJoCo episode on the bridge as a robot: cameras, joint state, commands."""
    _logging(verbose)
    from rvaf_cli.commands.sim_commands import split_names
    from rvaf_cli.errors import fail, refused
    from rvaf_robot.bridge.keys import check_name
    from rvaf_robot.bridge.session import BridgeConfig, BridgeConfigError
    from rvaf_sim.camera_rig import CAMERA_NAMES, CameraRigConfig
    from rvaf_sim.sim_robot import SimRobot
    from rvaf_sim.simulation import SimConfig
    from rvaf_sim.tasks.registry import UnknownTaskError, get_task

    # Everything is checked before the simulator is built and the session opened.
    try:
        get_task(task)
        rig = CameraRigConfig(cameras=tuple(split_names(cameras)) or CAMERA_NAMES)
        check_name(robot, "--robot-name")
        check_name(controller, "--controller")
    except (UnknownTaskError, ValueError) as error:
        fail(str(error))
    if endpoint is None and zenoh_config is None:
        endpoint = DEFAULT_ENDPOINT
    listen = () if endpoint is None else (endpoint,)
    with refused(BridgeConfigError):
        bridge = BridgeConfig(listen=listen, config_file=zenoh_config)
    with SimRobot(
        task,
        seed,
        bridge,
        robot=robot,
        controller=controller,
        serve_expert=serve_expert,
        sim_config=SimConfig(rig=rig),
    ) as sim_robot:
        typer.echo(
            f"simulated robot {robot!r} ({task}, seed {seed}) on {endpoint or zenoh_config}: "
            f"{sim_robot.sim.instruction()!r}; Ctrl-C to stop",
        )
        _wait_for_signal()
    typer.echo("simulated robot stopped")


def deploy_command(
    robot: Annotated[
        str, typer.Option("--robot", help="'sim' (starts a simulated robot) or a robot JSON file.")
    ] = "sim",
    checkpoint: Annotated[
        Path | None, typer.Option("--checkpoint", "-c", help="RVAF checkpoint directory.")
    ] = None,
    policy_endpoint: Annotated[
        str | None,
        typer.Option("--policy-endpoint", help="Use the `rvaf serve` listening there instead."),
    ] = None,
    expert: Annotated[
        bool,
        typer.Option("--expert", help="Sim only: the scripted expert (privileged), for testing."),
    ] = False,
    instruction: Annotated[str | None, typer.Option("--instruction", "-i")] = None,
    task: Annotated[str, typer.Option("--task", "-t", help="Sim only.")] = "reach_target",
    seed: Annotated[int, typer.Option("--seed", help="Sim only: episode seed.")] = 1_000_000,
    max_steps: Annotated[int, typer.Option("--max-steps", min=1)] = 25,
    endpoint: Annotated[str | None, typer.Option("--endpoint", help="Sim only.")] = None,
    device: Annotated[str, typer.Option("--device")] = "cpu",
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Run a policy on a robot behind the bridge: observe → keyframe → IK → trajectory → move."""
    _logging(verbose)
    from rvaf_cli.errors import fail, refused
    from rvaf_cli.workflows.deploy_session import (
        DeployRequest,
        DeployRequestError,
        check_deploy_request,
        run_deploy_session,
    )
    from rvaf_robot.robot_config import RobotConfigError

    # The request, the robot file, the endpoints, the task and the checkpoint's presence are
    # checked before a simulated robot is started or a model loaded.
    with refused(DeployRequestError, RobotConfigError):
        request = DeployRequest(
            robot=robot,
            checkpoint=checkpoint,
            policy_endpoint=policy_endpoint,
            expert=expert,
            instruction=instruction,
            task=task,
            seed=seed,
            max_steps=max_steps,
            endpoint=endpoint,
            device=device,
        )
        robot_config = check_deploy_request(request)
    try:
        result = run_deploy_session(request, echo=typer.echo, robot=robot_config)
    except DeployRequestError as error:  # a checkpoint that does not load
        fail(str(error))
    except (ValueError, TimeoutError, RuntimeError) as error:
        typer.echo(f"deploy failed: {error}", err=True)
        raise typer.Exit(1) from None
    if result.stopped_by_user:
        typer.echo("stopped by the user; the arm was told to stop")
        raise typer.Exit(130)
    outcome = {True: "success", False: "not solved", None: "done (no success signal)"}
    typer.echo(
        f"{outcome[result.success]} after {len(result.steps)} step(s), "
        f"{result.refused_steps} not executed"
    )


def serve_command(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", "-c", help="Checkpoint directory.")],
    listen: Annotated[
        str | None,
        typer.Option(
            "--listen",
            help=f"Endpoint to listen on; default {DEFAULT_POLICY_ENDPOINT}, or the "
            "--zenoh-config file's.",
        ),
    ] = None,
    robot: Annotated[str, typer.Option("--robot-name", help="Key prefix rvaf/<robot>/.")] = "sim",
    zenoh_config: Annotated[Path | None, typer.Option("--zenoh-config", help=ZENOH_CONFIG_HELP)] = (
        None
    ),
    clients: Annotated[
        list[str] | None,
        typer.Option(
            "--client",
            help="Node allowed to query the policy (repeat for several); default "
            f"{DEFAULT_POLICY_CLIENT!r}, the node name `rvaf deploy` uses.",
        ),
    ] = None,
    device: Annotated[str, typer.Option("--device")] = "cpu",
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
) -> None:
    """Serve a checkpoint as a Zenoh queryable: observation in, keyframe action out."""
    _logging(verbose)
    from rvaf_cli.errors import fail, refused
    from rvaf_robot.bridge.keys import RobotKeys, check_name
    from rvaf_robot.bridge.session import BridgeConfig, BridgeConfigError

    # Checked before torch is imported and the model loaded: the names, the endpoint, the file.
    try:
        keys = RobotKeys(robot)
        allowed = {check_name(name, "--client") for name in clients or [DEFAULT_POLICY_CLIENT]}
    except ValueError as error:
        fail(str(error))
    if listen is None and zenoh_config is None:
        listen = DEFAULT_POLICY_ENDPOINT
    endpoints = () if listen is None else (listen,)
    with refused(BridgeConfigError):
        bridge = BridgeConfig(listen=endpoints, config_file=zenoh_config)
    if not checkpoint.is_dir():
        fail(f"--checkpoint {checkpoint}: no such checkpoint directory")
    from rvaf_model.checkpoint.files import CheckpointError
    from rvaf_model.policy import RVAFPolicy
    from rvaf_robot.bridge.policy_service import PolicyServer
    from rvaf_robot.bridge.session import open_session

    with refused(CheckpointError):
        policy = RVAFPolicy.from_checkpoint(checkpoint, device=device)
    with refused(ConnectionError):
        session = open_session(bridge)
    server = PolicyServer(
        session, keys, policy, label=f"rvaf checkpoint {checkpoint}", clients=allowed
    )
    typer.echo(
        f"serving {checkpoint} on {listen or zenoh_config} as rvaf/{robot}/policy/predict "
        f"to {sorted(allowed)}; Ctrl-C to stop"
    )
    try:
        _wait_for_signal()
    finally:
        server.close()
        session.close()
    typer.echo(f"stopped after {server.answered} answer(s)")
