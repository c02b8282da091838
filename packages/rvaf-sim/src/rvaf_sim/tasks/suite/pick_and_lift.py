"""pick_and_lift: pick up the block of the named colour and lift it, with distractor blocks.

Modelled on RLBench's ``pick_and_lift``. Success: the target block is held by both fingers at
least 15 cm above the table.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction
from rvaf_sim.colours import COLOUR_NAMES, rgba
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import add_box, grasp_yaw, sample_positions, top_down_action
from rvaf_sim.tasks.registration import register_task

BLOCK_HALF = 0.025  # metres: 5 cm blocks
LIFT_HEIGHT = 0.15  # metres above the table for success
APPROACH_HEIGHT = 0.12  # metres above the block's centre for the pre-grasp pose
# Fingertips a little below the block's centre: a firm grasp, clear of the table.
GRASP_DEPTH = 0.005


@register_task
class PickAndLift(Task):
    name = "pick_and_lift"
    variation_count = len(COLOUR_NAMES)
    description = "Pick up the block of the named colour and lift it; two distractor blocks."
    success_rule = f"target block grasped and {LIFT_HEIGHT * 100:.0f} cm above the table"

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.colour = COLOUR_NAMES[variation]
        others = [c for c in COLOUR_NAMES if c != self.colour]
        self.distractor_colours = [others[i] for i in rng.choice(len(others), 2, replace=False)]
        self.xy = sample_positions(rng, 3, 0.13)
        self.yaws = rng.uniform(-np.pi / 4, np.pi / 4, size=3)

    def instruction(self) -> str:
        return f"pick up the {self.colour} block and lift it up to the target"

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        colours = [self.colour, *self.distractor_colours]
        for index, colour in enumerate(colours):
            name = "block" if index == 0 else f"distractor_{index}"
            position = (*self.xy[index], BLOCK_HALF)
            add_box(spec, name, position, (BLOCK_HALF,) * 3, rgba(colour), yaw=self.yaws[index])

    def is_success(self, sim: TaskSimulation) -> bool:
        height = sim.body_pose("block")[2, 3] - BLOCK_HALF
        return bool(height >= LIFT_HEIGHT and sim.gripper_holds("block"))

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        pose = sim.body_pose("block")
        centre = pose[:3, 3]
        yaw = grasp_yaw(float(np.arctan2(pose[1, 0], pose[0, 0])))
        above = centre + np.array([0.0, 0.0, APPROACH_HEIGHT])
        grasp = centre - np.array([0.0, 0.0, GRASP_DEPTH])
        yield top_down_action(above, yaw, gripper_open=True, ignore_collisions=False)
        yield top_down_action(grasp, yaw, gripper_open=False, ignore_collisions=True)
        lifted = centre + np.array([0.0, 0.0, LIFT_HEIGHT + 0.05])
        yield top_down_action(lifted, yaw, gripper_open=False, ignore_collisions=False)

    def relevant_bodies(self) -> tuple[str, ...]:
        return ("block",)
