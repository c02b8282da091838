"""slide_block_to_target: push the block, without grasping it, onto the target of the named colour.

Modelled on RLBench's ``slide_block_to_target`` (in its colour-target form, where four coloured
squares lie around the block and the instruction names one). The squares are flat, visual-only
patches on the table in a cross around the block, turned by a random angle, their colours
shuffled. Success is judged as RLBench does, by an object inside a region: the block's centre
lies inside the named square (in the square's own frame), and the gripper does not hold it.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction
from rvaf_sim.colours import rgba
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import add_box, top_down_action, yaw_quat_wxyz
from rvaf_sim.tasks.registration import register_task

TARGET_COLOURS = ("red", "green", "blue", "yellow")
BLOCK_HALF = 0.025  # metres: a 5 cm cube
TARGET_HALF = 0.045  # metres: 9 cm squares
TARGET_DISTANCE = 0.13  # metres from the block's start to each square's centre
CENTRE_X = (0.46, 0.50)  # metres: the block's start, so every square stays within reach
CENTRE_Y = (-0.08, 0.08)
FINGER_HALF_THICKNESS = 0.012  # metres: closed fingers, across the line they push along
FINGERTIP_BELOW_TOOL = 0.018  # metres from the tool centre down to the closed fingertips
PUSH_HEIGHT = 0.012  # metres: fingertips just clear of the table, low on the block's face
BACKOFF = 0.03  # metres between the fingers and the block before a push
APPROACH = 0.10  # metres above the table for moves in the air
SEGMENT = 0.10  # metres: a long push is split so the joint-space path stays near the line
CORRECT_OVER = 0.015  # metres off the square's centre after which a second push corrects
TEMPLATES = (
    "slide the block to the {} target",
    "push the block onto the {} square",
    "slide the block onto the {} target",
)


@register_task
class SlideBlockToTarget(Task):
    name = "slide_block_to_target"
    variation_count = len(TARGET_COLOURS)
    description = "Push the block, without grasping it, onto the square of the named colour."
    success_rule = "block centre inside the named square, block not held"

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.colour = TARGET_COLOURS[variation]
        self.start = np.array([rng.uniform(*CENTRE_X), rng.uniform(*CENTRE_Y)])
        self.angle = float(rng.uniform(-np.pi / 4, np.pi / 4))
        # Square k sits at angle + k quarter turns; colours[k] is its colour.
        self.colours = [str(c) for c in rng.permutation(TARGET_COLOURS)]
        self.block_yaw = self.angle + float(rng.uniform(-0.1, 0.1))
        self.template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]

    def instruction(self) -> str:
        return self.template.format(self.colour)

    def _target_name(self) -> str:
        return f"target_{self.colours.index(self.colour)}"

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        for index, colour in enumerate(self.colours):
            heading = self.angle + index * np.pi / 2
            centre = self.start + TARGET_DISTANCE * np.array([np.cos(heading), np.sin(heading)])
            body = spec.worldbody.add_body(
                name=f"target_{index}", pos=[*centre, 0.0], quat=yaw_quat_wxyz(self.angle)
            )
            # Visual only (contype 0): a painted patch that the block slides over.
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[0.0, 0.0, 0.0005],
                size=[TARGET_HALF, TARGET_HALF, 0.0005],
                rgba=rgba(colour),
                contype=0,
                conaffinity=0,
            )
        position = (*self.start, BLOCK_HALF)
        add_box(
            spec, "block", position, (BLOCK_HALF,) * 3, [0.85, 0.85, 0.85, 1.0], yaw=self.block_yaw
        )

    def is_success(self, sim: TaskSimulation) -> bool:
        target = sim.body_pose(self._target_name())
        offset = target[:3, :3].T @ (sim.body_pose("block")[:3, 3] - target[:3, 3])
        inside = bool(np.all(np.abs(offset[:2]) <= TARGET_HALF))
        return inside and not sim.gripper_holds("block")

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        goal = sim.body_pose(self._target_name())[:2, 3]
        for push in range(2):
            block = sim.body_pose("block")[:2, 3]
            line = goal - block
            length = float(np.linalg.norm(line))
            if push > 0 and length <= CORRECT_OVER:
                break
            yield from self._push(block, goal, line / length)

    def _push(
        self, block: np.ndarray, goal: np.ndarray, direction: np.ndarray
    ) -> Iterator[KeyframeAction]:
        """Keyframes that push the block from ``block`` to ``goal`` along ``direction``."""
        heading = float(np.arctan2(direction[1], direction[0]))
        # Tool x (the line the fingers close along) across the push, so the closed fingers meet
        # the block's face with their full 4 cm width; folded since the gripper is symmetric.
        yaw = float((heading + np.pi / 2) % np.pi - np.pi / 2)
        contact = BLOCK_HALF + FINGER_HALF_THICKNESS
        tool_z = PUSH_HEIGHT + FINGERTIP_BELOW_TOOL

        def at(xy: np.ndarray, z: float, touching: bool) -> KeyframeAction:
            return top_down_action(
                np.array([*xy, z]), yaw, gripper_open=False, ignore_collisions=touching
            )

        behind = block - direction * (contact + BACKOFF)
        # Every push starts in the air (the first move also closes the gripper) and lowers the
        # fingers a little behind the block, clear of it.
        yield at(behind, APPROACH, touching=False)
        yield at(behind, tool_z, touching=False)
        end = goal - direction * contact
        travel = float(np.linalg.norm(end - behind))
        steps = max(1, int(np.ceil(travel / SEGMENT)))
        for step in range(1, steps + 1):
            yield at(behind + (end - behind) * step / steps, tool_z, touching=True)
        # Back off before lifting, so the fingers do not drag the block up with them.
        yield at(end - direction * 0.01, tool_z, touching=True)
        yield at(end - direction * 0.01, APPROACH, touching=False)

    def relevant_bodies(self) -> tuple[str, ...]:
        return ("block", self._target_name())
