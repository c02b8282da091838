"""The shipped MJCF: it loads in MuJoCo standalone and inside a scene, with the promised names."""

from __future__ import annotations

import numpy as np
import pytest

from rvaf_robot.assets import robot_description_path
from rvaf_robot.kinematics import ARM_JOINTS

mujoco = pytest.importorskip("mujoco")


def test_description_is_a_file_in_the_package() -> None:
    path = robot_description_path()
    assert path.is_file()
    assert path.parent.name == "assets"


def test_standalone_model_has_arm_gripper_and_tool_site() -> None:
    model = mujoco.MjModel.from_xml_path(str(robot_description_path()))
    joints = [model.joint(i).name for i in range(model.njnt)]
    assert joints == [*ARM_JOINTS, "finger_left", "finger_right"]
    actuators = [model.actuator(i).name for i in range(model.nu)]
    assert actuators == [*ARM_JOINTS, "gripper"]
    assert model.site("tool_center").id >= 0
    assert model.nmesh == 0  # primitives only
    elbow = model.joint("elbow").id
    np.testing.assert_allclose(model.jnt_range[elbow], [-np.pi, np.pi])
    np.testing.assert_allclose(model.tendon_range[0], [0.0, 0.085])
    assert np.all(model.body_gravcomp[model.body("shoulder_link").id :] == 1.0)


def test_tool_frame_axes_at_open_gripper() -> None:
    """z of tool_center points from the flange towards the fingertips; x joins the fingers."""
    model = mujoco.MjModel.from_xml_path(str(robot_description_path()))
    data = mujoco.MjData(model)
    data.qpos[model.joint("finger_left").qposadr[0]] = 0.03
    data.qpos[model.joint("finger_right").qposadr[0]] = 0.03
    mujoco.mj_forward(model, data)
    site = data.site("tool_center")
    R = site.xmat.reshape(3, 3)
    approach = site.xpos - data.site("flange").xpos
    np.testing.assert_allclose(approach / np.linalg.norm(approach), R[:, 2], atol=1e-9)
    left = data.geom("left_pad").xpos - site.xpos
    right = data.geom("right_pad").xpos - site.xpos
    assert left @ R[:, 0] > 0 > right @ R[:, 0]
    np.testing.assert_allclose(left + right, 0.0, atol=1e-9)  # symmetric about the tool centre


def test_included_into_a_scene(tmp_path) -> None:
    scene = tmp_path / "scene.xml"
    scene.write_text(
        f'<mujoco><include file="{robot_description_path()}"/>'
        '<worldbody><geom name="floor" type="plane" size="1 1 0.1"/></worldbody></mujoco>'
    )
    model = mujoco.MjModel.from_xml_path(str(scene))
    assert model.joint("shoulder_pan").id >= 0
    assert model.geom("floor").id >= 0


def test_attached_with_a_prefix_keeps_radians_and_the_coupling() -> None:
    scene = mujoco.MjSpec.from_string(
        '<mujoco><option timestep="0.001" integrator="implicitfast" cone="elliptic" '
        'impratio="10"/><worldbody/></mujoco>'
    )
    robot = mujoco.MjSpec.from_file(str(robot_description_path()))
    scene.worldbody.add_frame(pos=[0.1, 0.0, 0.0]).attach_body(robot.body("base_link"), "ur5e/", "")
    model = scene.compile()
    elbow = model.joint("ur5e/elbow").id
    np.testing.assert_allclose(model.jnt_range[elbow], [-np.pi, np.pi])
    assert model.neq == 1
    assert model.actuator("ur5e/gripper").id >= 0
