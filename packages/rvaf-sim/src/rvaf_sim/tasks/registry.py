"""Tasks registered by name (as dm_control's suite does), loaded by name."""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    from rvaf_sim.tasks.base import Task

_REGISTRY: dict[str, type[Task]] = {}
T = TypeVar("T", bound="type[Task]")


class UnknownTaskError(KeyError):
    """A task name that is not registered."""

    def __str__(self) -> str:  # KeyError's default repr-quotes the message
        return str(self.args[0])


def register_task(cls: T) -> T:
    """Class decorator: make a ``Task`` subclass loadable by its ``name``."""
    name = cls.name
    if not name or name in _REGISTRY:
        raise ValueError(f"task name {name!r} is empty or registered twice")
    _REGISTRY[name] = cls
    return cls


def _load_builtin_tasks() -> None:
    # Importing the package registers every built-in task through its decorator.
    import rvaf_sim.tasks.suite  # noqa: F401


def get_task(name: str) -> type[Task]:
    """The task class registered under ``name``."""
    _load_builtin_tasks()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownTaskError(
            f"unknown task {name!r}; registered tasks: {', '.join(sorted(_REGISTRY))}"
        ) from None


def task_names() -> list[str]:
    """Every registered task name, sorted."""
    _load_builtin_tasks()
    return sorted(_REGISTRY)
