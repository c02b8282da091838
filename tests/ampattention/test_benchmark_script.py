"""The benchmark script runs and prints its table (its figures are not checked: noisy)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_ampattention.py"


@pytest.mark.slow
def test_benchmark_prints_a_row_per_layer(tmp_path: Path) -> None:
    out_json = tmp_path / "bench.json"
    result = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "--sizes",
            "quickstart",
            "--reps",
            "1",
            "--json",
            str(out_json),
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    for layer in ("| amp |", "| amp_no_cmrr |", "| standard |", "| nn.MHA |"):
        assert layer in result.stdout
    assert out_json.is_file()
