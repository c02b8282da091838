"""What the adversarial suites of datasets, checkpoints and `rvaf train`/`rvaf eval` share: a real
collected dataset and a run trained on it, each made once per session (tests damage copies),
and the helpers that tell whether a refusal left everything as it was."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cli_refusals
import pytest

TASK = "reach_target"


@pytest.fixture(scope="session")
def collected_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two `reach_target` demonstrations from `rvaf collect` (never modified: copy it)."""
    from rvaf_sim.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("collected") / "data"
    # isolate: the tests train in this process later; no GL context opens in it.
    config = CollectConfig(tasks=(TASK,), episodes=2, out=out, isolate=True)
    assert len(collect(config, progress=False).written) == 2
    return out


@pytest.fixture(scope="session")
def trained_run(collected_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run of the tiny preset trained 2 steps with a checkpoint after each (never modified:
    copy it): checkpoint/, metrics.csv, loss_curve.png."""
    from rvaf_model.config import tiny
    from rvaf_model.training.loop import TrainOptions, train

    run = tmp_path_factory.mktemp("trained") / "run"
    options = TrainOptions(data=collected_dataset, out=run, steps=2, save_every=1, progress=False)
    train(tiny(), options)
    return run


@pytest.fixture
def snapshot() -> Callable[[Path], dict[str, bytes | None]]:
    """``snapshot(root)``: every path under ``root`` with its bytes (None for a directory)."""
    return cli_refusals.snapshot


def _rerecord_digests(directory: Path) -> None:
    if (directory / "manifest.json").exists():
        from rvaf_core.file_digests import write_manifest

        (directory / "manifest.json").unlink()
        write_manifest(directory, [p.name for p in directory.iterdir()])


@pytest.fixture
def rerecord_digests() -> Callable[[Path], None]:
    """``rerecord_digests(directory)``: record an episode's or a checkpoint's digests again
    after an edit, so that a check of the edited value is what a test reaches, not the digest
    check (a directory from before the manifests has none to redo, and gets none)."""
    return _rerecord_digests
