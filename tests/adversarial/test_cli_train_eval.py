"""Adversarial input to `rvaf train` and `rvaf eval` (issue 16, points 10 and 11): each is
refused with exit code 2 and exactly one line on stderr, `error: ...`, naming the input and the
problem; no traceback; nothing written that was not there before (no run directory made, no
checkpoint or metrics touched, no results).

The commands run in-process through typer's CliRunner (one test runs them as `python -m
rvaf_cli` too, for the real exit code and stderr). The collected dataset and the trained run
are conftest.py's; every test damages its own copy.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from cli_refusals import SYS_DIR, Outcome, assert_refused, run_in_process
from cli_runner import rvaf


@pytest.fixture
def workspace(tmp_path: Path, trained_run: Path, snapshot):
    """``tmp_path`` holding a copy of the trained run and a regular file; after the test,
    nothing under it has changed."""
    shutil.copytree(trained_run, tmp_path / "run")
    (tmp_path / "file").write_text("not a directory\n")
    before = snapshot(tmp_path)
    yield tmp_path
    assert snapshot(tmp_path) == before, "the refused command left something behind"


def _train(data: Path, out: Path, *extra: object) -> Outcome:
    return run_in_process(
        "train", "--data", data, "--out", out, "--preset", "tiny", "--steps", 3, *extra
    )


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


# ------------------------------------------------------------------ 10: rvaf train


def test_train_refuses_an_unknown_device(collected_dataset: Path, workspace: Path) -> None:
    assert_refused(
        _train(collected_dataset, workspace / "new", "--device", "tpu"), "--device", "'tpu'"
    )


@pytest.mark.parametrize(
    ("assignment", "named"),
    [("zoom_scale=3", "--set zoom_scale"), ("width=wide", "width"), ("zoom", "FIELD=VALUE")],
)
def test_train_refuses_a_bad_override(
    collected_dataset: Path, workspace: Path, assignment: str, named: str
) -> None:
    assert_refused(_train(collected_dataset, workspace / "new", "--set", assignment), named)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_train_refuses_cuda_without_cuda(collected_dataset: Path, workspace: Path) -> None:
    assert_refused(
        _train(collected_dataset, workspace / "new", "--device", "cuda"), "CUDA is not available"
    )


@pytest.mark.parametrize(
    ("out", "fragment"),
    [
        (lambda w: w / "file" / "run", "file is not a directory"),
        (lambda w: w / "file", "exists and is not a directory"),
        (lambda w: SYS_DIR / "rvaf-run", "cannot write in /sys"),
    ],
    ids=["under a file", "a file", "read-only"],
)
def test_train_refuses_an_unwritable_out(
    collected_dataset: Path, workspace: Path, out, fragment: str
) -> None:
    assert_refused(_train(collected_dataset, out(workspace)), "--out", fragment)
    assert not (SYS_DIR / "rvaf-run").exists()


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-50])


DAMAGE = {
    "model garbage": ("model.safetensors", lambda p: p.write_bytes(b"garbage")),
    "model missing": ("model.safetensors", lambda p: p.unlink()),
    "optimizer truncated": ("optimizer.safetensors", _truncate),
    "optimizer garbage": ("optimizer.json", lambda p: p.write_text("{not json")),
    "optimizer missing": ("optimizer.safetensors", lambda p: p.unlink()),
    "training garbage": ("training.json", lambda p: p.write_text("garbage")),
    "rng state": (
        "training.json",
        lambda p: _edit_json(p, lambda d: d["rng"].update(torch=[1, 2, 3])),
    ),
    "step not an integer": (
        "training.json",
        lambda p: _edit_json(p, lambda d: d.update(step="two")),
    ),
}


@pytest.mark.parametrize("case", list(DAMAGE))
def test_train_refuses_a_damaged_checkpoint(
    collected_dataset: Path, tmp_path: Path, trained_run: Path, case: str, snapshot
) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained_run, run)
    name, damage = DAMAGE[case]
    damage(run / "checkpoint" / name)
    before = snapshot(tmp_path)
    assert_refused(_train(collected_dataset, run), f"checkpoint/{name}")
    assert snapshot(tmp_path) == before  # no step trained, no metrics row, no new curve


def test_train_says_when_there_is_nothing_to_train(
    collected_dataset: Path, workspace: Path
) -> None:
    outcome = run_in_process(
        "train", "--data", collected_dataset, "--out", workspace / "run", "--preset", "tiny",
        "--steps", 2,
    )  # fmt: skip
    assert outcome.code == 0, outcome.stderr
    assert "nothing to train: the checkpoint is at step 2" in outcome.stdout
    assert "trained 2 steps" not in outcome.stdout


# ------------------------------------------------------------------- 11: rvaf eval


def _eval(checkpoint: Path, out: Path) -> Outcome:
    return run_in_process(
        "eval", "--checkpoint", checkpoint, "--tasks", "reach_target", "--episodes", 1,
        "--runs", 1, "--max-steps", 1, "--out", out,
    )  # fmt: skip


EVAL_FAULTS = {
    "config garbage": ("config.json", lambda p: p.write_bytes(b"\xff\xfe{{"), "not valid JSON"),
    "config a list": ("config.json", lambda p: p.write_text("[]"), "expected a JSON object"),
    "config without config": (
        "config.json",
        lambda p: _edit_json(p, lambda d: d.pop("config")),
        "missing field 'config'",
    ),
    "config bad field": (
        "config.json",
        lambda p: _edit_json(p, lambda d: d["config"].update(views="top")),
        "RVAFConfig.views must be a list of strings, got 'top'",
    ),
    "config unknown field": (
        "config.json",
        lambda p: _edit_json(p, lambda d: d["config"].update(colour="red")),
        "unknown RVAFConfig fields ['colour']",
    ),
    "training garbage": ("training.json", lambda p: p.write_text("\x00\x01"), "not valid JSON"),
    "unknown camera": (
        "training.json",
        lambda p: _edit_json(p, lambda d: d.update(cameras=["front", "ceiling"])),
        "trained on cameras ['front', 'ceiling']; the simulator renders",
    ),
}


@pytest.mark.parametrize("case", list(EVAL_FAULTS))
def test_eval_refuses_a_damaged_checkpoint(
    tmp_path: Path, trained_run: Path, case: str, snapshot, rerecord_digests
) -> None:
    name, damage, fragment = EVAL_FAULTS[case]
    checkpoint = tmp_path / "run" / "checkpoint"
    shutil.copytree(trained_run, checkpoint.parent)
    damage(checkpoint / name)
    rerecord_digests(checkpoint)
    before = snapshot(tmp_path)
    assert_refused(_eval(checkpoint, tmp_path / "eval"), name, fragment)
    assert snapshot(tmp_path) == before  # no eval/ results


@pytest.mark.slow
def test_refusals_are_one_line_from_the_real_command(
    collected_dataset: Path, tmp_path: Path
) -> None:
    """The same refusals through `python -m rvaf_cli`: the real exit code and stderr (no log
    line or progress bar before the error)."""
    trained = rvaf(
        "train",
        "--data",
        collected_dataset,
        "--out",
        tmp_path / "x",
        "--device",
        "tpu",
        timeout=300,
    )
    assert_refused(Outcome(trained.returncode, trained.stdout, trained.stderr), "'tpu'")
    assert not (tmp_path / "x").exists()
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "config.json").write_text("[]")
    evaluated = rvaf(
        "eval", "--checkpoint", tmp_path / "ckpt", "--tasks", "reach_target",
         "--out", tmp_path / "eval",
        timeout=300,
    )  # fmt: skip
    assert_refused(
        Outcome(evaluated.returncode, evaluated.stdout, evaluated.stderr),
        "config.json: expected a JSON object, got list",
    )
    assert not (tmp_path / "eval").exists()
