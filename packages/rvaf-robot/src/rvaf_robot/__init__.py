"""The robot side of RVAF, importing no torch (and no MuJoCo).

Contents so far (see ``docs/ARCHITECTURE.md`` for the whole plan):

* ``rvaf_robot.assets``: the robot description, a UR5e-like arm with a parallel gripper (MJCF),
  shared by the simulator and the kinematics;
* ``rvaf_robot.kinematics``: Placo forward and inverse kinematics of the tool frame;
* ``rvaf_robot.trajectory``: ruckig jerk-limited joint trajectories sampled at 200 Hz;
* ``rvaf_robot.errors``: ``UnreachablePoseError``.

Still to come: the Zenoh bridge, the CAN gripper driver, safety and calibration.
"""

__version__ = "0.1.0"
