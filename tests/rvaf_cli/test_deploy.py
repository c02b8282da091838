"""`rvaf deploy` against the simulated arm over Zenoh on loopback, and `rvaf serve`.

The run that must solve its task is driven by the simulator's scripted expert, served over the
bridge and labelled as such (it reads privileged state; it is not a learned policy). A tiny
checkpoint drives the same loop, locally and through `rvaf serve`, to prove that the learned
policy's path works end to end (a tiny model trained for 2 steps does not solve anything).
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from cli_runner import rvaf, rvaf_background, rvaf_ok

from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.observer import CameraObserver, SimStatusWatcher
from rvaf_robot.bridge.policy_service import RemotePolicy
from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint
from rvaf_robot.deploy import DeployConfig, run_deploy
from rvaf_robot.kinematics import ArmKinematics
from rvaf_sim.sim_robot import SimRobot

CAMERAS = ("front", "left_shoulder", "right_shoulder", "wrist")


def test_run_deploy_with_the_served_expert_solves_pick_and_lift() -> None:
    endpoint, keys = free_loopback_endpoint(), RobotKeys("sim")
    with (
        SimRobot("pick_and_lift", 1_000_005, BridgeConfig.server(endpoint), serve_expert=True),
        ZenohArm(keys, BridgeConfig.client(endpoint)) as arm,
    ):
        observer = CameraObserver(arm.session, keys, CAMERAS)
        status = SimStatusWatcher(arm.session, keys)
        instruction = status.latest(timeout=5).instruction
        records = []
        result = run_deploy(
            arm,
            observer,
            RemotePolicy(arm.session, keys, node="controller"),
            instruction,
            kinematics=ArmKinematics(),
            config=DeployConfig(max_steps=8),
            status=status,
            on_step=records.append,
        )
        observer.close()
        status.close()
    assert result.success is True
    assert 2 <= len(result.steps) <= 8
    assert records == result.steps
    assert all(record.executed for record in result.steps)


def test_rvaf_deploy_cli_with_the_expert_completes_reach_target() -> None:
    run = rvaf(
        "deploy",
        "--robot",
        "sim",
        "--expert",
        "--task",
        "reach_target",
        "--seed",
        "1000007",
        "--max-steps",
        "4",
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "policy: scripted expert (privileged simulator state" in run.stdout
    assert "step 1:" in run.stdout
    assert "success after" in run.stdout


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("deploy")
    for command in (
        ["collect", "--tasks", "reach_target", "--out", str(root / "data"), "--episodes", "1"],
        [
            "train",
            "--data",
            str(root / "data"),
            "--out",
            str(root / "train"),
            "--preset",
            "tiny",
            "--steps",
            "2",
            "--device",
            "cpu",
        ],
    ):
        rvaf_ok(*command)
    return root / "train" / "checkpoint"


@pytest.mark.slow
def test_rvaf_deploy_runs_a_checkpoint_locally(tiny_checkpoint: Path) -> None:
    run = rvaf(
        "deploy",
        "--robot",
        "sim",
        "--checkpoint",
        str(tiny_checkpoint),
        "--max-steps",
        "2",
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"policy: RVAF checkpoint {tiny_checkpoint}" in run.stdout
    assert "step 1:" in run.stdout
    assert "step 2:" in run.stdout


@pytest.fixture
def policy_server(tiny_checkpoint: Path) -> Iterator[str]:
    endpoint = free_loopback_endpoint()
    server = rvaf_background("serve", "--checkpoint", tiny_checkpoint, "--listen", endpoint)
    assert server.stdout is not None
    line = server.stdout.readline()
    assert "serving" in line, server.stderr.read() if server.stderr else line
    try:
        yield endpoint
    finally:
        server.send_signal(signal.SIGINT)
        try:
            out, _ = server.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
            server.communicate()
            raise
        assert "answer(s)" in out


@pytest.mark.slow
def test_rvaf_deploy_through_rvaf_serve(policy_server: str) -> None:
    started = time.monotonic()
    run = rvaf_ok(
        "deploy",
        "--robot",
        "sim",
        "--policy-endpoint",
        policy_server,
        "--max-steps",
        "2",
        timeout=300,
    )
    assert f"policy: remote policy server at {policy_server}" in run.stdout
    assert "step 2:" in run.stdout
    assert time.monotonic() - started < 300


def test_deploy_refuses_contradictory_policy_choices(tmp_path: Path) -> None:
    run = rvaf(
        "deploy",
        "--robot",
        "sim",
        "--expert",
        "--checkpoint",
        str(tmp_path),
        timeout=60,
    )
    assert run.returncode != 0
    assert "exactly one of" in run.stderr
