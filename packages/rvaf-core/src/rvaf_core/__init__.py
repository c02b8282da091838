"""Shared contracts of RVAF, with numpy as their only heavy dependency.

Every package that exchanges data with another one speaks through the types defined here
(observations, keyframe actions, camera parameters, the dataset format, keyframe extraction,
the wire codec), so that the robot computer needs no torch and a training cluster needs no
Zenoh or CAN. See ``docs/ARCHITECTURE.md`` at the repository root. The contracts are filled in
by the simulator, model and robot issues; this package holds no behaviour yet.
"""

__version__ = "0.1.0"
