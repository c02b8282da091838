"""Adversarial input to `rvaf collect`, `deploy`, `sim-robot`, `serve` and `calibrate` (issue 16,
points 12–14): each is refused with exit code 2 and exactly one line on stderr, `error: ...`,
naming the input and the problem; no traceback; nothing left on disk that was not there.

Commands that would start something when they fail to refuse (a simulated robot, a Zenoh
session, a child process) run as `python -m rvaf_cli` in a subprocess, which also checks the real
exit code and stderr; cheap ones run in-process through typer's CliRunner. Zenoh endpoints are on
loopback only.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from cli_refusals import SYS_DIR, assert_refused, run_in_process, run_subprocess, snapshot


@pytest.fixture
def workspace(tmp_path: Path):
    """Where the refused command is told to write: ``tmp_path`` with a regular file in it.
    After the test, nothing under it has changed."""
    (tmp_path / "file").write_text("not a directory\n")
    before = snapshot(tmp_path)
    yield tmp_path
    assert snapshot(tmp_path) == before, "the refused command left something behind"


@pytest.fixture
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory for the command's input files (robot files), apart from ``workspace``."""
    return tmp_path_factory.mktemp("inputs")


def robot_file(directory: Path, **fields: object) -> Path:
    """A robot file on a loopback port nobody listens on, with ``fields`` changed."""
    content = {"robot": "lab-arm", "endpoints": ["tcp/127.0.0.1:9"], "cameras": ["front"]}
    content.update(fields)
    path = directory / "robot.json"
    path.write_text(json.dumps(content))
    return path


def make_dataset(out: Path, cameras: tuple[str, ...]) -> None:
    from rvaf_core.dataset import DatasetWriter
    from rvaf_sim.scene import SCENE_BOUNDS
    from rvaf_sim.tasks.registry import get_task

    DatasetWriter(
        out,
        creator="a test",
        cameras=cameras,
        image_size=(128, 128),
        scene_bounds=SCENE_BOUNDS,
        tasks={"reach_target": get_task("reach_target").variation_count},
        config={},
    )


# ---------------------------------------------------------------------- 12: rvaf collect

COLLECT = ("collect", "--tasks", "reach_target", "--episodes", "1")


@pytest.mark.parametrize("mode", ["sim", "bridge-sim"])
def test_collect_refuses_a_nonempty_directory_that_is_not_a_dataset(tmp_path: Path, mode) -> None:
    out = tmp_path / "notes"
    out.mkdir()
    (out / "readme.txt").write_text("mine\n")
    before = snapshot(tmp_path)
    robot = ("--robot", "sim") if mode == "bridge-sim" else ()
    line = assert_refused(run_in_process(*COLLECT, *robot, "--out", out), str(out))
    assert "not a dataset" in line
    assert "readme.txt" in line
    assert snapshot(tmp_path) == before


def test_collect_refuses_a_dataset_of_a_version_it_does_not_read(tmp_path: Path) -> None:
    make_dataset(tmp_path / "data", ("front",))
    info = tmp_path / "data" / "dataset.json"
    content = json.loads(info.read_text())
    content["format_version"] = 99  # a version no code reads
    info.write_text(json.dumps(content))
    before = snapshot(tmp_path)
    line = assert_refused(
        run_in_process(*COLLECT, "--cameras", "front", "--out", tmp_path / "data"), "99"
    )
    assert "version" in line
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("mode", ["sim", "bridge-sim"])
def test_collect_refuses_to_append_to_a_version_1_dataset(tmp_path: Path, mode) -> None:
    """Version 1 is still read (unverified), but this writer's episodes would mix formats."""
    make_dataset(tmp_path / "data", ("front",))
    info = tmp_path / "data" / "dataset.json"
    info.write_text(json.dumps(json.loads(info.read_text()) | {"format_version": 1}))
    before = snapshot(tmp_path)
    robot = ("--robot", "sim") if mode == "bridge-sim" else ()
    line = assert_refused(
        run_in_process(*COLLECT, *robot, "--cameras", "front", "--out", tmp_path / "data"),
        "format version 1",
    )
    assert "new directory" in line
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("mode", ["sim", "bridge-sim"])
def test_collect_refuses_to_resume_with_other_cameras(tmp_path: Path, mode) -> None:
    make_dataset(tmp_path / "data", ("front",))
    before = snapshot(tmp_path)
    robot = ("--robot", "sim") if mode == "bridge-sim" else ()
    line = assert_refused(
        run_in_process(*COLLECT, *robot, "--cameras", "wrist", "--out", tmp_path / "data")
    )
    assert "['front']" in line
    assert "['wrist']" in line
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(
    ("out", "fragment"),
    [
        ("file", "exists and is not a directory"),
        ("file/data", "is not a directory"),
        ("file/deeper/data", "is not a directory"),
        # mkdir -p would make new/ and only then fail on the name: a half-made tree
        ("new/" + "x" * 300, "longer than the 255 bytes"),
    ],
)
def test_collect_refuses_an_unwritable_out_before_making_anything(workspace, out, fragment):
    assert_refused(run_in_process(*COLLECT, "--out", workspace / out), "--out", fragment)


