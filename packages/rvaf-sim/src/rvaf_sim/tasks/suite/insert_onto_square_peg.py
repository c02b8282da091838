"""insert_onto_square_peg: put the square ring onto the peg of the named colour.

Modelled on RLBench's ``insert_onto_square_peg``: a square ring (a frame of four thin boxes
around a square hole, with a handle on one side) lies on the table; a fixed board carries three
square pegs of different colours. Success, judged as RLBench does (the ring inside the named
peg's region, nothing grasped): the ring's centre lies within the target peg's square
cross-section horizontally and below the peg's top, and the gripper does not hold the ring.
The hole leaves 3 mm of clearance on each side of the peg, so placing it is a precision task.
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
from rvaf_sim.colours import rgba
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import top_down_action, yaw_quat_wxyz
from rvaf_sim.tasks.registration import register_task

# Well separated colours, so that each peg is named unambiguously.
PEG_COLOURS = ("red", "lime", "blue", "yellow", "cyan", "magenta", "orange", "purple", "white")
PEG_HALF = 0.0125  # metres: 2.5 cm square pegs
PEG_HEIGHT = 0.07  # metres above the board
PEG_SPACING = 0.1  # metres between neighbouring pegs along the board
BOARD_HALF = (0.16, 0.04, 0.01)  # metres: along the pegs' line, across it, thickness
HOLE_HALF = 0.0155  # metres: 3 mm of clearance on each side of a peg
BAR_WIDTH = 0.012  # metres: width of the ring's sides
RING_HALF_HEIGHT = 0.012  # metres
# The handle: a bar out of the ring's +x side with a cap on top and two flanges that box the
# finger pads in, so the grasp is held by shape as well as friction: the pads sit between the
# flanges (no sliding along the handle) and under the cap (no sliding down).
HANDLE_LENGTH = 0.05  # metres; its end stays 1 cm short of a neighbouring peg
HANDLE_HALF_WIDTH = 0.008  # metres: the fingers close on 1.6 cm
HANDLE_HEIGHT = 0.04  # metres from the ring's bottom to the cap
CAP_HALF = (0.014, 0.003)  # metres: half width across the handle, half thickness
FLANGE_HALF_THICKNESS = 0.002  # metres, along the handle
PAD_HALF_WIDTH = 0.0115  # metres: the pads' half width (0.011) and 0.5 mm of play
HANDLE_MASS = 0.03  # kg, most of the ring's mass: it hangs from the pads with little torque
SIDE_MASS = 0.005  # kg
# Along the handle from the ring's centre to the grasp: the near flange just clears the frame.
GRASP_OFFSET = HOLE_HALF + BAR_WIDTH + PAD_HALF_WIDTH + 2 * FLANGE_HALF_THICKNESS + 0.002
# Tool height when grasping: the pads' tops (1.8 cm above the tool centre) 2 mm under the cap.
GRASP_HEIGHT = HANDLE_HEIGHT - 0.018 - 0.002
# metres above the grasp for the pre-grasp pose: low enough that the ring lies inside the
# policy's zoomed second-stage view around it (± 8 cm), which sets the grasp's yaw; at 0.1 the
# yaw of that keyframe was not fitted on the policy's own training demos (40° median).
APPROACH_HEIGHT = 0.05
CARRY_HEIGHT = 0.15  # metres: tool height while carrying, the ring clear of the pegs
HOVER_CLEARANCE = 0.015  # metres between the ring's bottom and the peg's top before descending
RELEASE_CLEARANCE = 0.02  # metres between the ring's bottom and the board when it is let go
TEMPLATES = (
    "put the ring on the {} peg",
    "slide the square ring onto the {} peg",
    "place the ring around the {} spoke",
)


@register_task
class InsertOntoSquarePeg(Task):
    name = "insert_onto_square_peg"
    variation_count = len(PEG_COLOURS)
    description = "Put the square ring onto the peg of the named colour; three pegs on a board."
    success_rule = "ring centre inside the named peg's cross-section, below its top; not held"
    keyframe_tolerance = 0.015  # the ring must go over the peg

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.colour = PEG_COLOURS[variation]
        others = [c for c in PEG_COLOURS if c != self.colour]
        self.distractor_colours = [others[i] for i in rng.choice(len(others), 2, replace=False)]
        self.target_slot = int(rng.integers(3))  # which of the three pegs is the named one
        side = float(rng.choice([-1.0, 1.0]))  # the board on one side of the workspace
        self.board_xy = np.array([rng.uniform(0.46, 0.5), side * rng.uniform(0.14, 0.19)])
        self.board_yaw = float(rng.uniform(-np.pi / 12, np.pi / 12))
        # The ring near the board: a short carry (a held object creeps a little as it moves).
        self.ring_xy = np.array([rng.uniform(0.42, 0.54), -side * rng.uniform(0.0, 0.05)])
        self.ring_yaw = float(rng.uniform(-np.pi, np.pi))
        self.template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]

    def instruction(self) -> str:
        return self.template.format(self.colour)

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        board = spec.worldbody.add_body(
            name="board",
            pos=[*self.board_xy, BOARD_HALF[2]],
            quat=yaw_quat_wxyz(self.board_yaw),
        )
        board.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX, size=list(BOARD_HALF), rgba=[0.35, 0.24, 0.16, 1.0]
        )
        distractors = iter(enumerate(self.distractor_colours, start=1))
        for slot in range(3):
            if slot == self.target_slot:
                name, colour = "peg", self.colour
            else:
                index, colour = next(distractors)
                name = f"distractor_peg_{index}"
            peg = board.add_body(
                name=name, pos=[(slot - 1) * PEG_SPACING, 0.0, BOARD_HALF[2] + PEG_HEIGHT / 2]
            )
            peg.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[PEG_HALF, PEG_HALF, PEG_HEIGHT / 2],
                rgba=rgba(colour),
            )
        self._add_ring(spec)

    def _add_ring(self, spec: mujoco.MjSpec) -> None:
        ring = spec.worldbody.add_body(
            name="ring", pos=[*self.ring_xy, RING_HALF_HEIGHT], quat=yaw_quat_wxyz(self.ring_yaw)
        )
        ring.add_freejoint(name="ring_joint")
        middle = HOLE_HALF + BAR_WIDTH / 2
        outer = HOLE_HALF + BAR_WIDTH
        low = -RING_HALF_HEIGHT  # the ring's bottom in its own frame
        handle_x = outer + HANDLE_LENGTH / 2
        flange_dx = PAD_HALF_WIDTH + FLANGE_HALF_THICKNESS
        boxes = [  # (centre, half size, mass) in the ring's frame
            ((0.0, middle, 0.0), (outer, BAR_WIDTH / 2, RING_HALF_HEIGHT), SIDE_MASS),
            ((0.0, -middle, 0.0), (outer, BAR_WIDTH / 2, RING_HALF_HEIGHT), SIDE_MASS),
            ((middle, 0.0, 0.0), (BAR_WIDTH / 2, HOLE_HALF, RING_HALF_HEIGHT), SIDE_MASS),
            ((-middle, 0.0, 0.0), (BAR_WIDTH / 2, HOLE_HALF, RING_HALF_HEIGHT), SIDE_MASS),
            (  # the bar the fingers close on
                (handle_x, 0.0, low + HANDLE_HEIGHT / 2),
                (HANDLE_LENGTH / 2, HANDLE_HALF_WIDTH, HANDLE_HEIGHT / 2),
                HANDLE_MASS,
            ),
            (  # the cap
                (handle_x, 0.0, low + HANDLE_HEIGHT + CAP_HALF[1]),
                (HANDLE_LENGTH / 2, CAP_HALF[0], CAP_HALF[1]),
                SIDE_MASS,
            ),
        ]
        for sign in (-1.0, 1.0):  # the flanges either side of the pads
            centre = (GRASP_OFFSET + sign * flange_dx, 0.0, low + HANDLE_HEIGHT / 2)
            half = (FLANGE_HALF_THICKNESS, CAP_HALF[0], HANDLE_HEIGHT / 2)
            boxes.append((centre, half, SIDE_MASS))
        for index, (centre, half_size, mass) in enumerate(boxes):
            ring.add_geom(
                name=f"ring_geom_{index}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=list(centre),
                size=list(half_size),
                rgba=rgba("silver"),
                mass=mass,
                friction=[1.0, 0.005, 0.0001],
                condim=4,
            )

    def is_success(self, sim: TaskSimulation) -> bool:
        peg = sim.body_pose("peg")
        ring_in_peg = invert_transform(peg) @ sim.body_pose("ring")[:, 3]
        inside = bool(np.all(np.abs(ring_in_peg[:2]) <= PEG_HALF))
        below_top = bool(ring_in_peg[2] < PEG_HEIGHT / 2)
        return inside and below_top and not sim.gripper_holds("ring")

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        ring = sim.body_pose("ring")
        handle = ring[:3, :3] @ np.array([GRASP_OFFSET, 0.0, 0.0])
        grasp = np.array([*(ring[:2, 3] + handle[:2]), GRASP_HEIGHT])
        # Fingers close across the handle (along the ring's y axis); the gripper is symmetric
        # under a half turn, so take the tool yaw within ±90° to keep the wrist unwound.
        yaw = float((_yaw(ring) + np.pi / 2) % np.pi - np.pi / 2)
        up = np.array([0.0, 0.0, APPROACH_HEIGHT])
        yield top_down_action(grasp + up, yaw, gripper_open=True, ignore_collisions=False)
        yield top_down_action(grasp, yaw, gripper_open=False, ignore_collisions=True)
        lifted = np.array([*grasp[:2], CARRY_HEIGHT])
        yield top_down_action(lifted, yaw, gripper_open=False, ignore_collisions=False)

        # The peg is square: of the four yaws that fit it, take the one that needs the smallest
        # wrist turn (the handle and fingers clear the other pegs in each of them).
        peg = sim.body_pose("peg")
        peg_yaw = float(np.arctan2(peg[1, 0], peg[0, 0]))
        held_yaw = _yaw(sim.body_pose("ring"))
        options = [peg_yaw + k * np.pi / 2 for k in range(4)]
        ring_yaw = min(options, key=lambda a: abs(float(wrap_angle(np.array(a - held_yaw)))))
        peg_top = peg[2, 3] + PEG_HEIGHT / 2
        hover = np.array([*peg[:2, 3], peg_top + HOVER_CLEARANCE + RING_HALF_HEIGHT])
        yield _ring_goal(sim, hover, ring_yaw, gripper_open=False)
        release = hover - np.array([0.0, 0.0, PEG_HEIGHT + HOVER_CLEARANCE - RELEASE_CLEARANCE])
        yield _ring_goal(sim, release, ring_yaw, gripper_open=True)
        retreat = sim.tool_pose()[:3, 3] + np.array([0.0, 0.0, 0.1])
        yield KeyframeAction(
            retreat,
            matrix_to_quat(sim.tool_pose()[:3, :3]),
            gripper_open=True,
            ignore_collisions=False,
        )

    def relevant_bodies(self) -> tuple[str, ...]:
        return ("ring", "peg")


def _yaw(pose: np.ndarray) -> float:
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


def _ring_goal(
    sim: TaskSimulation, centre: np.ndarray, yaw: float, *, gripper_open: bool
) -> KeyframeAction:
    """The tool pose that puts the ring, as it hangs in the fingers now, level at ``centre``.

    Aiming the ring rather than the tool absorbs how it slipped or swung in the grasp, which
    matters with 3 mm of clearance.
    """
    ring_in_tool = invert_transform(sim.tool_pose()) @ sim.body_pose("ring")
    ring_target = make_transform(euler_xyz_to_matrix(np.array([0.0, 0.0, yaw])), centre)
    tool_target = ring_target @ invert_transform(ring_in_tool)
    return KeyframeAction(
        tool_target[:3, 3],
        matrix_to_quat(tool_target[:3, :3]),
        gripper_open=gripper_open,
        ignore_collisions=True,
    )
