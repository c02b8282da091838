"""The benchmark scripts run and print their tables (their figures are not checked: noisy)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def _run(script: str, *args: str) -> str:
    """Run a benchmark script as a user would; its stdout."""
    result = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    return result.stdout


@pytest.mark.slow
def test_benchmark_prints_a_row_per_layer(tmp_path: Path) -> None:
    out_json = tmp_path / "bench.json"
    stdout = _run(
        "bench_ampattention.py",
        "--sizes",
        "quickstart-inter",
        "quickstart-inter-infer",
        "--reps",
        "1",
        "--runs",
        "2",
        "--json",
        str(out_json),
    )
    for layer in ("| amp |", "| amp_no_cmrr |", "| standard |", "| nn.MHA |"):
        assert layer in stdout
    assert out_json.is_file()


@pytest.mark.slow
def test_breakdown_prints_every_pass_and_the_budget() -> None:
    stdout = _run("bench_ampattention_breakdown.py", "--reps", "1")
    for row in ("standard layer", "amp layer", "sdpa core", "amp kernel", "amp products"):
        assert f"| {row} |" in stdout
    assert "the kernel may take" in stdout
