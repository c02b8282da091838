"""reach_target: touch the sphere of the named colour, with two distractor spheres.

Modelled on RLBench's ``reach_target``. Success: the tool centre within 3 cm of the target.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction
from rvaf_sim.colours import COLOUR_NAMES, rgba
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import sample_positions, top_down_action
from rvaf_sim.tasks.registration import register_task

SUCCESS_RADIUS = 0.03  # metres between the tool centre and the target's centre


@register_task
class ReachTarget(Task):
    name = "reach_target"
    variation_count = len(COLOUR_NAMES)
    description = "Reach the sphere of the named colour; two distractors of other colours."
    success_rule = f"tool centre within {SUCCESS_RADIUS * 100:.0f} cm of the target sphere"
    keyframe_yaw_matters = False  # a sphere: only where the tool centre ends matters

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.colour = COLOUR_NAMES[variation]
        others = [c for c in COLOUR_NAMES if c != self.colour]
        self.distractor_colours = [others[i] for i in rng.choice(len(others), 2, replace=False)]
        xy = sample_positions(rng, 3, 0.12)
        heights = rng.uniform(0.08, 0.3, size=3)
        self.positions = np.column_stack([xy, heights])

    def instruction(self) -> str:
        return f"reach the {self.colour} target"

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        colours = [self.colour, *self.distractor_colours]
        for index, (colour, position) in enumerate(zip(colours, self.positions, strict=True)):
            name = "target" if index == 0 else f"distractor_{index}"
            body = spec.worldbody.add_body(name=name, pos=position.tolist())
            # Visual only (contype 0): the targets float and must not stop the arm.
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[0.025, 0, 0],
                rgba=rgba(colour),
                contype=0,
                conaffinity=0,
            )

    def is_success(self, sim: TaskSimulation) -> bool:
        distance = np.linalg.norm(sim.tool_pose()[:3, 3] - sim.body_pose("target")[:3, 3])
        return bool(distance <= SUCCESS_RADIUS)

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        yield top_down_action(
            sim.body_pose("target")[:3, 3], gripper_open=True, ignore_collisions=True
        )

    def relevant_bodies(self) -> tuple[str, ...]:
        return ("target",)
