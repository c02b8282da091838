"""The Meta-World side of ``rvaf collect|eval --suite metaworld``: a small command line that
runs inside ``suites/metaworld``'s environment (``uv run --project suites/metaworld python -m
rvaf_sim.metaworld.runner …``), where Meta-World and its MuJoCo are installed and torch is not.

- ``collect TASK… --episodes N --out DIR [--seed K]``: scripted demonstrations into a dataset
  (``rvaf_sim.metaworld.collection``), one JSON line per task on stdout at the end.
- ``evaluate TASK… --connect ENDPOINT [--robot-name NAME] …``: the policy is a ``RemotePolicy``
  that asks a ``PolicyServer`` (started by ``rvaf eval --suite metaworld`` in the workspace's
  environment, the checkpoint loaded there) over Zenoh; results under ``--out``.

Exit status 2 with a one-line message for bad arguments, a policy server that does not answer,
or a dataset that cannot be resumed; 0 otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

from rvaf_core.dataset import DatasetError
from rvaf_sim.metaworld.suite import UnknownMetaWorldTaskError, chosen_metaworld_tasks

EVAL_NODE = "metaworld-eval"  # the node name the evaluation asks the policy server as


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rvaf_sim.metaworld.runner")
    commands = parser.add_subparsers(dest="command", required=True)
    collect = commands.add_parser("collect", help="scripted demonstrations into a dataset")
    collect.add_argument("tasks", nargs="+", help="task names, mt10, a group, or all")
    collect.add_argument("--episodes", type=int, default=10)
    collect.add_argument("--out", required=True)
    collect.add_argument("--seed", type=int, default=0, help="offset of the training seeds")
    collect.add_argument("--image-size", type=int, default=None)
    collect.add_argument(
        "--merge-tolerance", type=float, default=None, help="metres; RecordConfig's default"
    )
    collect.add_argument(
        "--path-tolerance",
        type=float,
        default=None,
        help="metres; drop keyframes this close to the straight path between their neighbours",
    )
    collect.add_argument(
        "--path-replay-check",
        action="store_true",
        help="with --path-tolerance: where the simplified keyframes, replayed, do not solve "
        "the instance, keep the merged ones",
    )
    collect.add_argument(
        "--between-frames",
        type=int,
        default=None,
        help="frames rendered per motion between keyframes (extra training samples)",
    )
    collect.add_argument("--no-progress", action="store_true")
    evaluate = commands.add_parser("evaluate", help="a served policy on unseen instances")
    evaluate.add_argument("tasks", nargs="+")
    evaluate.add_argument("--connect", required=True, help="the policy server's Zenoh endpoint")
    evaluate.add_argument("--robot-name", default="sim")
    evaluate.add_argument("--episodes", type=int, default=20)
    evaluate.add_argument("--split", default="test")
    evaluate.add_argument("--max-keyframes", type=int, default=None)
    evaluate.add_argument("--cameras", nargs="+", default=None)
    evaluate.add_argument("--image-size", type=int, default=None)
    evaluate.add_argument("--timeout", type=float, default=60.0, help="seconds per answer")
    evaluate.add_argument("--out", required=True)
    evaluate.add_argument("--no-progress", action="store_true")
    return parser


def _collect(args: argparse.Namespace) -> int:
    from rvaf_sim.metaworld.collection import collect_metaworld
    from rvaf_sim.metaworld.demonstrations import RecordConfig

    settings: dict[str, Any] = {}
    if args.image_size is not None:
        settings["image_size"] = args.image_size
    if args.merge_tolerance is not None:
        settings["merge_tolerance"] = args.merge_tolerance
    if args.path_tolerance is not None:
        settings["path_tolerance"] = args.path_tolerance
    if args.between_frames is not None:
        settings["between_frames"] = args.between_frames
    if args.path_replay_check:
        settings["path_replay_check"] = True
    config = RecordConfig(**settings)
    report = collect_metaworld(
        chosen_metaworld_tasks(args.tasks),
        args.episodes,
        args.out,
        seed_offset=args.seed,
        config=config,
        progress=not args.no_progress,
    )
    for task in report.tasks:
        print(json.dumps({**asdict(task), "expert_success_rate": task.expert_success_rate}))
    return 1 if any(t.failed_episodes for t in report.tasks) else 0


def _evaluate(args: argparse.Namespace) -> int:
    from rvaf_robot.bridge.keys import RobotKeys
    from rvaf_robot.bridge.policy_service import RemotePolicy
    from rvaf_robot.bridge.session import BridgeConfig, open_session
    from rvaf_sim.metaworld.evaluation import MetaWorldEvalConfig, evaluate_metaworld

    settings: dict[str, object] = {
        "tasks": chosen_metaworld_tasks(args.tasks),
        "episodes": args.episodes,
        "split": args.split,
    }
    if args.max_keyframes is not None:
        settings["max_keyframes"] = args.max_keyframes
    if args.cameras is not None:
        settings["cameras"] = tuple(args.cameras)
    if args.image_size is not None:
        settings["image_size"] = args.image_size
    config = MetaWorldEvalConfig(**settings)  # type: ignore[arg-type]
    session = open_session(BridgeConfig.client(args.connect))
    try:
        policy = RemotePolicy(
            session, RobotKeys(args.robot_name), node=EVAL_NODE, timeout=args.timeout
        )
        report = evaluate_metaworld(policy, config, args.out, progress=not args.no_progress)
    finally:
        session.close()
    print(report.markdown())
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command == "collect":
            return _collect(args)
        return _evaluate(args)
    except (UnknownMetaWorldTaskError, ValueError, DatasetError, OSError, RuntimeError) as error:
        # bad arguments, a dataset that cannot be resumed, no policy server (TimeoutError and
        # ConnectionError are OSErrors), a policy that raised or answered garbage
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
