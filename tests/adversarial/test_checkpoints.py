"""Adversarial checkpoints and run directories (issue 16, points 6, 7, 8 and the library side of
10): crashes at every step of a checkpoint save, what older saves left, damaged and foreign
files, bogus steps. Each fault is recovered from, or refused with a ``CheckpointError`` naming
the file, before anything of the run is overwritten.

One real run is trained once (the tiny preset, 2 steps, a checkpoint after each, on a
collected_dataset dataset); every test works on its own copy.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from rvaf_model.checkpoint.directory import load_config, load_weights, save_checkpoint
from rvaf_model.checkpoint.files import CheckpointError
from rvaf_model.config import tiny
from rvaf_model.network.model import RVAFModel
from rvaf_model.training.loop import TrainOptions, train

CONFIG = tiny()
TEXT_DIM = 384  # the default text encoder's (MiniLM) width, which training uses


class Crash(BaseException):
    """A kill -9 at this point: no handler of the code under test runs."""


def _train(data: Path, out: Path, steps: int, **options: object):
    return train(
        CONFIG,
        TrainOptions(data=data, out=out, steps=steps, save_every=1, progress=False, **options),
    )


@pytest.fixture
def run(trained_run: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(trained_run, copy)
    return copy


def _metric_steps(run: Path) -> list[int]:
    with (run / "metrics.csv").open() as handle:
        return [int(row["step"]) for row in csv.DictReader(handle)]


def _step(run: Path) -> int:
    return json.loads((run / "checkpoint" / "training.json").read_text())["step"]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


# ------------------------------------------------------------- 6: crash-safe replacement


def _crash_on_rename(monkeypatch: pytest.MonkeyPatch, checkpoint: Path, which: int) -> None:
    """Crash at the ``which``-th rename that moves a directory into place at ``checkpoint``
    (the first is the first save's), whatever the code calls its other entries."""
    real, seen = os.rename, []

    def rename(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        if Path(dst) == checkpoint:
            seen.append(dst)
            if len(seen) == which:
                monkeypatch.setattr(os, "rename", real)
                raise Crash("between the renames")
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)


def test_a_crash_between_the_renames_resumes_from_the_new_checkpoint(
    collected_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The probe's case: the old checkpoint moved aside, the new one not yet in place."""
    run = tmp_path / "run"
    _crash_on_rename(monkeypatch, run / "checkpoint", which=2)  # the save after step 2
    with pytest.raises(Crash):
        _train(collected_dataset, run, steps=3)
    monkeypatch.undo()
    assert not (run / "checkpoint").exists()

    result = _train(collected_dataset, run, steps=3)
    assert (result.start_step, result.steps) == (2, 3)  # resumed, not restarted at 0
    assert _metric_steps(run) == [0, 1, 2]  # one row per step
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint", "loss_curve.png", "metrics.csv"]


@pytest.mark.parametrize("k", [1, 2, 3], ids=["commit", "old aside", "new in"])
def test_a_crash_at_every_rename_of_a_save_keeps_a_whole_checkpoint(
    run: Path, monkeypatch: pytest.MonkeyPatch, k: int
) -> None:
    from rvaf_model.checkpoint.directory import recover_checkpoint
    from rvaf_model.checkpoint.training_state import load_training_state

    checkpoint = run / "checkpoint"
    model = RVAFModel(CONFIG, TEXT_DIM)
    load_weights(checkpoint, model)
    real, calls = os.rename, []

    def rename(src: os.PathLike[str], dst: os.PathLike[str]) -> None:
        calls.append(dst)
        if len(calls) == k:
            monkeypatch.setattr(os, "rename", real)
            raise Crash(f"rename {k}")
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(Crash):
        save_checkpoint(checkpoint, CONFIG, model, training={"step": 7, "total_steps": 9})
    monkeypatch.undo()
    recover_checkpoint(checkpoint)
    assert load_training_state(checkpoint).step == (2 if k == 1 else 7)
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint", "loss_curve.png", "metrics.csv"]


def test_every_file_of_a_checkpoint_is_synced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    synced: list[str] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        synced.append(os.path.basename(os.readlink(f"/proc/self/fd/{fd}")))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    model = RVAFModel(CONFIG, TEXT_DIM)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    save_checkpoint(tmp_path / "checkpoint", CONFIG, model, optimizer, {"step": 1})
    files = {p.name for p in (tmp_path / "checkpoint").iterdir()}
    assert files == {
        "config.json",
        "model.safetensors",
        "optimizer.safetensors",
        "optimizer.json",
        "training.json",
        "manifest.json",
    }
    assert files <= set(synced)
    assert tmp_path.name in synced  # the renames themselves


# ------------------------------------------------------------------------- 7: no litter


def test_leftovers_of_interrupted_saves_are_deleted_on_resume(
    collected_dataset: Path, run: Path
) -> None:
    pid = _dead_pid()
    for name in (f".tmp-{pid}-checkpoint", f".old-{pid}-checkpoint", f".tmp-checkpoint-{pid}-ab"):
        (run / name).mkdir()  # older saves' names, and this version's staged directory
        (run / name / "model.safetensors").write_bytes(b"\0" * 1000)
    _train(collected_dataset, run, steps=3)
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint", "loss_curve.png", "metrics.csv"]


def test_a_resume_adds_no_duplicate_metrics_rows(collected_dataset: Path, run: Path) -> None:
    # A crash after the row of step 2 was logged but before step 3's checkpoint was saved.
    rows = (run / "metrics.csv").read_text().splitlines()
    (run / "metrics.csv").write_text("\n".join([*rows, "2" + rows[-1][1:]]) + "\n")
    assert _metric_steps(run) == [0, 1, 2]
    _train(collected_dataset, run, steps=4)
    assert _metric_steps(run) == [0, 1, 2, 3]


def test_an_older_saves_interrupted_rename_is_refused_and_named(
    collected_dataset: Path, run: Path, snapshot
) -> None:
    """What version 1 left in the probe: checkpoint missing, the previous one aside."""
    pid = _dead_pid()
    (run / "checkpoint").rename(run / f".old-{pid}-checkpoint")
    before = snapshot(run)
    with pytest.raises(CheckpointError, match=f"previous checkpoint in .*old-{pid}-checkpoint"):
        _train(collected_dataset, run, steps=3)
    assert snapshot(run) == before


def test_metrics_without_a_checkpoint_are_not_overwritten(
    collected_dataset: Path, run: Path, snapshot
) -> None:
    shutil.rmtree(run / "checkpoint")
    before = snapshot(run)
    with pytest.raises(CheckpointError, match=r"holds metrics\.csv, loss_curve\.png but no checkp"):
        _train(collected_dataset, run, steps=3)
    assert snapshot(run) == before


# ------------------------------------------------------ 8: config.json and training.json


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


CONFIG_FAULTS = {
    "garbage": (lambda p: p.write_text("{garbage"), "config.json: not valid JSON"),
    "a list": (lambda p: p.write_text("[1, 2]"), "config.json: expected a JSON object"),
    "an unknown version": (
        lambda p: _edit_json(p, lambda d: d.update(checkpoint_version=99)),
        "config.json: checkpoint version 99",
    ),
    "no config": (lambda p: _edit_json(p, lambda d: d.pop("config")), "missing field 'config'"),
    "a bad field": (
        lambda p: _edit_json(p, lambda d: d["config"].update(width="wide")),
        "RVAFConfig.width must be an integer, got 'wide'",
    ),
    "another config": (
        lambda p: _edit_json(p, lambda d: d["config"].update(attention="standard")),
        "trained with another config .*attention: checkpoint 'standard', this run 'amp'",
    ),
}


@pytest.mark.parametrize("case", list(CONFIG_FAULTS))
def test_resume_checks_config_json(
    collected_dataset: Path, run: Path, case: str, snapshot, rerecord_digests
) -> None:
    damage, match = CONFIG_FAULTS[case]
    damage(run / "checkpoint" / "config.json")
    rerecord_digests(run / "checkpoint")
    before = snapshot(run)
    with pytest.raises(CheckpointError, match=match):
        _train(collected_dataset, run, steps=3)
    assert snapshot(run) == before  # resumed over and overwritten: not any more


STEP_FAULTS = {
    "past its own total": ({"step": 10**9}, "'total_steps' must be an integer ≥ 1 and ≥ 'step'"),
    "negative": ({"step": -1}, "'step' must be an integer ≥ 0, got -1"),
    "a string": ({"step": "2"}, "'step' must be an integer ≥ 0, got '2'"),
    "a float": ({"step": 2.5}, "'step' must be an integer ≥ 0, got 2.5"),
    "a boolean": ({"step": True}, "'step' must be an integer ≥ 0, got True"),
    "missing": ({"step": None}, "'step' must be an integer ≥ 0, got None"),
    "rng too short": ({"rng": {"torch": [1, 2, 3]}}, "'rng.torch' must be a list of 5056 bytes"),
    "rng not bytes": ({"rng": {"torch": [300] * 5056}}, "'rng.torch' must be a list of 5056"),
    "rng a string": ({"rng": {"torch": "seed"}}, "'rng.torch' must be a list of 5056 bytes"),
}


@pytest.mark.parametrize("case", list(STEP_FAULTS))
def test_resume_checks_training_json(
    collected_dataset: Path, run: Path, case: str, snapshot, rerecord_digests
) -> None:
    changes, match = STEP_FAULTS[case]
    _edit_json(run / "checkpoint" / "training.json", lambda d: d.update(changes))
    rerecord_digests(run / "checkpoint")
    before = snapshot(run)
    with pytest.raises(CheckpointError, match=match) as error:
        _train(collected_dataset, run, steps=3)
    assert "training.json" in str(error.value)
    assert snapshot(run) == before


def test_a_checkpoint_at_the_end_trains_nothing_and_says_so(
    collected_dataset: Path, run: Path, snapshot
) -> None:
    before = snapshot(run)
    result = _train(collected_dataset, run, steps=2)
    assert (result.start_step, result.steps, result.trained_steps) == (2, 2, 0)
    assert result.samples_per_second == 0
    assert result.final_metrics["loss"] > 0  # the checkpoint's, not an empty dict
    shorter = _train(collected_dataset, run, steps=1)  # past --steps: still step 2, nothing trained
    assert (shorter.steps, shorter.trained_steps) == (2, 0)
    assert snapshot(run) == before


# -------------------------------------------------- 10: damaged files, CheckpointError


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-50])


