"""The robot side of RVAF, importing no torch.

Planned contents (see ``docs/ARCHITECTURE.md``): Placo inverse kinematics and ruckig
jerk-limited trajectories for the 6-DoF arm, the Zenoh camera and arm bridge, the CAN gripper
driver and the safety layer. Nothing is implemented yet.
"""

__version__ = "0.1.0"
