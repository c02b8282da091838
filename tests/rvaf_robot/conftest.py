"""Shared fixtures: one Placo model of the arm for the whole session (loading takes ~50 ms)."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_robot.kinematics import ArmKinematics


@pytest.fixture(scope="session")
def kinematics() -> ArmKinematics:
    return ArmKinematics()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
