"""push_buttons: press the buttons of the named colours, in the named order.

Modelled on RLBench's ``push_buttons``. Three buttons stand on the table, each a fixed base
with a cap on a short vertical slide joint; a preloaded spring holds the cap up against its
stop. The instruction names one, two or three colours in order. Success is judged as RLBench
does, by joints moved past a threshold, in sequence: a press is the cap's slide travelling more
than ``PRESS_DEPTH`` down (it counts again only after the cap has come back up), and the task is
done when the first presses of the episode are the named buttons in the named order (any other
button pressed before them fails the episode). Presses are watched by a tick listener that
``on_reset`` installs, so they are seen for any policy, not only the expert.
"""

from __future__ import annotations

from collections.abc import Iterator
from itertools import permutations

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction
from rvaf_sim.colours import rgba
from rvaf_sim.tasks.base import Task, TaskSimulation
from rvaf_sim.tasks.objects import sample_positions, top_down_action
from rvaf_sim.tasks.registration import register_task
from rvaf_sim.tick_state import TickState

PALETTE = ("red", "green", "blue", "yellow", "cyan", "magenta")
BUTTON_COUNT = 3
# Variation index -> colour sequence: every ordered choice of 1, 2, then 3 distinct palette
# colours, in itertools.permutations order (6 + 30 + 120 = 156 variations).
SEQUENCES: tuple[tuple[str, ...], ...] = tuple(
    seq for length in range(1, BUTTON_COUNT + 1) for seq in permutations(PALETTE, length)
)
BASE_HALF = (0.035, 0.035, 0.015)  # metres: the housing the cap sits in
CAP_RADIUS = 0.022  # metres: wider than the closed fingers' 4 x 2.4 cm footprint
CAP_HALF_HEIGHT = 0.01  # metres
TRAVEL = 0.015  # metres the cap can slide down before it hits its stop
PRESS_DEPTH = 0.008  # metres of travel that count as a press
RELEASE_DEPTH = 0.004  # metres: the cap must come back above this before it counts again
PUSH_DEPTH = 0.012  # metres the expert pushes the cap down (between press and stop)
SPRING_STIFFNESS = 150.0  # N/m; with its preload the cap needs ~1-3 N to press
SPRING_PRELOAD = 0.01  # metres: spring rest point above the stop, so gravity cannot sag it
FINGERTIP_BELOW_TOOL = 0.018  # metres from the tool centre down to the closed fingertips
HOVER = 0.06  # metres above a cap's top for moves between buttons
TEMPLATES = ("push the {}", "press the {}", "push down the {}")


def _joint(index: int) -> str:
    return f"button_{index}_slide"


@register_task
class PushButtons(Task):
    name = "push_buttons"
    variation_count = len(SEQUENCES)
    description = "Press one to three coloured buttons in the order the instruction names."
    success_rule = (
        f"the named buttons pressed (cap down > {PRESS_DEPTH * 1000:.0f} mm) in order, "
        "no other button pressed before them"
    )
    keyframe_tolerance = 0.02  # a button is a few centimetres across
    keyframe_yaw_matters = False  # a round cap, pressed by the closed fingers' flat tip

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        super().__init__(variation, rng)
        self.sequence = SEQUENCES[variation]
        others = [c for c in PALETTE if c not in self.sequence]
        count = BUTTON_COUNT - len(self.sequence)
        fill = [others[i] for i in rng.choice(len(others), count, replace=False)]
        # Button i has colour colours[i]; shuffled so the order on the table is no hint.
        self.colours = [str(c) for c in rng.permutation([*self.sequence, *fill])]
        self.xy = sample_positions(rng, BUTTON_COUNT, 0.13)
        self.template = TEMPLATES[int(rng.integers(len(TEMPLATES)))]
        self.presses: list[int] = []  # button indices, in the order they were pressed

    def instruction(self) -> str:
        buttons = [f"{colour} button" for colour in self.sequence]
        return self.template.format(", then the ".join(buttons))

    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        for index, (colour, xy) in enumerate(zip(self.colours, self.xy, strict=True)):
            base = spec.worldbody.add_body(name=f"button_{index}_base", pos=[*xy, 0.0])
            base.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[0.0, 0.0, BASE_HALF[2]],
                size=list(BASE_HALF),
                rgba=[0.2, 0.2, 0.22, 1.0],
            )
            cap = base.add_body(name=f"button_{index}", pos=[0.0, 0.0, 2 * BASE_HALF[2]])
            slide = cap.add_joint(
                name=_joint(index),
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=[0.0, 0.0, 1.0],
                range=[-TRAVEL, 0.0],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                springref=SPRING_PRELOAD,
            )
            slide.solref_limit = [0.004, 1.0]  # a stiff stop: the preload barely sinks into it
            slide.stiffness[0] = SPRING_STIFFNESS
            slide.damping[0] = 2.0
            # The cap is a child of its base, so MuJoCo never lets the two collide.
            cap.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                pos=[0.0, 0.0, CAP_HALF_HEIGHT],
                size=[CAP_RADIUS, CAP_HALF_HEIGHT, 0.0],
                rgba=rgba(colour),
                mass=0.02,
            )

    def on_reset(self, sim: TaskSimulation) -> None:
        addresses = [sim.model.joint(_joint(i)).qposadr[0] for i in range(BUTTON_COUNT)]
        down = [False] * BUTTON_COUNT

        def watch(state: TickState) -> None:
            for index, address in enumerate(addresses):
                travel = -float(state.qpos[address])
                if not down[index] and travel > PRESS_DEPTH:
                    down[index] = True
                    self.presses.append(index)
                elif down[index] and travel < RELEASE_DEPTH:
                    down[index] = False

        self.presses.clear()
        sim.add_tick_listener(watch)

    def is_success(self, sim: TaskSimulation) -> bool:
        pressed = [self.colours[i] for i in self.presses[: len(self.sequence)]]
        return tuple(pressed) == self.sequence

    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        up = np.array([0.0, 0.0, 1.0])
        for step, colour in enumerate(self.sequence):
            cap = sim.body_pose(f"button_{self.colours.index(colour)}")[:3, 3]
            # The tool centre when the closed fingertips rest on the cap's top.
            top = cap + (2 * CAP_HALF_HEIGHT + FINGERTIP_BELOW_TOOL) * up
            # The first hover closes the gripper, so the fingers press as one flat tip; later
            # hovers start with the fingers still on the previous cap.
            yield top_down_action(top + HOVER * up, gripper_open=False, ignore_collisions=step > 0)
            yield top_down_action(top - PUSH_DEPTH * up, gripper_open=False, ignore_collisions=True)
        yield top_down_action(top + HOVER * up, gripper_open=False, ignore_collisions=True)

    def relevant_bodies(self) -> tuple[str, ...]:
        return tuple(f"button_{self.colours.index(colour)}" for colour in self.sequence)
