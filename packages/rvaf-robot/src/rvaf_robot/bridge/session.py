"""Opening Zenoh sessions for the bridge, with defaults that let no one in.

Without a configuration file a session runs in peer mode with multicast and gossip scouting
off, so it finds no one by itself; it talks only to the endpoints it is told to listen on or
connect to, by default on loopback (``tcp/127.0.0.1:7447``). The server side of a link (the
arm node, the policy server) listens; clients connect.

With a configuration file (JSON5, Zenoh's own format) the file is used as written: TLS,
mutual TLS, access control and the endpoints all come from it. ``listen``/``connect`` given
here are added on top only when the caller passes them explicitly.
"""

from __future__ import annotations

import json
import socket
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class BridgeConfig:
    """Where a node's Zenoh session listens and connects."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None  # the user's Zenoh configuration (TLS, ACL, …)
    extra: dict[str, object] = field(default_factory=dict)  # JSON5 paths → values, set last

    def __post_init__(self) -> None:
        for endpoint in (*self.listen, *self.connect):
            if not isinstance(endpoint, str) or "/" not in endpoint:
                raise ValueError(
                    f"endpoint {endpoint!r} must look like 'tcp/127.0.0.1:7447' or 'tls/host:port'"
                )
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise FileNotFoundError(f"Zenoh configuration file {self.config_file} does not exist")

    @classmethod
    def server(cls, endpoint: str = DEFAULT_ENDPOINT, **kwargs: object) -> BridgeConfig:
        """A node that others connect to (the arm, the policy server)."""
        return cls(listen=(endpoint,), **kwargs)  # type: ignore[arg-type]

    @classmethod
    def client(cls, endpoint: str = DEFAULT_ENDPOINT, **kwargs: object) -> BridgeConfig:
        """A node that connects to a server."""
        return cls(connect=(endpoint,), **kwargs)  # type: ignore[arg-type]

    def to_zenoh(self) -> zenoh.Config:
        if self.config_file is not None:
            config = zenoh.Config.from_file(str(self.config_file))
        else:
            config = zenoh.Config()
            config.insert_json5("mode", '"peer"')
            config.insert_json5("scouting/multicast/enabled", "false")
            config.insert_json5("scouting/gossip/enabled", "false")
            config.insert_json5("listen/endpoints", "[]")
            config.insert_json5("connect/endpoints", "[]")
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        for path, value in self.extra.items():
            config.insert_json5(path, json.dumps(value))
        return config


def open_session(config: BridgeConfig) -> zenoh.Session:
    """Open a Zenoh session; a bad endpoint or configuration raises ``ConnectionError``."""
    try:
        return zenoh.open(config.to_zenoh())
    except zenoh.ZError as error:
        raise ConnectionError(f"could not open a Zenoh session with {config}: {error}") from error


def free_loopback_endpoint(scheme: str = "tcp") -> str:
    """An endpoint on a loopback port that was free a moment ago (for tests and local runs)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    return f"{scheme}/127.0.0.1:{port}"
