"""stack_blocks' expert takes the named colour's blocks in an order the cameras can see."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_sim.simulation import Simulation


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_the_expert_stacks_the_blocks_nearest_the_patch_first(seed: int) -> None:
    with Simulation("stack_blocks", seed) as sim:
        task = sim.task
        patch_xy = sim.body_pose("target")[:2, 3]
        blocks = {name: sim.body_pose(name)[:2, 3].copy() for name in task.target_names()}
        distance = {name: float(np.linalg.norm(xy - patch_xy)) for name, xy in blocks.items()}
        plan = task.expert(sim)
        first_approach = next(plan)  # above the first block to grasp
        grasped = min(blocks, key=lambda n: np.linalg.norm(blocks[n] - first_approach.position[:2]))
        assert np.linalg.norm(blocks[grasped] - first_approach.position[:2]) < 1e-6
        assert grasped == min(distance, key=distance.get)
        assert task.stacking_order(sim)[0] == grasped
        assert sorted(task.stacking_order(sim)) == sorted(blocks)  # each block once
