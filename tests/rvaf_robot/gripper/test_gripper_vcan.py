"""The same driver and simulated device on a SocketCAN vcan interface, where one exists.

Set one up with ``sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0``; the test
is skipped otherwise (CI machines and containers usually have none).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from rvaf_robot.gripper import CanGripper, FaultCode, SimulatedGripperDevice

VCAN = "vcan0"

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or not Path(f"/sys/class/net/{VCAN}").exists(),
    reason=f"no SocketCAN interface {VCAN}",
)


def test_move_and_grasp_over_vcan() -> None:
    # node 99: unlikely to meet another test's traffic on the shared interface
    with (
        SimulatedGripperDevice(VCAN, "socketcan", node_id=99) as device,
        CanGripper(VCAN, "socketcan", node_id=99, response_timeout=1.0) as gripper,
    ):
        gripper.move_to(0.04, speed_m_s=0.15)
        assert gripper.wait_until_still().position_m == pytest.approx(0.04, abs=1e-4)
        device.obstacle_width_m = 0.02
        grasped = gripper.grasp(force_n=50.0, speed_m_s=0.15)
        assert grasped.fault is FaultCode.OBSTRUCTED
        assert grasped.position_m == pytest.approx(0.02, abs=1e-4)
