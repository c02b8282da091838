"""stack_blocks: stack N blocks of the named colour on the target patch, among distractors.

Modelled on RLBench's ``stack_blocks`` (there 2..4 of 4 target blocks; here 2..3 of 3). Success,
judged as RLBench does (blocks inside the target region, nothing grasped): N blocks of the named
colour form a stack whose bottom block rests on the table inside the target patch and each of
whose others rests on the one below (its centre within 2 cm of it horizontally, one block
height above it), and the gripper holds no block.

Variations: ``variation = (count - 2) * len(COLOUR_NAMES) + colour index``, so variations
0..19 stack 2 blocks of ``COLOUR_NAMES[v]`` and 20..39 stack 3 blocks of ``COLOUR_NAMES[v - 20]``.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from rvaf_core.geometry import (
    euler_xyz_to_matrix,
    invert_transform,
    make_transform,
    matrix_to_quat,
    wrap_angle,
)
from rvaf_core.types import KeyframeAction
from rvaf_sim.colours import COLOUR_NAMES, rgba
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import (
    add_box,
    grasp_yaw,
    sample_positions,
    top_down_action,
    yaw_quat_wxyz,
)
from rvaf_sim.tasks.registration import register_task

COUNTS = (2, 3)  # how many blocks to stack
TARGET_BLOCKS = 3  # blocks of the named colour on the table
DISTRACTOR_BLOCKS = 3  # blocks of other colours
BLOCK_HALF = 0.02  # metres: 4 cm blocks
PATCH_HALF = 0.035  # metres: the target patch, a little wider than a block
STACK_TOLERANCE = 0.02  # metres: a block's centre from the one below it, horizontally
HEIGHT_TOLERANCE = 0.01  # metres: a block's height from its level in the stack
APPROACH_HEIGHT = 0.1  # metres above a block's centre for the pre-grasp pose
# metres below a block's centre for the tool centre: at its centre, the same height above the
# table as pick_and_lift's grasp. 5 mm lower (pick_and_lift's depth, on its 5 cm blocks) put the
# fingertips on the table, whose friction held them open until the arm lifted: the recorded
# frame after the close showed open fingers, which a policy's own grasp never does.
GRASP_DEPTH = 0.0
CARRY_CLEARANCE = 0.06  # metres between a carried block's bottom and the stack's top
RETREAT_HEIGHT = 0.05  # metres straight up after letting a block go
RELEASE_GAP = 0.003  # metres between a placed block and the stack: let go, do not press
TEMPLATES = (
    "stack {count} {colour} blocks",
    "place {count} of the {colour} cubes on top of each other",
    "build a tall tower out of {count} {colour} cubes",
)
_NUMBERS = {2: "two", 3: "three"}


@register_task
class StackBlocks(Task):
    name = "stack_blocks"
    variation_count = len(COUNTS) * len(COLOUR_NAMES)
    description = "Stack 2 or 3 blocks of the named colour on the target; distractor blocks."
    success_rule = "N blocks of the colour stacked on the target patch; nothing grasped"

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.count = COUNTS[variation // len(COLOUR_NAMES)]
        self.colour = COLOUR_NAMES[variation % len(COLOUR_NAMES)]
        others = [c for c in COLOUR_NAMES if c != self.colour]
        picks = rng.choice(len(others), DISTRACTOR_BLOCKS, replace=False)
        self.distractor_colours = [others[i] for i in picks]
        self.xy = sample_positions(rng, 1 + TARGET_BLOCKS + DISTRACTOR_BLOCKS, 0.095)
        self.yaws = rng.uniform(-np.pi / 4, np.pi / 4, size=len(self.xy))
        self.template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]

    def instruction(self) -> str:
        count = str(self.count) if "{count} {colour}" in self.template else _NUMBERS[self.count]
        return self.template.format(count=count, colour=self.colour)

    def target_names(self) -> list[str]:
        return [f"block_{i}" for i in range(TARGET_BLOCKS)]

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        patch = spec.worldbody.add_body(
            name="target", pos=[*self.xy[0], 0.0005], quat=yaw_quat_wxyz(self.yaws[0])
        )
        # Visual only: the bottom block stands on the table, inside the patch.
        patch.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[PATCH_HALF, PATCH_HALF, 0.0005],
            rgba=[0.15, 0.2, 0.3, 1.0],
            contype=0,
            conaffinity=0,
        )
        colours = [self.colour] * TARGET_BLOCKS + self.distractor_colours
        names = self.target_names() + [f"distractor_{i}" for i in range(DISTRACTOR_BLOCKS)]
        for index, (name, colour) in enumerate(zip(names, colours, strict=True)):
            position = (*self.xy[index + 1], BLOCK_HALF)
            yaw = self.yaws[index + 1]
            add_box(spec, name, position, (BLOCK_HALF,) * 3, rgba(colour), yaw=yaw, mass=0.05)

    def is_success(self, sim: TaskSimulation) -> bool:
        blocks = [sim.body_pose(name)[:3, 3] for name in self.target_names()]
        if any(sim.gripper_holds(name) for name in self.target_names()):
            return False
        patch = invert_transform(sim.body_pose("target"))
        below: np.ndarray | None = None
        for level in range(self.count):
            height = (2 * level + 1) * BLOCK_HALF
            found = None
            for centre in blocks:
                if abs(centre[2] - height) > HEIGHT_TOLERANCE:
                    continue
                if below is None:
                    local = patch @ np.array([*centre, 1.0])
                    ok = bool(np.all(np.abs(local[:2]) <= PATCH_HALF))
                else:
                    ok = bool(np.linalg.norm(centre[:2] - below[:2]) <= STACK_TOLERANCE)
                if ok:
                    found = centre
                    break
            if found is None:
                return False
            below = found
        return True

    def stacking_order(self, sim: TaskSimulation) -> list[str]:
        """The named colour's blocks in the order the expert stacks them: nearest to the
        target patch first. The three look alike, so the order must follow from what the
        cameras see; taking them by index instead made the demonstrations' first block a
        coin toss among three (docs/results.md, "The whole suite in a workspace crop")."""
        patch_xy = sim.body_pose("target")[:2, 3]
        return sorted(
            self.target_names(),
            key=lambda name: float(np.linalg.norm(sim.body_pose(name)[:2, 3] - patch_xy)),
        )

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        patch = sim.body_pose("target")
        base_xy, base_yaw = patch[:2, 3], _yaw(patch)
        order = self.stacking_order(sim)
        for level, name in enumerate(order[: self.count]):
            pose = sim.body_pose(name)
            yaw = grasp_yaw(_yaw(pose))
            centre = pose[:3, 3]
            grasp = centre - np.array([0.0, 0.0, GRASP_DEPTH])
            above = centre + np.array([0.0, 0.0, APPROACH_HEIGHT])
            yield top_down_action(above, yaw, gripper_open=True, ignore_collisions=False)
            yield top_down_action(grasp, yaw, gripper_open=False, ignore_collisions=True)
            top = 2 * level * BLOCK_HALF  # the stack's top surface
            lifted = np.array([*centre[:2], top + CARRY_CLEARANCE + 2 * BLOCK_HALF + GRASP_DEPTH])
            yield top_down_action(lifted, yaw, gripper_open=False, ignore_collisions=False)
            if level > 0:  # stack on the block below as it stands now
                below = sim.body_pose(order[level - 1])
                base_xy, base_yaw = below[:2, 3], _yaw(below)
            held_yaw = _yaw(sim.body_pose(name))
            options = [base_yaw + k * np.pi / 2 for k in range(4)]
            block_yaw = min(options, key=lambda a: abs(float(wrap_angle(np.array(a - held_yaw)))))
            hover = np.array([*base_xy, top + CARRY_CLEARANCE + BLOCK_HALF])
            yield _block_goal(sim, name, hover, block_yaw, gripper_open=False)
            place = np.array([*base_xy, top + BLOCK_HALF + RELEASE_GAP])
            yield _block_goal(sim, name, place, block_yaw, gripper_open=True)
            # Straight up before moving on: a sideways sweep would knock the stack over.
            retreat = sim.tool_pose()[:3, 3] + np.array([0.0, 0.0, RETREAT_HEIGHT])
            quat = matrix_to_quat(sim.tool_pose()[:3, :3])
            yield KeyframeAction(retreat, quat, gripper_open=True, ignore_collisions=True)

    def relevant_bodies(self) -> tuple[str, ...]:
        # Every block of the named colour: the instruction is about them all, whichever of
        # them end up in the stack.
        return ("target", *self.target_names())


def _yaw(pose: np.ndarray) -> float:
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


def _block_goal(
    sim: TaskSimulation, name: str, centre: np.ndarray, yaw: float, *, gripper_open: bool
) -> KeyframeAction:
    """The tool pose that puts the block, as it sits in the fingers now, level at ``centre``."""
    block_in_tool = invert_transform(sim.tool_pose()) @ sim.body_pose(name)
    block_target = make_transform(euler_xyz_to_matrix(np.array([0.0, 0.0, yaw])), centre)
    tool_target = block_target @ invert_transform(block_in_tool)
    return KeyframeAction(
        tool_target[:3, 3],
        matrix_to_quat(tool_target[:3, :3]),
        gripper_open=gripper_open,
        ignore_collisions=True,
    )
