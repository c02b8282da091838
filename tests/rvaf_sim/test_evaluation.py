"""Closed-loop evaluation of a policy; the scripted expert, wrapped as a policy and labelled as
such, is the reference that must succeed, and a policy that raises fails only its episode."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.seeds import TEST_SEEDS, TRAIN_SEEDS, VAL_SEEDS
from rvaf_core.types import KeyframeAction, Observation
from rvaf_sim.evaluation import EvalConfig, evaluation_seeds, run_policy_episode
from rvaf_sim.simulation import Simulation


class ScriptedExpertPolicy:
    """NOT a learned policy: replays the task's scripted expert (a test reference only)."""

    def __init__(self, task: str, seed: int) -> None:
        self._sim = Simulation(task, seed)  # a twin of the evaluated scene, to read the plan
        self._plan = list(self._sim.task.expert(self._sim))

    def reset(self) -> None:
        self._next = 0

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        action = self._plan[min(self._next, len(self._plan) - 1)]
        self._next += 1
        return action


class CrashingPolicy:
    def reset(self) -> None:
        pass

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        raise RuntimeError("boom")


def test_evaluation_seeds_are_unseen_and_test_by_default() -> None:
    seeds = evaluation_seeds(25, run=3)
    assert len(set(seeds)) == 25
    assert all(s in TEST_SEEDS and s not in TRAIN_SEEDS for s in seeds)
    assert set(seeds).isdisjoint(evaluation_seeds(25, run=2))
    assert EvalConfig(tasks=("reach_target",)).split == "test"


def test_validation_and_test_episodes_never_meet() -> None:
    validation = set(evaluation_seeds(100, run=0, split="val"))
    test = set(evaluation_seeds(100, run=0, split="test"))
    assert validation <= set(VAL_SEEDS)
    assert test <= set(TEST_SEEDS)
    assert validation.isdisjoint(test)
    assert validation.isdisjoint(TRAIN_SEEDS)
    assert test.isdisjoint(TRAIN_SEEDS)


@pytest.mark.parametrize("split", ["train", "eval", ""])
def test_an_evaluation_on_anything_but_val_or_test_is_refused(split: str) -> None:
    with pytest.raises(ValueError, match="evaluation split"):
        EvalConfig(tasks=("reach_target",), split=split)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="evaluation split"):
        evaluation_seeds(1, split=split)  # type: ignore[arg-type]


def test_the_wrapped_expert_succeeds_in_closed_loop() -> None:
    seed = evaluation_seeds(1)[0]
    result = run_policy_episode(ScriptedExpertPolicy("reach_target", seed), "reach_target", seed)
    assert result.success, result.reason
    assert result.steps == 1


def test_a_crashing_policy_fails_its_episode_with_the_reason() -> None:
    result = run_policy_episode(CrashingPolicy(), "reach_target", evaluation_seeds(1)[0])
    assert not result.success
    assert "RuntimeError: boom" in result.reason
    assert np.isfinite(result.steps)
