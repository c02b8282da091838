"""The paper's Table II rows 1–3 at this project's scale: AmpAttention, AmpAttention without
the CMRR loss, and standard attention, each trained with several seeds at the same budget on
the same demonstrations and evaluated on the same unseen episodes; success rate (mean ± std over
training seeds), attention focus (TRR, TIR, their ratio) and training time per row.
"""

from __future__ import annotations

import dataclasses
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rvaf_cli.workflows.quickstart import DEFAULT_DEMOS, DEFAULT_TASKS, collect_demonstrations
from rvaf_core.atomic_files import write_bytes_atomic, write_json_atomic
from rvaf_core.seeds import EvalSplit, check_eval_split

VARIANTS = ("amp", "amp_no_cmrr", "standard")
RESULT_FILE = "result.json"
TRAIN_TIME_FILE = "train_time.json"


class AblationSettingsError(RuntimeError):
    """The ablation's settings are invalid, or a run directory holds the result of an ablation
    with other settings."""


@dataclass(frozen=True)
class AblationConfig:
    out: Path = Path("runs/ablation")
    tasks: tuple[str, ...] = DEFAULT_TASKS
    episodes: int = DEFAULT_DEMOS  # demonstrations per task, shared by every row
    variants: tuple[str, ...] = VARIANTS  # rows, any of VARIANTS in any order
    seeds: tuple[int, ...] = (0, 1, 2)  # training seeds per row
    preset: str = "quickstart"
    steps: int | None = None
    eval_episodes: int = 10  # unseen episodes per task (the same for every row)
    eval_split: EvalSplit = "test"  # 'val' when the ablation chooses a recipe, 'test' to report
    max_steps: int = 10
    attention_episodes: int = 3  # unseen episodes per task for TRR/TIR
    workers: int = 2
    progress: bool = True

    def __post_init__(self) -> None:
        check_eval_split(self.eval_split)  # before any collecting or training, not after
        unknown = [name for name in self.variants if name not in VARIANTS]
        if unknown or not self.variants or len(set(self.variants)) != len(self.variants):
            raise AblationSettingsError(
                f"variants must be distinct names from {', '.join(VARIANTS)}; got "
                f"{', '.join(self.variants) or 'none'}"
            )


def run_ablation(config: AblationConfig) -> list[dict]:
    """Train and evaluate every (variant, seed) run, seed by seed so that an interrupted
    ablation has balanced rows; a run whose ``result.json`` exists (with these settings) is
    reused, and an interrupted training resumes from its checkpoint, so the command can be
    run again to finish."""
    data = config.out / "data"
    collect_demonstrations(config.tasks, config.episodes, data, config.workers, config.progress)
    results: dict[str, list[dict]] = {variant: [] for variant in config.variants}
    for seed in config.seeds:
        for variant in config.variants:
            results[variant].append(_run_once(config, data, variant, seed))
    rows = [_row(variant, per_seed) for variant, per_seed in results.items()]
    write_ablation(config, rows)
    return rows


def run_settings(config: AblationConfig, variant: str, seed: int) -> dict:
    """What makes one run's result comparable to another's."""
    return {
        "variant": variant,
        "seed": seed,
        "tasks": list(config.tasks),
        "episodes": config.episodes,
        "preset": config.preset,
        "steps": config.steps,
        "eval_episodes": config.eval_episodes,
        "eval_split": config.eval_split,
        "max_steps": config.max_steps,
        "attention_episodes": config.attention_episodes,
    }


def _run_once(config: AblationConfig, data: Path, variant: str, seed: int) -> dict:
    from rvaf_cli.workflows.attention_focus import attention_focus
    from rvaf_model.config import preset
    from rvaf_model.policy import RVAFPolicy
    from rvaf_model.training.loop import TrainOptions, train
    from rvaf_sim.evaluation import EvalConfig, evaluate, evaluation_seeds

    run = config.out / variant / f"seed{seed}"
    settings = run_settings(config, variant, seed)
    done = run / RESULT_FILE
    if done.is_file():
        saved = json.loads(done.read_text())
        if saved.get("settings") != settings:
            raise AblationSettingsError(
                f"{done} was written by an ablation with other settings "
                f"({saved.get('settings')}); use another --out"
            )
        return saved["result"]
    model_config = dataclasses.replace(preset(config.preset), attention=variant)
    trained = train(
        model_config,
        TrainOptions(data=data, out=run, steps=config.steps, seed=seed, progress=config.progress),
    )
    train_seconds = _training_time(run, trained, model_config.batch_size)
    policy = RVAFPolicy.from_checkpoint(run / "checkpoint")
    report = evaluate(
        policy,
        EvalConfig(
            tasks=config.tasks,
            episodes=config.eval_episodes,
            runs=1,
            max_steps=config.max_steps,
            split=config.eval_split,
        ),
        out=run / "eval",
        progress=config.progress,
    )
    focus = attention_focus(
        policy,
        config.tasks,
        evaluation_seeds(config.attention_episodes, split=config.eval_split),
        figure_dir=run / "attention",
    )
    summary = report.summary()
    result = {
        "seed": seed,
        "success": summary["overall"]["mean"],
        "per_task": {t: summary[t]["mean"] for t in config.tasks},
        "trr": focus.trr,
        "tir": focus.tir,
        "ratio": focus.ratio,
        "train_seconds": train_seconds,
    }
    write_json_atomic(done, {"settings": settings, "result": result}, "ablation run result")
    return result


