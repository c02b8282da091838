"""``rvaf collect|eval --suite metaworld``: the workspace's side of the Meta-World suite.

Meta-World needs its own MuJoCo (``mujoco==3.3.0``), so it runs in ``suites/metaworld``'s uv
environment (docs/ARCHITECTURE.md, "The Meta-World suite"). These functions start
``python -m rvaf_sim.metaworld.runner`` there with ``uv run --frozen --project
suites/metaworld`` (the first call installs that environment from its lock). For an
evaluation the checkpoint stays here, in the environment with torch, behind a
``PolicyServer`` on a loopback Zenoh endpoint that only the runner's node may query; the
runner's ``RemotePolicy`` asks it for every keyframe.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

from rvaf_core.policy import Policy

PROJECT_ENV = "RVAF_METAWORLD_PROJECT"  # where suites/metaworld is, if not found by itself
RUNNER = "rvaf_sim.metaworld.runner"
EVAL_NODE = "metaworld-eval"  # rvaf_sim.metaworld.runner.EVAL_NODE (not importable here)
ROBOT_NAME = "metaworld"  # the key prefix rvaf/metaworld/policy/predict


class MetaWorldSuiteError(RuntimeError):
    """The Meta-World environment cannot be found or started, or its runner failed."""


def metaworld_project() -> Path:
    """The ``suites/metaworld`` directory: ``$RVAF_METAWORLD_PROJECT``, else the first one found
    above the working directory or above this file (a clone of the repository)."""
    configured = os.environ.get(PROJECT_ENV)
    if configured:
        path = Path(configured).expanduser()
        if not (path / "pyproject.toml").is_file():
            raise MetaWorldSuiteError(f"${PROJECT_ENV}={configured}: no pyproject.toml there")
        return path
    for start in (Path.cwd(), Path(__file__).resolve()):
        for folder in (start, *start.parents):
            candidate = folder / "suites" / "metaworld"
            if (candidate / "pyproject.toml").is_file():
                return candidate
    raise MetaWorldSuiteError(
        "the Meta-World suite runs in suites/metaworld of a clone of the repository, and none "
        f"was found above {Path.cwd()}; run from the clone or set ${PROJECT_ENV}"
    )


def runner_command(arguments: Sequence[str]) -> list[str]:
    """The command line that runs the Meta-World runner with ``arguments``."""
    uv = shutil.which("uv")
    if uv is None:
        raise MetaWorldSuiteError(
            "the Meta-World suite is started with uv (pip install uv), which is not on PATH"
        )
    project = metaworld_project()
    return [uv, "run", "--frozen", "--project", str(project), "python", "-m", RUNNER, *arguments]


def _run(command: Sequence[str]) -> int:
    environment = dict(os.environ)
    environment.pop("VIRTUAL_ENV", None)  # the workspace's; uv would warn that it is not used
    environment.setdefault("MUJOCO_GL", "egl")
    return subprocess.run(list(command), env=environment, check=False).returncode


def collect_metaworld_demos(
    tasks: Sequence[str],
    episodes: int,
    out: Path,
    *,
    seed: int = 0,
    image_size: int | None = None,
    merge_tolerance: float | None = None,
    path_tolerance: float | None = None,
    path_replay_check: bool = False,
    between_frames: int | None = None,
) -> int:
    """Scripted Meta-World demonstrations into ``out``; the runner's exit status."""
    arguments = ["collect", *tasks, "--episodes", str(episodes), "--out", str(out)]
    arguments += ["--seed", str(seed)]
    if image_size is not None:
        arguments += ["--image-size", str(image_size)]
    if merge_tolerance is not None:
        arguments += ["--merge-tolerance", repr(merge_tolerance)]
    if path_tolerance is not None:
        arguments += ["--path-tolerance", repr(path_tolerance)]
    if path_replay_check:
        arguments += ["--path-replay-check"]
    if between_frames is not None:
        arguments += ["--between-frames", str(between_frames)]
    return _run(runner_command(arguments))


def evaluate_metaworld_policy(
    policy: Policy,
    label: str,
    tasks: Sequence[str],
    out: Path,
    *,
    episodes: int,
    split: str,
    max_keyframes: int | None,
    cameras: Sequence[str] | None,
    image_size: int | None,
) -> int:
    """Serve ``policy`` on loopback and run the Meta-World evaluation against it; the runner's
    exit status (its results are under ``out``)."""
    from rvaf_robot.bridge.keys import RobotKeys
    from rvaf_robot.bridge.policy_service import PolicyServer
    from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session

    endpoint = free_loopback_endpoint()
    arguments = ["evaluate", *tasks, "--connect", endpoint, "--robot-name", ROBOT_NAME]
    arguments += ["--episodes", str(episodes), "--split", split, "--out", str(out)]
    if max_keyframes is not None:
        arguments += ["--max-keyframes", str(max_keyframes)]
    if cameras:
        arguments += ["--cameras", *cameras]
    if image_size is not None:
        arguments += ["--image-size", str(image_size)]
    command = runner_command(arguments)  # refuses before a session opens
    session = open_session(BridgeConfig.server(endpoint))
    server = PolicyServer(session, RobotKeys(ROBOT_NAME), policy, label=label, clients={EVAL_NODE})
    try:
        return _run(command)
    finally:
        server.close()
        session.close()
