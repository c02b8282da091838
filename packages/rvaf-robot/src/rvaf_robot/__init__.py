"""The robot side of RVAF, importing no torch (and no MuJoCo).

Contents so far (see ``docs/ARCHITECTURE.md`` for the whole plan):

* ``rvaf_robot.assets``: the robot description, a UR5e-like arm with a parallel gripper (MJCF),
  shared by the simulator and the kinematics;
* ``rvaf_robot.kinematics``: Placo forward and inverse kinematics of the tool frame;
* ``rvaf_robot.trajectory``: ruckig jerk-limited joint trajectories sampled at 200 Hz;
* ``rvaf_robot.errors``: ``UnreachablePoseError``;
* ``rvaf_robot.bridge``: the Zenoh bridge (keys, typed messages over the ``rvaf_core.wire``
  codec, sessions, heartbeats, the camera observer, the policy service);
* ``rvaf_robot.arm``: the abstract ``Arm``, the ``ArmServer`` node over an ``ArmBackend``, and
  the ``ZenohArm`` client;
* ``rvaf_robot.safety``: joint limits, the workspace box, trajectory checks;
* ``rvaf_robot.deploy``: the policy loop of ``rvaf deploy``;
* ``rvaf_robot.gripper``: the CAN gripper driver (python-can) and a simulated device;
* ``rvaf_robot.recording``: demonstrations recorded from the bridge into the dataset format;
* ``rvaf_robot.calibration``: checkerboard camera-to-robot calibration and its file.
"""

__version__ = "0.1.0"
