"""The RVAF policy (paper §III), built on ``ampattention``.

Planned contents (see ``docs/ARCHITECTURE.md``): virtual-view rendering of the fused point
cloud, task-guided intra-view and inter-view AmpAttention, RVT-2-style heads with
coarse-to-fine, training and inference, and RVAF++. Nothing is implemented yet.
"""

__version__ = "0.1.0"
