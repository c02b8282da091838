"""How well a checkpoint fits the data it was trained on: per task, the distance between the
policy's predicted position and the stored keyframe's, on the dataset's own samples (each frame
with the keyframe index it has in training), split into the first keyframe of an episode and
the later ones, and the same for the orientation (degrees; a half turn about the tool's z axis
is the same grasp, as ``rvaf eval``'s failure analysis counts it). A policy that misses its own
training samples underfits (or cannot see what decides them); one that fits them and misses new
instances does not generalise.

With coarse-to-fine, stage 1's point is reported too, and how often it is farther from the
keyframe on some axis than the zoom centres stage 2 was trained around
(``stage2_location_noise`` cube units): there stage 2 works outside what it has seen.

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
from rvaf_model.geometry.point_cloud import cube_to_base
from rvaf_model.policy import RVAFPolicy
from rvaf_sim.failure_analysis import rotation_distance


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--tasks", default=None, help="comma-separated; default: all")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument(
        "--grid-refinement",
        type=int,
        default=None,
        help="decoding lattice; default: the checkpoint's",
    )
    parser.add_argument("--stage2-passes", type=int, default=None, help="default: the checkpoint's")
    args = parser.parse_args()
    torch.set_num_threads(1)
    dataset = Dataset(args.dataset)
    policy = RVAFPolicy.from_checkpoint(
        args.checkpoint, grid_refinement=args.grid_refinement, stage2_passes=args.stage2_passes
    )
    wanted = set(args.tasks.split(",")) if args.tasks else None
    chosen = [(t, i) for t, i in dataset.episodes() if wanted is None or t in wanted]
    if not chosen:
        parser.error(f"no episode of {sorted(wanted or [])} in {args.dataset}")
    config = policy.config
    bounds = np.asarray(config.scene_bounds, dtype=np.float64)
    noise_m = config.stage2_location_noise * (bounds[3:] - bounds[:3]) / 2  # per axis, metres
    errors: dict[str, dict[str, list[float]]] = defaultdict(
        lambda: {
            "first": [],
            "later": [],
            "first_rotation": [],
            "later_rotation": [],
            "stage1": [],
            "stage1_outside": [],
        }
    )
    for task, index in tqdm(chosen, desc="training samples", unit="episode"):
        episode = dataset.load_episode(task, index)
        for step, (observation, target) in enumerate(episode.samples()):
            policy.reset()
            policy.step = step  # the keyframe index the sample has in training
            predicted = policy.predict(observation, episode.instruction)
            error = float(np.linalg.norm(predicted.position - np.asarray(target.position)))
            part = "first" if step == 0 else "later"
            errors[task][part].append(error)
            turn = rotation_distance(predicted.quaternion, np.asarray(target.quaternion))
            errors[task][f"{part}_rotation"].append(turn)
            if config.coarse_to_fine and policy.last_prediction is not None:
                cube = policy.last_prediction.stage_points[0][0].cpu().numpy()[None]
                stage1 = cube_to_base(cube.astype(np.float64), config.scene_bounds)[0]
                offset = np.abs(stage1 - np.asarray(target.position))
                errors[task]["stage1"].append(float(np.linalg.norm(offset)))
                errors[task]["stage1_outside"].append(float(np.any(offset > noise_m)))
    print(
        "| task | first keyframe: median cm | max cm | later: median cm | 90th pct cm | n "
        "| first keyframe: median ° | later: median ° "
        "| stage 1, all: median cm | stage 1 outside stage 2's training offsets % |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for task, parts in sorted(errors.items()):
        first, later = np.array(parts["first"]) * 100, np.array(parts["later"]) * 100
        later_cells = (
            f"{np.median(later):.1f} | {np.percentile(later, 90):.1f}" if len(later) else "– | –"
        )
        turns = [np.degrees(parts[f"{p}_rotation"]) for p in ("first", "later")]
        rotation_cells = " | ".join(f"{np.median(t):.0f}" if len(t) else "–" for t in turns)
        stage1 = np.array(parts["stage1"]) * 100
        stage1_cells = (
            f"{np.median(stage1):.1f} | {100 * np.mean(parts['stage1_outside']):.0f}"
            if len(stage1)
            else "– | –"
        )
        print(
            f"| {task} | {np.median(first):.1f} | {first.max():.1f} | {later_cells} | "
            f"{len(later)} | {rotation_cells} | {stage1_cells} |"
        )
    if args.json is not None:
        write_json_atomic(
            args.json,
            {"dataset": str(args.dataset), "errors_m": errors},  # the *_rotation lists: radians
            "the training-fit errors",
        )


if __name__ == "__main__":
    main()
