"""Replay a Meta-World dataset's stored keyframes on their own instances: the ceiling that a
keyframe policy trained on it cannot exceed, measured with the evaluator's executor. Run in
Meta-World's environment:

    uv run --project suites/metaworld python suites/metaworld/probes/replay_dataset.py DATASET

Per task: how many of its demonstrations succeed when only their keyframes are executed
(``rvaf_sim.metaworld.execution.replay_keyframes``: the executor ``rvaf eval --suite metaworld``
runs a policy's answers with, without rendering observations). Prints a table and the mean over
tasks (and, for a dataset recorded with ``--path-replay-check``, how many demonstrations kept the
path rule's keyframes); ``--json FILE`` writes them too.
``--path-tolerance T`` first drops the stored keyframes that lie within T metres of the
straight path between their neighbours (``rvaf_core.keyframe_simplification``), the ceiling a
recorder with that setting would give.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rvaf_core.atomic_files import write_json_atomic
from rvaf_core.dataset import Dataset
from rvaf_core.keyframe_simplification import simplify_keyframe_path
from rvaf_sim.metaworld.execution import replay_keyframes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--path-tolerance", type=float, default=None, metavar="METRES")
    args = parser.parse_args()
    dataset = Dataset(args.dataset)
    solved: dict[str, list[bool]] = defaultdict(list)
    counts: dict[str, list[int]] = defaultdict(list)
    kept_rule: dict[str, list[bool]] = defaultdict(list)  # recorded with --path-replay-check
    for task, index in tqdm(dataset.episodes(), desc="replay", unit="episode"):
        episode = dataset.load_episode(task, index)
        stored = list(episode.keyframe_actions)
        if args.path_tolerance is not None:
            kept = simplify_keyframe_path(
                np.arange(len(stored)),
                np.array([a.position for a in stored]),
                np.array([a.quaternion for a in stored]),
                np.array([a.gripper_open for a in stored]),
                tolerance=args.path_tolerance,
            )
            stored = [stored[int(i)] for i in kept]
        counts[task].append(len(stored))
        result = replay_keyframes(stored, task, episode.seed, image_size=dataset.image_size[0])
        solved[task].append(result.success)
        if episode.extra.get("path_rule_kept") is not None:
            kept_rule[task].append(bool(episode.extra["path_rule_kept"]))
    rates = {task: sum(runs) / len(runs) for task, runs in solved.items()}
    keyframes = {task: sum(c) / len(c) for task, c in counts.items()}
    print("| task | demos | keyframes (mean) | path rule kept | replayed keyframes solve % |")
    print("|---|---:|---:|---:|---:|")
    for task, runs in solved.items():
        kept = kept_rule.get(task)
        kept_text = f"{sum(kept)} of {len(kept)}" if kept else ""
        print(
            f"| {task} | {len(runs)} | {keyframes[task]:.1f} | {kept_text} "
            f"| {100 * rates[task]:.0f} |"
        )
    mean = sum(rates.values()) / len(rates)
    mean_keyframes = sum(keyframes.values()) / len(keyframes)
    print(f"| **mean over {len(rates)} tasks** | | {mean_keyframes:.1f} | | **{100 * mean:.1f}** |")
    if args.json is not None:
        write_json_atomic(
            args.json,
            {
                "tasks": rates,
                "mean": mean,
                "keyframes": keyframes,
                "path_tolerance": args.path_tolerance,
            },
            "replay ceiling",
        )


if __name__ == "__main__":
    main()
