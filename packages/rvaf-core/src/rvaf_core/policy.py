"""The interface between a policy and whatever runs it (simulation, a real robot).

Anything with ``reset()`` and ``predict(observation, instruction) -> KeyframeAction`` is a
policy: the RVAF model (``rvaf_model.policy.RVAFPolicy``), a scripted expert wrapped for
evaluation, a remote policy behind the bridge. The runner calls ``reset`` at the start of every
episode and ``predict`` once per keyframe step.

A policy may also offer ``diagnostics()`` (``DiagnosticPolicy``): what it saw and computed in
its latest ``predict``, as named numpy arrays. It is optional and duck-typed: a runner that
wants them (``rvaf eval --save-predictions``) asks :func:`step_diagnostics`, which returns
None for a policy without the method, so every other policy stays as it is.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from rvaf_core.types import KeyframeAction, Observation


@runtime_checkable
class Policy(Protocol):
    def reset(self) -> None:
        """Forget the previous episode."""

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        """The next keyframe action for this observation and instruction."""


@runtime_checkable
class DiagnosticPolicy(Policy, Protocol):
    def diagnostics(self) -> dict[str, np.ndarray]:
        """Named arrays describing the latest ``predict`` (heatmaps, rendered views, ...);
        names may contain ``/``. Called after ``predict``, before the next one."""


def step_diagnostics(policy: Policy) -> dict[str, np.ndarray] | None:
    """``policy.diagnostics()`` for a policy that has the method, else None.

    ``TypeError`` if it returns anything but a dict of numpy arrays keyed by strings."""
    if not isinstance(policy, DiagnosticPolicy):
        return None
    result = policy.diagnostics()
    if not isinstance(result, dict) or not all(
        isinstance(k, str) and isinstance(v, np.ndarray) for k, v in result.items()
    ):
        raise TypeError(
            f"{type(policy).__name__}.diagnostics() must return dict[str, numpy.ndarray], got "
            f"{type(result).__name__}"
        )
    return result
