"""Mutual TLS through the documented example configurations (docs/examples/zenoh-tls).

The example JSON5 files are the single source: the test reads them, points their placeholder
certificate paths (``"certs/…"``) at certificates it makes with the ``openssl`` CLI, and moves
the example port (``localhost:7448``) to a free one. It then shows that

- a client with a certificate signed by the example CA gets data through;
- a client whose certificate is signed by another CA is refused (it trusts the right CA, so
  only the server's mTLS check can be what stops it);
- a plain ``tcp`` client cannot talk to the TLS listener.
"""

from __future__ import annotations

import itertools
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session

EXAMPLES = Path(__file__).resolve().parents[3] / "docs" / "examples" / "zenoh-tls"
CERT_PLACEHOLDER = '"certs/'
PORT_PLACEHOLDER = "localhost:7448"

pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None, reason="the openssl CLI is needed to make test certificates"
)

_keys = itertools.count()


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def _make_ca(directory: Path, name: str) -> None:
    """``ca.key`` and the self-signed ``ca.pem`` in ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", f"/CN={name}",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        cwd=directory,
    )  # fmt: skip


def _make_cert(directory: Path, ca_directory: Path, name: str) -> None:
    """``{name}.key`` and ``{name}.pem`` in ``directory``, signed by the CA in ``ca_directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"{name}.ext").write_text(
        "basicConstraints=critical,CA:FALSE\n"
        "keyUsage=critical,digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
        "subjectAltName=DNS:localhost,IP:127.0.0.1\n"
    )
    _openssl(
        "req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
        "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN=rvaf-{name}",
        cwd=directory,
    )  # fmt: skip
    _openssl(
        "x509", "-req", "-in", f"{name}.csr", "-days", "2",
        "-CA", str(ca_directory / "ca.pem"), "-CAkey", str(ca_directory / "ca.key"),
        "-CAcreateserial", "-extfile", f"{name}.ext", "-out", f"{name}.pem",
        cwd=directory,
    )  # fmt: skip


def _config_from_example(example: str, cert_dir: Path, port: int, out: Path) -> Path:
    """The example file with its certificate directory and port replaced."""
    text = (EXAMPLES / example).read_text()
    assert CERT_PLACEHOLDER in text, f"{example} no longer uses {CERT_PLACEHOLDER}… paths"
    assert PORT_PLACEHOLDER in text, f"{example} no longer uses {PORT_PLACEHOLDER}"
    text = text.replace(CERT_PLACEHOLDER, f'"{cert_dir.as_posix()}/')
    text = text.replace(PORT_PLACEHOLDER, f"localhost:{port}")
    out.write_text(text)
    return out


class _Server:
    def __init__(self, session: zenoh.Session, port: int, trusted: Path, rogue: Path) -> None:
        self.session = session
        self.port = port
        self.trusted_client = trusted
        self.rogue_client = rogue


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[_Server]:
    root = tmp_path_factory.mktemp("tls")
    certs = root / "certs"
    _make_ca(certs, "rvaf test CA")
    _make_cert(certs, certs, "server")
    _make_cert(certs, certs, "client")

    # The rogue client trusts the real CA (so it accepts the server) but shows a certificate
    # from a CA of its own: only the server's mTLS check can turn it away.
    rogue_ca, rogue = root / "rogue-ca", root / "rogue"
    _make_ca(rogue_ca, "rogue CA")
    _make_cert(rogue, rogue_ca, "client")
    shutil.copy(certs / "ca.pem", rogue / "ca.pem")

    port = int(free_loopback_endpoint().rsplit(":", 1)[1])
    server_config = _config_from_example("server.json5", certs, port, root / "server.json5")
    trusted = _config_from_example("client.json5", certs, port, root / "client.json5")
    rogue_config = _config_from_example("client.json5", rogue, port, root / "rogue.json5")

    session = open_session(BridgeConfig(config_file=server_config))
    try:
        yield _Server(session, port, trusted, rogue_config)
    finally:
        session.close()


def _delivers(server: _Server, client: BridgeConfig, within_s: float) -> bool:
    """Whether a put from a session opened with ``client`` reaches the server in time."""
    key = f"rvaf/test/tls/{next(_keys)}"
    arrived = threading.Event()
    subscriber = server.session.declare_subscriber(key, lambda _sample: arrived.set())
    try:
        session = open_session(client)
        try:
            deadline = time.monotonic() + within_s
            while time.monotonic() < deadline:
                session.put(key, b"ping")
                if arrived.wait(0.05):
                    return True
            return False
        finally:
            session.close()
    finally:
        subscriber.undeclare()


def test_trusted_client_round_trip_over_tls(server: _Server) -> None:
    client = BridgeConfig(config_file=server.trusted_client)
    assert _delivers(server, client, within_s=5.0)


def test_client_with_certificate_from_another_ca_is_refused(server: _Server) -> None:
    assert not _delivers(server, BridgeConfig(config_file=server.rogue_client), within_s=1.0)
    assert not server.session.info.peers_zid()
    # The listener was up all along: a trusted client still gets through.
    assert _delivers(server, BridgeConfig(config_file=server.trusted_client), within_s=5.0)


def test_plain_tcp_client_cannot_reach_the_tls_listener(server: _Server) -> None:
    plain = BridgeConfig.client(f"tcp/127.0.0.1:{server.port}")
    assert not _delivers(server, plain, within_s=1.0)
    assert not server.session.info.peers_zid()
    assert _delivers(server, BridgeConfig(config_file=server.trusted_client), within_s=5.0)
