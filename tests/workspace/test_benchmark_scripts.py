"""The speed benchmarks of issue 17 run and print their tables, on a tiny configuration (their
figures are not checked: timings are noisy, and they belong to the scripts, not to tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCHMARKS = ROOT / "benchmarks"


def _run(script: str, *args: object, timeout: float = 600) -> str:
    result = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *(str(a) for a in args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return result.stdout


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two collected `reach_target` demonstrations."""
    from rvaf_sim.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("bench") / "data"
    config = CollectConfig(tasks=("reach_target",), episodes=2, out=out, isolate=True)
    assert len(collect(config, progress=False).written) == 2
    return out


@pytest.mark.slow
def test_the_step_profile_prints_every_part(dataset: Path, tmp_path: Path) -> None:
    out = _run(
        "profile_training_step.py", "--data", dataset, "--preset", "tiny", "--steps", 2,
        "--warmup", 1, "--json", tmp_path / "profile.json",
    )  # fmt: skip
    for part in (
        "stage 1: virtual views",
        "stage 2: inter-view attention",
        "backward",
        "optimizer (LAMB)",
    ):
        assert f"| {part}" in out or f"|   {part}" in out, part
    assert (tmp_path / "profile.json").is_file()


@pytest.mark.slow
def test_the_ab_comparison_runs_both_trees(dataset: Path) -> None:
    out = _run(
        "ab_training_step.py", "--data", dataset, "--base", "HEAD", "--preset", "tiny",
        "--rounds", 1, "--steps", 1, "--warmup", 1,
    )  # fmt: skip
    assert "| base HEAD |" in out
    assert "speed-up (base time / this time)" in out


@pytest.mark.slow
def test_the_policy_latency_benchmark_prints_both_attentions() -> None:
    out = _run("bench_policy_latency.py", "--preset", "tiny", "--reps", 1)
    assert "| amp |" in out
    assert "| standard |" in out


@pytest.mark.slow
def test_the_training_fit_reports_every_sample_of_the_chosen_tasks(
    dataset: Path, tmp_path: Path
) -> None:
    import json

    from rvaf_core.dataset import Dataset
    from rvaf_model.checkpoint.directory import save_checkpoint
    from rvaf_model.config import tiny
    from rvaf_model.network.model import RVAFModel

    config = tiny()
    save_checkpoint(tmp_path / "ckpt", config, RVAFModel(config, 384))  # MiniLM's width
    out = _run(
        "training_fit.py", dataset, tmp_path / "ckpt", "--tasks", "reach_target",
        "--grid-refinement", 2, "--json", tmp_path / "fit.json",
    )  # fmt: skip
    assert "| reach_target |" in out
    errors = json.loads((tmp_path / "fit.json").read_text())["errors_m"]["reach_target"]
    data = Dataset(dataset)
    samples = sum(len(data.load_episode(t, i).keyframe_actions) for t, i in data.episodes())
    assert len(errors["first"]) == 2  # one first keyframe per episode
    assert len(errors["first"]) + len(errors["later"]) == samples
    assert len(errors["first_rotation"]) == 2
    assert len(errors["later_rotation"]) == len(errors["later"])
    assert all(0.0 <= turn <= np.pi for turn in errors["first_rotation"] + errors["later_rotation"])
    assert len(errors["stage1"]) == samples  # the tiny preset is coarse-to-fine
    assert len(errors["stage1_outside"]) == samples
    assert set(errors["stage1_outside"]) <= {0.0, 1.0}


@pytest.mark.slow
def test_the_instruction_order_probe_prints_a_row_per_seed() -> None:
    out = _run("instruction_order_probe.py", "--train", 20, "--seeds", 2)
    rows = [line for line in out.splitlines() if line.startswith("| ") and "seed" not in line]
    assert [row.split("|")[1].strip() for row in rows] == ["0", "1"]
    for row in rows:
        first, all_three = (float(cell) for cell in row.split("|")[3:5])
        assert 0.0 <= all_three <= first <= 100.0
