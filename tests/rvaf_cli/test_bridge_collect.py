"""`rvaf collect --robot sim`: demonstrations recorded from the bridge (the scripted expert as
the teacher, the simulated arm as the robot) are labelled like the simulator's own, and a
single-camera dataset trains and evaluates like a four-camera one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_runner import rvaf_ok

from rvaf_cli.workflows.bridge_collect import collect_sim_over_bridge
from rvaf_core.dataset_reader import Dataset
from rvaf_core.seeds import episode_seed
from rvaf_sim.camera_rig import CAMERA_NAMES
from rvaf_sim.recording import record_demonstration


def _rotation_angle(q1: np.ndarray, q2: np.ndarray) -> float:
    return float(2 * np.arccos(np.clip(abs(np.dot(q1, q2)), 0.0, 1.0)))


def test_bridge_recording_matches_the_simulators_own_labels(tmp_path: Path) -> None:
    report = collect_sim_over_bridge(("pick_and_lift",), 1, tmp_path, cameras=CAMERA_NAMES)
    assert report.written == [("pick_and_lift", 0, 4)]
    assert report.max_gap <= 0.02
    dataset = Dataset(tmp_path)
    assert dataset.cameras == CAMERA_NAMES
    episode = dataset.load_episode("pick_and_lift", 0)
    recorded = [action for _, action in dataset.samples("pick_and_lift", 0)]
    # The simulator's own recording of the same episode (same seed).
    demo = record_demonstration("pick_and_lift", episode_seed("train", 0, 0))
    assert len(recorded) == len(demo.keyframe_actions)
    for got, want in zip(recorded, demo.keyframe_actions, strict=True):
        assert np.linalg.norm(got.position - want.position) < 0.005
        assert _rotation_angle(got.quaternion, want.quaternion) < 0.02
        assert got.gripper_open == want.gripper_open
    meta = json.loads(
        (tmp_path / "episodes" / "pick_and_lift" / "000000" / "episode.json").read_text()
    )
    assert meta["extra"]["recorder"] == "bridge"
    assert meta["extra"]["max_state_gap_s"] <= 0.02
    assert episode.instruction.startswith("pick up the")
    stamps = [observation.timestamp for observation, _ in dataset.samples("pick_and_lift", 0)]
    assert stamps[0] >= 0.0
    assert stamps == sorted(stamps)


@pytest.mark.slow
def test_a_single_camera_dataset_trains_and_evaluates(tmp_path: Path) -> None:
    data, run, evaluation = tmp_path / "data", tmp_path / "run", tmp_path / "eval"
    steps = [
        [
            "collect",
            "--robot",
            "sim",
            "--tasks",
            "reach_target",
            "--episodes",
            "1",
            "--cameras",
            "front",
            "--out",
            str(data),
        ],
        [
            "train",
            "--data",
            str(data),
            "--out",
            str(run),
            "--preset",
            "tiny",
            "--steps",
            "2",
            "--device",
            "cpu",
        ],
        [
            "eval",
            "--checkpoint",
            str(run / "checkpoint"),
            "--tasks",
            "reach_target",
            "--episodes",
            "1",
            "--runs",
            "1",
            "--max-steps",
            "1",
            "--out",
            str(evaluation),
            "--video",
        ],
    ]
    for command in steps:
        rvaf_ok(*command)
    assert Dataset(data).cameras == ("front",)
    training = json.loads((run / "checkpoint" / "training.json").read_text())
    assert training["cameras"] == ["front"]
    results = json.loads((evaluation / "results.json").read_text())
    assert len(results["episodes"]) == 1
    assert "policy raised" not in results["episodes"][0]["reason"]
    assert list((evaluation / "videos").rglob("*.mp4"))


def _losses(run: Path) -> np.ndarray:
    lines = (run / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    column = header.index("loss")
    return np.array([float(line.split(",")[column]) for line in lines[1:]])


@pytest.mark.slow
def test_a_model_learns_from_bridge_recordings_like_from_sim_recordings(tmp_path: Path) -> None:
    """Same episodes (same seeds), recorded by the simulator and over the bridge, the same
    training: the losses must fall alike (a small check; the datasets differ only in how they
    were recorded)."""
    commands = {
        "sim": ["collect", "--tasks", "reach_target,pick_and_lift", "--episodes", "2"],
        "bridge": [
            "collect",
            "--robot",
            "sim",
            "--tasks",
            "reach_target,pick_and_lift",
            "--episodes",
            "2",
        ],
    }
    curves = {}
    for name, collect in commands.items():
        data, run = tmp_path / f"{name}-data", tmp_path / f"{name}-run"
        for command in (
            [*collect, "--out", str(data)],
            [
                "train",
                "--data",
                str(data),
                "--out",
                str(run),
                "--preset",
                "tiny",
                "--steps",
                "40",
                "--device",
                "cpu",
                "--seed",
                "0",
            ],
        ):
            rvaf_ok(*command)
        curves[name] = _losses(run)
    for name, curve in curves.items():
        print(name, np.round(curve, 2).tolist())
        assert curve[-10:].mean() < 0.93 * curve[:5].mean(), f"{name} did not learn: {curve}"
    ratio = curves["bridge"][-10:].mean() / curves["sim"][-10:].mean()
    assert 0.8 < ratio < 1.25, f"final loss bridge / sim = {ratio:.2f}"


def test_real_robot_recording_keeps_and_discards_from_the_keyboard(tmp_path: Path) -> None:
    """The teaching loop of `rvaf collect --robot robot.json`, against a simulated arm named in
    a robot file: keep the first episode, discard the second, record a third, then quit."""
    import time

    from rvaf_cli.workflows.bridge_collect import collect_real_over_bridge
    from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint
    from rvaf_sim.scene import SCENE_BOUNDS
    from rvaf_sim.sim_robot import SimRobot

    endpoint = free_loopback_endpoint()
    robot_file = tmp_path / "robot.json"
    robot_file.write_text(
        json.dumps({"robot": "sim", "endpoints": [endpoint], "cameras": ["front", "wrist"]})
    )
    # start, stop, keep / start, stop, discard / start, stop, (default) keep / quit
    answers = ["", "", "k", "", "", "d", "", "", "", "q"]

    def ask(prompt: str) -> str:
        time.sleep(0.3)  # the "teacher" takes a moment between keys
        return answers.pop(0)

    with SimRobot("reach_target", 5, BridgeConfig.server(endpoint)):
        report = collect_real_over_bridge(
            robot_file,
            "reach_target",
            "reach the target",
            3,
            tmp_path / "data",
            scene_bounds=SCENE_BOUNDS,
            ask=ask,
            echo=lambda _: None,
        )
    assert [(task, index) for task, index, _ in report.written] == [
        ("reach_target", 0),
        ("reach_target", 1),
    ]
    assert answers == []  # every key was read: the loop quit on "q"
    dataset = Dataset(tmp_path / "data")
    assert dataset.cameras == ("front", "wrist")
    assert [index for _, index in dataset.episodes()] == [0, 1]
    meta = json.loads(
        (tmp_path / "data" / "episodes" / "reach_target" / "000001" / "episode.json").read_text()
    )
    assert meta["source"] == "real"
    assert meta["instruction"] == "reach the target"


def test_an_episode_cut_short_by_the_arm_stopping_is_recorded_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An arm that stops mid-episode (here: the first attempt's deploy raises ArmError, as a
    watchdog trip does) costs that attempt, not the collection: the episode is recorded again
    from the next attempt's seed and nothing of the cut recording is written."""
    import rvaf_cli.workflows.bridge_collect as bridge_collect
    from rvaf_robot.arm.interface import ArmError

    calls = []
    real_run_deploy = bridge_collect.run_deploy

    def stops_the_first_time(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise ArmError("the arm stopped before the end: watchdog: controller silent")
        return real_run_deploy(*args, **kwargs)

    monkeypatch.setattr(bridge_collect, "run_deploy", stops_the_first_time)
    messages: list[str] = []
    report = collect_sim_over_bridge(
        ("reach_target",), 1, tmp_path, cameras=("front",), echo=messages.append
    )
    assert len(calls) == 2
    assert report.written[0][:2] == ("reach_target", 0)
    assert report.failed == []
    assert any("the arm stopped" in message and "retrying" in message for message in messages)
    episode = Dataset(tmp_path).load_episode("reach_target", 0)
    assert episode.extra["attempt"] == 1
