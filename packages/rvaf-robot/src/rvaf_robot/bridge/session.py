"""Opening Zenoh sessions for the bridge, with defaults that let no one in.

Without a configuration file a session runs in peer mode with multicast and gossip scouting
off, so it finds no one by itself; it talks only to the endpoints it is told to listen on or
connect to, by default on loopback (``tcp/127.0.0.1:7447``). The server side of a link (the
arm node, the policy server) listens; clients connect.

With a configuration file (JSON5, Zenoh's own format) the file is used as written: TLS,
mutual TLS, access control and the endpoints all come from it. ``listen``/``connect`` given
here are added on top only when the caller passes them explicitly.

Endpoints and the configuration file are checked when a ``BridgeConfig`` is built, so that a
malformed endpoint ("nonsense", a port above 65535) or an unreadable file is refused there with
its reason (``BridgeConfigError``) instead of as a session that silently reaches no one and a
timeout seconds later.
"""

from __future__ import annotations

import json
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
ENDPOINT_EXAMPLE = "'tcp/127.0.0.1:7447' or 'tls/host:7448'"
# Zenoh's link protocols whose address is host:port, and those whose address is something else
# (a socket path, a device); anything outside both is a typo Zenoh would only log.
_HOST_PORT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_OTHER_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe", "serial", "vsock"})
# A host name or IPv4 address, or an IPv6 address in brackets.
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.\-]+)$")


class BridgeConfigError(ValueError):
    """A bridge configuration that cannot work: a malformed endpoint, an unreadable or invalid
    Zenoh configuration file. The message names the input and the problem."""


def check_endpoint(endpoint: object, *, listen: bool = False) -> str:
    """``endpoint`` if it is a well-formed Zenoh endpoint, else ``BridgeConfigError`` saying why.

    ``<protocol>/<address>[?metadata][#config]``; for tcp, udp, tls, quic and ws the address is
    ``host:port`` with a port in 1..65535 (0 too where it is listened on: any free port).
    """
    if not isinstance(endpoint, str):
        raise BridgeConfigError(f"endpoint {endpoint!r} must be a string like {ENDPOINT_EXAMPLE}")
    protocol, slash, rest = endpoint.partition("/")
    if not slash or not protocol:
        raise BridgeConfigError(
            f"endpoint {endpoint!r} has no '<protocol>/' prefix; it must look like "
            f"{ENDPOINT_EXAMPLE}"
        )
    if protocol not in _HOST_PORT_PROTOCOLS | _OTHER_PROTOCOLS:
        known = sorted(_HOST_PORT_PROTOCOLS | _OTHER_PROTOCOLS)
        raise BridgeConfigError(
            f"endpoint {endpoint!r}: unknown protocol {protocol!r}; Zenoh's are {known}"
        )
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not address:
        raise BridgeConfigError(f"endpoint {endpoint!r} has no address after {protocol + '/'!r}")
    if protocol in _OTHER_PROTOCOLS:
        return endpoint
    host, colon, port = address.rpartition(":")
    if not colon or not _HOST.match(host):
        raise BridgeConfigError(
            f"endpoint {endpoint!r}: the address must be host:port, got {address!r}"
        )
    if not port.isascii() or not port.isdecimal():
        raise BridgeConfigError(f"endpoint {endpoint!r}: port {port!r} is not a number")
    lowest = 0 if listen else 1
    if not lowest <= int(port) <= 65535:
        raise BridgeConfigError(
            f"endpoint {endpoint!r}: port {int(port)} is outside {lowest}..65535"
        )
    return endpoint


@dataclass(frozen=True)
class BridgeConfig:
    """Where a node's Zenoh session listens and connects."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None  # the user's Zenoh configuration (TLS, ACL, …)
    extra: dict[str, object] = field(default_factory=dict)  # JSON5 paths → values, set last

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):
            endpoints = getattr(self, name)
            if isinstance(endpoints, str):  # a bare string would be taken letter by letter
                raise BridgeConfigError(f"{name} must be a tuple of endpoints, got {endpoints!r}")
            object.__setattr__(self, name, tuple(endpoints))
        for endpoint in self.listen:
            check_endpoint(endpoint, listen=True)
        for endpoint in self.connect:
            check_endpoint(endpoint)
        if self.config_file is not None:
            path = Path(self.config_file)
            if not path.is_file():
                raise BridgeConfigError(f"Zenoh configuration file {path} does not exist")
            # Parsed now, so that a broken file is refused here rather than when a node opens
            # its session (for the arm, after its simulator or driver has started).
            try:
                zenoh.Config.from_file(str(path))
            except zenoh.ZError as error:
                raise BridgeConfigError(
                    f"Zenoh configuration file {path} is not valid: {error}"
                ) from None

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
