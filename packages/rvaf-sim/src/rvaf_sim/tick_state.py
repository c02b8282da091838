"""What one control tick of the simulation leaves behind, for whoever listens to ticks.

The recorder stores these to re-render frames later; a task whose success depends on history
(``push_buttons``) watches them. Its own module so that tasks can name it without importing the
simulation that runs them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TickState:
    """The state after one control tick, as the recorder sees it."""

    time: float  # simulated seconds since the episode started
    qpos: np.ndarray  # full MuJoCo qpos (to re-render the frame later)
    qvel: np.ndarray  # full MuJoCo qvel
    joint_velocities: np.ndarray  # (6,) arm joint velocities, rad/s
    gripper_open: bool  # the gripper command (1 = open)
    ignore_collisions: bool  # the flag of the action being executed