def _flip_last_byte(path: Path) -> None:
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 0x01  # inside the last tensor's data: a still valid file, other numbers
    path.write_bytes(bytes(raw))


def _to_dev_zero(path: Path) -> None:
    path.unlink()
    path.symlink_to("/dev/zero")


FILE_FAULTS = {
    "model truncated": ("model.safetensors", _truncate, "bytes, but manifest.json records"),
    "model garbage": ("model.safetensors", lambda p: p.write_bytes(b"x" * 64), "bytes, but"),
    "model missing": ("model.safetensors", lambda p: p.unlink(), "missing file"),
    "model bit flip": ("model.safetensors", _flip_last_byte, r"SHA-256 .* differs"),
    "model /dev/zero": ("model.safetensors", _to_dev_zero, "not a regular file"),
    "optimizer truncated": ("optimizer.safetensors", _truncate, "bytes, but manifest"),
    "optimizer garbage": ("optimizer.json", lambda p: p.write_text("{no"), "bytes, but"),
    "optimizer missing": ("optimizer.json", lambda p: p.unlink(), "missing file"),
    "training garbage": ("training.json", lambda p: p.write_text("]"), "bytes, but manifest"),
    "training missing": ("training.json", lambda p: p.unlink(), "missing file"),
}


@pytest.mark.parametrize("case", list(FILE_FAULTS))
def test_a_damaged_checkpoint_file_is_named(
    collected_dataset: Path, run: Path, case: str, snapshot
) -> None:
    name, damage, match = FILE_FAULTS[case]
    damage(run / "checkpoint" / name)
    before = None if "/dev/zero" in case else snapshot(run)  # never read /dev/zero
    with pytest.raises(CheckpointError, match=match) as error:
        _train(collected_dataset, run, steps=3)
    assert f"checkpoint/{name}" in str(error.value)
    if before is not None:
        assert snapshot(run) == before


