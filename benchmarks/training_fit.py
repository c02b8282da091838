"""How well a checkpoint fits the data it was trained on: per task, the distance between the
policy's predicted position and the stored keyframe's, on the dataset's own samples (each frame
with the keyframe index it has in training), split into the first keyframe of an episode and
the later ones. A policy that misses its own training samples underfits (or cannot see what
decides them); one that fits them and misses new instances does not generalise.

    uv run python benchmarks/training_fit.py DATASET CHECKPOINT [--tasks a,b] [--json FILE]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rvaf_core.atomic_files import write_json_atomic
from rvaf_core.dataset import Dataset
from rvaf_model.policy import RVAFPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--tasks", default=None, help="comma-separated; default: all")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    dataset = Dataset(args.dataset)
    policy = RVAFPolicy.from_checkpoint(args.checkpoint)
    wanted = set(args.tasks.split(",")) if args.tasks else None
    chosen = [(t, i) for t, i in dataset.episodes() if wanted is None or t in wanted]
    if not chosen:
        parser.error(f"no episode of {sorted(wanted or [])} in {args.dataset}")
    errors: dict[str, dict[str, list[float]]] = defaultdict(lambda: {"first": [], "later": []})
    for task, index in tqdm(chosen, desc="training samples", unit="episode"):
        episode = dataset.load_episode(task, index)
        for step, (observation, target) in enumerate(episode.samples()):
            policy.reset()
            policy.step = step  # the keyframe index the sample has in training
            predicted = policy.predict(observation, episode.instruction)
            error = float(np.linalg.norm(predicted.position - np.asarray(target.position)))
            errors[task]["first" if step == 0 else "later"].append(error)
    print("| task | first keyframe: median cm | max cm | later: median cm | 90th pct cm | n |")
    print("|---|---:|---:|---:|---:|---:|")
    for task, parts in sorted(errors.items()):
        first, later = np.array(parts["first"]) * 100, np.array(parts["later"]) * 100
        later_cells = (
            f"{np.median(later):.1f} | {np.percentile(later, 90):.1f}" if len(later) else "– | –"
        )
        print(
            f"| {task} | {np.median(first):.1f} | {first.max():.1f} | {later_cells} | "
            f"{len(later)} |"
        )
    if args.json is not None:
        write_json_atomic(
            args.json, {"dataset": str(args.dataset), "errors_m": errors}, "the training-fit errors"
        )


if __name__ == "__main__":
    main()
