"""A real robot's deployment file (``rvaf deploy --robot robot.json``): who is where on the bridge.

```json
{
  "robot": "ur5e-lab",
  "endpoints": ["tls/192.168.1.10:7448"],
  "zenoh_config": "zenoh-client.json5",
  "arm_node": "arm",
  "controller": "controller",
  "cameras": ["front"],
  "workspace": {"lower": [-0.15, -0.6, -0.02], "upper": [0.85, 0.6, 0.8]}
}
```

Relative paths are relative to the file. Unknown keys are an error (a typo must not be
silently ignored on a robot). Everything is checked when the file is loaded (endpoints, that
the Zenoh configuration file exists and parses, the workspace box), so that a command refuses a
bad file with ``RobotConfigError`` naming the file, the field and the problem before it starts
anything.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from rvaf_robot.bridge.keys import RobotKeys, check_name
from rvaf_robot.bridge.session import BridgeConfig, BridgeConfigError
from rvaf_robot.safety import SafetyConfig, WorkspaceBox

_FIELDS = {"robot", "endpoints", "zenoh_config", "arm_node", "controller", "cameras", "workspace"}


class RobotConfigError(ValueError):
    """A robot file (or a ``RobotConfig``) that cannot be used: the message names the file or
    the field, and the problem."""


@dataclass(frozen=True)
class RobotConfig:
    robot: str
    endpoints: tuple[str, ...]
    zenoh_config: Path | None = None
    arm_node: str = "arm"
    controller: str = "controller"
    cameras: tuple[str, ...] | None = None  # None: whichever cameras publish
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)

    def __post_init__(self) -> None:
        try:
            check_name(self.robot, "robot")
            check_name(self.arm_node, "arm_node")
            check_name(self.controller, "controller")
            for camera in self.cameras or ():
                check_name(camera, "camera")
        except ValueError as error:
            raise RobotConfigError(str(error)) from None
        if isinstance(self.endpoints, str):  # one endpoint given bare would be split into letters
            raise RobotConfigError(f"'endpoints' must be a list, got the string {self.endpoints!r}")
        if not self.endpoints and self.zenoh_config is None:
            raise RobotConfigError(
                "a robot config needs 'endpoints' or a 'zenoh_config' that has them"
            )
        try:
            self.bridge()  # the endpoints and the Zenoh file, checked now rather than at connect
        except BridgeConfigError as error:
            raise RobotConfigError(str(error)) from None

    @property
    def keys(self) -> RobotKeys:
        return RobotKeys(self.robot)

    def bridge(self, extra_connect: tuple[str, ...] = ()) -> BridgeConfig:
        return BridgeConfig(
            connect=(*self.endpoints, *extra_connect), config_file=self.zenoh_config
        )

    def safety(self) -> SafetyConfig:
        return SafetyConfig(workspace=self.workspace)

    @classmethod
    def load(cls, path: Path) -> RobotConfig:
        """Read and check a robot file; ``RobotConfigError`` names the file and the problem."""
        path = Path(path)
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise RobotConfigError(f"robot file {path} does not exist") from None
        except IsADirectoryError:
            raise RobotConfigError(f"robot file {path} is a directory, not a JSON file") from None
        except OSError as error:
            raise RobotConfigError(
                f"robot file {path}: cannot read it: {error.strerror or error}"
            ) from None
        except UnicodeDecodeError:
            raise RobotConfigError(f"robot file {path} is not UTF-8 text") from None
        except json.JSONDecodeError as error:
            raise RobotConfigError(
                f"robot file {path} is not valid JSON ({error.msg} at line {error.lineno}, "
                f"column {error.colno})"
            ) from None
        if not isinstance(raw, dict):
            raise RobotConfigError(f"robot file {path}: the robot config must be a JSON object")
        unknown = set(raw) - _FIELDS
        if unknown:
            raise RobotConfigError(
                f"robot file {path}: unknown field(s) {sorted(unknown)}; known: {sorted(_FIELDS)}"
            )
        if "robot" not in raw:
            raise RobotConfigError(f"robot file {path}: the robot config needs a 'robot' name")
        try:
            zenoh_config = raw.get("zenoh_config")
            if zenoh_config is not None and not isinstance(zenoh_config, str):
                raise RobotConfigError(f"'zenoh_config' must be a path, got {zenoh_config!r}")
            return cls(
                robot=raw["robot"],
                endpoints=_strings(raw.get("endpoints", []), "endpoints"),
                zenoh_config=None if zenoh_config is None else path.parent / zenoh_config,
                arm_node=raw.get("arm_node", "arm"),
                controller=raw.get("controller", "controller"),
                cameras=None if raw.get("cameras") is None else _strings(raw["cameras"], "cameras"),
                workspace=_workspace(raw.get("workspace")),
            )
        except RobotConfigError as error:
            raise RobotConfigError(f"robot file {path}: {error}") from None


def _strings(value: object, name: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise RobotConfigError(f"{name!r} must be a list of strings, got {value!r}")
    return tuple(value)


def _workspace(value: object) -> WorkspaceBox:
    """The ``workspace`` field: absent for the default box, else both corners, 3 finite numbers
    each, lower < upper per axis."""
    if value is None:
        return WorkspaceBox()
    if not isinstance(value, dict):
        raise RobotConfigError(
            f"'workspace' must be an object with 'lower' and 'upper', got {value!r}"
        )
    unknown = set(value) - {"lower", "upper"}
    if unknown:
        raise RobotConfigError(
            f"workspace has unknown field(s) {sorted(unknown)}; it takes 'lower' and 'upper'"
        )
    corners = []
    for corner in ("lower", "upper"):
        if corner not in value:
            raise RobotConfigError(
                f"workspace needs {corner!r}: [x, y, z] metres in the base frame"
            )
        numbers = value[corner]
        if (
            not isinstance(numbers, list)
            or len(numbers) != 3
            or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in numbers
            )
        ):
            raise RobotConfigError(
                f"workspace {corner!r} must be 3 finite numbers [x, y, z] (metres), got {numbers!r}"
            )
        corners.append(tuple(float(v) for v in numbers))
    lower, upper = corners
    if not all(low < high for low, high in zip(lower, upper, strict=True)):
        raise RobotConfigError(
            f"workspace needs lower < upper on every axis, got lower {list(lower)}, "
            f"upper {list(upper)}"
        )
    return WorkspaceBox(lower, upper)
