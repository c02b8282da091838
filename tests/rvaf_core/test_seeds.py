"""Training, validation and test seeds never overlap, and every seed stays in its split."""

from __future__ import annotations

import itertools

import pytest

from rvaf_core.seeds import (
    ATTEMPTS_PER_EPISODE,
    EVAL_SPLITS,
    TEST_SEEDS,
    TRAIN_SEEDS,
    VAL_SEEDS,
    check_eval_split,
    episode_seed,
    seed_range,
)

RANGES = {"train": TRAIN_SEEDS, "val": VAL_SEEDS, "test": TEST_SEEDS}


@pytest.mark.parametrize(("one", "other"), list(itertools.combinations(RANGES, 2)))
def test_ranges_are_disjoint(one: str, other: str) -> None:
    a, b = RANGES[one], RANGES[other]
    assert a.stop <= b.start or b.stop <= a.start


def test_the_validation_range_is_the_one_evaluations_used_before_the_split() -> None:
    assert VAL_SEEDS.start == 1_000_000


@pytest.mark.parametrize("split", sorted(RANGES))
def test_episode_seeds_stay_in_their_split_and_never_collide(split: str) -> None:
    seeds = {
        episode_seed(split, i, a, offset=5)  # type: ignore[arg-type]
        for i in range(200)
        for a in range(ATTEMPTS_PER_EPISODE)
    }
    assert len(seeds) == 200 * ATTEMPTS_PER_EPISODE  # every (episode, attempt) has its own seed
    assert seeds <= set(RANGES[split])
    assert seed_range(split) == RANGES[split]  # type: ignore[arg-type]


@pytest.mark.parametrize("split", sorted(RANGES))
def test_the_last_episode_of_a_split_is_inside_it_and_the_next_is_refused(split: str) -> None:
    last = len(RANGES[split]) // ATTEMPTS_PER_EPISODE - 1
    assert episode_seed(split, last, ATTEMPTS_PER_EPISODE - 1) == RANGES[split].stop - 1  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=f"leaves the {split} seed range"):
        episode_seed(split, last + 1)  # type: ignore[arg-type]


def test_an_unknown_split_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"one of \['test', 'train', 'val'\], got 'eval'"):
        episode_seed("eval", 0)  # type: ignore[arg-type]


def test_only_validation_and_test_are_evaluation_splits() -> None:
    assert EVAL_SPLITS == ("val", "test")
    assert check_eval_split("val") == "val"
    with pytest.raises(ValueError, match="training seeds are never evaluated on"):
        check_eval_split("train")
