"""Test-session setup shared by every package's tests."""

import importlib
import importlib.util
import os

# Headless MuJoCo rendering (software EGL on CPU machines); must be set before mujoco loads,
# and test modules may import mujoco before rvaf_sim gets the chance to set it.
os.environ.setdefault("MUJOCO_GL", "egl")

# Load Triton's LLVM before anything can load Mesa's (software EGL rendering loads llvmpipe):
# the other order crashes the process (a segfault when torch._dynamo first imports triton after
# a MuJoCo render in the same process). Tests of several packages share one pytest process, so
# the order must not depend on which test ran first. Library code keeps the two apart by
# process (rvaf_sim.collect's isolated workers) or by importing the model before rendering.
if importlib.util.find_spec("triton") is not None:
    importlib.import_module("triton._C.libtriton")
