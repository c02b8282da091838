"""`rvaf quickstart` end to end in a reduced configuration, then `rvaf eval` on its checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_runner import rvaf, rvaf_ok

from rvaf_core.seeds import TEST_SEEDS, VAL_SEEDS
from rvaf_sim.evaluation import EpisodeResult, EvalConfig, EvalReport


@pytest.fixture(scope="module")
def quickstart_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("qs") / "run"
    result = rvaf(
        "quickstart",
        "--out",
        str(out),
        "--tasks",
        "reach_target",
        "--episodes",
        "2",
        "--preset",
        "tiny",
        "--steps",
        "3",
        "--eval-episodes",
        "1",
        "--max-steps",
        "1",
        "--workers",
        "1",
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return out, result.stdout


@pytest.mark.slow
def test_quickstart_writes_everything_it_announces(quickstart_run: tuple[Path, str]) -> None:
    out, stdout = quickstart_run
    assert "| reach_target |" in stdout
    assert "total" in stdout
    for path in (
        "train/checkpoint/model.safetensors",
        "train/checkpoint/config.json",
        "train/loss_curve.png",
        "train/metrics.csv",
        "eval/results.md",
        "eval/results.json",
        "data/dataset.json",
    ):
        assert (out / path).is_file(), path
    assert list((out / "eval" / "videos" / "reach_target").glob("*.mp4"))
    results = json.loads((out / "eval" / "results.json").read_text())
    assert set(results["summary"]) == {"reach_target", "overall"}
    seeds = [e["seed"] for e in results["episodes"]]
    assert results["config"]["split"] == "test"  # the quickstart reports on test episodes
    assert all(seed in TEST_SEEDS for seed in seeds)


@pytest.mark.slow
def test_eval_command_prints_the_table(quickstart_run: tuple[Path, str], tmp_path: Path) -> None:
    out, _ = quickstart_run
    result = rvaf(
        "eval",
        "--checkpoint",
        str(out / "train" / "checkpoint"),
        "--tasks",
        "reach_target",
        "--episodes",
        "2",
        "--runs",
        "2",
        "--max-steps",
        "1",
        "--out",
        str(tmp_path / "eval"),
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| **overall** |" in result.stdout
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    episodes = results["episodes"]
    assert len(episodes) == 4
    assert {e["run"] for e in episodes} == {0, 1}
    assert results["config"]["split"] == "test"  # the default: reported figures
    assert all(e["seed"] in TEST_SEEDS for e in episodes)
    assert "unseen test episodes" in result.stdout


@pytest.mark.slow
def test_eval_on_the_validation_split(quickstart_run: tuple[Path, str], tmp_path: Path) -> None:
    out, _ = quickstart_run
    checkpoint = str(out / "train" / "checkpoint")
    result = rvaf_ok(
        "eval", "--checkpoint", checkpoint, "--tasks", "reach_target", "--episodes", "1",
        "--runs", "1", "--max-steps", "1", "--split", "val", "--out", str(tmp_path / "eval"),
        "--grid-refinement", "2", "--stage2-passes", "2",  # decoding options, as a user tries them
        timeout=600,
    )  # fmt: skip
    assert "unseen val episodes" in result.stdout
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert results["config"]["split"] == "val"
    assert all(e["seed"] in VAL_SEEDS for e in results["episodes"])


def test_report_means_and_stds_over_runs() -> None:
    config = EvalConfig(tasks=("a", "b"), episodes=2, runs=2)

    def result(task: str, run: int, success: bool) -> EpisodeResult:
        return EpisodeResult(task, 1_000_000, "", success, 1, run=run)

    report = EvalReport(
        config,
        [
            result("a", 0, True),
            result("a", 0, True),
            result("a", 1, True),
            result("a", 1, False),
            result("b", 0, False),
            result("b", 0, False),
            result("b", 1, True),
            result("b", 1, False),
        ],
    )
    summary = report.summary()
    assert summary["a"] == {"mean": 0.75, "std": 0.25}
    assert summary["b"] == {"mean": 0.25, "std": 0.25}
    assert summary["overall"] == {"mean": 0.5, "std": 0.0}  # runs: (1 + 0)/2 and (0.5 + 0.5)/2
    assert "| **overall** | 50.0 ± 0.0 |" in report.markdown()


@pytest.mark.slow
def test_ablation_runs_every_row_and_writes_its_table(tmp_path: Path) -> None:
    out = tmp_path / "ablation"
    command = [
        "ablate",
        "--out",
        str(out),
        "--tasks",
        "pick_and_lift",
        "--episodes",
        "2",
        "--seeds",
        "1",
        "--preset",
        "tiny",
        "--steps",
        "2",
        "--eval-episodes",
        "1",
        "--max-steps",
        "1",
        "--attention-episodes",
        "1",
    ]
    result = rvaf_ok(*command, timeout=900)
    rows = json.loads((out / "ablation.json").read_text())
    assert [r["variant"] for r in rows] == ["amp", "amp_no_cmrr", "standard"]
    for row in rows:
        assert 0.0 <= row["trr"] <= 1.0
        assert 0.0 <= row["tir"] <= 1.0
        assert row["trr"] + row["tir"] <= 1.0 + 1e-6
        assert row["train_seconds"] > 0
    assert (out / "ablation.png").stat().st_size > 1000
    assert list((out / "amp" / "seed0" / "attention").glob("*.png"))
    assert "| amp_no_cmrr |" in result.stdout
    assert "| pick_and_lift | " in result.stdout  # the per-task table
    assert "train:" in result.stderr  # the progress bar of each training

    # Run again: every finished run is reused from its result.json, not trained again.
    saved = out / "standard" / "seed0" / "result.json"
    record = json.loads(saved.read_text())
    record["result"]["success"] = 0.123
    saved.write_text(json.dumps(record))
    again = rvaf_ok(*command, timeout=900)
    rows = json.loads((out / "ablation.json").read_text())
    assert rows[2]["success_mean"] == pytest.approx(0.123)
    assert "train:" not in again.stderr  # no progress bar of a training

    # A result written under other settings is refused, not mixed into the table.
    other = [*command[:-8], "--steps", "3", *command[-6:]]
    refused = rvaf(*other, timeout=900)
    assert refused.returncode != 0
    assert "other settings" in refused.stderr


def test_ablation_refuses_an_unknown_row_before_collecting(tmp_path: Path) -> None:
    out = tmp_path / "ablation"
    result = rvaf("ablate", "--out", str(out), "--variants", "amp,flash", timeout=120)
    assert result.returncode == 2
    assert "variants must be distinct names from amp, amp_no_cmrr, standard" in result.stderr
    assert "flash" in result.stderr
    assert not out.exists()  # nothing collected or trained


def test_the_per_task_table_is_mean_and_spread_over_seeds() -> None:
    from rvaf_cli.workflows.ablation import per_task_markdown

    def seed(a: float, b: float) -> dict:
        return {"per_task": {"reach": a, "drawer": b}, "success": (a + b) / 2}

    rows = [
        {"variant": "amp", "seeds": [seed(1.0, 0.5), seed(0.8, 0.7)]},
        {"variant": "standard", "seeds": [seed(0.6, 0.2), seed(0.6, 0.4)]},
    ]
    lines = per_task_markdown(("reach", "drawer"), rows)
    assert lines[0] == "| task | amp | standard |"
    assert lines[2] == "| reach | 90.0 ± 10.0 | 60.0 ± 0.0 |"
    assert lines[3] == "| drawer | 60.0 ± 10.0 | 30.0 ± 10.0 |"
    assert lines[4] == "| **average** | 75.0 ± 0.0 | 45.0 ± 5.0 |"


def test_task_lists_take_all_commas_and_a_default() -> None:
    from rvaf_cli.commands.sim_commands import chosen_tasks
    from rvaf_sim.tasks.registry import task_names

    assert chosen_tasks(["all"], ("reach_target",)) == tuple(task_names())
    assert len(task_names()) == 8
    assert chosen_tasks(None, ("reach_target",)) == ("reach_target",)
    assert chosen_tasks(["open_drawer,turn_tap", "push_buttons"], ()) == (
        "open_drawer",
        "turn_tap",
        "push_buttons",
    )
