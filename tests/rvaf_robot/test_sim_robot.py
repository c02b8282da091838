"""The description in MuJoCo: the position servos track a 200 Hz trajectory, the gripper holds
a block. These prove the gains and the grasp physics that the simulator relies on."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_core.geometry import make_transform
from rvaf_robot.assets import robot_description_path
from rvaf_robot.kinematics import HOME_Q, ArmKinematics
from rvaf_robot.trajectory import JointTrajectory, plan_through_waypoints

mujoco = pytest.importorskip("mujoco")

CONTROL_PERIOD = 1 / 200  # s
TOOL_DOWN = np.diag([1.0, -1.0, -1.0])
OPEN, CLOSED = 0.085, 0.0  # gripper actuator ctrl: target opening in metres
BLOCK = 0.05  # m, edge of the block to grasp


class Robot:
    """A MuJoCo model with the arm at ``q`` and the gripper open, stepped at 200 Hz."""

    def __init__(self, model, q: np.ndarray) -> None:
        self.model, self.data = model, mujoco.MjData(model)
        self.arm = [model.joint(n).qposadr[0] for n in ArmKinematics().joint_names]
        self.data.qpos[self.arm] = q
        for finger in ("finger_left", "finger_right"):
            self.data.qpos[model.joint(finger).qposadr[0]] = OPEN / 2
        self.data.ctrl[:6] = q
        self.data.ctrl[6] = OPEN
        self.substeps = round(CONTROL_PERIOD / model.opt.timestep)
        mujoco.mj_forward(model, self.data)

    def tick(self) -> None:
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)

    def follow(self, trajectory: JointTrajectory, kinematics: ArmKinematics) -> float:
        """Command every sample for one period; the largest tool error (m) against it."""
        worst = 0.0
        for q in trajectory.positions:
            self.data.ctrl[:6] = q
            self.tick()
            reference = kinematics.forward(q)[:3, 3]
            worst = max(worst, float(np.linalg.norm(self.tool() - reference)))
        return worst

    def hold(self, seconds: float) -> None:
        for _ in range(round(seconds / CONTROL_PERIOD)):
            self.tick()

    def tool(self) -> np.ndarray:
        return self.data.site("tool_center").xpos.copy()


@pytest.mark.parametrize(
    ("name", "goal", "bound"),
    [
        # A reach from home down to a tabletop pre-grasp, as the expert commands (tool ≤ 1 m/s).
        ("reach", make_transform(TOOL_DOWN, [-0.5, 0.2, 0.1]), 3e-3),
        # A fast swing across the workspace: pan at 2.5 rad/s, the tool at about 2 m/s.
        ("swing", np.array([1.5, -1.0, 1.2, -1.8, -1.2, 1.0]), 7e-3),
    ],
)
def test_position_servos_track_a_200hz_trajectory(
    kinematics: ArmKinematics, name: str, goal: np.ndarray, bound: float
) -> None:
    model = mujoco.MjModel.from_xml_path(str(robot_description_path()))
    limits = kinematics.joint_limits(acceleration=5.0, jerk=50.0)
    q_goal = kinematics.solve_with_restarts(goal, HOME_Q) if goal.shape == (4, 4) else goal
    trajectory = plan_through_waypoints([HOME_Q, q_goal], limits)
    robot = Robot(model, HOME_Q)
    worst = robot.follow(trajectory, kinematics)
    robot.hold(0.2)
    settled = np.linalg.norm(robot.tool() - kinematics.forward(q_goal)[:3, 3])
    speed = (
        np.max(
            np.linalg.norm(
                np.diff([kinematics.forward(q)[:3, 3] for q in trajectory.positions], axis=0),
                axis=1,
            )
        )
        * 200
    )
    print(
        f"{name}: peak tool speed {speed:.2f} m/s, worst tool error {worst * 1e3:.2f} mm, "
        f"settled {settled * 1e3:.4f} mm"
    )
    assert worst < bound
    assert settled < 1e-4


def test_gripper_grasps_and_lifts_a_block(kinematics: ArmKinematics, tmp_path) -> None:
    block = np.array([-0.5, 0.1, BLOCK / 2])
    scene = tmp_path / "scene.xml"
    scene.write_text(
        f'<mujoco><include file="{robot_description_path()}"/><worldbody>'
        '<geom name="floor" type="plane" size="2 2 0.1"/>'
        f'<body name="block" pos="{block[0]} {block[1]} {block[2]}"><freejoint/>'
        f'<geom type="box" size="{BLOCK / 2} {BLOCK / 2} {BLOCK / 2}" mass="0.1"/></body>'
        "</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_path(str(scene))
    limits = kinematics.joint_limits()
    above = kinematics.solve_with_restarts(
        make_transform(TOOL_DOWN, block + np.array([0.0, 0.0, 0.1])), HOME_Q
    )
    at_block = kinematics.solve(make_transform(TOOL_DOWN, block), above)
    robot = Robot(model, HOME_Q)
    robot.follow(plan_through_waypoints([HOME_Q, above, at_block], limits), kinematics)
    robot.hold(0.2)
    robot.data.ctrl[6] = CLOSED
    robot.hold(0.6)
    opening = robot.data.ten_length[model.tendon("gripper_opening").id]
    assert opening == pytest.approx(BLOCK, abs=3e-3)  # stopped by the block, not closed
    robot.follow(plan_through_waypoints([at_block, above], limits), kinematics)
    robot.hold(0.5)
    lifted = robot.data.body("block").xpos - block
    slip = robot.data.body("block").xpos - robot.tool()
    print(
        f"grasp: opening {opening * 1e3:.2f} mm, lifted {lifted[2] * 1e3:.1f} mm, slip {slip * 1e3}"
    )
    assert lifted[2] == pytest.approx(0.1, abs=0.01)
    assert np.linalg.norm(slip) < 0.01  # still between the pads
