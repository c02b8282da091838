"""Training and evaluation seeds never overlap."""

from __future__ import annotations

import pytest

from rvaf_core.seeds import ATTEMPTS_PER_EPISODE, EVAL_SEEDS, TRAIN_SEEDS, episode_seed


def test_ranges_are_disjoint() -> None:
    assert set(TRAIN_SEEDS).isdisjoint(EVAL_SEEDS)


def test_episode_seeds_stay_in_their_split_and_never_collide() -> None:
    train = {
        episode_seed("train", i, a, offset=5)
        for i in range(200)
        for a in range(ATTEMPTS_PER_EPISODE)
    }
    evaluation = {
        episode_seed("eval", i, a) for i in range(200) for a in range(ATTEMPTS_PER_EPISODE)
    }
    assert len(train) == 200 * ATTEMPTS_PER_EPISODE  # every (episode, attempt) has its own seed
    assert train <= set(TRAIN_SEEDS)
    assert evaluation <= set(EVAL_SEEDS)
    assert train.isdisjoint(evaluation)


def test_leaving_the_range_is_an_error() -> None:
    with pytest.raises(ValueError, match="leaves the train seed range"):
        episode_seed("train", len(TRAIN_SEEDS) // ATTEMPTS_PER_EPISODE)
    with pytest.raises(ValueError, match="split"):
        episode_seed("test", 0)  # type: ignore[arg-type]
