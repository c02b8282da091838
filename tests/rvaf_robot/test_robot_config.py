"""The robot file and the bridge configuration refuse bad input where they are built, with the
input and the reason, rather than later as a traceback or a session that reaches no one."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from rvaf_robot.bridge.session import BridgeConfig, BridgeConfigError, check_endpoint
from rvaf_robot.robot_config import RobotConfig, RobotConfigError

# ------------------------------------------------------------------------------- endpoints


@pytest.mark.parametrize(
    ("endpoint", "message"),
    [
        ("nonsense", "endpoint 'nonsense' has no '<protocol>/' prefix"),
        ("tcp/127.0.0.1:99999", "port 99999 is outside 1..65535"),
        ("tcp/127.0.0.1:0", "port 0 is outside 1..65535"),
        ("tcp/127.0.0.1:port", "port 'port' is not a number"),
        ("tcp/127.0.0.1", "the address must be host:port, got '127.0.0.1'"),
        ("tcp/", "has no address after 'tcp/'"),
        ("tpc/127.0.0.1:7447", "unknown protocol 'tpc'"),
        ("tcp/my host:7447", "the address must be host:port"),
    ],
)
def test_a_malformed_endpoint_is_refused_with_the_reason(endpoint: str, message: str) -> None:
    with pytest.raises(BridgeConfigError, match=re.escape(message)):
        BridgeConfig.client(endpoint)


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "tls/localhost:7448",
        "tcp/[::1]:7447",
        "udp/10.0.0.2:7447?rel=0",
        "quic/robot.lab:443#iface=eth0",
        "unixsock-stream//tmp/rvaf.sock",
    ],
)
def test_well_formed_endpoints_are_accepted(endpoint: str) -> None:
    assert BridgeConfig.client(endpoint).connect == (endpoint,)


def test_port_zero_is_only_for_listening() -> None:
    assert check_endpoint("tcp/127.0.0.1:0", listen=True) == "tcp/127.0.0.1:0"
    assert BridgeConfig.server("tcp/127.0.0.1:0").listen == ("tcp/127.0.0.1:0",)
    with pytest.raises(BridgeConfigError, match="port 0"):
        BridgeConfig.client("tcp/127.0.0.1:0")


def test_a_bare_string_is_not_taken_letter_by_letter() -> None:
    with pytest.raises(BridgeConfigError, match="must be a tuple of endpoints"):
        BridgeConfig(connect="tcp/127.0.0.1:7447")  # type: ignore[arg-type]


def test_a_missing_or_invalid_zenoh_file_is_refused_when_the_config_is_built(
    tmp_path: Path,
) -> None:
    with pytest.raises(BridgeConfigError, match=r"Zenoh configuration file .*nosuch\.json5"):
        BridgeConfig(config_file=tmp_path / "nosuch.json5")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(BridgeConfigError, match=r"broken\.json5 is not valid"):
        BridgeConfig(config_file=broken)


# ------------------------------------------------------------------------------ robot file


def _robot_file(tmp_path: Path, content: object) -> Path:
    path = tmp_path / "robot.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


GOOD = {"robot": "lab-arm", "endpoints": ["tcp/127.0.0.1:7447"], "cameras": ["front"]}


def test_a_good_robot_file_loads(tmp_path: Path) -> None:
    workspace = {"lower": [-0.1, -0.5, 0.0], "upper": [0.8, 0.5, 0.7]}
    config = RobotConfig.load(_robot_file(tmp_path, {**GOOD, "workspace": workspace}))
    assert config.endpoints == ("tcp/127.0.0.1:7447",)
    assert config.cameras == ("front",)
    assert config.workspace.lower == (-0.1, -0.5, 0.0)
    assert config.workspace.upper == (0.8, 0.5, 0.7)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        # the case: today's message was just 'upper'
        ({**GOOD, "workspace": {"lower": [0, 0, 0]}}, "workspace needs 'upper'"),
        ({**GOOD, "workspace": {"upper": [1, 1, 1]}}, "workspace needs 'lower'"),
        ({**GOOD, "workspace": {"lower": [0, 0], "upper": [1, 1, 1]}}, "'lower' must be 3 finite"),
        ({**GOOD, "workspace": {"lower": [0, 0, 0], "upper": [1, 1, 1e999]}}, "'upper' must be 3"),
        ({**GOOD, "workspace": {"lower": [0, 0, 0], "upper": [1, -1, 1]}}, "lower < upper"),
        ({**GOOD, "workspace": {"lower": [0, 0, 0], "upper": [1, 1, 1], "z": 2}}, "unknown field"),
        ({**GOOD, "workspace": [0, 0, 0]}, "'workspace' must be an object"),
        ({**GOOD, "endpoints": ["tcp/127.0.0.1:99999"]}, "port 99999 is outside 1..65535"),
        ({**GOOD, "endpoints": ["nonsense"]}, "'nonsense' has no '<protocol>/' prefix"),
        ({**GOOD, "endpoints": "tcp/127.0.0.1:7447"}, "'endpoints' must be a list of strings"),
        ({**GOOD, "zenoh_config": "missing.json5"}, r"Zenoh configuration file .*missing\.json5"),
        ({**GOOD, "zenoh_config": 3}, "'zenoh_config' must be a path"),
        ({**GOOD, "cameras": ["front/left"]}, "camera 'front/left' must be a non-empty name"),
        ({**GOOD, "cameras": "front"}, "'cameras' must be a list of strings"),
        ({**GOOD, "controler": "me"}, r"unknown field\(s\) \['controler'\]"),
        ({"endpoints": ["tcp/127.0.0.1:7447"]}, "needs a 'robot' name"),
        ({"robot": "lab-arm"}, "needs 'endpoints' or a 'zenoh_config'"),
        ({**GOOD, "robot": "lab arm"}, "robot 'lab arm' must be a non-empty name"),
        ([GOOD], "must be a JSON object"),
        ("{not json", r"is not valid JSON \(Expecting property name"),
    ],
)
def test_a_bad_robot_file_is_refused_naming_the_file_and_the_problem(
    tmp_path: Path, content: object, message: str
) -> None:
    path = _robot_file(tmp_path, content)
    with pytest.raises(RobotConfigError, match=message) as error:
        RobotConfig.load(path)
    assert str(error.value).startswith(f"robot file {path}")


def test_a_missing_robot_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(RobotConfigError, match=r"robot file .*nosuch\.json does not exist"):
        RobotConfig.load(tmp_path / "nosuch.json")
    with pytest.raises(RobotConfigError, match="is a directory"):
        RobotConfig.load(tmp_path)


def test_the_zenoh_file_is_found_beside_the_robot_file(tmp_path: Path) -> None:
    (tmp_path / "client.json5").write_text('{ mode: "client" }')
    config = RobotConfig.load(_robot_file(tmp_path, {**GOOD, "zenoh_config": "client.json5"}))
    assert config.zenoh_config == tmp_path / "client.json5"


def test_a_robot_config_built_in_code_is_checked_too() -> None:
    with pytest.raises(RobotConfigError, match="port 99999"):
        RobotConfig(robot="sim", endpoints=("tcp/127.0.0.1:99999",))
