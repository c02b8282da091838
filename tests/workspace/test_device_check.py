"""The prepared accelerator check runs: on the CPU with tiny sizes (``--smoke``), every command
of ``benchmarks/device_check.sh`` as it would run on a GPU, so that the script cannot rot while
no GPU is lent to the project."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "device_check.sh"


@pytest.mark.slow
def test_the_device_check_runs_every_step_on_the_cpu() -> None:
    result = subprocess.run(
        ["bash", str(SCRIPT), "--smoke"], capture_output=True, text=True, timeout=600
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    out = result.stdout
    for section in ("== 1. CUDA-only tests", "== 2. attention benchmark", "== 3. training steps"):
        assert section in out
    assert out.count("| amp |") == 2  # float32 and bfloat16
    assert "steps/s" in out
    assert "peak memory" in out
    assert out.rstrip().endswith("== device check done")


def test_without_cuda_the_full_check_refuses_clearly() -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    result = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "no CUDA device here; use --smoke" in result.stderr
