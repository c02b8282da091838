"""The MuJoCo task suite of RVAF, modelled on RLBench (imports no torch).

* ``scene``, ``camera_rig``, ``rendering``, ``colours``: the arm on its table, the four RGB-D
  cameras and their headless rendering, the colour palette of the variations;
* ``simulation`` (with ``tick_state``): one episode of one task, observed and driven by keyframe
  actions;
* ``tasks``: what a task is, the registry that loads tasks by name, and the built-in suite;
* ``expert``, ``recording``, ``collect``, ``video``: scripted demonstrations, their keyframes
  and frames, written in parallel into the dataset format, and their videos;
* ``evaluation``: any ``rvaf_core.policy.Policy`` run closed loop on unseen episodes;
* ``sim_robot``: a simulated arm served on the Zenoh bridge like a real arm node;
* ``calibration_board``: a checkerboard in the gripper, for calibrating in simulation.

See ``docs/ARCHITECTURE.md``.
"""

import importlib.metadata
import os

# Headless rendering through EGL unless the user chose a backend; must precede any mujoco import.
if not os.environ.get("MUJOCO_GL"):  # unset or empty
    os.environ["MUJOCO_GL"] = "egl"

__version__ = importlib.metadata.version("rvaf-sim")
