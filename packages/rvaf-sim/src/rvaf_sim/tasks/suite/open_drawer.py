"""open_drawer: pull open the named drawer (top, middle or bottom) of a three-drawer cabinet.

Modelled on RLBench's ``open_drawer``. Each drawer runs on a damped slide joint with 0.22 m of
travel and carries a bar handle standing off its front. Success, in RLBench's manner: the named
drawer's slide joint has opened more than 0.15 m. The expert approaches the handle along the
drawer's axis with the tool horizontal, closes the fingers (one above, one below the bar),
pulls straight out along the axis and lets go.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from rvaf_core.geometry import matrix_to_quat
from rvaf_core.types import KeyframeAction
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import yaw_quat_wxyz
from rvaf_sim.tasks.registration import register_task

DRAWERS = ("bottom", "middle", "top")  # index = bay, counted from the floor
TRAVEL = 0.22  # metres: the slide joint's range
OPEN_THRESHOLD = 0.15  # metres opened for success (RLBench's open_drawer)
HALF_DEPTH, HALF_WIDTH, WALL = 0.14, 0.16, 0.01  # cabinet shell, metres
PLINTH = 0.04  # metres: lifts the bottom handle clear of the table for a horizontal tool
BAY_HEIGHT = 0.11  # metres inside each bay; bays are stacked with one wall between them
HANDLE_STANDOFF = 0.035  # metres from the drawer front to the bar's axis: room for a finger
BAR_RADIUS, BAR_HALF_LENGTH = 0.009, 0.05  # metres
FRONT_X = -HALF_DEPTH - 0.002  # drawer front face, cabinet frame: a little proud of the shell
# One long pull: a grip creeps a little in every start and stop, so splitting the pull into
# steps (measured: 2-5) only lost travel.
PULL_DISTANCE = 0.21  # metres: past the threshold, short of the joint limit
# The tool centre goes this far past the bar's axis, so the bar sits near the pads' inner
# edge and the few millimetres by which a grip creeps during a pull keep it between them.
GRASP_DEPTH = 0.012  # metres
APPROACH = 0.12  # metres in front of the handle for the pre-grasp pose
RETREAT = 0.04  # metres backed off the handle after letting go
TEMPLATES = ("open the {} drawer", "pull the {} drawer open", "slide the {} drawer out")
WOOD = [0.55, 0.38, 0.24, 1.0]
DRAWER_FRONT = [0.8, 0.72, 0.58, 1.0]
METAL = [0.75, 0.75, 0.78, 1.0]


def _bay_centre_z(bay: int) -> float:
    """Height of a bay's centre in the cabinet frame (the cabinet's origin is on the table)."""
    return PLINTH + WALL + bay * (BAY_HEIGHT + WALL) + BAY_HEIGHT / 2


def _box(body: mujoco.MjsBody, centre: list[float], half: list[float], rgba: list[float]) -> None:
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, pos=centre, size=half, rgba=rgba, density=400)


@register_task
class OpenDrawer(Task):
    name = "open_drawer"
    variation_count = len(DRAWERS)
    description = "Open the named drawer (top, middle or bottom) of a three-drawer cabinet."
    success_rule = f"the named drawer's slide joint opened more than {OPEN_THRESHOLD} m"
    keyframe_tolerance = 0.02  # the handle must be within the fingers

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.drawer = DRAWERS[variation]
        self.template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
        # Cabinet centre and yaw: the fronts face the robot, turned at most 20° either way.
        self.position = np.array([rng.uniform(0.78, 0.86), rng.uniform(-0.12, 0.12), 0.0])
        self.yaw = float(rng.uniform(-np.radians(20), np.radians(20)))

    def instruction(self) -> str:
        return self.template.format(self.drawer)

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        cabinet = spec.worldbody.add_body(
            name="cabinet", pos=self.position.tolist(), quat=yaw_quat_wxyz(self.yaw)
        )
        top = _bay_centre_z(len(DRAWERS) - 1) + BAY_HEIGHT / 2 + WALL
        _box(cabinet, [0, 0, PLINTH / 2], [HALF_DEPTH, HALF_WIDTH, PLINTH / 2], WOOD)
        for side in (-1, 1):
            y = side * (HALF_WIDTH - WALL / 2)
            _box(cabinet, [0, y, top / 2], [HALF_DEPTH, WALL / 2, top / 2], WOOD)
        _box(cabinet, [HALF_DEPTH - WALL / 2, 0, top / 2], [WALL / 2, HALF_WIDTH, top / 2], WOOD)
        for level in range(len(DRAWERS) + 1):  # floor, the walls between bays, the top
            z = PLINTH + WALL / 2 + level * (BAY_HEIGHT + WALL)
            _box(cabinet, [0, 0, z], [HALF_DEPTH, HALF_WIDTH, WALL / 2], WOOD)
        for bay, label in enumerate(DRAWERS):
            self._add_drawer(spec, cabinet, bay, label)

    def _add_drawer(
        self, spec: mujoco.MjSpec, cabinet: mujoco.MjsBody, bay: int, label: str
    ) -> None:
        drawer = cabinet.add_body(name=f"drawer_{label}", pos=[0, 0, _bay_centre_z(bay)])
        # Opening = moving along the cabinet's −x, out of its front towards the robot.
        drawer.add_joint(
            name=f"drawer_{label}_slide",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[-1, 0, 0],
            range=[0, TRAVEL],
            damping=2.0,
            frictionloss=0.2,
            armature=0.05,
        )
        inner_y = HALF_WIDTH - WALL - 0.003  # 3 mm of clearance to the side walls
        front_half = BAY_HEIGHT / 2 - 0.005
        _box(drawer, [FRONT_X + 0.006, 0, 0], [0.006, inner_y, front_half], DRAWER_FRONT)
        box_half_x = (HALF_DEPTH - WALL - 0.01 - (FRONT_X + 0.012)) / 2
        box_centre_x = FRONT_X + 0.012 + box_half_x
        _box(drawer, [box_centre_x, 0, -0.04], [box_half_x, inner_y, 0.004], DRAWER_FRONT)
        for side in (-1, 1):
            y = side * (inner_y - 0.004)
            _box(drawer, [box_centre_x, y, -0.01], [box_half_x, 0.004, 0.03], DRAWER_FRONT)
        _box(drawer, [box_centre_x + box_half_x, 0, -0.01], [0.004, inner_y, 0.03], DRAWER_FRONT)
        bar_x = FRONT_X - HANDLE_STANDOFF
        drawer.add_geom(
            name=f"drawer_{label}_handle",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[bar_x, -BAR_HALF_LENGTH, 0, bar_x, BAR_HALF_LENGTH, 0],
            size=[BAR_RADIUS, 0, 0],
            rgba=METAL,
            condim=4,
            friction=[1.5, 0.005, 0.0001],
            # MuJoCo's friction is soft: a grip creeps in proportion to the load it carries.
            # Harder impedance here (this geom's priority makes its parameters win) keeps the
            # creep of a pull to a few millimetres.
            priority=1,
            solref=[0.004, 1.0],
            solimp=[0.99, 0.999, 0.001, 0.5, 2.0],
        )
        for y in (-BAR_HALF_LENGTH, BAR_HALF_LENGTH):
            _box(drawer, [(bar_x + FRONT_X) / 2, y, 0], [HANDLE_STANDOFF / 2, 0.006, 0.006], METAL)
        # The slide joint keeps the drawer in its bay; shell contacts would only add friction.
        spec.add_exclude(bodyname1="cabinet", bodyname2=f"drawer_{label}")

    def is_success(self, sim: TaskSimulation) -> bool:
        return bool(sim.joint_value(f"drawer_{self.drawer}_slide") > OPEN_THRESHOLD)

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        pose = sim.body_pose(f"drawer_{self.drawer}")
        into = pose[:3, 0]  # cabinet +x: into the cabinet, against the pull
        handle = pose[:3, 3] + (FRONT_X - HANDLE_STANDOFF + GRASP_DEPTH) * into
        # Tool z into the cabinet, fingers moving vertically (one above, one below the bar).
        finger_axis = np.array([0.0, 0.0, -1.0])
        quat = matrix_to_quat(np.column_stack([finger_axis, np.cross(into, finger_axis), into]))

        def at(position: np.ndarray, gripper_open: bool, ignore: bool) -> KeyframeAction:
            return KeyframeAction(
                position, quat, gripper_open=gripper_open, ignore_collisions=ignore
            )

        yield at(handle - APPROACH * into, True, False)
        yield at(handle, False, True)
        opened = handle - PULL_DISTANCE * into
        yield at(opened, False, True)
        yield at(opened, True, True)
        yield at(opened - RETREAT * into, True, True)

    def relevant_bodies(self) -> tuple[str, ...]:
        return (f"drawer_{self.drawer}",)
