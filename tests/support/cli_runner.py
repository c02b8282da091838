"""Running the ``rvaf`` command as users do, ``python -m rvaf_cli ...`` in a child process: one
place for the plumbing that the CLI test suites share (on the test path through
``[tool.pytest.ini_options] pythonpath``)."""

from __future__ import annotations

import subprocess
import sys

RVAF = [sys.executable, "-m", "rvaf_cli"]


def rvaf(*args: object, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """Run ``rvaf ARGS`` to its end (``timeout`` seconds at most), its output captured as text.

    The child gets ``os.environ`` as it is: a PYTHONPATH set to run the suite against other
    code reaches it too."""
    return subprocess.run(
        [*RVAF, *(str(a) for a in args)], capture_output=True, text=True, timeout=timeout
    )


def rvaf_ok(*args: object, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """``rvaf`` that must succeed: fails the test with the command and its stderr's tail."""
    result = rvaf(*args, timeout=timeout)
    assert result.returncode == 0, (
        f"rvaf {' '.join(str(a) for a in args[:2])} exited {result.returncode}:\n"
        f"{result.stderr[-3000:]}"
    )
    return result


def rvaf_background(*args: object) -> subprocess.Popen[str]:
    """Start ``rvaf ARGS`` without waiting (a server); stdout and stderr are pipes of text."""
    return subprocess.Popen(
        [*RVAF, *(str(a) for a in args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
