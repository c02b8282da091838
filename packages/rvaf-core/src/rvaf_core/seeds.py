"""Episode seeds: training, validation and test ranges that are disjoint by construction.

Every episode is laid out from one integer seed. Demonstrations draw from ``TRAIN_SEEDS``;
evaluations from ``VAL_SEEDS`` (for choosing recipes) or ``TEST_SEEDS`` (for the figures that
are reported, never used for a choice). No evaluation replays a scene the policy was trained
on (the paper evaluates on unseen episodes), and a recipe tuned on validation episodes is
reported on others.

The validation range starts where the single evaluation range of earlier versions started
(1,000,000), so evaluations made before the split ran on validation episodes.
"""

from __future__ import annotations

from typing import Literal, get_args

Split = Literal["train", "val", "test"]
EvalSplit = Literal["val", "test"]
EVAL_SPLITS: tuple[EvalSplit, ...] = get_args(EvalSplit)

TRAIN_SEEDS = range(0, 1_000_000)
VAL_SEEDS = range(1_000_000, 1_500_000)
TEST_SEEDS = range(1_500_000, 2_000_000)
_RANGES: dict[str, range] = {"train": TRAIN_SEEDS, "val": VAL_SEEDS, "test": TEST_SEEDS}
# A demonstration whose expert fails is retried with the next seed of its block, so episode
# i of a dataset always comes from the same few seeds, whatever ran before it.
ATTEMPTS_PER_EPISODE = 8


def seed_range(split: Split) -> range:
    """The seeds of ``split``; ``ValueError`` naming the splits for any other name."""
    try:
        return _RANGES[split]
    except (KeyError, TypeError):
        raise ValueError(f"split must be one of {sorted(_RANGES)}, got {split!r}") from None


def check_eval_split(split: str) -> EvalSplit:
    """``split`` if it is an evaluation split ('val' or 'test'), else ``ValueError``."""
    if split not in EVAL_SPLITS:
        raise ValueError(
            f"an evaluation split is one of {list(EVAL_SPLITS)}, got {split!r} "
            "(training seeds are never evaluated on)"
        )
    return split


def episode_seed(split: Split, episode_index: int, attempt: int = 0, *, offset: int = 0) -> int:
    """The seed of attempt ``attempt`` at episode ``episode_index`` of ``split``.

    ``offset`` shifts the whole block of episodes (``rvaf collect --seed``); the result must
    stay inside the split's range, else ``ValueError``.
    """
    if episode_index < 0 or offset < 0 or not 0 <= attempt < ATTEMPTS_PER_EPISODE:
        raise ValueError(
            f"need episode_index >= 0, offset >= 0 and 0 <= attempt < {ATTEMPTS_PER_EPISODE}; "
            f"got {episode_index}, {offset}, {attempt}"
        )
    seeds = seed_range(split)
    seed = seeds.start + (offset + episode_index) * ATTEMPTS_PER_EPISODE + attempt
    if seed not in seeds:
        raise ValueError(
            f"episode {episode_index} with offset {offset} leaves the {split} seed range "
            f"[{seeds.start}, {seeds.stop})"
        )
    return seed
