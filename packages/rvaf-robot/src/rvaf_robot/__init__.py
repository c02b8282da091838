"""The robot side of RVAF, importing no torch (and no MuJoCo).

* ``assets``: the robot description, a UR5e-like arm with a parallel gripper (MJCF), shared by
  the simulator and the kinematics;
* ``kinematics``: Placo forward and inverse kinematics of the tool frame;
* ``trajectory``: ruckig jerk-limited joint trajectories sampled at 200 Hz;
* ``safety``: joint limits, the workspace box, trajectory checks, enforced on the arm's side;
* ``errors``: ``UnreachablePoseError``;
* ``bridge``: the Zenoh bridge (keys, typed messages declared field by field over the
  ``rvaf_core.wire`` codec, sessions, heartbeats, the camera publisher and observer, the
  policy service);
* ``arm``: the abstract ``Arm``, the ``ArmServer`` node over an ``ArmBackend``, and the
  ``ZenohArm`` client;
* ``deploy``: the policy loop of ``rvaf deploy``; ``robot_config``: a real robot's deployment
  file;
* ``recording``: demonstrations recorded from the bridge into the dataset format;
* ``calibration``: checkerboard camera-to-robot calibration and its file;
* ``gripper``: the CAN gripper driver and a simulated device;
* ``extras``: the optional parts and ``MissingExtraError``.

Kinematics, trajectories and the bridge are always installed. The CAN gripper needs the
``can`` extra (python-can) and the calibration solver the ``calibration`` extra (OpenCV):
``pip install 'rvaf-robot[can,calibration]'``; a module that needs a missing one says so.
"""

import importlib.metadata

__version__ = importlib.metadata.version("rvaf-robot")
