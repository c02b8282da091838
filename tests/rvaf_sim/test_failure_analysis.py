"""Failure classes decided by the simulator: each is produced by a policy built to make exactly
that mistake on a real episode, and a recorded demonstration's own keyframes are classed as no
failure."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from rvaf_core.geometry import euler_xyz_to_matrix, matrix_to_quat, pose_to_transform
from rvaf_core.types import KeyframeAction, Observation
from rvaf_sim.evaluation import EpisodeResult, EvalConfig, EvalReport, run_policy_episode
from rvaf_sim.failure_analysis import (
    FAILURE_CLASSES,
    HALF_TURN_ABOUT_TOOL_Z,
    rotation_distance,
    tilt_distance,
)
from rvaf_sim.recording import demonstration_keyframes, record_demonstration
from rvaf_sim.simulation import Simulation

SEED = 1_500_000  # the first test-split episode (reach_target and pick_and_lift have distractors)
Edit = Callable[[int, KeyframeAction, Simulation], KeyframeAction]


class EditedExpertPolicy:
    """NOT a learned policy: a recorded demonstration's keyframes with one deliberate mistake
    per step (``edit``), to check that the analysis names that mistake."""

    def __init__(self, task: str, seed: int, edit: Edit | None = None) -> None:
        self._sim = Simulation(task, seed)  # a twin of the evaluated scene, to read poses
        self._plan = demonstration_keyframes(task, seed)
        self._edit = edit

    def reset(self) -> None:
        self._next = 0

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        index = min(self._next, len(self._plan) - 1)
        self._next += 1
        action = self._plan[index]
        return self._edit(index, action, self._sim) if self._edit else action


def _run(task: str, edit: Edit | None = None, max_steps: int = 10) -> EpisodeResult:
    policy = EditedExpertPolicy(task, SEED, edit)
    return run_policy_episode(policy, task, SEED, max_steps=max_steps)


def _rotated(action: KeyframeAction, axis: int, degrees: float) -> KeyframeAction:
    T = pose_to_transform(action.position, action.quaternion)
    angles = np.zeros(3)
    angles[axis] = np.radians(degrees)
    R = euler_xyz_to_matrix(angles)  # about one tool axis (applied in the tool's frame)
    return dataclasses.replace(action, quaternion=matrix_to_quat(T[:3, :3] @ R))


def test_the_demonstrations_keyframes_are_no_failure_and_every_step_is_recorded() -> None:
    result = _run("pick_and_lift")
    assert result.success, result.reason
    assert result.failure == ""
    # pre-grasp, the grasp pose reached open, the same pose closed, the lift: one step more
    # than the expert's script, whose grasp step also closes the gripper
    assert len(result.keyframes) == result.steps == 4
    for step in result.keyframes:
        assert step.position_error == pytest.approx(0.0, abs=1e-9)
        assert step.rotation_error == pytest.approx(0.0, abs=1e-6)
        assert step.gripper_matches
        assert step.collision_flag_matches
    assert result.keyframes[0].expert_object == "block"


def test_each_step_is_compared_with_the_keyframe_a_demonstration_records() -> None:
    """The analysis's reference is what `rvaf collect` stores (the same keyframes, found
    without rendering), not the expert's script: push_buttons' first hover is two keyframes
    (arrived open, then closed), so the script is a step shorter and would pair every later
    push with the hover before it."""
    recorded = record_demonstration("push_buttons", SEED).keyframe_actions
    found = demonstration_keyframes("push_buttons", SEED)
    assert len(found) == len(recorded)
    for a, b in zip(found, recorded, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-12)
        np.testing.assert_allclose(a.quaternion, b.quaternion, atol=1e-12)
        assert (a.gripper_open, a.ignore_collisions) == (b.gripper_open, b.ignore_collisions)
    sim = Simulation("push_buttons", SEED)
    assert len(list(sim.task.expert(sim))) == len(found) - 1

    result = _run("push_buttons", max_steps=len(found))
    assert result.success, result.reason
    assert len(result.keyframes) >= len(found) - 1  # done once the last push counts
    assert all(s.gripper_matches and s.collision_flag_matches for s in result.keyframes)
    assert max(s.position_error or 0.0 for s in result.keyframes) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    "task", ["push_buttons", "slide_block_to_target", "insert_onto_square_peg"]
)
def test_a_twin_with_the_episodes_variation_is_the_same_scene(task: str) -> None:
    """The analysis lays the expert out on a twin built with the episode's variation; before
    the variation was always drawn, 20 of 25 push_buttons and 25 of 25 slide episodes got
    another layout."""
    for seed in range(1_000_000, 1_000_006):
        episode = Simulation(task, seed)
        with episode, Simulation(task, seed, variation=episode.task.variation) as twin:
            for body in episode.object_bodies():
                np.testing.assert_array_equal(twin.body_pose(body), episode.body_pose(body))
            assert twin.instruction() == episode.instruction()


def test_aiming_at_a_distractor_is_the_wrong_object() -> None:
    def at_distractor(index: int, action: KeyframeAction, sim: Simulation) -> KeyframeAction:
        return dataclasses.replace(action, position=sim.body_pose("distractor_2")[:3, 3])

    result = _run("reach_target", at_distractor)
    assert not result.success
    assert result.failure == "wrong_object"
    assert result.keyframes[0].nearest_object == "distractor_2"
    assert result.keyframes[0].expert_object == "target"


def test_missing_the_right_object_by_more_than_the_tolerance_is_off_target() -> None:
    def too_high(index: int, action: KeyframeAction, sim: Simulation) -> KeyframeAction:
        return dataclasses.replace(action, position=np.add(action.position, (0.0, 0.0, 0.06)))

    result = _run("reach_target", too_high)
    assert not result.success
    assert result.failure == "off_target"
    assert result.keyframes[0].nearest_object == "target"


def test_the_right_place_with_another_grasp_is_a_rotation_failure() -> None:
    def tilted(index: int, action: KeyframeAction, sim: Simulation) -> KeyframeAction:
        return _rotated(action, axis=1, degrees=90.0)  # fingers across the block's top face

    result = _run("pick_and_lift", tilted)
    assert not result.success
    assert result.failure == "rotation"


def test_closing_the_gripper_too_early_is_a_gripper_failure() -> None:
    def closed(index: int, action: KeyframeAction, sim: Simulation) -> KeyframeAction:
        return dataclasses.replace(action, gripper_open=False)

    result = _run("pick_and_lift", closed)
    assert not result.success
    assert result.failure == "gripper"


def test_stopping_before_the_plan_ends_is_out_of_steps() -> None:
    result = _run("pick_and_lift", max_steps=2)
    assert not result.success
    assert result.failure == "out_of_steps"
    assert len(result.keyframes) == 2


def test_a_raising_policy_is_a_policy_error() -> None:
    class Raising:
        def reset(self) -> None:
            pass

        def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
            raise RuntimeError("boom")

    result = run_policy_episode(Raising(), "reach_target", SEED)
    assert result.failure == "policy_error"
    assert result.keyframes == ()


def test_a_half_turn_about_the_tool_axis_is_the_same_grasp() -> None:
    q = matrix_to_quat(np.eye(3))
    assert rotation_distance(q, matrix_to_quat(HALF_TURN_ABOUT_TOOL_Z)) == pytest.approx(0.0)
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert rotation_distance(q, matrix_to_quat(quarter)) == pytest.approx(np.pi / 2)


def test_a_turn_about_the_tool_axis_is_no_rotation_failure_where_the_target_is_round() -> None:
    """push_buttons' caps are round: a quarter turn of the pressing tool changes nothing, so
    its steps show no rotation error; a tilt of the tool's axis still counts in full."""

    def turned(index: int, action: KeyframeAction, sim: Simulation) -> KeyframeAction:
        return _rotated(action, axis=2, degrees=90.0)

    result = _run("push_buttons", turned)
    assert result.success, result.reason
    assert max(s.rotation_error or 0.0 for s in result.keyframes) == pytest.approx(0.0, abs=1e-6)
    q = matrix_to_quat(np.eye(3))
    tilted = _rotated(
        KeyframeAction(np.zeros(3), q, gripper_open=False, ignore_collisions=True),
        axis=0,
        degrees=30.0,
    )
    assert tilt_distance(q, np.asarray(tilted.quaternion)) == pytest.approx(np.radians(30.0))


def test_the_report_counts_failures_by_class_and_task() -> None:
    config = EvalConfig(tasks=("a", "b"), episodes=2, runs=1)
    episodes = [
        EpisodeResult("a", 1, "", False, 1, failure="wrong_object"),
        EpisodeResult("a", 2, "", True, 1),
        EpisodeResult("b", 1, "", False, 1, failure="wrong_object"),
        EpisodeResult("b", 2, "", False, 1, failure="contact"),
    ]
    report = EvalReport(config, episodes)
    table = report.failures()
    assert set(table["a"]) == set(FAILURE_CLASSES)
    assert table["a"]["wrong_object"] == 1
    assert table["all"] == {**dict.fromkeys(FAILURE_CLASSES, 0), "wrong_object": 2, "contact": 1}
    markdown = report.failures_markdown()
    assert "| task | wrong_object | contact |" in markdown
    assert "| **all** | 2 | 1 |" in markdown
