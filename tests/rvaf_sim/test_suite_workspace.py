"""The ``suite`` preset's workspace crop holds what the suite's experts do."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_model.config import SUITE_WORKSPACE, suite
from rvaf_sim.scene import SCENE_BOUNDS
from rvaf_sim.simulation import Simulation
from rvaf_sim.tasks.registry import task_names

MARGIN = 0.05  # metres every keyframe keeps from the crop's faces


def test_the_crop_is_a_cube_inside_the_rvaf_scene() -> None:
    low, high = np.asarray(SUITE_WORKSPACE[:3]), np.asarray(SUITE_WORKSPACE[3:])
    np.testing.assert_allclose(high - low, (high - low)[0])  # isotropic, as the views need
    assert np.all(low >= np.asarray(SCENE_BOUNDS[:3]))
    assert np.all(high <= np.asarray(SCENE_BOUNDS[3:]))
    assert tuple(suite().scene_bounds) == SUITE_WORKSPACE


@pytest.mark.parametrize("task", task_names())
def test_every_expert_keyframe_lies_well_inside_the_crop(task: str) -> None:
    low = np.asarray(SUITE_WORKSPACE[:3]) + MARGIN
    high = np.asarray(SUITE_WORKSPACE[3:]) - MARGIN
    for seed in (0, 1, 2):
        with Simulation(task, seed) as sim:
            for action in sim.task.expert(sim):
                position = np.asarray(action.position)
                assert np.all(position >= low), (task, seed, position)
                assert np.all(position <= high), (task, seed, position)
                sim.execute(action)
