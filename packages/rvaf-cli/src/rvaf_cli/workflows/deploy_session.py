"""What ``rvaf deploy`` sets up around ``rvaf_robot.deploy.run_deploy``: the robot (a simulated
one in a child process, or a real one from its JSON file), the link, the policy, the logging."""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from rvaf_robot.arm.interface import ArmTimeoutError
from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.observer import CameraObserver, SimStatusWatcher
from rvaf_robot.bridge.policy_service import RemotePolicy
from rvaf_robot.bridge.session import BridgeConfigError, check_endpoint, free_loopback_endpoint
from rvaf_robot.deploy import DeployConfig, DeployResult, StepRecord, run_deploy
from rvaf_robot.kinematics import ArmKinematics
from rvaf_robot.robot_config import RobotConfig

SIM_CAMERAS = ("front", "left_shoulder", "right_shoulder", "wrist")  # rvaf_sim's rig
SIM_START_TIMEOUT = 90.0  # s for the child to import MuJoCo, build the scene and publish


class DeployRequestError(ValueError):
    """A deploy request that cannot run as given: the message names the option and why."""


@dataclass(frozen=True)
class DeployRequest:
    robot: str  # "sim" or a robot JSON file
    checkpoint: Path | None = None
    policy_endpoint: str | None = None
    expert: bool = False
    instruction: str | None = None
    task: str = "reach_target"
    seed: int = 1_000_000
    max_steps: int = 25
    endpoint: str | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        chosen = [self.checkpoint is not None, self.policy_endpoint is not None, self.expert]
        if sum(chosen) != 1:
            raise DeployRequestError(
                "give exactly one of --checkpoint, --policy-endpoint, --expert"
            )
        if self.expert and self.robot != "sim":
            raise DeployRequestError("--expert needs --robot sim (it reads the simulator's state)")
        if self.max_steps < 1:
            raise DeployRequestError(f"--max-steps must be at least 1, got {self.max_steps}")


def check_deploy_request(request: DeployRequest) -> RobotConfig:
    """The robot the request deploys on, after checking everything that can be checked without
    starting anything: the robot file (``RobotConfigError``), a simulated robot's task and
    endpoint, the policy endpoint and that the checkpoint directory exists
    (``DeployRequestError``)."""
    if request.policy_endpoint is not None:
        try:
            check_endpoint(request.policy_endpoint)
        except BridgeConfigError as error:
            raise DeployRequestError(f"--policy-endpoint: {error}") from None
    if request.checkpoint is not None and not Path(request.checkpoint).is_dir():
        raise DeployRequestError(f"--checkpoint {request.checkpoint}: no such checkpoint directory")
    if request.robot != "sim":
        return RobotConfig.load(Path(request.robot))
    from rvaf_sim.tasks.registry import UnknownTaskError, get_task

    try:
        get_task(request.task)
    except UnknownTaskError as error:
        raise DeployRequestError(f"--task: {error}") from None
    endpoint = request.endpoint or free_loopback_endpoint()
    try:
        check_endpoint(endpoint, listen=True)  # the simulated robot started here listens on it
    except BridgeConfigError as error:
        raise DeployRequestError(f"--endpoint: {error}") from None
    # A simulated robot started here talks plain loopback; for TLS start `rvaf sim-robot
    # --zenoh-config ...` yourself and deploy with a robot file (docs/examples/zenoh-tls).
    return RobotConfig(robot="sim", endpoints=(endpoint,), cameras=SIM_CAMERAS)


@dataclass(frozen=True)
class RobotProcess:
    """A simulated robot running in a child process, and the file its output goes to."""

    process: subprocess.Popen
    log: IO[str]


@contextmanager
def simulated_robot_process(
    task: str,
    seed: int,
    endpoint: str,
    *,
    expert: bool = False,
    cameras: tuple[str, ...] | None = None,
) -> Iterator[RobotProcess]:
    """``rvaf sim-robot`` in a child process (its own interpreter: the simulator's threads do not
    share a GIL with the controller), stopped with SIGINT on exit."""
    command = [
        sys.executable,
        "-m",
        "rvaf_cli",
        "sim-robot",
        "--task",
        task,
        "--seed",
        str(seed),
        "--endpoint",
        endpoint,
    ]
    if expert:
        command.append("--serve-expert")
    if cameras:
        command += ["--cameras", ",".join(cameras)]
    # Its output goes to a file (a pipe nobody reads would fill up and stall it).
    with tempfile.TemporaryFile("w+") as log:
        child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, text=True)
        try:
            yield RobotProcess(child, log)
        finally:
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
                try:
                    child.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait()


