"""Evaluating a keyframe policy on Meta-World (issue 20): unseen instances, Meta-World's own
success check, per task and per difficulty group.

Episode ``i`` of a task runs on instance ``episode_seed(split, i)`` (``rvaf_core.seeds``): the
validation or test range, never a training seed, so never an instance a demonstration was
recorded on. One instance per seed, one run per episode (an instance is the randomness; the
policy and the execution are deterministic). An episode is ``run_keyframe_episode``: observe,
predict a keyframe, servo it through Meta-World's action space, until ``info["success"]``, the
keyframe budget or Meta-World's 500 steps.

The policy is any ``rvaf_core.policy.Policy``: in ``rvaf eval --suite metaworld`` it is a
``RemotePolicy`` that asks ``rvaf serve``'s ``PolicyServer`` in the workspace's environment (this
module runs in ``suites/metaworld``'s, which has no torch).

``results.json`` (written atomically when the evaluation ends): ``config``, ``summary``
(per task and per group: success fraction and episodes; ``overall`` over tasks, the mean of the
tasks' rates, as DP3 averages), ``episodes`` (task, seed, instruction, success, environment
steps, keyframes with their predicted position and whether the mocap reached it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from rvaf_core.atomic_files import write_bytes_atomic, write_json_atomic
from rvaf_core.policy import Policy
from rvaf_core.seeds import EvalSplit, check_eval_split, episode_seed
from rvaf_core.types import KeyframeAction, Observation
from rvaf_sim.metaworld.environment import DEFAULT_CAMERAS, IMAGE_SIZE
from rvaf_sim.metaworld.execution import run_keyframe_episode
from rvaf_sim.metaworld.suite import (
    DIFFICULTIES,
    DIFFUSION_POLICY_BY_GROUP,
    DP3_BY_GROUP,
    metaworld_task,
)

# Policy calls per episode: as many as the rvaf suite allows. MT10's demonstrations have 1 to 34
# keyframes (peg-insert-side's median 11, with the recorder's pauses), and Meta-World's 500
# environment steps usually end an episode first.
DEFAULT_MAX_KEYFRAMES = 25


@dataclass(frozen=True)
class MetaWorldEvalConfig:
    tasks: tuple[str, ...]
    episodes: int = 20  # instances per task, DP3's 20
    split: EvalSplit = "test"
    max_keyframes: int = DEFAULT_MAX_KEYFRAMES  # policy calls per episode
    cameras: tuple[str, ...] = DEFAULT_CAMERAS
    image_size: int = IMAGE_SIZE

    def __post_init__(self) -> None:
        if isinstance(self.tasks, str) or not self.tasks:
            raise ValueError(f"tasks must be one or more Meta-World task names, got {self.tasks!r}")
        object.__setattr__(self, "tasks", tuple(metaworld_task(t).name for t in self.tasks))
        object.__setattr__(self, "cameras", tuple(self.cameras))
        check_eval_split(self.split)
        if self.episodes < 1 or self.max_keyframes < 1 or self.image_size < 1:
            raise ValueError(
                "episodes, max_keyframes and image_size must be >= 1, got "
                f"{self.episodes}, {self.max_keyframes}, {self.image_size}"
            )


@dataclass(frozen=True)
class MetaWorldEpisodeRecord:
    task: str
    seed: int
    instruction: str
    success: bool
    steps: int  # environment steps
    keyframes: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class MetaWorldReport:
    config: MetaWorldEvalConfig
    episodes: tuple[MetaWorldEpisodeRecord, ...]
    seconds: float

    def task_success(self) -> dict[str, float]:
        """Success fraction per task, in the config's order."""
        rates = {}
        for task in self.config.tasks:
            runs = [e.success for e in self.episodes if e.task == task]
            rates[task] = sum(runs) / len(runs) if runs else float("nan")
        return rates

    def group_success(self) -> dict[str, tuple[float, int]]:
        """Per difficulty group present: the mean of its tasks' rates and how many tasks."""
        rates = self.task_success()
        groups: dict[str, tuple[float, int]] = {}
        for group in DIFFICULTIES:
            members = [r for t, r in rates.items() if metaworld_task(t).difficulty == group]
            if members:
                groups[group] = (sum(members) / len(members), len(members))
        return groups

    def overall(self) -> float:
        rates = list(self.task_success().values())
        return sum(rates) / len(rates)

    def to_json(self) -> dict[str, Any]:
        return {
            "config": asdict(self.config),
            "seconds": self.seconds,
            "summary": {
                "tasks": {
                    t: {"success": r, "episodes": self.config.episodes}
                    for t, r in self.task_success().items()
                },
                "groups": {
                    g: {"success": r, "tasks": n} for g, (r, n) in self.group_success().items()
                },
                "overall": self.overall(),
            },
            "episodes": [asdict(e) for e in self.episodes],
        }

    def markdown(self) -> str:
        c = self.config
        lines = [
            f"Meta-World, {c.episodes} {c.split} instances per task, at most {c.max_keyframes} "
            "keyframes and 500 environment steps per episode, success = info['success'] at any "
            "step.",
            "",
            "| task | difficulty | success % |",
            "|---|---|---:|",
        ]
        for task, rate in self.task_success().items():
            lines.append(f"| {task} | {metaworld_task(task).difficulty} | {100 * rate:.0f} |")
        lines += [
            f"| **mean over {len(c.tasks)} tasks** | | **{100 * self.overall():.1f}** |",
            "",
            "| group | tasks here | success % | DP3 (all its tasks) | Diffusion Policy |",
            "|---|---:|---:|---:|---:|",
        ]
        for group, (rate, count) in self.group_success().items():
            lines.append(
                f"| {group} | {count} | {100 * rate:.1f} | {DP3_BY_GROUP[group]} | "
                f"{DIFFUSION_POLICY_BY_GROUP[group]} |"
            )
        return "\n".join(lines) + "\n"

    def save(self, out: Path) -> tuple[Path, Path]:
        out.mkdir(parents=True, exist_ok=True)
        json_path, md_path = out / "results.json", out / "results.md"
        write_json_atomic(json_path, self.to_json(), "Meta-World results")
        write_bytes_atomic(md_path, self.markdown().encode())
        return json_path, md_path


