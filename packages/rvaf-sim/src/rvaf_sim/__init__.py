"""MuJoCo task suite of RVAF, modelled on RLBench.

Planned contents (see ``docs/ARCHITECTURE.md``): the arm and scene models, the four RGB-D
cameras, tasks with variations and success checks, scripted experts, the dataset writer,
evaluation in simulation and a simulated arm behind the robot bridge. Nothing is implemented
yet.
"""

__version__ = "0.1.0"
