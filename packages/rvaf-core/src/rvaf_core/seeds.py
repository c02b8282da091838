"""Episode seeds: training and evaluation ranges that are disjoint by construction.

Every episode is laid out from one integer seed. Training episodes (demonstrations) draw from
``TRAIN_SEEDS`` and evaluation episodes from ``EVAL_SEEDS``, so an evaluation never replays a
scene the policy was trained on (the paper evaluates on unseen episodes).
"""

from __future__ import annotations

from typing import Literal

Split = Literal["train", "eval"]

TRAIN_SEEDS = range(0, 1_000_000)
EVAL_SEEDS = range(1_000_000, 2_000_000)
# A demonstration whose expert fails is retried with the next seed of its block, so episode
# i of a dataset always comes from the same few seeds, whatever ran before it.
ATTEMPTS_PER_EPISODE = 8


def seed_range(split: Split) -> range:
    if split == "train":
        return TRAIN_SEEDS
    if split == "eval":
        return EVAL_SEEDS
    raise ValueError(f"split must be 'train' or 'eval', got {split!r}")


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
