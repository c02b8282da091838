"""SE(3) augmentation of a sample's cloud and target together (RVT-2 / PerAct): a random
translation of up to ±12.5% of the bounds per axis and a random yaw of up to ±45° about the
cube's vertical axis through its centre. A perturbation that would push the target out of the
cube is redrawn (up to 10 times, then the sample is kept as it is).

Points the perturbation moves out of the cube are not drawn: they stay in the sample's arrays
with ``Sample.inside`` False (the renderer skips them, exactly as if they were gone), since
copying the others out was most of the augmentation's time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from rvaf_core.geometry import euler_xyz_to_matrix, matrix_to_quat, quat_to_matrix
from rvaf_model.training.data import Sample

TARGET_MARGIN = 0.95  # the target must stay within this fraction of the cube


def augment(
    sample: Sample, rng: np.random.Generator, translation: float, yaw_degrees: float
) -> Sample:
    """A perturbed copy of ``sample``; ``translation`` is a fraction of the bounds' size."""
    for _ in range(10):
        shift = rng.uniform(-1, 1, size=3) * translation * 2.0  # the cube is 2 units wide
        yaw = np.radians(rng.uniform(-yaw_degrees, yaw_degrees))
        rotation = euler_xyz_to_matrix([0.0, 0.0, yaw])
        target = rotation @ sample.target_position + shift
        if np.all(np.abs(target) <= TARGET_MARGIN):
            break
    else:
        return sample
    points = sample.points @ rotation.T.astype(np.float32)  # (n, 3) float32
    points += shift.astype(np.float32)
    magnitude = np.abs(points)
    inside = (magnitude[:, 0] <= 1.0) & (magnitude[:, 1] <= 1.0) & (magnitude[:, 2] <= 1.0)
    if sample.inside is not None:
        inside &= sample.inside
    quaternion = matrix_to_quat(rotation @ quat_to_matrix(sample.target_quaternion))
    return dataclasses.replace(
        sample,
        points=points,
        inside=None if inside.all() else inside,
        target_position=target.astype(np.float32),
        target_quaternion=quaternion,
    )
