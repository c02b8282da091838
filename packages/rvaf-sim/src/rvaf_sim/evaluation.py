"""Running a policy in simulation on unseen episodes (evaluation seeds), closed loop.

Each step renders an observation, asks the policy for the next keyframe action and executes it
through the same motion stack as the expert, until the task succeeds or the step budget ends.
A policy that raises, or asks for an unreachable pose, fails that episode with the reason; the
evaluation carries on.
"""

from __future__ import annotations

from dataclasses import dataclass

from rvaf_core.policy import Policy
from rvaf_core.seeds import episode_seed
from rvaf_sim.simulation import SimConfig, Simulation


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    seed: int
    instruction: str
    success: bool
    steps: int
    reason: str = ""  # why it failed, when it did


def run_policy_episode(
    policy: Policy, task: str, seed: int, *, max_steps: int = 10, config: SimConfig | None = None
) -> EpisodeResult:
    """One closed-loop episode of ``policy`` on ``task`` laid out from ``seed``."""
    with Simulation(task, seed, config=config) as sim:
        policy.reset()
        instruction = sim.instruction()
        reason = ""
        steps = 0
        for steps in range(1, max_steps + 1):
            try:
                action = policy.predict(sim.observe(), instruction)
            except Exception as error:  # a crashing policy fails its episode, not the run
                reason = f"policy raised {type(error).__name__}: {error}"
                break
            result = sim.execute(action)
            if not result.reached:
                reason = result.reason
            if sim.is_success():
                return EpisodeResult(task, seed, instruction, True, steps)
        if not reason:
            reason = f"not done after {steps} steps"
        return EpisodeResult(task, seed, instruction, False, steps, reason)


def evaluation_seeds(episodes: int, run: int = 0) -> list[int]:
    """Seeds of ``episodes`` unseen episodes for evaluation run ``run`` (never training seeds)."""
    return [episode_seed("eval", index, offset=run * episodes) for index in range(episodes)]
