"""Success rate of every task's scripted expert over a range of seeds.

Usage: ``uv run benchmarks/expert_success.py [--tasks ...] [--seeds 50]``. Prints one line per
task (rate, mean seconds per demo) and the first failure reasons.
"""

from __future__ import annotations

import argparse
import time

from rvaf_sim.expert import expert_success_rate
from rvaf_sim.tasks.registry import task_names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=None)
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--first-seed", type=int, default=0)
    args = parser.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print("| task | expert success | s per demo |")
    print("|---|---:|---:|")
    failures = []
    for task in args.tasks or task_names():
        start = time.perf_counter()
        rate, runs = expert_success_rate(task, seeds)
        per_demo = (time.perf_counter() - start) / len(runs)
        print(
            f"| {task} | {rate * 100:.0f}% ({sum(r.success for r in runs)}/{len(runs)}) | "
            f"{per_demo:.2f} |",
            flush=True,
        )
        failures += [(r.task, r.seed, r.failure_reason) for r in runs if not r.success]
    for task, seed, reason in failures[:20]:
        print(f"failed: {task} seed {seed}: {reason}")


if __name__ == "__main__":
    main()