@pytest.mark.skipif(not SYS_DIR.is_dir(), reason="no /sys on this system")
def test_collect_refuses_an_out_on_a_file_system_that_takes_no_new_entries() -> None:
    out = SYS_DIR / "rvaf-adversarial" / "data"
    assert_refused(run_in_process(*COLLECT, "--out", out), "--out", f"cannot write in {SYS_DIR}")
    assert not out.parent.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory anyway")
def test_collect_refuses_a_read_only_directory(workspace: Path) -> None:
    locked = workspace / "locked"
    locked.mkdir(mode=0o555)
    try:
        assert_refused(run_in_process(*COLLECT, "--out", locked / "data"), "cannot write in")
    finally:
        locked.rmdir()


def test_collect_refuses_a_missing_robot_file(workspace: Path, inputs: Path) -> None:
    assert_refused(
        run_in_process(
            *COLLECT,
            "--robot",
            inputs / "nosuch.json",
            "--instruction",
            "reach it",
            "--out",
            workspace / "data",
        ),
        "robot file",
        "nosuch.json does not exist",
    )


@pytest.mark.parametrize(
    ("fields", "fragment"),
    [
        ({"workspace": {"lower": [0, 0, 0]}}, "workspace needs 'upper'"),
        ({"endpoints": ["tcp/127.0.0.1:99999"]}, "port 99999 is outside 1..65535"),
        ({"cameras": []}, "name the 'cameras' to record"),
    ],
)
def test_collect_refuses_a_bad_robot_file_before_connecting(workspace, inputs, fields, fragment):
    robot = robot_file(inputs, **fields)
    outcome = run_in_process(
        *COLLECT, "--robot", robot, "--instruction", "reach it", "--out", workspace / "data"
    )
    assert_refused(outcome, str(robot), fragment)


def test_collect_from_a_robot_checks_out_before_connecting(workspace, inputs) -> None:
    """--out that cannot take the episodes is refused before the arm is connected (the robot
    file names a loopback port nobody listens on: connecting would time out)."""
    robot = robot_file(inputs)
    outcome = run_in_process(
        *COLLECT, "--robot", robot, "--instruction", "reach it", "--out", workspace / "file"
    )
    assert_refused(outcome, "exists and is not a directory")


# --------------------------------------------------------- 13: deploy, sim-robot, serve


def test_deploy_refuses_an_unknown_task_before_starting_a_robot() -> None:
    outcome = run_subprocess("deploy", "--robot", "sim", "--expert", "--task", "nosuch")
    assert_refused(outcome, "unknown task 'nosuch'", "reach_target")


@pytest.mark.parametrize(
    ("fields", "fragment"),
    [
        ({"zenoh_config": "missing.json5"}, "missing.json5 does not exist"),
        ({"workspace": {"lower": [0, 0, 0]}}, "workspace needs 'upper'"),
        ({"endpoints": ["tcp/127.0.0.1:99999"]}, "port 99999 is outside 1..65535"),
        ({"endpoints": ["nonsense"]}, "'nonsense' has no '<protocol>/' prefix"),
    ],
)
def test_deploy_refuses_a_bad_robot_file(inputs: Path, fields, fragment) -> None:
    robot = robot_file(inputs, **fields)
    outcome = run_subprocess("deploy", "--robot", robot, "--policy-endpoint", "tcp/127.0.0.1:9")
    assert_refused(outcome, str(robot), fragment)


