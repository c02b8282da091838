"""The probe that compares an evaluation's keyframes with the expert's on the same instance
(suites/metaworld/probes/policy_vs_expert.py; runs in suites/metaworld's environment)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("metaworld", reason="Meta-World runs in its own environment (suites/metaworld)")

from rvaf_sim.metaworld.demonstrations import RecordConfig, keyframe_steps, run_expert
from rvaf_sim.metaworld.environment import MetaWorldEpisode

PROBE = Path(__file__).parents[2] / "suites" / "metaworld" / "probes" / "policy_vs_expert.py"
TASK, SEED = "reach", 1_000_000  # a validation instance


def _probe():
    spec = importlib.util.spec_from_file_location("policy_vs_expert", PROBE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def expert_keyframes() -> np.ndarray:
    config = RecordConfig()
    with MetaWorldEpisode(TASK, SEED, image_size=32) as episode:
        stream = run_expert(episode, config)
    steps = keyframe_steps(stream, config.keyframes, config.merge_tolerance)
    return np.array([stream.steps[k - 1].mocap_position for k in steps])


def _record(positions: np.ndarray) -> dict:
    keyframes = [{"position": p.tolist(), "gripper_open": True} for p in positions]
    return {"task": TASK, "seed": SEED, "success": True, "keyframes": keyframes}


def test_the_experts_own_keyframes_never_leave_its_path(expert_keyframes) -> None:
    row = _probe().compare_episode(_record(expert_keyframes), RecordConfig(), 0.05)
    assert row["expert_success"]
    assert row["first_keyframe_error"] == pytest.approx(0.0, abs=1e-9)
    assert row["first_departure"] is None


def test_a_keyframe_10_cm_off_is_the_first_departure(expert_keyframes) -> None:
    moved = np.concatenate([expert_keyframes, expert_keyframes[-1:] + np.array([0.0, 0.0, 0.1])])
    row = _probe().compare_episode(_record(moved), RecordConfig(), 0.05)
    assert row["first_departure"] == len(expert_keyframes)
    assert row["policy_keyframes"] == len(expert_keyframes) + 1
