"""tf lookups over the transforms a bag recorded: ``/tf_static`` edges hold for all time,
``/tf`` edges are taken at the sample nearest the lookup time within a bound (the same
nearest-within-a-bound rule the recorder aligns states with; no interpolation)."""

from __future__ import annotations

from collections import defaultdict, deque
from itertools import pairwise
from typing import Any

import numpy as np

from rvaf_core.geometry import invert_transform, pose_to_transform
from rvaf_robot.rosbag_import.images import stamp_seconds


class TransformError(LookupError):
    """No chain of transforms between two frames, or none recorded near the time asked."""

    def __str__(self) -> str:
        return str(self.args[0])


def _matrix(transform: Any) -> np.ndarray:
    t, r = transform.translation, transform.rotation
    return pose_to_transform(np.array([t.x, t.y, t.z]), np.array([r.x, r.y, r.z, r.w]))


class TransformTree:
    def __init__(self) -> None:
        self._static: dict[tuple[str, str], np.ndarray] = {}
        self._dynamic: dict[tuple[str, str], tuple[list[float], list[np.ndarray]]] = defaultdict(
            lambda: ([], [])
        )
        self._neighbours: dict[str, set[str]] = defaultdict(set)

    def add_message(self, msg: Any, *, static: bool) -> None:
        """A ``tf2_msgs/TFMessage``: every TransformStamped is parent (header) → child."""
        for stamped in msg.transforms:
            parent, child = stamped.header.frame_id.lstrip("/"), stamped.child_frame_id.lstrip("/")
            matrix = _matrix(stamped.transform)
            if static:
                self._static[(parent, child)] = matrix
            else:
                times, matrices = self._dynamic[(parent, child)]
                times.append(stamp_seconds(stamped.header))
                matrices.append(matrix)
            self._neighbours[parent].add(child)
            self._neighbours[child].add(parent)

    @property
    def frames(self) -> list[str]:
        return sorted(self._neighbours)

    def _edge(self, parent: str, child: str, time: float, max_gap: float) -> np.ndarray:
        if (parent, child) in self._static:
            return self._static[(parent, child)]
        times, matrices = self._dynamic[(parent, child)]
        stamps = np.asarray(times)
        nearest = int(np.argmin(np.abs(stamps - time)))
        gap = abs(stamps[nearest] - time)
        if gap > max_gap:
            raise TransformError(
                f"tf {parent} → {child}: the nearest transform is {gap * 1000:.0f} ms from "
                f"t = {time:.3f} s (bound {max_gap * 1000:.0f} ms)"
            )
        return matrices[nearest]

    def _path(self, target: str, source: str) -> list[str]:
        missing = [f for f in (target, source) if f not in self._neighbours]
        if missing:
            raise TransformError(
                f"no transform names frame(s) {missing}; the bag's tf frames: {self.frames}"
            )
        previous: dict[str, str | None] = {target: None}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            if frame == source:
                break
            for nxt in sorted(self._neighbours[frame]):
                if nxt not in previous:
                    previous[nxt] = frame
                    queue.append(nxt)
        if source not in previous:
            raise TransformError(f"no chain of tf transforms joins {target} and {source}")
        path = [source]
        while previous[path[-1]] is not None:
            path.append(previous[path[-1]])  # type: ignore[arg-type]
        return path[::-1]  # target … source

    def lookup(self, target: str, source: str, time: float, max_gap: float) -> np.ndarray:
        """T_target_source (4, 4): the pose of ``source`` in ``target`` at ``time``."""
        path = self._path(target.lstrip("/"), source.lstrip("/"))
        result = np.eye(4)
        for here, there in pairwise(path):
            if there in self._children(here):
                result = result @ self._edge(here, there, time, max_gap)
            else:
                result = result @ invert_transform(self._edge(there, here, time, max_gap))
        return result

    def _children(self, parent: str) -> set[str]:
        return {c for (p, c) in (*self._static, *self._dynamic) if p == parent}
