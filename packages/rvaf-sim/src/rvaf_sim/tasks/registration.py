"""The ``@register_task`` decorator and the table it fills (as dm_control's suite registers).

Task modules import only this; ``registry`` imports the suite and reads the table, so no module
on either side imports the other back.
"""

from __future__ import annotations

from typing import TypeVar

from rvaf_sim.tasks.base import Task

REGISTERED: dict[str, type[Task]] = {}
T = TypeVar("T", bound=type[Task])


def register_task(cls: T) -> T:
    """Class decorator: make a ``Task`` subclass loadable by its ``name``."""
    name = cls.name
    if not name or name in REGISTERED:
        raise ValueError(f"task name {name!r} is empty or registered twice")
    REGISTERED[name] = cls
    return cls
