"""Evaluating a policy on Meta-World instances: the evaluator, its results files, and the runner
that reaches a served policy over loopback Zenoh (suites/metaworld's environment; skipped
elsewhere)."""

import json

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="Meta-World runs in its own environment (suites/metaworld)")

from rvaf_core.seeds import TRAIN_SEEDS, episode_seed
from rvaf_core.types import KeyframeAction
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.policy_service import PolicyServer
from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session
from rvaf_sim.metaworld import runner
from rvaf_sim.metaworld.demonstrations import RecordConfig, record_demonstration
from rvaf_sim.metaworld.evaluation import (
    MetaWorldEpisodeRecord,
    MetaWorldEvalConfig,
    MetaWorldReport,
    evaluate_metaworld,
)
from rvaf_sim.metaworld.suite import DP3_BY_GROUP, metaworld_task

SIZE = 32
HAND_DOWN = np.array([0.0, 0.5**0.5, 0.0, 0.5**0.5])


class ReplayPolicy:
    """Answers with the scripted expert's keyframes for each instance it is asked about: an
    oracle that tells the evaluator's bookkeeping from the learner's skill."""

    def __init__(self, demonstrations):
        self.demonstrations = demonstrations  # instruction -> list of keyframe actions
        self.resets = 0
        self.instructions: list[str] = []
        self._queue: list[KeyframeAction] = []

    def reset(self):
        self.resets += 1
        self._queue = []

    def predict(self, observation, instruction):
        if not self._queue:
            self._queue = list(self.demonstrations[instruction])
        self.instructions.append(instruction)
        return self._queue.pop(0)


class FixedPolicy:
    """Always the same keyframe, far from anything a task needs."""

    def __init__(self, position):
        self.action = KeyframeAction(np.asarray(position, float), HAND_DOWN, True, True)

    def reset(self):
        pass

    def predict(self, observation, instruction):
        return self.action


@pytest.fixture(scope="module")
def reach_oracle():
    seed = episode_seed("val", 0)
    demo = record_demonstration("reach", seed, RecordConfig(image_size=SIZE))
    assert demo.success
    return ReplayPolicy({metaworld_task("reach").instruction: demo.keyframe_actions})


def test_the_evaluation_seeds_are_never_training_seeds():
    for split in ("val", "test"):
        assert not {episode_seed(split, i) for i in range(20)} & set(TRAIN_SEEDS)


def test_the_expert_keyframes_replayed_on_an_unseen_instance_succeed(reach_oracle, tmp_path):
    config = MetaWorldEvalConfig(("reach",), episodes=1, split="val", image_size=SIZE)
    report = evaluate_metaworld(reach_oracle, config, tmp_path, progress=False)
    assert report.task_success() == {"reach": 1.0}
    (episode,) = report.episodes
    assert episode.seed == episode_seed("val", 0)
    assert episode.success
    assert 0 < episode.steps <= 500
    assert reach_oracle.resets >= 1
    assert set(reach_oracle.instructions) == {metaworld_task("reach").instruction}
    assert episode.keyframes
    assert episode.keyframes[-1]["reached"]

    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["summary"]["tasks"] == {"reach": {"success": 1.0, "episodes": 1}}
    assert saved["summary"]["groups"] == {"easy": {"success": 1.0, "tasks": 1}}
    assert saved["summary"]["overall"] == 1.0
    assert saved["config"]["split"] == "val"
    assert saved["episodes"][0]["keyframes"][0]["position"] == pytest.approx(
        list(episode.keyframes[0]["position"])
    )
    table = (tmp_path / "results.md").read_text()
    assert "| reach | easy | 100 |" in table
    assert f"| easy | 1 | 100.0 | {DP3_BY_GROUP['easy']} |" in table


def test_a_keyframe_far_from_the_goal_fails_within_its_budget(tmp_path):
    config = MetaWorldEvalConfig(
        ("reach", "drawer-open"), episodes=1, split="val", max_keyframes=2, image_size=SIZE
    )
    report = evaluate_metaworld(FixedPolicy([-0.4, 0.45, 0.35]), config, None, progress=False)
    assert report.task_success() == {"reach": 0.0, "drawer-open": 0.0}
    for episode in report.episodes:
        assert not episode.success
        assert 1 <= len(episode.keyframes) <= 2
    assert not (tmp_path / "results.json").exists()


def test_groups_average_their_tasks_and_overall_averages_the_tasks():
    config = MetaWorldEvalConfig(("reach", "drawer-open", "push"), episodes=2, image_size=SIZE)
    records = []
    outcomes = {"reach": (True, True), "drawer-open": (True, False), "push": (False, False)}
    for task, successes in outcomes.items():
        for i, success in enumerate(successes):
            records.append(MetaWorldEpisodeRecord(task, episode_seed("test", i), "", success, 10))
    report = MetaWorldReport(config, tuple(records), 1.0)
    assert report.task_success() == {"reach": 1.0, "drawer-open": 0.5, "push": 0.0}
    groups = report.group_success()
    assert groups == {"easy": (0.75, 2), "hard": (0.0, 1)}
    assert report.overall() == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"tasks": ()}, "one or more"),
        ({"tasks": ("reach",), "episodes": 0}, ">= 1"),
        ({"tasks": ("reach",), "split": "train"}, "split"),
        ({"tasks": ("no-such-task",)}, "no-such-task"),
    ],
)
def test_a_bad_evaluation_config_is_refused(settings, message):
    with pytest.raises((ValueError, KeyError), match=message):
        MetaWorldEvalConfig(**settings)


def test_the_runner_evaluates_a_policy_served_over_loopback_zenoh(reach_oracle, tmp_path, capsys):
    endpoint = free_loopback_endpoint()
    session = open_session(BridgeConfig.server(endpoint))
    server = PolicyServer(
        session, RobotKeys("mwtest"), reach_oracle, label="oracle", clients={runner.EVAL_NODE}
    )
    try:
        status = runner.main(
            [
                "evaluate",
                "reach",
                "--connect",
                endpoint,
                "--robot-name",
                "mwtest",
                "--episodes",
                "1",
                "--split",
                "val",
                "--image-size",
                str(SIZE),
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
    finally:
        server.close()
        session.close()
    assert status == 0, capsys.readouterr().err
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["summary"]["tasks"]["reach"]["success"] == 1.0
    assert "| reach | easy | 100 |" in capsys.readouterr().out


def test_the_runner_says_so_when_no_policy_server_answers(tmp_path, capsys):
    status = runner.main(
        [
            "evaluate",
            "reach",
            "--connect",
            free_loopback_endpoint(),
            "--episodes",
            "1",
            "--image-size",
            str(SIZE),
            "--timeout",
            "1",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert status == 2
    assert "no policy server answered" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_the_runner_refuses_an_unknown_task(tmp_path, capsys):
    status = runner.main(["collect", "reach", "no-such-task", "--out", str(tmp_path / "d")])
    assert status == 2
    assert "no-such-task" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
