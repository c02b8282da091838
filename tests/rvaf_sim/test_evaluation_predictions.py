"""``EvalConfig.save_predictions``: a policy's per-step ``diagnostics()`` stored per episode,
asked for only when the flag is on; a policy without them, and the default, store nothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rvaf_core.policy import DiagnosticPolicy, Policy
from rvaf_core.prediction_records import index_predictions, predictions_path, read_predictions
from rvaf_core.types import KeyframeAction, Observation
from rvaf_sim.evaluation import EvalConfig, evaluate

DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # x y z w: tool pointing down


class HoveringPolicy:
    """Predicts the same pose every step; counts how often it is asked for diagnostics."""

    def __init__(self) -> None:
        self.asked = 0

    def reset(self) -> None:
        self.steps = 0

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        self.steps += 1
        return KeyframeAction(np.array([0.45, 0.0, 0.35]), DOWN, True, False)


class DiagnosedHoveringPolicy(HoveringPolicy):
    def diagnostics(self) -> dict[str, np.ndarray]:
        self.asked += 1
        return {"stage0/heatmaps": np.full((2, 4, 4), 1 / 16, np.float16)}


def _config(save: bool) -> EvalConfig:
    return EvalConfig(
        tasks=("reach_target",), episodes=1, runs=1, max_steps=2, save_predictions=save
    )


def test_saved_predictions_hold_each_step(tmp_path: Path) -> None:
    policy = DiagnosedHoveringPolicy()
    assert isinstance(policy, DiagnosticPolicy)
    report = evaluate(policy, _config(True), out=tmp_path, progress=False)
    [episode] = report.episodes
    path = predictions_path(tmp_path, episode.task, episode.seed)
    index = index_predictions(path)
    assert (index.task, index.seed, index.run, index.steps) == ("reach_target", episode.seed, 0, 2)
    assert policy.asked == episode.steps == 2
    steps = read_predictions(path).steps
    assert [sorted(s) for s in steps] == [["stage0/heatmaps"]] * 2
    np.testing.assert_allclose(steps[1]["stage0/heatmaps"].sum(axis=(1, 2)), 1.0, atol=1e-3)


def test_default_and_undiagnosed_evaluations_store_nothing(tmp_path: Path) -> None:
    policy = DiagnosedHoveringPolicy()
    evaluate(policy, _config(False), out=tmp_path / "default", progress=False)
    assert policy.asked == 0
    assert not (tmp_path / "default" / "predictions").exists()
    plain = HoveringPolicy()
    assert isinstance(plain, Policy)
    assert not isinstance(plain, DiagnosticPolicy)
    evaluate(plain, _config(True), out=tmp_path / "plain", progress=False)
    assert not (tmp_path / "plain" / "predictions").exists()