def connect_to_robot(arm: ZenohArm, child: RobotProcess | None, timeout: float) -> None:
    """Connect, retrying until the robot (a starting child process) publishes its state."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            arm.connect(timeout=2.0)
            return
        except ArmTimeoutError:
            if child is not None and child.process.poll() is not None:
                child.log.seek(0)
                output = child.log.read()
                raise RuntimeError(
                    f"the simulated robot exited with code {child.process.returncode}:\n"
                    f"{output[-2000:]}"
                ) from None
            if time.monotonic() > deadline:
                raise


def _describe(record: StepRecord) -> str:
    action = record.action
    pose = np.round(action.position, 3).tolist()
    quat = np.round(action.quaternion, 3).tolist()
    gripper = "open" if action.gripper_open else "closed"
    result = "executed" if record.executed else f"not executed ({record.note})"
    return (
        f"step {record.step + 1}: position {pose} m, quaternion {quat}, gripper {gripper} → "
        f"{result} [{record.seconds:.1f} s]"
    )


def run_deploy_session(
    request: DeployRequest,
    echo: Callable[[str], None] = print,
    *,
    robot: RobotConfig | None = None,
) -> DeployResult:
    """Deploy as ``request`` says; ``robot``: what :func:`check_deploy_request` returned for it
    (checked here when not given). A checkpoint that cannot be loaded is a
    ``DeployRequestError``, raised before a simulated robot is started."""
    is_sim = request.robot == "sim"
    if robot is None:
        robot = check_deploy_request(request)
    extra = (request.policy_endpoint,) if request.policy_endpoint else ()
    arm = ZenohArm(robot.keys, robot.bridge(extra), node=robot.controller, arm_node=robot.arm_node)

    policy_label = "scripted expert (privileged simulator state, not a learned policy)"
    policy = None
    if request.checkpoint is not None:
        from rvaf_model.checkpoint.files import CheckpointError
        from rvaf_model.policy import RVAFPolicy

        try:
            policy = RVAFPolicy.from_checkpoint(request.checkpoint, device=request.device)
        except CheckpointError as error:
            raise DeployRequestError(f"--checkpoint: {error}") from None
        policy_label = f"RVAF checkpoint {request.checkpoint}"
    elif request.policy_endpoint is not None:
        policy_label = f"remote policy server at {request.policy_endpoint}"

    with ExitStack() as stack:
        child = (
            stack.enter_context(
                simulated_robot_process(
                    request.task, request.seed, robot.endpoints[0], expert=request.expert
                )
            )
            if is_sim
            else None
        )
        echo(f"connecting to robot {robot.robot!r} …")
        connect_to_robot(arm, child, SIM_START_TIMEOUT if is_sim else 10.0)
        stack.callback(arm.disconnect)
        if policy is None:
            policy = RemotePolicy(arm.session, robot.keys, node=robot.controller)
        observer = CameraObserver(arm.session, robot.keys, robot.cameras)
        stack.callback(observer.close)
        # A simulated robot (started here or not) says on sim/status whether the task is solved
        # and what it asks for; a real robot publishes nothing there.
        status = SimStatusWatcher(arm.session, robot.keys)
        stack.callback(status.close)
        latest = status.latest(timeout=5.0 if is_sim else 0.5)
        instruction = request.instruction or (latest.instruction if latest else None)
        if instruction is None:
            raise ValueError("--instruction is required: this robot publishes no sim/status")
        echo(f"policy: {policy_label}")
        echo(f"instruction: {instruction!r}")
        return run_deploy(
            arm,
            observer,
            policy,
            instruction,
            kinematics=ArmKinematics(),
            config=DeployConfig(max_steps=request.max_steps, safety=robot.safety()),
            status=status,
            on_step=lambda record: echo(_describe(record)),
        )
