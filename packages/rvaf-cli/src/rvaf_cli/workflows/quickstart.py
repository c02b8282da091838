"""The quickstart pipeline: demonstrations in simulation → training → evaluation on unseen
episodes, all local. This module only chains the libraries (``rvaf_sim.collect``,
``rvaf_model.training.loop``, ``rvaf_sim.evaluation``); it lives in the CLI package because it
is the one package allowed to depend on both the simulator and the model.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from rvaf_core.seeds import EvalSplit, check_eval_split

DEFAULT_TASKS = ("reach_target", "pick_and_lift", "open_drawer")
# Demonstrations per task: 100 as in RVT-2's and the paper's RLBench training; on the validation
# split 100 beat 40 in every training seed (docs/results.md, "Choosing the recipe on the
# validation split").
DEFAULT_DEMOS = 100


@dataclass(frozen=True)
class QuickstartConfig:
    out: Path = Path("runs/quickstart")
    tasks: tuple[str, ...] = DEFAULT_TASKS
    episodes: int = DEFAULT_DEMOS  # demonstrations per task
    preset: str = "quickstart"
    steps: int | None = None  # training steps (the preset's when None)
    eval_episodes: int = 10  # unseen episodes per task
    eval_split: EvalSplit = "test"  # the reported figure: test episodes, never chosen on
    eval_runs: int = 1
    max_steps: int = 10  # keyframe steps per evaluation episode
    workers: int = 2
    video: bool = True  # an mp4 per evaluation episode
    progress: bool = True

    def __post_init__(self) -> None:
        check_eval_split(self.eval_split)  # before any collecting or training, not after


@dataclass(frozen=True)
class QuickstartResult:
    data: Path
    checkpoint: Path
    loss_curve: Path
    results_md: Path
    results_json: Path
    videos: Path
    markdown: str
    seconds: dict[str, float]


def collect_demonstrations(
    tasks: tuple[str, ...], episodes: int, out: Path, workers: int, progress: bool
) -> None:
    """Record (or complete) the demonstrations into ``out``; any failed demo is an error."""
    from rvaf_sim.collect import CollectConfig, collect

    report = collect(
        CollectConfig(
            tasks=tasks,
            episodes=episodes,
            out=out,
            workers=workers,
            isolate=True,  # no GL context in this process before torch loads (see collect)
        ),
        progress=progress,
    )
    if report.failed:
        raise RuntimeError(f"{len(report.failed)} demonstrations failed: {report.failed[:3]}")


def run_quickstart(config: QuickstartConfig) -> QuickstartResult:
    from rvaf_model.config import preset
    from rvaf_model.policy import RVAFPolicy
    from rvaf_model.training.loop import TrainOptions, train
    from rvaf_sim.evaluation import EvalConfig, evaluate

    seconds: dict[str, float] = {}
    data, run, evaluation = config.out / "data", config.out / "train", config.out / "eval"

    start = time.perf_counter()
    collect_demonstrations(config.tasks, config.episodes, data, config.workers, config.progress)
    seconds["collect"] = time.perf_counter() - start

    start = time.perf_counter()
    train(
        preset(config.preset),
        TrainOptions(data=data, out=run, steps=config.steps, progress=config.progress),
    )
    seconds["train"] = time.perf_counter() - start

    start = time.perf_counter()
    policy = RVAFPolicy.from_checkpoint(run / "checkpoint")
    results = evaluate(
        policy,
        EvalConfig(
            tasks=config.tasks,
            episodes=config.eval_episodes,
            runs=config.eval_runs,
            max_steps=config.max_steps,
            video=config.video,
            split=config.eval_split,
        ),
        out=evaluation,
        progress=config.progress,
    )
    seconds["evaluate"] = time.perf_counter() - start
    return QuickstartResult(
        data=data,
        checkpoint=run / "checkpoint",
        loss_curve=run / "loss_curve.png",
        results_md=evaluation / "results.md",
        results_json=evaluation / "results.json",
        videos=evaluation / "videos",
        markdown=results.markdown(),
        seconds=seconds,
    )
