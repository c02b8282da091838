"""RVAF++ from the command line: `rvaf train --preset tiny_plus --encoder-weights DIR` on a
collected dataset, then `rvaf eval` on its checkpoint with no extra flag (the checkpoint
remembers the encoder's directory), and with `--encoder-weights` once the encoder has moved."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from cli_runner import rvaf

from rvaf_model.encoders.sam2_weights import save_random_encoder


@pytest.mark.slow
def test_train_and_eval_tiny_plus(tmp_path: Path) -> None:
    data, run, encoder = tmp_path / "data", tmp_path / "run", tmp_path / "sam2"
    collected = rvaf("collect", "--tasks", "reach_target", "--episodes", "1", "--out", str(data))
    assert collected.returncode == 0, collected.stderr[-3000:]
    save_random_encoder(encoder)  # a tiny SAM2 of the real classes, via save_pretrained

    trained = rvaf(
        "train",
        "--data",
        str(data),
        "--out",
        str(run),
        "--preset",
        "tiny_plus",
        "--steps",
        "2",
        "--encoder-weights",
        str(encoder),
        "--device",
        "cpu",
    )
    assert trained.returncode == 0, trained.stderr[-3000:]
    checkpoint = run / "checkpoint"
    assert (checkpoint / "adapter.safetensors").is_file()
    assert not (checkpoint / "model.safetensors").exists()
    record = json.loads((checkpoint / "base_encoder.json").read_text())
    assert record["weights"] == str(encoder.resolve())

    def evaluate(*extra: str) -> subprocess.CompletedProcess[str]:
        return rvaf(
            "eval",
            "--checkpoint",
            str(checkpoint),
            "--tasks",
            "reach_target",
            "--episodes",
            "1",
            "--runs",
            "1",
            "--max-steps",
            "1",
            "--out",
            str(tmp_path / "eval"),
            *extra,
        )

    result = evaluate()
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| **overall** |" in result.stdout

    moved = encoder.rename(tmp_path / "sam2-moved")
    missing = evaluate()
    assert missing.returncode == 2
    assert "hf download" in missing.stderr
    assert str(encoder.resolve()) in missing.stderr
    result = evaluate("--encoder-weights", str(moved))
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| **overall** |" in result.stdout
