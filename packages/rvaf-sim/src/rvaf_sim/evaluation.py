"""Running a policy in simulation on unseen episodes (evaluation seeds), closed loop, and the
paper's protocol around it: several runs of N unseen episodes per task, success rate as
mean ± std over the runs.

Each step renders an observation, asks the policy for the next keyframe action and executes it
through the same motion stack as the expert, until the task succeeds or the step budget ends
(25 steps, as RLBench). A policy that raises, or an episode that crashes, fails that episode
with the reason; the evaluation carries on.

With ``EvalConfig.save_predictions`` (``rvaf eval --save-predictions``) each episode also
stores what the policy saw and predicted at each step, from its optional ``diagnostics()``
(``rvaf_core.policy.DiagnosticPolicy``), in ``predictions/<task>/seed<seed>.safetensors``
(``rvaf_core.prediction_records``); a policy without the method stores nothing. Off by default:
then no diagnostics are asked for and nothing is written beside ``results.json``.
"""

from __future__ import annotations

import json
import logging
import statistics
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rvaf_core.atomic_files import write_bytes_atomic
from rvaf_core.policy import Policy, step_diagnostics
from rvaf_core.prediction_records import predictions_path, write_predictions
from rvaf_core.seeds import EvalSplit, check_eval_split, episode_seed
from rvaf_sim.failure_analysis import FAILURE_CLASSES, EpisodeRecorder, KeyframeStep
from rvaf_sim.recording import StreamRecorder
from rvaf_sim.simulation import SimConfig, Simulation
from rvaf_sim.video import write_mp4

logger = logging.getLogger(__name__)
MAX_STEPS = 25  # keyframe steps per episode (RLBench's evaluation budget)


@dataclass(frozen=True)
class EpisodeResult:
    task: str
    seed: int
    instruction: str
    success: bool
    steps: int
    reason: str = ""  # why it failed, when it did
    run: int = 0
    video: str | None = None
    failure: str = ""  # its class (rvaf_sim.failure_analysis.FAILURE_CLASSES), when it failed
    keyframes: tuple[KeyframeStep, ...] = ()  # every step: predicted vs the expert's keyframe


def run_policy_episode(
    policy: Policy,
    task: str,
    seed: int,
    *,
    max_steps: int = MAX_STEPS,
    config: SimConfig | None = None,
    video_path: Path | None = None,
    predictions: Path | None = None,
    run: int = 0,
) -> EpisodeResult:
    """One closed-loop episode of ``policy`` on ``task`` laid out from ``seed``.

    ``predictions``: a file to write the policy's per-step ``diagnostics()`` to, if it has
    them (``rvaf_core.prediction_records``; ``run`` goes into its metadata)."""
    diagnostics: list[dict[str, np.ndarray]] | None = [] if predictions is not None else None
    with Simulation(task, seed, config=config) as sim:
        recorder = None
        if video_path is not None:
            recorder = StreamRecorder(round(sim.config.control_rate_hz / sim.config.record_rate_hz))
            sim.add_tick_listener(recorder)
        analysis = EpisodeRecorder.for_episode(sim)
        policy.reset()
        instruction = sim.instruction()
        reason, success, steps, raised = "", False, 0, False
        while steps < max_steps:
            steps += 1
            try:
                action = policy.predict(sim.observe(), instruction)
            except Exception as error:  # a crashing policy fails its episode, not the run
                reason = f"policy raised {type(error).__name__}: {error}"
                raised = True
                break
            if diagnostics is not None:
                diagnostics = _collect(policy, diagnostics, task, seed)
            analysis.before_execution(action)
            result = sim.execute(action)
            analysis.after_execution(result)
            if not result.reached:
                reason = result.reason
            if sim.is_success():
                success, reason = True, ""
                break
        if not success and not reason:
            reason = f"not done after {steps} steps"
        video = None
        if recorder is not None and recorder.states and video_path is not None:
            rig = sim.config.rig.cameras
            camera = "front" if "front" in rig else rig[0]  # a single-camera rig has no front
            frames = [
                sim.observe_state(s.qpos, s.qvel).cameras[camera].rgb for s in recorder.states
            ]
            video = str(write_mp4(video_path, frames, fps=sim.config.record_rate_hz))
    if predictions is not None and diagnostics:
        write_predictions(predictions, diagnostics, task=task, seed=seed, run=run)
    failure = analysis.classify(success=success, policy_raised=raised)
    return EpisodeResult(
        task,
        seed,
        instruction,
        success,
        steps,
        reason,
        video=video,
        failure=failure,
        keyframes=tuple(analysis.steps),
    )


def _collect(
    policy: Policy, collected: list[dict[str, np.ndarray]], task: str, seed: int
) -> list[dict[str, np.ndarray]] | None:
    """``collected`` with this step's diagnostics appended; None (stop asking) for a policy
    without them or whose ``diagnostics()`` failed: the episode itself goes on unchanged."""
    try:
        step = step_diagnostics(policy)
    except Exception:  # diagnostics are a by-product; they never fail the episode
        logger.exception("%s seed %d: diagnostics() failed; no predictions saved", task, seed)
        return None
    if step is None:
        logger.warning("%s has no diagnostics(); no predictions saved", type(policy).__name__)
        return None
    collected.append(step)
    return collected


def evaluation_seeds(episodes: int, run: int = 0, split: EvalSplit = "test") -> list[int]:
    """Seeds of ``episodes`` unseen episodes of ``split`` ('val' to choose recipes on, 'test'
    to report) for evaluation run ``run``; never training seeds."""
    split = check_eval_split(split)
    return [episode_seed(split, index, offset=run * episodes) for index in range(episodes)]