# A writer's bug rather than damage: the digests match, the contents do not fit.
CONTENT_FAULTS = {
    "optimizer json not an object": (
        "optimizer.json",
        lambda p: p.write_text("[]"),
        "expected an object with 'param_groups' and 'state'",
    ),
    "optimizer state of another shape": (
        "optimizer.json",
        lambda p: _edit_json(p, lambda d: d["state"].update({"0": d["state"]["1"]})),
        r"state 0\.exp_avg has shape",
    ),
    "optimizer group garbage": (
        "optimizer.json",
        lambda p: _edit_json(p, lambda d: d["param_groups"][0].update(lr="fast")),
        "parameter group 0: 'lr' is 'fast'",
    ),
    "weights with NaN": (
        "model.safetensors",
        lambda p: _nan_weights(p),
        "holds NaN or infinite values",
    ),
}


def _nan_weights(path: Path) -> None:
    from safetensors.torch import load_file, save_file

    weights = load_file(path)
    name = next(iter(weights))
    weights[name] = torch.full_like(weights[name], float("nan"))
    save_file(weights, path)


@pytest.mark.parametrize("case", list(CONTENT_FAULTS))
def test_contents_that_do_not_fit_are_named(
    collected_dataset: Path, run: Path, case: str, snapshot, rerecord_digests
) -> None:
    name, damage, match = CONTENT_FAULTS[case]
    damage(run / "checkpoint" / name)
    rerecord_digests(run / "checkpoint")
    before = snapshot(run)
    with pytest.raises(CheckpointError, match=match) as error:
        _train(collected_dataset, run, steps=3)
    assert f"checkpoint/{name}" in str(error.value)
    assert snapshot(run) == before


def test_a_checkpoint_from_before_the_manifest_still_loads(run: Path, caplog) -> None:
    checkpoint = run / "checkpoint"
    (checkpoint / "manifest.json").unlink()
    _edit_json(checkpoint / "config.json", lambda d: d.update(checkpoint_version=1))
    model = RVAFModel(load_config(checkpoint), TEXT_DIM)
    load_weights(checkpoint, model)
    assert "a version-1 checkpoint, without file digests" in caplog.text
    # A version-2 checkpoint without its manifest is damaged, not old.
    _edit_json(checkpoint / "config.json", lambda d: d.update(checkpoint_version=2))
    with pytest.raises(CheckpointError, match=r"manifest\.json: missing file"):
        load_config(checkpoint)


def test_a_checkpoint_of_another_model_size_is_named(run: Path) -> None:
    model = RVAFModel(dataclasses.replace(CONFIG, width=64, heads=2), TEXT_DIM)
    with pytest.raises(CheckpointError, match=r"model\.safetensors: tensor .* the model's is"):
        load_weights(run / "checkpoint", model)
