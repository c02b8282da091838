"""What a task is: a scene addition, an instruction, a success check and a scripted expert.

One task = one Python file under ``rvaf_sim/tasks/suite/`` that subclasses :class:`Task` and is
decorated with ``@register_task``. A task instance is one episode's layout: the constructor
draws everything random (positions, colours, distractors) from the episode's generator, so the
same seed and variation always give the same scene and the same demonstration.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction

if TYPE_CHECKING:
    from rvaf_sim.simulation import Simulation


class Task(ABC):
    """Base class of every task. Subclasses set the class variables and implement the rest."""

    name: ClassVar[str]  # registry name, snake_case as in RLBench
    variation_count: ClassVar[int]  # number of distinct variations
    description: ClassVar[str]  # one line for `rvaf tasks`
    success_rule: ClassVar[str]  # how success is judged, for the README table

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
    def is_success(self, sim: Simulation) -> bool:
        """Whether the task is done in the simulation's current state."""

    @abstractmethod
    def expert(self, sim: Simulation) -> Iterator[KeyframeAction]:
        """The scripted demonstration: keyframe actions, computed from the live state."""

    def on_reset(self, sim: Simulation) -> None:
        """Called once when the episode's simulation is ready (the arm at home, objects at
        rest): a task whose success depends on history subscribes to ``sim.add_tick_listener``
        here, so that it watches every policy, not only its expert."""
        return  # most tasks judge success from the final state alone

    def relevant_bodies(self) -> tuple[str, ...]:
        """Bodies that the instruction is about (task-relevant regions for attention metrics)."""
        return ()
