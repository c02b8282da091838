"""Test-session setup shared by every package's tests."""

import os

# Headless MuJoCo rendering (software EGL on CPU machines); must be set before mujoco loads,
# and test modules may import mujoco before rvaf_sim gets the chance to set it.
os.environ.setdefault("MUJOCO_GL", "egl")
