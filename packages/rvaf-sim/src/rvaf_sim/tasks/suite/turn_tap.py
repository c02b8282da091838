"""turn_tap: turn the named handle (left or right) of a two-handled tap by a quarter turn.

Modelled on RLBench's ``turn_tap``. Each handle is a lever on a damped vertical hinge. Success,
in RLBench's manner: the named handle's hinge has turned more than 90° from where it started
(either way). Left and right are as the robot sees the tap from its base. The expert grasps the
lever at its hub from above and turns the wrist (a pure tool yaw, i.e. the last wrist joint)
in 45° steps to 135°, then lets go and lifts clear.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import top_down_action, yaw_quat_wxyz
from rvaf_sim.tasks.registration import register_task

SIDES = ("left", "right")
SIDE_Y = {"left": 0.1, "right": -0.1}  # metres from the tap's centre, along its y
TURN_THRESHOLD = np.pi / 2  # radians turned for success (RLBench's turn_tap)
BASE_HALF = (0.05, 0.16, 0.02)  # metres; the handles stand on the base's top
HINGE_HEIGHT = 2 * BASE_HALF[2]  # metres: the handles' hinges sit on the base
LEVER_HEIGHT = 0.05  # metres above the hinge to the lever's centre line
LEVER_HALF = (0.05, 0.01, 0.008)  # metres: long along the handle's x
TURN_STEP = np.radians(45)  # radians per keyframe: small steps keep the IK on one branch
TURN_STEPS = 3  # 135° in all: a margin over the 90° threshold for a lagging lever
APPROACH_HEIGHT = 0.1  # metres above the lever for the pre-grasp and the final lift
TEMPLATES = ("turn {} tap", "turn the {} tap", "rotate the {} handle of the tap")
CHROME = [0.78, 0.8, 0.84, 1.0]
BASE = [0.35, 0.37, 0.4, 1.0]
KNOB = {"left": [0.85, 0.2, 0.2, 1.0], "right": [0.2, 0.35, 0.85, 1.0]}  # hot and cold


@register_task
class TurnTap(Task):
    name = "turn_tap"
    variation_count = len(SIDES)
    description = "Turn the left or the right handle of a tap by more than a quarter turn."
    success_rule = "the named handle's hinge turned more than 90° from its start"

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.side = SIDES[variation]
        self.template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
        self.position = np.array([rng.uniform(0.42, 0.55), rng.uniform(-0.12, 0.12), 0.0])
        self.yaw = float(rng.uniform(-np.radians(30), np.radians(30)))

    def instruction(self) -> str:
        return self.template.format(self.side)

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        tap = spec.worldbody.add_body(
            name="tap", pos=self.position.tolist(), quat=yaw_quat_wxyz(self.yaw)
        )
        tap.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, BASE_HALF[2]],
            size=list(BASE_HALF),
            rgba=BASE,
        )
        # The spout: a column and an arm reaching towards the robot, clear of both handles.
        tap.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[0, 0, HINGE_HEIGHT + 0.05],
            size=[0.015, 0.05, 0],
            rgba=CHROME,
        )
        tap.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, 0, HINGE_HEIGHT + 0.09, -0.08, 0, HINGE_HEIGHT + 0.09],
            size=[0.012, 0, 0],
            rgba=CHROME,
        )
        for side in SIDES:
            self._add_handle(tap, side)

    def _add_handle(self, tap: mujoco.MjsBody, side: str) -> None:
        handle = tap.add_body(name=f"tap_{side}", pos=[0, SIDE_Y[side], HINGE_HEIGHT])
        handle.add_joint(
            name=f"tap_{side}_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[-2.8, 2.8],
            damping=0.05,
            frictionloss=0.02,
            armature=0.001,
        )
        handle.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            pos=[0, 0, LEVER_HEIGHT / 2],
            size=[0.008, LEVER_HEIGHT / 2, 0],
            rgba=CHROME,
            density=2000,
        )
        handle.add_geom(
            name=f"tap_{side}_lever",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, LEVER_HEIGHT],
            size=list(LEVER_HALF),
            rgba=CHROME,
            density=2000,
            condim=4,
        )
        for end in (-1, 1):
            handle.add_geom(
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                pos=[end * LEVER_HALF[0], 0, LEVER_HEIGHT],
                size=[0.012, 0, 0],
                rgba=KNOB[side],
                density=2000,
            )

    def is_success(self, sim: TaskSimulation) -> bool:
        # The hinge's zero is the lever's starting angle (it starts at rest there).
        return bool(abs(sim.joint_value(f"tap_{self.side}_hinge")) > TURN_THRESHOLD)

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        pose = sim.body_pose(f"tap_{self.side}")
        lever = pose[:3, 3] + pose[:3, 2] * LEVER_HEIGHT
        # Fingers close across the lever: a tool yaw equal to the lever's heading, folded into
        # ±90° (the lever and the gripper both look the same after half a turn).
        heading = float(np.arctan2(pose[1, 0], pose[0, 0]))
        yaw = float((heading + np.pi / 2) % np.pi - np.pi / 2)
        direction = 1.0 if self.side == "left" else -1.0  # each opens outwards, as real taps do
        above = lever + np.array([0.0, 0.0, APPROACH_HEIGHT])
        yield top_down_action(above, yaw, gripper_open=True, ignore_collisions=False)
        yield top_down_action(lever, yaw, gripper_open=False, ignore_collisions=True)
        for step in range(1, TURN_STEPS + 1):
            turned = yaw + direction * step * TURN_STEP
            yield top_down_action(lever, turned, gripper_open=False, ignore_collisions=True)
        turned = yaw + direction * TURN_STEPS * TURN_STEP
        yield top_down_action(lever, turned, gripper_open=True, ignore_collisions=True)
        yield top_down_action(above, turned, gripper_open=True, ignore_collisions=True)

    def relevant_bodies(self) -> tuple[str, ...]:
        return (f"tap_{self.side}",)
