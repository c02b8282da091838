"""Where an evaluated policy leaves the expert's path: for each episode of an evaluation's
``results.json``, run Meta-World's scripted expert on the same instance, find its keyframes
with the recorder's rule, and compare the policy's keyframes with them. Run in Meta-World's
environment:

    uv run --project suites/metaworld python suites/metaworld/probes/policy_vs_expert.py \\
        runs/mw/easy_eval/results.json --tasks reach,lever-pull [--path-tolerance 0.01]

Per episode: success, the first keyframe's distance to the expert's first keyframe (both are
answers to the same first observation), and the first policy keyframe farther than
``--departure`` metres (default 5 cm) from every expert keyframe. Per task: the medians. The
expert's keyframes are recomputed, not read from a dataset, so give the recorder options the
policy's training data used (``--merge-tolerance``, ``--path-tolerance``). ``--json FILE``
writes the per-episode rows too.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from rvaf_core.atomic_files import write_json_atomic
from rvaf_sim.metaworld.demonstrations import (
    MERGE_TOLERANCE,
    RecordConfig,
    keyframe_steps,
    run_expert,
)
from rvaf_sim.metaworld.environment import MetaWorldEpisode


def compare_episode(episode: dict[str, Any], config: RecordConfig, departure: float) -> dict:
    """One row: the policy's keyframes of ``episode`` against the expert's on its instance."""
    with MetaWorldEpisode(episode["task"], episode["seed"], image_size=32) as instance:
        stream = run_expert(instance, config)
    steps = keyframe_steps(stream, config.keyframes, config.merge_tolerance, config.path_tolerance)
    expert = np.array([stream.steps[k - 1].mocap_position for k in steps])  # (E, 3) metres
    policy = np.array([k["position"] for k in episode["keyframes"]])  # (P, 3) metres
    distances = np.linalg.norm(policy[:, None] - expert[None], axis=-1)  # (P, E)
    nearest = distances.min(axis=1)
    away = np.flatnonzero(nearest > departure)
    return {
        "task": episode["task"],
        "seed": episode["seed"],
        "success": bool(episode["success"]),
        "expert_success": stream.success,
        "expert_keyframes": len(expert),
        "policy_keyframes": len(policy),
        "first_keyframe_error": float(np.linalg.norm(policy[0] - expert[0])),
        "first_departure": int(away[0]) if len(away) else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="an evaluation's results.json")
    parser.add_argument("--tasks", default=None, help="comma-separated; default: all of them")
    parser.add_argument("--merge-tolerance", type=float, default=MERGE_TOLERANCE)
    parser.add_argument("--path-tolerance", type=float, default=None)
    parser.add_argument("--departure", type=float, default=0.05, metavar="METRES")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    results = json.loads(args.results.read_text())
    wanted = set(args.tasks.split(",")) if args.tasks else None
    episodes = [e for e in results["episodes"] if wanted is None or e["task"] in wanted]
    if not episodes:
        parser.error(f"no episode of {sorted(wanted or [])} in {args.results}")
    config = RecordConfig(merge_tolerance=args.merge_tolerance, path_tolerance=args.path_tolerance)
    rows = [
        compare_episode(e, config, args.departure)
        for e in tqdm(episodes, desc="expert replays", unit="episode")
    ]
    by_task: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        by_task[row["task"]].append(row)
    print(
        "| task | success % | first keyframe off by (median, cm) | "
        f"episodes leaving the expert's path by > {100 * args.departure:.0f} cm | "
        "at keyframe (median) | expert keyframes (median) |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for task, task_rows in sorted(by_task.items()):
        left = [r["first_departure"] for r in task_rows if r["first_departure"] is not None]
        print(
            f"| {task} | {100 * np.mean([r['success'] for r in task_rows]):.0f} | "
            f"{100 * np.median([r['first_keyframe_error'] for r in task_rows]):.1f} | "
            f"{len(left)} of {len(task_rows)} | "
            f"{np.median(left) if left else float('nan'):.0f} | "
            f"{np.median([r['expert_keyframes'] for r in task_rows]):.0f} |"
        )
    if args.json is not None:
        settings = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
        write_json_atomic(
            args.json, {"config": settings, "episodes": rows}, "the policy-vs-expert rows"
        )


if __name__ == "__main__":
    main()
