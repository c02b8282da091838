<!--
  A UR5e-like 6-DoF arm with a parallel-jaw gripper, from primitive geoms only.

  Kinematics: the UR5e's published standard DH parameters
    d1 = 0.1625, a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 (metres),
    alpha = (pi/2, 0, 0, pi/2, -pi/2, 0).
  Every arm body's frame is the DH frame in which its joint axis is +z, so a child's pos/quat is
  Tz(d) Tx(a) Rx(alpha) of the parent's row (quat "1 1 0 0" = Rx(+90deg), "1 -1 0 0" = Rx(-90deg)).
  At q = 0 the arm stretches along the base's -x axis (the DH base frame, which is the UR
  controller's base frame turned 180deg about z).

  Frames: the base is at the origin of the including frame, z up, metres. The site
  `tool_center` lies midway between the finger pads, 0.135 m out of the flange: its z axis points
  out of the flange (the approach direction), its x axis is the line along which the fingers
  move (the left finger on +x), y = z cross x.

  Gripper: two fingers on slide joints, each 0..0.0425 m from the centre line, kept symmetric by a
  joint equality. The fixed tendon `gripper_opening` is the sum of both slides, i.e. the distance
  between the pads in metres (0 = closed, 0.085 = open, like a Robotiq 2F-85 stroke). The
  actuator `gripper` is a position actuator on that tendon: ctrl = target opening in metres; its
  force (at most 60 N, applied to each finger) is the grip force.

  Arm actuators: one position actuator per joint, named like the joint, ctrl in radians,
  torque limited like the UR5e (150 N m shoulder/elbow, 28 N m wrists). Gains are stiff so that
  a 200 Hz setpoint stream is tracked closely; the damping term makes the joint trail its
  setpoint by kv/kp = 5 ms (one 200 Hz period) times its velocity, so a controller that wants
  no lag sends the sample one period ahead. Armature stands for the reflected rotor inertia of
  the gearboxes and keeps the stiff servos stable at the 1 ms time step, also under explicit
  Euler, where the damping term is explicit: with 0.3 on the big joints, some folded poses
  chattered at the step's period (0.14 rad/s read at a standing tool), 0.6 leaves a margin.
  Gravity of every robot body is compensated (gravcomp = 1), as a real arm's controller does.

  Joint velocity limits (rad/s, joint order) are in the custom numeric `arm_velocity_limits`;
  MJCF has no joint velocity attribute. rvaf_robot.kinematics reads them from this file.

  Using it in a bigger scene: `<include file=".../ur5e_gripper.xml"/>` inside the scene's
  <mujoco> element (names then stay as they are: joints shoulder_pan ... wrist_3, finger_left,
  finger_right; actuators the same names plus `gripper`; body `base_link` and its subtree), or
  MjSpec: `scene.worldbody.add_frame().attach_body(robot.body("base_link"), "ur5e/", "")`
  to prefix every name. The <option> below is what the stiff servos need (1 ms step,
  implicitfast integrator, elliptic cones with impratio 10 for grasping); an including scene
  should set the same values (MjSpec.attach warns when the parent's differ). <compiler
  angle="radian"> applies to a scene that <include>s this file.
  Collision classes: robot geoms have contype 0, conaffinity 1: they collide with the default
  geoms of a scene (contype = conaffinity = 1) but not with each other.
-->
<mujoco model="ur5e_gripper">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <default class="ur5e">
      <joint type="hinge" axis="0 0 1" armature="0.1" damping="1" limited="true"/>
      <geom contype="0" conaffinity="1" group="1" density="0" rgba="0.7 0.72 0.75 1"/>
      <position ctrllimited="true" forcelimited="true"/>
      <default class="ur5e_big">
        <joint armature="0.6" range="-6.283185307179586 6.283185307179586"/>
        <position kp="200000" kv="1000" ctrlrange="-6.283185307179586 6.283185307179586"
                  forcerange="-150 150"/>
      </default>
      <default class="ur5e_wrist">
        <joint range="-6.283185307179586 6.283185307179586"/>
        <position kp="30000" kv="150" ctrlrange="-6.283185307179586 6.283185307179586"
                  forcerange="-28 28"/>
      </default>
      <default class="ur5e_finger">
        <joint type="slide" axis="1 0 0" range="0 0.0425" armature="0.01" damping="200"/>
        <geom rgba="0.15 0.15 0.15 1"/>
        <default class="ur5e_pad">
          <geom condim="4" friction="1.5 0.02 0.001" solref="0.004 1" solimp="0.95 0.99 0.001"
                rgba="0.3 0.3 0.32 1"/>
        </default>
      </default>
    </default>
  </default>

  <custom>
    <numeric name="arm_velocity_limits" size="6"
             data="3.14159 3.14159 3.14159 3.14159 3.14159 3.14159"/>
  </custom>

  <worldbody>
    <body name="base_link" childclass="ur5e">
      <inertial pos="0 0 0.04" mass="4.0" diaginertia="0.0061 0.0061 0.0056"/>
      <geom name="base_geom" type="cylinder" fromto="0 0 0 0 0 0.09" size="0.075"/>

      <body name="shoulder_link" gravcomp="1">
        <inertial pos="0 -0.02 0.14" mass="3.7" diaginertia="0.0103 0.0103 0.0067"/>
        <joint name="shoulder_pan" class="ur5e_big"/>
        <geom type="cylinder" fromto="0 0 0.09 0 0 0.2" size="0.06"/>
        <geom type="cylinder" fromto="0 0.06 0.1625 0 -0.19 0.1625" size="0.06"/>

        <body name="upper_arm_link" pos="0 0 0.1625" quat="1 1 0 0" gravcomp="1">
          <inertial pos="-0.2125 0 0.138" mass="8.4" diaginertia="0.0105 0.1317 0.1317"/>
          <joint name="shoulder_lift" class="ur5e_big"/>
          <geom type="capsule" fromto="-0.03 0 0.138 -0.395 0 0.138" size="0.05"/>
          <geom type="cylinder" fromto="-0.425 0 0.19 -0.425 0 -0.04" size="0.05"/>

          <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
            <inertial pos="-0.196 0 0.007" mass="2.3" diaginertia="0.0018 0.0304 0.0304"/>
            <joint name="elbow" class="ur5e_big" range="-3.141592653589793 3.141592653589793"/>
            <geom type="capsule" fromto="-0.04 0 0.007 -0.36 0 0.007" size="0.04"/>
            <geom type="cylinder" fromto="-0.3922 0 -0.04 -0.3922 0 0.09" size="0.04"/>

            <body name="wrist_1_link" pos="-0.3922 0 0" gravcomp="1">
              <inertial pos="0 0 0.12" mass="1.2" diaginertia="0.0025 0.0025 0.0012"/>
              <joint name="wrist_1" class="ur5e_wrist"/>
              <geom type="cylinder" fromto="0 0 0.09 0 0 0.1733" size="0.045"/>

              <body name="wrist_2_link" pos="0 0 0.1333" quat="1 1 0 0" gravcomp="1">
                <inertial pos="0 0 0.09" mass="1.2" diaginertia="0.0025 0.0025 0.0012"/>
                <joint name="wrist_2" class="ur5e_wrist"/>
                <geom type="cylinder" fromto="0 0 0.045 0 0 0.14" size="0.045"/>

                <body name="wrist_3_link" pos="0 0 0.0997" quat="1 -1 0 0" gravcomp="1">
                  <inertial pos="0 0 0.08" mass="0.25" diaginertia="0.0002 0.0002 0.0002"/>
                  <joint name="wrist_3" class="ur5e_wrist"/>
                  <geom type="cylinder" fromto="0 0 0.045 0 0 0.0996" size="0.04"/>
                  <site name="flange" pos="0 0 0.0996" size="0.005" group="3"/>

                  <body name="gripper_base" pos="0 0 0.0996" gravcomp="1">
                    <inertial pos="0 0 0.05" mass="0.9" diaginertia="0.00064 0.00128 0.00118"/>
                    <geom type="cylinder" fromto="0 0 0 0 0 0.02" size="0.038"/>
                    <geom name="palm" type="box" pos="0 0 0.055" size="0.055 0.03 0.035"/>
                    <site name="tool_center" pos="0 0 0.135" size="0.006" group="3"
                          rgba="1 0 0 1"/>

                    <body name="left_finger" pos="0 0 0.09" gravcomp="1">
                      <inertial pos="0.01 0 0.035" mass="0.05" diaginertia="2e-5 2e-5 5e-6"/>
                      <joint name="finger_left" class="ur5e_finger"/>
                      <geom class="ur5e_finger" type="box" pos="0.014 0 0.03"
                            size="0.006 0.012 0.03"/>
                      <geom name="left_pad" class="ur5e_pad" type="box" pos="0.004 0 0.045"
                            size="0.004 0.011 0.018"/>
                    </body>

                    <!-- The same finger turned half a turn about z: its +x slides along -x. -->
                    <body name="right_finger" pos="0 0 0.09" quat="0 0 0 1" gravcomp="1">
                      <inertial pos="0.01 0 0.035" mass="0.05" diaginertia="2e-5 2e-5 5e-6"/>
                      <joint name="finger_right" class="ur5e_finger"/>
                      <geom class="ur5e_finger" type="box" pos="0.014 0 0.03"
                            size="0.006 0.012 0.03"/>
                      <geom name="right_pad" class="ur5e_pad" type="box" pos="0.004 0 0.045"
                            size="0.004 0.011 0.018"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <fixed name="gripper_opening" limited="true" range="0 0.085">
      <joint joint="finger_left" coef="1"/>
      <joint joint="finger_right" coef="1"/>
    </fixed>
  </tendon>

  <equality>
    <joint name="fingers_coupled" joint1="finger_right" joint2="finger_left"
           polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" class="ur5e_big"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="ur5e_big"/>
    <position name="elbow" joint="elbow" class="ur5e_big"
              ctrlrange="-3.141592653589793 3.141592653589793"/>
    <position name="wrist_1" joint="wrist_1" class="ur5e_wrist"/>
    <position name="wrist_2" joint="wrist_2" class="ur5e_wrist"/>
    <position name="wrist_3" joint="wrist_3" class="ur5e_wrist"/>
    <position name="gripper" tendon="gripper_opening" class="ur5e" kp="2000"
              ctrlrange="0 0.085" forcerange="-60 60"/>
  </actuator>
</mujoco>
