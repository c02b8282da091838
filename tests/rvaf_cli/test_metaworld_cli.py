"""`rvaf collect|train|eval --suite metaworld` from the workspace: the refusals, finding
suites/metaworld, training in the dataset's own scene cube, and (slow) the three commands end to
end through suites/metaworld's environment."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from cli_runner import rvaf, rvaf_ok
from recorded_datasets import BOUNDS, write_recording

from rvaf_cli.commands.model_commands import _scene_bounds_of_the_data
from rvaf_cli.workflows import metaworld_suite
from rvaf_model.config import tiny

REPOSITORY = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--video"], "--video"),
        (["--workers", "2"], "--workers"),
        (["--cameras", "front"], "--cameras"),
    ],
)
def test_collect_refuses_what_the_metaworld_suite_does_not_do(tmp_path, flags, named):
    result = rvaf("collect", "--suite", "metaworld", "--tasks", "reach", "--out", tmp_path, *flags)
    assert result.returncode != 0
    assert named in result.stderr
    assert not list(tmp_path.iterdir())


# keyword of collect_metaworld_demos, its flag, a value, what the rvaf suite's refusal says
RECORDER_OPTIONS = [
    ("merge_tolerance", "--merge-tolerance", 0.02, "the rvaf suite's recorder merges at 5 mm"),
    ("path_tolerance", "--path-tolerance", 0.01, "the rvaf suite keeps every keyframe"),
    ("between_frames", "--between-frames", 2, "the rvaf suite stores keyframes only"),
]


@pytest.mark.parametrize(("keyword", "flag", "value", "refusal"), RECORDER_OPTIONS)
def test_a_recorder_option_reaches_the_runner_and_only_for_metaworld(
    tmp_path, monkeypatch, keyword, flag, value, refusal
):
    commands = []
    monkeypatch.setattr(metaworld_suite, "_run", lambda command: commands.append(command) or 0)
    status = metaworld_suite.collect_metaworld_demos(
        ["peg-insert-side"], 2, tmp_path, **{keyword: value}
    )
    assert status == 0
    assert commands[0][-2:] == [flag, str(value)]
    metaworld_suite.collect_metaworld_demos(["reach"], 1, tmp_path)
    assert flag not in commands[1]  # the recorder's default
    result = rvaf("collect", "--tasks", "reach_target", "--out", tmp_path / "d", flag, str(value))
    assert result.returncode != 0
    assert f"{flag} is for --suite metaworld; {refusal}" in result.stderr
    assert not (tmp_path / "d").exists()


def test_collect_names_an_unknown_metaworld_task_before_starting(tmp_path):
    result = rvaf(
        "collect", "--suite", "metaworld", "--tasks", "reach,pick-lift", "--out", tmp_path
    )
    assert result.returncode != 0
    assert "pick-lift" in result.stderr
    assert "rvaf tasks --suite metaworld" in result.stderr


def test_an_unknown_suite_is_refused(tmp_path):
    for command in (["collect", "--out", tmp_path], ["eval", "-c", tmp_path]):
        result = rvaf(*command, "--suite", "rlbench", "--tasks", "reach")
        assert result.returncode != 0
        assert "rlbench" in result.stderr


def test_eval_refuses_runs_videos_and_predictions_for_metaworld(tmp_path):
    for flag in (["--runs", "2"], ["--video"], ["--save-predictions"]):
        result = rvaf("eval", "--suite", "metaworld", "-c", tmp_path, "--tasks", "reach", *flag)
        assert result.returncode != 0
        assert flag[0] in result.stderr


def test_the_metaworld_project_is_found_in_the_clone_or_where_the_environment_says(
    tmp_path, monkeypatch
):
    monkeypatch.delenv(metaworld_suite.PROJECT_ENV, raising=False)
    assert metaworld_suite.metaworld_project() == REPOSITORY / "suites" / "metaworld"
    command = metaworld_suite.runner_command(["collect", "reach"])
    assert command[-4:] == ["-m", metaworld_suite.RUNNER, "collect", "reach"]
    assert str(REPOSITORY / "suites" / "metaworld") in command

    monkeypatch.setenv(metaworld_suite.PROJECT_ENV, str(tmp_path))
    with pytest.raises(metaworld_suite.MetaWorldSuiteError, match=r"no pyproject\.toml"):
        metaworld_suite.metaworld_project()


def test_training_takes_the_scene_cube_the_dataset_was_recorded_in(tmp_path):
    data = write_recording(tmp_path / "recording", episodes=1)
    config = tiny()
    assert tuple(config.scene_bounds) != BOUNDS
    assert tuple(_scene_bounds_of_the_data(config, data, []).scene_bounds) == BOUNDS
    chosen = dataclasses.replace(config, scene_bounds=(-1.0, -1.0, 0.0, 1.0, 1.0, 1.0))
    kept = _scene_bounds_of_the_data(chosen, data, ["scene_bounds=[-1,-1,0,1,1,1]"])
    assert kept is chosen


def test_the_configs_default_cube_is_the_rvaf_scenes():
    # The CLI recognises data of the rvaf scene by this default (a crop rule depends on it).
    from rvaf_model.config import RVAFConfig
    from rvaf_sim.scene import SCENE_BOUNDS

    assert tuple(RVAFConfig().scene_bounds) == tuple(SCENE_BOUNDS)


def test_a_preset_cube_cropping_the_rvaf_scene_is_kept_only_for_rvaf_scene_data(tmp_path):
    from rvaf_model.config import SUITE_WORKSPACE

    rvaf_scene = tiny().scene_bounds
    config = dataclasses.replace(tiny(), scene_bounds=SUITE_WORKSPACE)
    in_the_rvaf_scene = write_recording(tmp_path / "rvaf", episodes=1, scene_bounds=rvaf_scene)
    assert _scene_bounds_of_the_data(config, in_the_rvaf_scene, []) is config
    # Another recorder's cube holds the crop too, but it is not the scene the crop was made
    # for: its own cube is taken.
    elsewhere = write_recording(tmp_path / "other", episodes=1, scene_bounds=(-1, -1, -1, 1, 1, 1))
    taken = _scene_bounds_of_the_data(config, elsewhere, [])
    assert tuple(taken.scene_bounds) == (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)


@pytest.mark.slow
def test_collect_train_and_eval_on_metaworld_from_the_workspace(tmp_path):
    data, run, results = tmp_path / "data", tmp_path / "run", tmp_path / "eval"
    collected = rvaf_ok(
        "collect", "--suite", "metaworld", "--tasks", "reach", "--episodes", "1", "--out", data
    )
    assert "Meta-World demonstrations of 1 tasks" in collected.stdout
    assert json.loads((data / "dataset.json").read_text())["tasks"] == {"reach": 1}

    trained = rvaf_ok("train", "--data", data, "--out", run, "--preset", "tiny", "--steps", "2")
    assert "scene cube from" in trained.stdout

    rvaf_ok(
        "eval",
        "--suite",
        "metaworld",
        "-c",
        run / "checkpoint",
        "--tasks",
        "reach",
        "--episodes",
        "1",
        "--split",
        "val",
        "--max-steps",
        "1",
        "--out",
        results,
        timeout=900,
    )
    saved = json.loads((results / "results.json").read_text())
    assert set(saved["summary"]["tasks"]) == {"reach"}
    assert saved["config"]["split"] == "val"
    (episode,) = saved["episodes"]
    assert len(episode["keyframes"]) == 1  # one policy answer, served over loopback
    assert (results / "results.md").is_file()
