"""What a task is: a scene addition, an instruction, a success check and a scripted expert.

One task = one Python file under ``rvaf_sim/tasks/suite/`` that subclasses :class:`Task` and is
decorated with ``@register_task`` (``tasks.registration``). A task instance is one episode's
layout: the constructor draws everything random (positions, colours, distractors) from the
episode's generator, so the same seed and variation always give the same scene and the same
demonstration.

A task sees the running episode through :class:`TaskSimulation`, the few reads (and the one
subscription) its success check and expert need; ``rvaf_sim.simulation.Simulation`` provides
them. Tasks never import the simulation, so the simulation can load tasks by name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from typing import ClassVar, Protocol

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction
from rvaf_sim.tick_state import TickState


class TaskSimulation(Protocol):
    """What a task reads of the episode it runs in (poses are 4×4 in the base frame)."""

    model: mujoco.MjModel  # the compiled scene, with the task's own objects

    def tool_pose(self) -> np.ndarray: ...

    def body_pose(self, name: str) -> np.ndarray: ...

    def joint_value(self, name: str) -> float: ...  # radians or metres

    def gripper_holds(self, body_name: str) -> bool: ...

    def add_tick_listener(self, listener: Callable[[TickState], None]) -> None: ...


class Task(ABC):
    """Base class of every task. Subclasses set the class variables and implement the rest."""

    name: ClassVar[str]  # registry name, snake_case as in RLBench
    variation_count: ClassVar[int]  # number of distinct variations
    description: ClassVar[str]  # one line for `rvaf tasks`
    success_rule: ClassVar[str]  # how success is judged, for the README table
    # How far (metres) a predicted keyframe may be from the expert's and still count as the
    # same step in failure analysis (rvaf_sim.failure_analysis); tasks with small handles or
    # tight fits set less.
    keyframe_tolerance: ClassVar[float] = 0.03
    # Whether the tool's turn about its own (vertical, pointing-down) axis matters to the task.
    # False where the target is round (a button's cap, a sphere): failure analysis then compares
    # only the tool's tilt, so a yaw the task cannot tell apart is not called a rotation failure.
    keyframe_yaw_matters: ClassVar[bool] = True

    def __init__(self, variation: int, rng: np.random.Generator) -> None:
        if not 0 <= variation < self.variation_count:
            raise ValueError(
                f"task {self.name!r} has variations 0..{self.variation_count - 1}, got {variation}"
            )
        self.variation = variation
        self.rng = rng

    @abstractmethod
    def instruction(self) -> str:
        """The natural-language instruction of this episode (names the variation's target)."""

    @abstractmethod
    def add_to_scene(self, spec: mujoco.MjSpec) -> None:
        """Add this episode's objects to the scene (the robot and table are already there)."""

    @abstractmethod
    def is_success(self, sim: TaskSimulation) -> bool:
        """Whether the task is done in the simulation's current state."""

    @abstractmethod
    def expert(self, sim: TaskSimulation) -> Iterator[KeyframeAction]:
        """The scripted demonstration: keyframe actions, computed from the live state."""

    def on_reset(self, sim: TaskSimulation) -> None:
        """Called once when the episode's simulation is ready (the arm at home, objects at
        rest): a task whose success depends on history subscribes to ``sim.add_tick_listener``
        here, so that it watches every policy, not only its expert."""
        return  # most tasks judge success from the final state alone

    def relevant_bodies(self) -> tuple[str, ...]:
        """Bodies that the instruction is about (task-relevant regions for attention metrics)."""
        return ()
