"""An arm that stands still reads still: the keyframe rule finds stops by joint velocity, so a
servo that chatters at the physics step's period (the tool fixed, a joint's velocity flipping
sign every step) hides the stop and loses its keyframe. At the robot's first armature (0.3 on
the big joints) push_buttons' seed 0 did so at its first two hovers, 0.14 rad/s."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.keyframes import KeyframeConfig
from rvaf_sim.expert import run_expert
from rvaf_sim.simulation import Simulation
from rvaf_sim.tasks.registry import task_names
from rvaf_sim.tick_state import TickState

STANDING = 1e-5  # radians: no arm joint moved more than this over the last two ticks


def _chattering_ticks(task: str, seed: int) -> list[tuple[float, float]]:
    """(time, fastest joint's speed) of each tick where the arm stands but reads moving."""
    threshold = KeyframeConfig().velocity_threshold
    found: list[tuple[float, float]] = []
    with Simulation(task, seed) as sim:
        recent = [sim.arm_joint_positions()] * 2  # the arm's joints two ticks and a tick ago

        def watch(state: TickState) -> None:
            q = sim.arm_joint_positions()
            speed = float(np.abs(state.joint_velocities).max())
            # Two ticks, not one: a tick is an odd number of steps, so a chatter's position
            # alternates from tick to tick and comes back every second one.
            if np.abs(q - recent[0]).max() < STANDING and speed > threshold:
                found.append((state.time, speed))
            recent[:] = [recent[1], q]

        sim.add_tick_listener(watch)
        run_expert(sim)
    return found


def test_push_buttons_hovers_read_still() -> None:
    assert _chattering_ticks("push_buttons", 0) == []


@pytest.mark.slow
@pytest.mark.parametrize("task", task_names())
def test_no_task_chatters_while_standing(task: str) -> None:
    for seed in range(3):
        ticks = _chattering_ticks(task, seed)
        assert not ticks, f"{task} seed {seed}: {len(ticks)} standing ticks moving: {ticks[:3]}"
