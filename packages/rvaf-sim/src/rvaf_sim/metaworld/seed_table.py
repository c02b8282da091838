"""One table over training seeds: several ``rvaf eval --suite metaworld`` results, each from a
checkpoint trained with another seed, as mean ± standard deviation per task and per difficulty
group, beside DP3's and Diffusion Policy's group figures.

    python -m rvaf_sim.metaworld.seed_table runs/mw/eval_seed0 runs/mw/eval_seed1 … [--out F]

A group's rate on one seed is the mean of its tasks' rates (as ``results.json`` has it); the
table's group cell is the mean and spread of that over seeds. The standard deviation is the
population one (``ddof = 0``), as ``rvaf ablate``'s tables. Where the results record their
episodes, a row counts each seed's failed episodes and how many of them end in a fixed point
(``rvaf_sim.metaworld.fixed_points``). Needs nothing of Meta-World.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rvaf_core.atomic_files import write_bytes_atomic
from rvaf_sim.metaworld.fixed_points import (
    FIXED_POINT_RADIUS_M,
    FIXED_POINT_REPEATS,
    failure_counts,
)
from rvaf_sim.metaworld.suite import (
    DIFFICULTIES,
    DIFFUSION_POLICY_BY_GROUP,
    DP3_BY_GROUP,
    metaworld_task,
)


class SeedTableError(ValueError):
    """Results that cannot be put in one table (missing, or over different tasks or splits)."""


def load_results(directory: Path) -> dict[str, Any]:
    path = directory / "results.json" if directory.is_dir() else directory
    try:
        results = json.loads(path.read_text())
        if not isinstance(results["summary"]["tasks"], dict):
            raise TypeError("summary.tasks is not a mapping")
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise SeedTableError(f"{path}: not a Meta-World results.json ({error})") from error
    return results


def _cell(values: Sequence[float]) -> str:
    mean = 100 * statistics.fmean(values)
    spread = 100 * statistics.pstdev(values) if len(values) > 1 else 0.0
    return f"{mean:.1f} ± {spread:.1f}"


def seed_table(results: Sequence[dict[str, Any]], labels: Sequence[str]) -> str:
    """The markdown table of ``results`` (one per training seed, labelled ``labels``)."""
    if not results:
        raise SeedTableError("no results to put in a table")
    tasks = list(results[0]["summary"]["tasks"])
    setting = {k: results[0]["config"][k] for k in ("split", "episodes")}
    for label, result in zip(labels, results, strict=True):
        if list(result["summary"]["tasks"]) != tasks:
            raise SeedTableError(f"{label}: other tasks than {labels[0]}'s")
        if {k: result["config"][k] for k in setting} != setting:
            raise SeedTableError(f"{label}: another split or episode count than {labels[0]}'s")
    rate = {t: [r["summary"]["tasks"][t]["success"] for r in results] for t in tasks}
    head = " | ".join(labels)
    lines = [
        f"{setting['episodes']} {setting['split']} instances per task, {len(results)} training "
        "seeds; success % (mean ± std over seeds).",
        "",
        f"| task | group | {head} | mean ± std |",
        "|---|---|" + "---:|" * (len(labels) + 1),
    ]
    for task in tasks:
        per_seed = " | ".join(f"{100 * r:.0f}" for r in rate[task])
        group = metaworld_task(task).difficulty
        lines.append(f"| {task} | {group} | {per_seed} | {_cell(rate[task])} |")
    overall = [statistics.fmean(rate[t][s] for t in tasks) for s in range(len(results))]
    per_seed = " | ".join(f"{100 * r:.1f}" for r in overall)
    lines.append(f"| **mean over {len(tasks)} tasks** | | {per_seed} | **{_cell(overall)}** |")
    if all("episodes" in r for r in results):
        counts = [failure_counts(r["episodes"]) for r in results]
        cells = " | ".join(f"{failed} ({stuck})" for failed, stuck in counts)
        total = tuple(sum(c[i] for c in counts) for i in range(2))
        lines.append(
            f"| failed episodes (ending in a fixed point: {FIXED_POINT_REPEATS}+ keyframes "
            f"within {100 * FIXED_POINT_RADIUS_M:g} cm) | | {cells} | {total[0]} ({total[1]}) |"
        )
    lines += [
        "",
        "| group | tasks here | mean ± std over seeds | DP3 (all its tasks) | Diffusion Policy |",
        "|---|---:|---:|---:|---:|",
    ]
    for group in DIFFICULTIES:
        members = [t for t in tasks if metaworld_task(t).difficulty == group]
        if not members:
            continue
        by_seed = [statistics.fmean(rate[t][s] for t in members) for s in range(len(results))]
        lines.append(
            f"| {group} | {len(members)} | {_cell(by_seed)} | {DP3_BY_GROUP[group]} | "
            f"{DIFFUSION_POLICY_BY_GROUP[group]} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m rvaf_sim.metaworld.seed_table")
    parser.add_argument("results", nargs="+", type=Path, help="eval directories or results.json")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args(argv)
    try:
        table = seed_table([load_results(p) for p in args.results], [p.name for p in args.results])
    except SeedTableError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(table, end="")
    if args.out is not None:
        write_bytes_atomic(args.out, table.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
