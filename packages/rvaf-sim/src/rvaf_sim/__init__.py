"""MuJoCo task suite of RVAF, modelled on RLBench.

The arm and table scene, the four RGB-D cameras, tasks with variations and success checks,
scripted experts, dataset collection and evaluation in simulation. See ``docs/ARCHITECTURE.md``.
"""

import os

# Headless rendering through EGL unless the user chose a backend; must precede any mujoco import.
if not os.environ.get("MUJOCO_GL"):  # unset or empty
    os.environ["MUJOCO_GL"] = "egl"

__version__ = "0.1.0"