@dataclass(frozen=True)
class EvalConfig:
    tasks: tuple[str, ...]
    episodes: int = 25  # per task and run (the paper: 25)
    runs: int = 4  # the paper: 4
    max_steps: int = MAX_STEPS
    video: bool = False  # an mp4 per episode
    # the policy's per-step diagnostics (heatmaps, virtual views) under predictions/, for
    # `rvaf view`; off by default, as it costs time and disk space
    save_predictions: bool = False
    split: EvalSplit = "test"  # 'val' for choosing recipes; 'test' (reported) by default
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        check_eval_split(self.split)
        if not self.tasks or self.episodes < 1 or self.runs < 1 or self.max_steps < 1:
            raise ValueError(
                f"need tasks and episodes, runs, max_steps >= 1; got {self.tasks}, "
                f"{self.episodes}, {self.runs}, {self.max_steps}"
            )


@dataclass
class EvalReport:
    config: EvalConfig
    episodes: list[EpisodeResult]

    def rates(self, task: str) -> list[float]:
        """Success rate of ``task`` in each run."""
        return [
            float(np.mean([e.success for e in self.episodes if e.task == task and e.run == r]))
            for r in range(self.config.runs)
        ]

    def overall_rates(self) -> list[float]:
        per_run = np.array([self.rates(t) for t in self.config.tasks])  # (tasks, runs)
        return per_run.mean(axis=0).tolist()

    def summary(self) -> dict[str, dict[str, float]]:
        rows = {t: _mean_std(self.rates(t)) for t in self.config.tasks}
        rows["overall"] = _mean_std(self.overall_rates())
        return rows

    def failures(self) -> dict[str, dict[str, int]]:
        """Failed episodes per task (and "all") by failure class, over every run."""
        table = {t: dict.fromkeys(FAILURE_CLASSES, 0) for t in (*self.config.tasks, "all")}
        for episode in self.episodes:
            if not episode.success:
                table[episode.task][episode.failure] += 1
                table["all"][episode.failure] += 1
        return table

    def failures_markdown(self) -> str:
        """The failure classes that occurred, one column each, a row per task."""
        table = self.failures()
        seen = [c for c in FAILURE_CLASSES if table["all"][c]]
        if not seen:
            return "No failures.\n"
        lines = [
            "Failed episodes by class (rvaf_sim.failure_analysis), all runs",
            "",
            "| task | " + " | ".join(seen) + " |",
            "|---|" + "---:|" * len(seen),
        ]
        for task, row in table.items():
            label = f"**{task}**" if task == "all" else task
            lines.append(f"| {label} | " + " | ".join(str(row[c]) for c in seen) + " |")
        return "\n".join(lines) + "\n"

    def markdown(self) -> str:
        lines = [
            f"Success rate (%), {self.config.episodes} unseen {self.config.split} episodes × "
            f"{self.config.runs} runs per task, mean ± std over runs",
            "",
            "| task | success % |",
            "|---|---:|",
        ]
        for task, row in self.summary().items():
            label = f"**{task}**" if task == "overall" else task
            lines.append(f"| {label} | {row['mean'] * 100:.1f} ± {row['std'] * 100:.1f} |")
        return "\n".join(lines) + "\n"

    def write(self, out: Path) -> tuple[Path, Path]:
        out.mkdir(parents=True, exist_ok=True)
        data = {
            "config": {**asdict(self.config), "sim": None},
            "summary": self.summary(),
            "failures": self.failures(),
            "episodes": [asdict(e) for e in self.episodes],
        }
        json_path, md_path = out / "results.json", out / "results.md"
        write_bytes_atomic(json_path, json.dumps(data, indent=2).encode())
        write_bytes_atomic(md_path, (self.markdown() + "\n" + self.failures_markdown()).encode())
        return json_path, md_path


def _mean_std(values: Sequence[float]) -> dict[str, float]:
    return {
        "mean": float(np.mean(values)),
        "std": float(statistics.pstdev(values)) if len(values) > 1 else 0.0,
    }


def evaluate(
    policy: Policy, config: EvalConfig, *, out: Path | None = None, progress: bool = True
) -> EvalReport:
    """The paper's protocol for ``policy``; writes results.json/.md (and videos) under ``out``."""
    jobs = [
        (run, task, seed)
        for run in range(config.runs)
        for task in config.tasks
        for seed in evaluation_seeds(config.episodes, run, config.split)
    ]
    results: list[EpisodeResult] = []
    bar = tqdm(jobs, desc="evaluate", unit="episode", disable=not progress)
    for run, task, seed in bar:
        video = None
        if config.video and out is not None:
            video = out / "videos" / task / f"run{run}_seed{seed}.mp4"
        saved = None
        if config.save_predictions and out is not None:
            saved = predictions_path(out, task, seed)
        try:
            result = run_policy_episode(
                policy,
                task,
                seed,
                max_steps=config.max_steps,
                config=config.sim,
                video_path=video,
                predictions=saved,
                run=run,
            )
        except Exception as error:  # a crash of the simulation fails the episode only
            logger.exception("episode %s seed %d crashed", task, seed)
            result = EpisodeResult(
                task, seed, "", False, 0, f"crashed: {error!r}", failure="sim_crash"
            )
        results.append(replace(result, run=run))
        done = [r.success for r in results]
        bar.set_postfix(success=f"{np.mean(done) * 100:.0f}%")
    report = EvalReport(config, results)
    if out is not None:
        report.write(out)
    return report
