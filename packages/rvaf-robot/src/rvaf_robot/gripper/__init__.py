"""The CAN gripper driver: protocol, driver and a simulated device.

* :class:`CanGripper`: the driver (python-can), positions in metres;
* :class:`GripperProtocol`: the pluggable protocol layer; :class:`RvafGripperProtocol` the
  protocol of ``rvaf_robot/assets/gripper.dbc`` (see the package README, "CAN gripper protocol");
* :class:`SimulatedGripperDevice`: a gripper simulated on python-can's ``virtual`` bus or vcan.

cantools is not needed at runtime: the protocol is encoded with :mod:`struct`.
"""

from rvaf_robot.gripper.codes import CommandCode, FaultCode
from rvaf_robot.gripper.dbc import DBC_NODE_ID, gripper_dbc_path
from rvaf_robot.gripper.driver import CanGripper
from rvaf_robot.gripper.errors import (
    GripperConnectionError,
    GripperError,
    GripperFaultError,
    GripperProtocolError,
    GripperTimeoutError,
)
from rvaf_robot.gripper.limits import (
    DEFAULT_FORCE_N,
    DEFAULT_SPEED_M_S,
    MAX_FORCE_N,
    MAX_POSITION_M,
    MAX_SPEED_M_S,
    MIN_FORCE_N,
    MIN_POSITION_M,
    MIN_SPEED_M_S,
)
from rvaf_robot.gripper.messages import CanFrame, CanGripperCommand, FaultReport, StatusReport
from rvaf_robot.gripper.protocol import GripperProtocol
from rvaf_robot.gripper.rvaf_protocol import RvafGripperProtocol
from rvaf_robot.gripper.simulated import SimulatedGripperDevice
from rvaf_robot.gripper.simulated_fingers import SimulatedFingers
from rvaf_robot.gripper.stats import GripperStats
from rvaf_robot.gripper.status import GripperStatus

__all__ = [
    "DBC_NODE_ID",
    "DEFAULT_FORCE_N",
    "DEFAULT_SPEED_M_S",
    "MAX_FORCE_N",
    "MAX_POSITION_M",
    "MAX_SPEED_M_S",
    "MIN_FORCE_N",
    "MIN_POSITION_M",
    "MIN_SPEED_M_S",
    "CanFrame",
    "CanGripper",
    "CanGripperCommand",
    "CommandCode",
    "FaultCode",
    "FaultReport",
    "GripperConnectionError",
    "GripperError",
    "GripperFaultError",
    "GripperProtocol",
    "GripperProtocolError",
    "GripperStats",
    "GripperStatus",
    "GripperTimeoutError",
    "RvafGripperProtocol",
    "SimulatedFingers",
    "SimulatedGripperDevice",
    "StatusReport",
    "gripper_dbc_path",
]