def _training_time(run: Path, trained, batch_size: int) -> float:
    """Seconds for the whole training, also when part of it ran before an interruption (from
    the measured rate) or all of it did (from the time saved when it ended)."""
    saved = run / TRAIN_TIME_FILE
    if trained.samples_per_second > 0:
        seconds = trained.steps * batch_size / trained.samples_per_second
        write_json_atomic(saved, {"train_seconds": seconds}, "training time")
        return seconds
    return float(json.loads(saved.read_text())["train_seconds"])


def _row(variant: str, per_seed: list[dict]) -> dict:
    success = [s["success"] for s in per_seed]
    return {
        "variant": variant,
        "success_mean": float(np.mean(success)),
        "success_std": float(np.std(success)),
        "trr": float(np.mean([s["trr"] for s in per_seed])),
        "tir": float(np.mean([s["tir"] for s in per_seed])),
        "ratio": float(np.mean([s["ratio"] for s in per_seed])),
        "train_seconds": float(np.mean([s["train_seconds"] for s in per_seed])),
        "seeds": per_seed,
    }


def ablation_markdown(config: AblationConfig, rows: list[dict]) -> str:
    lines = [
        f"Tasks {', '.join(config.tasks)}; {config.episodes} demos per task; preset "
        f"{config.preset}; training seeds {list(config.seeds)}; {config.eval_episodes} unseen "
        f"{config.eval_split} episodes per task.",
        "",
        "| attention | success % (mean ± std over seeds) | TRR | TIR | TRR/TIR | train time s |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row['variant']} | {row['success_mean'] * 100:.1f} ± "
            f"{row['success_std'] * 100:.1f} | {row['trr']:.3f} | {row['tir']:.3f} | "
            f"{row['ratio']:.3f} | {row['train_seconds']:.0f} |"
        )
    lines += ["", *per_task_markdown(config.tasks, rows)]
    return "\n".join(lines) + "\n"


def per_task_markdown(tasks: tuple[str, ...], rows: list[dict]) -> list[str]:
    """The paper's Table I layout: one row per task, one column per variant, success % as mean
    ± std over the training seeds, and the average over tasks last."""
    variants = [row["variant"] for row in rows]
    lines = [
        "| task | " + " | ".join(variants) + " |",
        "|---|" + "---:|" * len(variants),
    ]

    def cell(values: list[float]) -> str:
        return f"{np.mean(values) * 100:.1f} ± {np.std(values) * 100:.1f}"

    for task in tasks:
        cells = [cell([seed["per_task"][task] for seed in row["seeds"]]) for row in rows]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    averages = [cell([seed["success"] for seed in row["seeds"]]) for row in rows]
    lines.append("| **average** | " + " | ".join(averages) + " |")
    return lines


def write_ablation(config: AblationConfig, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    config.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(config.out / "ablation.json", rows, "ablation table")
    write_bytes_atomic(config.out / "ablation.md", ablation_markdown(config, rows).encode())
    figure = Figure(figsize=(11, 3.5))
    success_axis, focus_axis, ratio_axis = figure.subplots(1, 3)
    names = [r["variant"] for r in rows]
    x = np.arange(len(rows))
    success_axis.bar(
        x,
        [r["success_mean"] * 100 for r in rows],
        yerr=[r["success_std"] * 100 for r in rows],
        capsize=4,
        color="#4477aa",
        label="mean ± std",
    )
    for i, row in enumerate(rows):  # every seed's own rate
        rates = [s["success"] * 100 for s in row["seeds"]]
        success_axis.plot([i] * len(rates), rates, "o", color="black", markersize=4)
    success_axis.plot([], [], "o", color="black", markersize=4, label="one seed")
    success_axis.set_xticks(x, names)
    success_axis.set_ylim(0, 100)
    success_axis.set_ylabel("success % (unseen episodes)")
    success_axis.legend(loc="lower right", fontsize=8)
    width = 0.38
    focus_axis.bar(x - width / 2, [r["trr"] for r in rows], width, label="TRR", color="#228833")
    focus_axis.bar(x + width / 2, [r["tir"] for r in rows], width, label="TIR", color="#cc6677")
    focus_axis.set_xticks(x, names)
    focus_axis.set_ylim(0, 1)
    focus_axis.set_ylabel("share of attention")
    focus_axis.legend(loc="upper left", fontsize=8, ncols=2)
    ratio_axis.bar(x, [r["ratio"] for r in rows], color="#ccbb44")
    ratio_axis.set_xticks(x, names)
    ratio_axis.set_ylabel("TRR / TIR")
    figure.tight_layout()
    png = io.BytesIO()
    figure.savefig(png, format="png", dpi=100)
    write_bytes_atomic(config.out / "ablation.png", png.getvalue())
