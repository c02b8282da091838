"""The interface between a policy and whatever runs it (simulation, a real robot).

Anything with ``reset()`` and ``predict(observation, instruction) -> KeyframeAction`` is a
policy: the RVAF model (``rvaf_model.policy.RVAFPolicy``), a scripted expert wrapped for
evaluation, a remote policy behind the bridge. The runner calls ``reset`` at the start of every
episode and ``predict`` once per keyframe step.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from rvaf_core.types import KeyframeAction, Observation


@runtime_checkable
class Policy(Protocol):
    def reset(self) -> None:
        """Forget the previous episode."""

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        """The next keyframe action for this observation and instruction."""
