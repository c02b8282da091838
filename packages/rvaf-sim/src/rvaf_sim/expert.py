"""Running a task's scripted expert in a simulation, and measuring how often it succeeds."""

from __future__ import annotations

from dataclasses import dataclass

from rvaf_sim.simulation import ExecutionResult, SimConfig, Simulation
from rvaf_sim.tasks.base import Task


@dataclass(frozen=True)
class ExpertRun:
    """The outcome of one expert demonstration."""

    task: str
    seed: int
    variation: int
    instruction: str
    success: bool
    steps: tuple[ExecutionResult, ...]  # one per keyframe action, in order

    @property
    def failure_reason(self) -> str:
        unreached = [s.reason for s in self.steps if not s.reached]
        if self.success:
            return ""
        return unreached[0] if unreached else "every keyframe reached, success check false"


def run_expert(sim: Simulation) -> ExpertRun:
    """Execute the expert's keyframes in ``sim`` (already reset) and check success."""
    steps = [sim.execute(action) for action in sim.task.expert(sim)]
    return ExpertRun(
        task=sim.task.name,
        seed=sim.seed,
        variation=sim.task.variation,
        instruction=sim.instruction(),
        success=sim.is_success(),
        steps=tuple(steps),
    )


def expert_success_rate(
    task: str | type[Task], seeds: range | list[int], config: SimConfig | None = None
) -> tuple[float, list[ExpertRun]]:
    """Fraction of ``seeds`` on which the expert succeeds, and every run."""
    runs = []
    for seed in seeds:
        with Simulation(task, seed, config=config) as sim:
            runs.append(run_expert(sim))
    return sum(r.success for r in runs) / max(len(runs), 1), runs
