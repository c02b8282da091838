"""The shared scene of every task: the arm on a table, lights and the camera rig.

The robot description is the one that the kinematics load (``rvaf_robot.assets``), so the
simulator and the motion stack agree on joints, limits and the tool frame. The world frame is
the robot base frame (z up, metres) and the table top is the plane z = 0.
"""

from __future__ import annotations

import mujoco
import numpy as np

from rvaf_robot.assets import robot_description_path
from rvaf_sim.camera_rig import WRIST_FOVY_DEGREES, WRIST_OFFSET_IN_TOOL, add_fixed_cameras

PHYSICS_TIMESTEP = (
    0.001  # seconds; 5 substeps per 200 Hz control tick keeps the stiff servos stable
)
TABLE_HALF_SIZE = (0.6, 0.7, 0.02)  # metres
TABLE_CENTRE = (0.45, 0.0, -0.02)  # its top is z = 0
TOOL_SITE = "tool_center"
# (x, y, z) extents of the region the policy sees, in the base frame: a 1 m cube over the table.
SCENE_BOUNDS = (-0.05, -0.5, -0.05, 0.95, 0.5, 0.95)


def build_scene_spec() -> mujoco.MjSpec:
    """A fresh MjSpec with the robot, the table, lights and the four cameras."""
    spec = mujoco.MjSpec.from_file(str(robot_description_path()))
    spec.option.timestep = PHYSICS_TIMESTEP
    # Explicit Euler, not implicitfast: with implicit servo damping, MuJoCo computes contact
    # forces against a mass matrix without the damping term (google-deepmind/mujoco#3443), and
    # held objects creep out of the fingers while the arm moves. At a 1 ms step the stiff
    # servos stay stable under Euler.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.visual.quality.shadowsize = 0  # no shadow maps: they dominate software rendering
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    world = spec.worldbody
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=list(TABLE_CENTRE),
        size=list(TABLE_HALF_SIZE),
        rgba=[0.72, 0.6, 0.45, 1.0],
        friction=[1.0, 0.005, 0.0001],
    )
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[0.0, 0.0, -0.75],
        size=[3.0, 3.0, 0.1],
        rgba=[0.3, 0.3, 0.32, 1.0],
    )
    world.add_light(
        name="sun",
        pos=[0.4, 0.0, 2.0],
        dir=[0.0, 0.0, -1.0],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        diffuse=[0.5, 0.5, 0.5],
        castshadow=False,
    )
    add_fixed_cameras(spec)
    tool_site = spec.site(TOOL_SITE)
    # The wrist camera looks along the tool's approach axis (tool z): MuJoCo cameras look along
    # their own −z, so the camera frame is the tool frame turned half a turn about x.
    tool_site.parent.add_camera(
        name="wrist",
        pos=(np.array(tool_site.pos) + WRIST_OFFSET_IN_TOOL).tolist(),
        quat=[0.0, 1.0, 0.0, 0.0],
        fovy=WRIST_FOVY_DEGREES,
    )
    return spec
