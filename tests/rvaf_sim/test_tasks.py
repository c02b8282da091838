"""One parametrised test file over every registered task (the dm_control suite's habit)."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.types import KeyframeAction
from rvaf_sim.expert import run_expert
from rvaf_sim.simulation import Simulation
from rvaf_sim.tasks.objects import top_down_action
from rvaf_sim.tasks.registry import UnknownTaskError, get_task, task_names

TASKS = task_names()
EXPERT_SEEDS = (0, 1, 2)


def test_the_suite_has_the_promised_kinds_of_task() -> None:
    assert len(TASKS) >= 8, TASKS
    for name in ("open_drawer", "turn_tap", "insert_onto_square_peg", "push_buttons"):
        assert name in TASKS


def test_unknown_task_names_list_the_registered_ones() -> None:
    with pytest.raises(UnknownTaskError, match=r"registered tasks: .*pick_and_lift"):
        get_task("no_such_task")


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_scene_and_same_demo(task: str) -> None:
    runs = []
    for _ in range(2):
        with Simulation(task, seed=11) as sim:
            start = sim.data.qpos.copy()
            run = run_expert(sim)
            runs.append((start, sim.data.qpos.copy(), run.instruction, run.success))
    (start_1, end_1, text_1, ok_1), (start_2, end_2, text_2, ok_2) = runs
    np.testing.assert_array_equal(start_1, start_2)  # same scene
    np.testing.assert_array_equal(end_1, end_2)  # same demonstration, to the last bit
    assert text_1 == text_2
    assert ok_1 == ok_2


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", EXPERT_SEEDS)
def test_expert_succeeds(task: str, seed: int) -> None:
    with Simulation(task, seed) as sim:
        run = run_expert(sim)
    assert run.success, f"{task} seed {seed}: {run.failure_reason}"


@pytest.mark.parametrize("task", TASKS)
def test_not_successful_at_reset_nor_after_doing_nothing(task: str) -> None:
    for seed in (0, 5):
        with Simulation(task, seed) as sim:
            assert not sim.is_success(), f"{task} seed {seed} is a success at reset"
            sim.hold(1.0)
            assert not sim.is_success(), f"{task} seed {seed} succeeds by doing nothing"


def _random_action(rng: np.random.Generator) -> KeyframeAction:
    position = np.array([rng.uniform(0.3, 0.65), rng.uniform(-0.3, 0.3), rng.uniform(0.05, 0.4)])
    return top_down_action(
        position,
        rng.uniform(-np.pi / 2, np.pi / 2),
        gripper_open=bool(rng.integers(2)),
        ignore_collisions=True,
    )


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_random_keyframes_do_not_succeed(task: str) -> None:
    rng = np.random.default_rng(0)
    for seed in (2, 3):
        with Simulation(task, seed) as sim:
            for _ in range(3):
                sim.execute(_random_action(rng))
            assert not sim.is_success(), f"{task} seed {seed}: random keyframes succeeded"


@pytest.mark.parametrize("task", TASKS)
def test_task_metadata(task: str) -> None:
    cls = get_task(task)
    assert cls.variation_count >= 1
    assert cls.description
    assert cls.success_rule
    with Simulation(task, seed=0) as sim:
        assert sim.instruction()
        for body in sim.task.relevant_bodies():
            sim.body_id(body)  # every named relevant body exists


def test_gripper_closed_on_nothing_still_observes() -> None:
    """Closing the empty gripper must not produce an invalid (negative) opening."""
    with Simulation("reach_target", seed=0) as sim:
        pose = sim.tool_pose()
        sim.execute(top_down_action(pose[:3, 3], gripper_open=False, ignore_collisions=True))
        sim.hold(0.5)
        assert sim.gripper_opening() >= 0.0
        sim.observe()  # validates the opening