def test_deploy_refuses_a_missing_robot_file(tmp_path: Path) -> None:
    outcome = run_subprocess(
        "deploy", "--robot", tmp_path / "nosuch.json", "--policy-endpoint", "tcp/127.0.0.1:9"
    )
    assert_refused(outcome, "nosuch.json does not exist")


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (("--expert", "--endpoint", "nonsense"), ("--endpoint", "'nonsense'")),
        (("--policy-endpoint", "tcp/127.0.0.1:99999"), ("--policy-endpoint", "port 99999")),
        (("--checkpoint", "no/such/checkpoint"), ("--checkpoint", "no such checkpoint")),
        (("--expert", "--checkpoint", "x"), ("exactly one of",)),
    ],
)
def test_deploy_refuses_bad_options_before_starting_a_robot(args, fragments) -> None:
    assert_refused(run_subprocess("deploy", "--robot", "sim", *args), *fragments)


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (("--task", "nosuch"), ("unknown task 'nosuch'",)),
        (("--endpoint", "nonsense"), ("'nonsense' has no '<protocol>/' prefix",)),
        (("--endpoint", "tcp/127.0.0.1:99999"), ("port 99999 is outside",)),
        (("--cameras", "nosuch"), ("cameras must be a non-empty subset",)),
        (("--zenoh-config", "missing.json5"), ("missing.json5 does not exist",)),
    ],
)
def test_sim_robot_refuses_bad_options_before_starting(args, fragments) -> None:
    assert_refused(run_subprocess("sim-robot", *args, timeout=60), *fragments)


def test_serve_refuses_a_missing_checkpoint(workspace: Path) -> None:
    missing = workspace / "runs" / "checkpoint"
    assert_refused(
        run_in_process("serve", "--checkpoint", missing), str(missing), "no such checkpoint"
    )


def test_serve_refuses_a_directory_that_is_not_a_checkpoint(workspace: Path) -> None:
    assert_refused(
        run_in_process("serve", "--checkpoint", workspace), str(workspace), "config.json"
    )


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("--listen", "nonsense"), "'nonsense' has no '<protocol>/' prefix"),
        (("--listen", "tcp/127.0.0.1:99999"), "port 99999"),
        (("--client", "a/b"), "--client 'a/b'"),
    ],
)
def test_serve_refuses_bad_options_before_loading_the_model(workspace, args, fragment) -> None:
    # The checkpoint directory exists but holds nothing: the option must be refused first.
    assert_refused(run_in_process("serve", "--checkpoint", workspace, *args), fragment)


