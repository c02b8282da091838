"""Time of the arm's forward and inverse kinematics (Placo on the shipped MJCF), on this CPU.

Measures, each as the median over ``--poses`` poses:

* ``forward``: one ``ArmKinematics.forward`` (set q, update kinematics, read the tool pose);
* ``solve (near seed)``: ``solve`` to the pose of a random q within limits from a seed 0.3 rad
  (σ per joint) away, the case of a controller following a moving target;
* ``solve_with_restarts``: a top-down tabletop pose from the home posture (all seeds tried).

Usage: ``uv run benchmarks/bench_kinematics.py [--poses 300] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from rvaf_core.geometry import make_transform
from rvaf_robot.errors import UnreachablePoseError
from rvaf_robot.kinematics import HOME_Q, ArmKinematics


def _median_us(samples: list[float]) -> float:
    return statistics.median(samples) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=300, help="poses per measurement")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    kinematics = ArmKinematics()
    lower, upper = kinematics.lower_limits, kinematics.upper_limits

    forward, near, restarts, iterations_failed = [], [], [], 0
    for _ in range(args.poses):
        q = rng.uniform(lower, upper)
        start = time.perf_counter()
        target = kinematics.forward(q)
        forward.append(time.perf_counter() - start)
        seed = np.clip(q + rng.normal(0.0, 0.3, 6), lower, upper)
        start = time.perf_counter()
        try:
            kinematics.solve(target, seed)
        except UnreachablePoseError:
            iterations_failed += 1
            continue
        near.append(time.perf_counter() - start)

    tool_down = np.diag([1.0, -1.0, -1.0])
    for _ in range(max(args.poses // 10, 1)):
        radius, azimuth = rng.uniform(0.3, 0.7), rng.uniform(-np.pi, np.pi)
        position = [radius * np.cos(azimuth), radius * np.sin(azimuth), rng.uniform(0.05, 0.4)]
        start = time.perf_counter()
        try:
            kinematics.solve_with_restarts(make_transform(tool_down, position), HOME_Q)
        except UnreachablePoseError:
            continue
        restarts.append(time.perf_counter() - start)

    print(f"forward:                {_median_us(forward):8.1f} µs (median of {len(forward)})")
    print(
        f"solve (near seed):      {_median_us(near):8.1f} µs (median of {len(near)}; "
        f"{iterations_failed} of {args.poses} did not converge from their seed)"
    )
    print(f"solve_with_restarts:    {_median_us(restarts):8.1f} µs (median of {len(restarts)})")


if __name__ == "__main__":
    main()
