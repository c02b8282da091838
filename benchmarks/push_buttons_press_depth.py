"""How deep a keyframe must reach below a push_buttons cap's top for the simulator to count a press.

Usage: ``uv run benchmarks/push_buttons_press_depth.py [--seeds 5 6 7] [--depths-mm 0 3 6 ...]``.

For each instance, the named first button is approached as the expert does (a closed-gripper
hover above the cap, then straight down), but the downward keyframe stops ``depth`` below the
tool height at which the closed fingertips touch the cap's top; then the tool goes back up.
Prints, per depth, the keyframe's height, the cap's deepest travel (mm) and whether the task's
tick listener registered a press (travel past ``PRESS_DEPTH``). A policy whose height is decoded
on a coarse lattice lands on one of a few such heights; this says which of them press.
"""

from __future__ import annotations

import argparse

import numpy as np

from rvaf_sim.simulation import Simulation
from rvaf_sim.tasks.objects import top_down_action
from rvaf_sim.tasks.suite.push_buttons import (
    CAP_HALF_HEIGHT,
    FINGERTIP_BELOW_TOOL,
    HOVER,
    PRESS_DEPTH,
    _joint,
)


def press_at_depth(seed: int, depth: float) -> tuple[float, float, bool]:
    """(keyframe height, deepest cap travel, press seen) for one push ``depth`` metres deep."""
    with Simulation("push_buttons", seed) as sim:
        task = sim.task
        index = task.colours.index(task.sequence[0])
        cap = sim.body_pose(f"button_{index}")[:3, 3]
        top = cap + np.array([0.0, 0.0, 2 * CAP_HALF_HEIGHT + FINGERTIP_BELOW_TOOL])
        address = sim.model.joint(_joint(index)).qposadr[0]
        deepest = [0.0]
        sim.add_tick_listener(
            lambda state: deepest.__setitem__(0, max(deepest[0], -float(state.qpos[address])))
        )
        up = np.array([0.0, 0.0, HOVER])
        down = top - np.array([0.0, 0.0, depth])
        sim.execute(top_down_action(top + up, gripper_open=False, ignore_collisions=False))
        sim.execute(top_down_action(down, gripper_open=False, ignore_collisions=True))
        sim.execute(top_down_action(top + up, gripper_open=False, ignore_collisions=True))
        return float(down[2]), deepest[0], index in task.presses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[5, 6, 7])
    parser.add_argument(
        "--depths-mm", type=float, nargs="+", default=[0, 3, 6, 8, 9, 10, 12, 14, 16]
    )
    args = parser.parse_args()
    print(f"press threshold: cap travel > {PRESS_DEPTH * 1000:.0f} mm")
    print("| seed | depth below cap top (mm) | keyframe z (m) | deepest cap travel (mm) | press |")
    print("|---:|---:|---:|---:|---|")
    for seed in args.seeds:
        for depth_mm in args.depths_mm:
            z, travel, pressed = press_at_depth(seed, depth_mm / 1000)
            print(
                f"| {seed} | {depth_mm:.0f} | {z:.4f} | {travel * 1000:.1f} | "
                f"{'yes' if pressed else 'no'} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
