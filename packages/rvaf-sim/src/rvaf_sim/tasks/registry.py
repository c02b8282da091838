"""Tasks loaded by name: every built-in task of ``rvaf_sim.tasks.suite``, registered on import."""

from __future__ import annotations

import rvaf_sim.tasks.suite  # noqa: F401  (importing the suite registers every built-in task)
from rvaf_sim.tasks.base import Task
from rvaf_sim.tasks.registration import REGISTERED


class UnknownTaskError(KeyError):
    """A task name that is not registered."""

    def __str__(self) -> str:  # KeyError's default repr-quotes the message
        return str(self.args[0])


def get_task(name: str) -> type[Task]:
    """The task class registered under ``name``."""
    try:
        return REGISTERED[name]
    except KeyError:
        raise UnknownTaskError(
            f"unknown task {name!r}; registered tasks: {', '.join(sorted(REGISTERED))}"
        ) from None


def task_names() -> list[str]:
    """Every registered task name, sorted."""
    return sorted(REGISTERED)
