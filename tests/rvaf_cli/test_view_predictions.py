"""``rvaf eval --save-predictions`` with a tiny trained policy, then ``rvaf view`` of that
evaluation: the stored heatmaps and virtual views, and the rerun entities made of them.

The policy is the tiny preset trained 2 steps on 2 collected ``reach_target`` demonstrations;
its predictions are meaningless, their shapes and normalisation are what is checked.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from cli_refusals import assert_refused, run_in_process
from cli_runner import rvaf_ok

from rvaf_core.prediction_records import index_predictions, predictions_path, read_predictions

rerun = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

TASK = "reach_target"


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An evaluation directory of 1 episode, 2 steps, with ``--save-predictions``."""
    from rvaf_model.config import tiny
    from rvaf_model.training.loop import TrainOptions, train
    from rvaf_sim.collect import CollectConfig, collect

    root = tmp_path_factory.mktemp("predictions")
    # isolate: this process trains next; no GL context opens in it (rvaf_sim.collect)
    collect(
        CollectConfig(tasks=(TASK,), episodes=2, out=root / "data", isolate=True), progress=False
    )
    train(tiny(), TrainOptions(data=root / "data", out=root / "run", steps=2, progress=False))
    out = root / "eval"
    rvaf_ok(
        "eval", "--checkpoint", root / "run" / "checkpoint", "--tasks", TASK, "--out", out,
        "--episodes", 1, "--runs", 1, "--max-steps", 2, "--save-predictions", timeout=300,
    )  # fmt: skip
    return out


def test_each_step_stores_heatmaps_and_views_of_every_stage(evaluated: Path) -> None:
    from rvaf_model.config import tiny

    config = tiny()
    [episode] = json.loads((evaluated / "results.json").read_text())["episodes"]
    path = predictions_path(evaluated, TASK, episode["seed"])
    index = index_predictions(path)
    assert index.steps == len(episode["keyframes"]) >= 1
    stages = 2 if config.coarse_to_fine else 1
    views, size = len(config.views), config.image_size
    for step in read_predictions(path).steps:
        assert sorted(step) == sorted(
            f"stage{s}/{name}"
            for s in range(stages)
            for name in ("attention", "heatmaps", "point", "views_rgb")
        )
        for s in range(stages):
            heatmaps = step[f"stage{s}/heatmaps"]
            assert heatmaps.shape == (views, size, size)
            assert heatmaps.dtype == np.float16
            np.testing.assert_allclose(heatmaps.astype(np.float64).sum(axis=(1, 2)), 1, atol=1e-2)
            rgb = step[f"stage{s}/views_rgb"]
            assert rgb.shape == (views, size, size, 3)
            assert rgb.dtype == np.uint8
            assert rgb.any()  # the cloud is drawn
            assert step[f"stage{s}/point"].shape == (3,)
            attention = step[f"stage{s}/attention"]  # the last inter-view block's, per token
            side = config.image_size // config.patch_size
            assert attention.shape == (views, side, side)
            assert attention.dtype == np.float16
            np.testing.assert_allclose(float(attention.astype(np.float64).sum()), 1, atol=1e-2)


def test_view_logs_the_heatmaps_and_says_when_there_are_none(
    evaluated: Path, tmp_path: Path
) -> None:
    out = tmp_path / "eval.rrd"
    result = run_in_process("view", evaluated, "--save", out)
    assert result.code == 0, result.stderr
    assert "heatmap images" in result.stdout
    chunks: dict[str, list] = defaultdict(list)
    for chunk in RrdReader(out).stream():
        chunks[chunk.entity_path].append(chunk.to_record_batch())
    heatmaps = [e for e in chunks if e.startswith("/evaluation/views/") and e.endswith("/heatmap")]
    assert "/evaluation/views/stage0/view0/heatmap" in heatmaps
    assert "/evaluation/views/stage0/view0/rgb" in chunks
    assert "/evaluation/attention/stage0/view0/mass" in chunks
    steps = {
        t
        for batch in chunks["/evaluation/views/stage0/view0/heatmap"]
        if "step" in batch.schema.names
        for t in batch.column("step").to_pylist()
    }
    [episode] = json.loads((evaluated / "results.json").read_text())["episodes"]
    assert steps == set(range(len(episode["keyframes"])))
    text = next(
        value
        for batch in chunks["/evaluation/episode"]
        for value in batch.column("TextDocument:text").to_pylist()
        if value
    )[0]
    assert "Predictions:" in text

    # the same evaluation without its predictions: said in the episode text, nothing logged
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "results.json").write_bytes((evaluated / "results.json").read_bytes())
    result = run_in_process("view", bare, "--save", tmp_path / "bare.rrd")
    assert result.code == 0, result.stderr
    assert "rvaf eval --save-predictions" in result.stdout
    entities = {c.entity_path for c in RrdReader(tmp_path / "bare.rrd").stream()}
    assert not any(e.startswith("/evaluation/views") for e in entities)
    texts = [
        c.to_record_batch().column("TextDocument:text").to_pylist()
        for c in RrdReader(tmp_path / "bare.rrd").stream()
        if c.entity_path == "/evaluation/episode"
    ]
    assert any("rvaf eval --save-predictions" in str(t) for t in texts)


def test_a_damaged_predictions_file_is_refused(evaluated: Path, tmp_path: Path) -> None:
    broken = tmp_path / "eval"
    broken.mkdir()
    (broken / "results.json").write_bytes((evaluated / "results.json").read_bytes())
    [episode] = json.loads((evaluated / "results.json").read_text())["episodes"]
    path = predictions_path(broken, TASK, episode["seed"])
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not safetensors")
    assert_refused(
        run_in_process("view", broken, "--save", tmp_path / "a.rrd"), "not a readable safetensors"
    )
    assert not (tmp_path / "a.rrd").exists()