def test_serve_answers_only_its_clients(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`rvaf serve` hands --client to the policy server: the deploy loop's node (the default,
    'controller') is answered, a stranger is not, and a --client named is."""
    from rvaf_cli.commands import robot_commands
    from rvaf_model.policy import RVAFPolicy
    from rvaf_robot.bridge.keys import RobotKeys
    from rvaf_robot.bridge.policy_service import RemotePolicy
    from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session

    class CountingPolicy:
        resets = 0

        def reset(self) -> None:
            CountingPolicy.resets += 1

        def predict(self, observation, instruction):
            raise AssertionError("not asked")

    monkeypatch.setattr(RVAFPolicy, "from_checkpoint", lambda *a, **k: CountingPolicy())
    answers: dict[str, str] = {}

    def ask_as_each_node() -> None:  # in place of waiting for Ctrl-C
        session = open_session(BridgeConfig.client(endpoint))
        try:
            for node in ("controller", "stranger", "tablet"):
                try:
                    RemotePolicy(session, RobotKeys("sim"), node=node, timeout=5.0).reset()
                    answers[node] = "answered"
                except RuntimeError as error:
                    answers[node] = str(error)
        finally:
            session.close()

    monkeypatch.setattr(robot_commands, "_wait_for_signal", ask_as_each_node)
    endpoint = free_loopback_endpoint()
    outcome = run_in_process("serve", "--checkpoint", tmp_path, "--listen", endpoint)
    assert outcome.code == 0, outcome
    assert answers["controller"] == "answered"
    assert "refused" in answers["stranger"]
    assert "refused" in answers["tablet"]

    answers.clear()
    endpoint = free_loopback_endpoint()
    args = ("--client", "tablet", "--client", "controller", "--listen", endpoint)
    outcome = run_in_process("serve", "--checkpoint", tmp_path, *args)
    assert outcome.code == 0, outcome
    assert answers["controller"] == answers["tablet"] == "answered"
    assert "refused" in answers["stranger"]
    assert CountingPolicy.resets == 3


def test_the_default_serve_client_is_the_node_deploy_queries_as() -> None:
    from rvaf_cli.commands.robot_commands import DEFAULT_POLICY_CLIENT
    from rvaf_cli.workflows.deploy_session import DeployRequest, check_deploy_request

    robot = check_deploy_request(DeployRequest(robot="sim", policy_endpoint="tcp/127.0.0.1:9"))
    assert robot.controller == DEFAULT_POLICY_CLIENT  # deploy's RemotePolicy node


# -------------------------------------------------------------- 13: rvaf calibrate


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        (None, "nosuch.json does not exist"),
        ("{not json", "is not valid JSON"),
        (
            {
                "robot": "lab-arm",
                "endpoints": ["tcp/127.0.0.1:9"],
                "workspace": {"lower": [0, 0, 0]},
            },
            "workspace needs 'upper'",
        ),
        ({"robot": "lab-arm", "endpoints": ["tcp/127.0.0.1:99999"]}, "port 99999"),
    ],
)
def test_calibrate_refuses_a_missing_or_invalid_robot_file(workspace, inputs, content, fragment):
    robot = inputs / ("nosuch.json" if content is None else "robot.json")
    if content is not None:
        robot.write_text(content if isinstance(content, str) else json.dumps(content))
    outcome = run_in_process("calibrate", "--robot", robot, "--out", workspace / "front.json")
    assert_refused(outcome, str(robot), fragment)


@pytest.mark.parametrize("robot", ["sim", "robot-file"])
@pytest.mark.parametrize(
    ("out", "fragment"),
    [
        ("file/front.json", "file is not a directory"),
        ("file/deeper/front.json", "file is not a directory"),
        (".", "is a directory"),
        ("y" * 300 + ".json", "longer than the 255 bytes"),
    ],
)
def test_calibrate_refuses_an_unwritable_out_before_taking_views(
    workspace, inputs, robot, out, fragment
):
    robot_arg = "sim" if robot == "sim" else robot_file(inputs)
    outcome = run_in_process("calibrate", "--robot", robot_arg, "--out", workspace / out)
    assert_refused(outcome, "--out", fragment)


@pytest.mark.skipif(not SYS_DIR.is_dir(), reason="no /sys on this system")
def test_calibrate_refuses_an_out_on_a_file_system_that_takes_no_new_entries() -> None:
    out = SYS_DIR / "rvaf-adversarial" / "front.json"
    outcome = run_in_process("calibrate", "--robot", "sim", "--out", out)
    assert_refused(outcome, "--out", f"cannot write in {SYS_DIR}")
    assert not out.parent.exists()


# ------------------------------------------------------ 14: the board's size, in every mode


@pytest.mark.parametrize("robot", ["sim", "robot-file"])
@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (("--board-corners", "1", "1"), "at least 3×3 inner corners, got 1×1"),
        (("--board-corners", "2", "3"), "at least 3×3 inner corners, got 2×3"),
        (("--board-corners", "7", "5"), "cols + rows must be odd"),
        (("--square", "-0.5"), "got -0.5"),
        (("--square", "0"), "got 0.0"),
        (("--square", "nan"), "got nan"),
        (("--square", "25"), "in metres in (0, 1), got 25.0"),
    ],
)
def test_calibrate_refuses_an_impossible_board(workspace, inputs, robot, args, fragment) -> None:
    robot_arg = "sim" if robot == "sim" else robot_file(inputs)
    outcome = run_in_process(
        "calibrate", "--robot", robot_arg, *args, "--out", workspace / "front.json"
    )
    assert_refused(outcome, "--board-corners", "--square", fragment)


def test_calibrate_refusals_are_one_line_from_the_real_command(workspace: Path) -> None:
    """The same refusal from `python -m rvaf_cli`: its own exit code, its own stderr."""
    outcome = run_subprocess(
        "calibrate", "--robot", "sim", "--board-corners", "1", "1", "--out", workspace / "f.json"
    )
    assert_refused(outcome, "at least 3×3 inner corners")
    outcome = run_subprocess("collect", *COLLECT[1:], "--out", workspace / "file" / "data")
    assert_refused(outcome, "is not a directory")


# ------------------------------------------- a robot file that is right, with no robot there


@pytest.mark.slow  # waits for the arm's state until the connection times out
@pytest.mark.parametrize("command", ["collect", "calibrate"])
def test_no_robot_behind_a_good_robot_file_is_one_line_and_nothing_written(
    workspace, inputs, command
) -> None:
    """Not bad input but a failure (exit code 1): still one line, and no dataset or file made."""
    robot = robot_file(inputs)  # a loopback port nobody listens on
    if command == "collect":
        args = (*COLLECT, "--robot", robot, "--instruction", "reach it", "--out", workspace / "d")
    else:
        args = ("calibrate", "--robot", robot, "--out", workspace / "front.json")
    outcome = run_in_process(*args)
    assert outcome.exception is None, repr(outcome.exception)
    assert outcome.code == 1, outcome
    lines = outcome.stderr.splitlines()
    assert len(lines) == 1, outcome.stderr
    assert "no state from arm node 'arm'" in lines[0]
