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
silently ignored on a robot).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from rvaf_robot.bridge.keys import RobotKeys, check_name
from rvaf_robot.bridge.session import BridgeConfig
from rvaf_robot.safety import SafetyConfig, WorkspaceBox

_FIELDS = {"robot", "endpoints", "zenoh_config", "arm_node", "controller", "cameras", "workspace"}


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
        check_name(self.robot, "robot")
        check_name(self.arm_node, "arm_node")
        check_name(self.controller, "controller")
        if not self.endpoints and self.zenoh_config is None:
            raise ValueError("a robot config needs 'endpoints' or a 'zenoh_config' that has them")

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
        path = Path(path)
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ValueError(f"{path}: cannot read the robot config: {error}") from error
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: the robot config must be a JSON object")
        unknown = set(raw) - _FIELDS
        if unknown:
            raise ValueError(
                f"{path}: unknown field(s) {sorted(unknown)}; known: {sorted(_FIELDS)}"
            )
        if "robot" not in raw:
            raise ValueError(f"{path}: the robot config needs a 'robot' name")
        try:
            zenoh_config = raw.get("zenoh_config")
            workspace = raw.get("workspace")
            cameras = raw.get("cameras")
            return cls(
                robot=raw["robot"],
                endpoints=tuple(raw.get("endpoints", ())),
                zenoh_config=None if zenoh_config is None else path.parent / zenoh_config,
                arm_node=raw.get("arm_node", "arm"),
                controller=raw.get("controller", "controller"),
                cameras=None if cameras is None else tuple(cameras),
                workspace=(
                    WorkspaceBox(tuple(workspace["lower"]), tuple(workspace["upper"]))
                    if workspace
                    else WorkspaceBox()
                ),
            )
        except (TypeError, ValueError, KeyError) as error:
            raise ValueError(f"{path}: {error}") from error
