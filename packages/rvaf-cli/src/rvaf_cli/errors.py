"""How a command refuses bad input: one line on stderr naming the problem, exit code 2.

Library errors that describe the user's input (a damaged dataset or checkpoint, an unknown
task, an unwritable directory, a malformed robot file) are not bugs, so they must not end in a
traceback. A command either calls :func:`fail` itself, or runs its library call inside
``with refused(DatasetError, CheckpointError, ...)``, which turns exactly those exception types
(and ``OSError``, the file system's refusals) into that one line. Anything else still raises:
a traceback then means a bug worth reporting.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import NoReturn

import typer

EXIT_BAD_INPUT = 2  # the same code typer and click use for a bad argument


def fail(message: str) -> NoReturn:
    """Print ``error: <message>`` (on one line) to stderr and exit with code 2."""
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(code=EXIT_BAD_INPUT)


def describe(error: BaseException) -> str:
    """``error`` as one line; an ``OSError`` names the path it concerns."""
    if isinstance(error, OSError) and error.filename is not None:
        reason = error.strerror or type(error).__name__
        return f"{error.filename}: {reason}"
    text = str(error) or type(error).__name__
    return text.strip("'\"") if isinstance(error, KeyError) else text


@contextlib.contextmanager
def refused(*errors: type[BaseException]) -> Iterator[None]:
    """Turn the given exception types, and ``OSError``, into :func:`fail`."""
    try:
        yield
    except (OSError, *errors) as error:
        fail(describe(error))
