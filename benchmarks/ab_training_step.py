"""The training step of a preset, this checkout against another commit, A/B in one run.

Checks the other commit out into a temporary git worktree, then alternates rounds between the
two source trees: each round starts a fresh process per side (the same virtual environment,
``PYTHONPATH`` pointing at that side's packages) that times ``--steps`` training steps on the
samples of ``--data`` after ``--warmup`` steps, and prints the median. Alternating puts the
machine's noise on both sides alike; the table gives each round's ratio and the median ratio.
A first, untimed round per side builds each side's compiled attention core (about 10 s) and
the process caches.

The step timed is the training loop's own (``rvaf_model.training.loop``): the augmented global
batch, the collate, the loss, backward, gradient clipping and LAMB, from the same seed.

Usage: ``uv run benchmarks/ab_training_step.py --data DATA --base REV [--preset quickstart]
[--rounds 5] [--steps 20]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ampattention", "rvaf-core", "rvaf-model", "rvaf-sim", "rvaf-robot", "rvaf-cli")

# Runs in each side's process: only APIs that both sides have (under either module layout).
CHILD = """
import json, statistics, sys, time
from functools import partial
import torch
from rvaf_model.config import preset
try:  # the subpackage layout (issue 18)
    from rvaf_model.encoders.text_encoder import make_text_encoder
    from rvaf_model.network.model import RVAFModel
    from rvaf_model.network.targets import quaternion_to_bins
    from rvaf_model.training import loop as training
    from rvaf_model.training.data import load_samples
except ImportError:  # a base commit from before it: flat modules
    from rvaf_model import training
    from rvaf_model.model import RVAFModel
    from rvaf_model.targets import quaternion_to_bins
    from rvaf_model.text_encoder import make_text_encoder
    from rvaf_model.training_data import load_samples

data, name, steps, warmup = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
config = preset(name)
torch.manual_seed(0)
samples = load_samples(data, config, progress=False)
text = make_text_encoder(config.text_encoder, clip_weights=config.clip_weights,
                         max_tokens=config.text_tokens)
model = RVAFModel(config, text.dim)
optimizer = training._make_optimizer(model, config, 1)
to_bins = partial(quaternion_to_bins, bins=config.rotation_bins)
model.train()
times = []
for step in range(warmup + steps):
    began = time.perf_counter()
    batch = training.collate(training.step_batch(samples, config, 0, step, 0, 1), text, to_bins)
    loss, _ = model(batch)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
    optimizer.step()
    times.append(time.perf_counter() - began)
print(json.dumps({"median_s": statistics.median(times[warmup:]), "source": training.__file__}))
"""


def side_environment(tree: Path) -> dict[str, str]:
    paths = [str(tree / "packages" / name / "src") for name in PACKAGES]
    return dict(os.environ, PYTHONPATH=os.pathsep.join(paths))


def time_side(tree: Path, args: argparse.Namespace, steps: int) -> float:
    result = subprocess.run(
        [sys.executable, "-c", CHILD, str(args.data), args.preset, str(steps), str(args.warmup)],
        env=side_environment(tree),
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        raise SystemExit(f"the run in {tree} failed:\n{result.stderr[-3000:]}")
    report = json.loads(result.stdout.strip().splitlines()[-1])
    if not report["source"].startswith(str(tree)):
        raise SystemExit(f"{tree}'s run imported {report['source']}: PYTHONPATH was not used")
    return report["median_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="a dataset (rvaf collect)")
    parser.add_argument("--base", required=True, help="the commit to compare with")
    parser.add_argument("--preset", default="quickstart")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="rvaf-ab-") as scratch:
        base = Path(scratch) / "base"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), args.base],
            check=True,
        )
        try:
            sides = {f"base {args.base}": base, f"this checkout ({head}+)": ROOT}
            for tree in sides.values():  # builds the compiled cores, fills the caches
                time_side(tree, args, 1)
            rounds: list[dict[str, float]] = []
            for index in range(args.rounds):
                order = list(sides.items()) if index % 2 == 0 else list(sides.items())[::-1]
                rounds.append({label: time_side(tree, args, args.steps) for label, tree in order})
                print(
                    f"round {index + 1}: "
                    + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in rounds[-1].items()),
                    flush=True,
                )
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False
            )
    base_label, new_label = list(sides)
    ratios = [r[base_label] / r[new_label] for r in rounds]
    medians = {label: statistics.median(r[label] for r in rounds) for label in sides}
    print(
        f"\n{args.preset} preset, {args.steps} steps per round after {args.warmup}, "
        f"{args.rounds} rounds alternated"
    )
    print("| side | median step ms | steps/s |\n|---|---:|---:|")
    for label, seconds in medians.items():
        print(f"| {label} | {seconds * 1e3:.1f} | {1 / seconds:.2f} |")
    print(
        f"speed-up (base time / this time): median {statistics.median(ratios):.2f}×, "
        f"rounds {', '.join(f'{r:.2f}' for r in ratios)}"
    )
    if args.json:
        args.json.write_text(
            json.dumps({"rounds": rounds, "ratios": ratios, "medians_s": medians}, indent=2)
        )


if __name__ == "__main__":
    main()
