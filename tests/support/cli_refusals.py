"""Helpers of the adversarial CLI suites: run an ``rvaf`` command, and tell whether it was
refused the way the CLI promises (rvaf_cli.errors: one ``error:`` line on stderr, exit code 2, no
traceback) and left the disk as it was.

On the test path through ``[tool.pytest.ini_options] pythonpath`` (test modules cannot import
one another under ``--import-mode=importlib``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cli_runner import rvaf
from typer.testing import CliRunner

from rvaf_cli.app import app

SYS_DIR = Path("/sys")  # a file system that refuses new entries, even to root


@dataclass(frozen=True)
class Outcome:
    code: int
    stdout: str
    stderr: str
    exception: BaseException | None = None


def run_in_process(*args: object) -> Outcome:
    result = CliRunner().invoke(app, [str(a) for a in args])
    exception = None if isinstance(result.exception, SystemExit) else result.exception
    return Outcome(result.exit_code, result.stdout, result.stderr, exception)


def run_subprocess(*args: object, timeout: float = 120) -> Outcome:
    result = rvaf(*args, timeout=timeout)
    return Outcome(result.returncode, result.stdout, result.stderr)


def assert_refused(outcome: Outcome, *fragments: str) -> str:
    """Exit code 2, one ``error:`` line on stderr containing every fragment, no traceback."""
    context = f"exit {outcome.code}\nstdout: {outcome.stdout[-1500:]}\nstderr: {outcome.stderr}"
    assert outcome.exception is None, f"raised {outcome.exception!r}\n{context}"
    assert "Traceback" not in outcome.stdout + outcome.stderr, context
    assert outcome.code == 2, context
    lines = outcome.stderr.splitlines()
    assert len(lines) == 1, context
    assert lines[0].startswith("error: "), context
    for fragment in fragments:
        assert fragment in lines[0], f"{fragment!r} not in {lines[0]!r}"
    return lines[0]


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` with its bytes (None for a directory)."""
    return {
        str(path.relative_to(root)): None if path.is_dir() else path.read_bytes()
        for path in sorted(root.rglob("*"))
    }