def _keyframe_record(action: KeyframeAction, reached: bool, steps: int) -> dict[str, Any]:
    return {
        "position": [float(x) for x in action.position],
        "gripper_open": bool(action.gripper_open),
        "reached": reached,
        "steps": steps,
    }


def _recording(
    policy: Policy, actions: list[KeyframeAction]
) -> Callable[[Observation, str], KeyframeAction]:
    """``policy.predict`` that also appends each answer to ``actions``."""

    def ask(observation: Observation, instruction: str) -> KeyframeAction:
        action = policy.predict(observation, instruction)
        actions.append(action)
        return action

    return ask


def evaluate_metaworld(
    policy: Policy,
    config: MetaWorldEvalConfig,
    out: str | Path | None = None,
    *,
    progress: bool = True,
) -> MetaWorldReport:
    """Run every task's ``config.episodes`` instances with ``policy``; save under ``out``."""
    start = time.perf_counter()
    records: list[MetaWorldEpisodeRecord] = []
    bar = tqdm(
        total=len(config.tasks) * config.episodes,
        desc="metaworld eval",
        unit="episode",
        disable=not progress,
    )
    try:
        for task in config.tasks:
            solved = 0
            for index in range(config.episodes):
                seed = episode_seed(config.split, index)
                policy.reset()
                actions: list[KeyframeAction] = []
                result = run_keyframe_episode(
                    _recording(policy, actions),
                    task,
                    seed,
                    config.max_keyframes,
                    cameras=config.cameras,
                    image_size=config.image_size,
                )
                solved += result.success
                records.append(
                    MetaWorldEpisodeRecord(
                        task=task,
                        seed=seed,
                        instruction=metaworld_task(task).instruction,
                        success=result.success,
                        steps=result.steps,
                        keyframes=[
                            _keyframe_record(a, k.reached, k.steps)
                            for a, k in zip(actions, result.keyframes, strict=True)
                        ],
                    )
                )
                bar.update(1)
                bar.set_postfix(task=task, solved=f"{solved}/{index + 1}")
    finally:
        bar.close()
    report = MetaWorldReport(config, tuple(records), time.perf_counter() - start)
    if out is not None:
        report.save(Path(out))
    return report
