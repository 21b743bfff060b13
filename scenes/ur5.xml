<!--
  UR5 (CB3) with a suction gripper, written for mjx_ur5 from Universal Robots' published
  DH parameters, masses and centres of mass.

  Frames: every link body sits on the DH frame i-1 and turns about its local z axis (the DH
  joint axis); the child body is placed by Tz(d_i) Tx(a_i) Rx(alpha_i). So the joint angles are
  exactly UR's DH angles (no offsets) and the body chain reproduces UR's forward kinematics.
    d     = 0.089159 0 0 0.10915 0.09465 0.0823
    a     = 0 -0.425 -0.39225 0 0 0
    alpha = pi/2 0 0 pi/2 -pi/2 0
  The physical link offsets along the joint axes (shoulder 0.13585, elbow -0.1197,
  wrist 1 0.093; they sum to d4) are used only to place the collision capsules.
  Inertial positions are UR's link CoMs mapped from DH frame i into the body frame.
  Inertias are solid-cylinder estimates of each link (UR publishes none).

  Joints carry no physics limits (limit constraints cost ~4x in MJX): the hardware range +-2pi
  is the actuators' ctrlrange, and the task's narrower allowable ranges are enforced by the
  environment. Gravity is compensated on every link (gravcomp), as UR's controller does, so
  position servos settle without droop.
-->
<mujoco model="ur5">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="Euler"/>

  <default>
    <default class="ur5">
      <joint axis="0 0 1" armature="0.1"/>
      <geom type="capsule" rgba="0.7 0.7 0.75 1" contype="1" conaffinity="1" group="2"/>
      <site group="4" size="0.01" rgba="1 0.6 0 1"/>
      <default class="big_joint">
        <joint damping="1"/>
        <position kp="2000" kv="150" forcerange="-150 150" ctrlrange="-6.2831853 6.2831853"/>
      </default>
      <default class="wrist_joint">
        <joint damping="0.5"/>
        <position kp="500" kv="20" forcerange="-28 28" ctrlrange="-6.2831853 6.2831853"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="ur5">
      <geom name="base_geom" type="cylinder" size="0.075 0.043" pos="0 0 0.043" rgba="0.2 0.2 0.25 1"/>
      <body name="shoulder_link" gravcomp="1">
        <joint name="shoulder_pan" class="big_joint"/>
        <inertial pos="0 -0.00193 0.06355" mass="3.7" diaginertia="0.0103 0.0103 0.0067"/>
        <geom name="shoulder_geom" size="0.06" fromto="0 0 0.09 0 0 0.12"/>
        <body name="upper_arm_link" pos="0 0 0.089159" quat="0.70710678 0.70710678 0 0" gravcomp="1">
          <joint name="shoulder_lift" class="big_joint"/>
          <inertial pos="-0.2125 0 0.11336" mass="8.393" diaginertia="0.0151 0.134 0.134"/>
          <geom name="upper_arm_geom" size="0.054" fromto="-0.05 0 0.13585 -0.375 0 0.13585"/>
          <body name="forearm_link" pos="-0.425 0 0" gravcomp="1">
            <joint name="elbow" class="big_joint"/>
            <inertial pos="-0.24225 0 0.0265" mass="2.33" diaginertia="0.0024 0.0307 0.0307"/>
            <geom name="forearm_geom" size="0.04" fromto="-0.06 0 0.01615 -0.35 0 0.01615"/>
            <site name="elbow" pos="0 0 0"/>
            <body name="wrist_1_link" pos="-0.39225 0 0" gravcomp="1">
              <joint name="wrist_1" class="wrist_joint"/>
              <inertial pos="0 -0.01634 0.10735" mass="1.219" diaginertia="0.002 0.002 0.001"/>
              <geom name="wrist_1_geom" size="0.037" fromto="0 0 0.06 0 0 0.09"/>
              <body name="wrist_2_link" pos="0 0 0.10915" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                <joint name="wrist_2" class="wrist_joint"/>
                <inertial pos="0 0.01634 0.09285" mass="1.219" diaginertia="0.002 0.002 0.001"/>
                <geom name="wrist_2_geom" size="0.037" fromto="0 0 0.05 0 0 0.075"/>
                <site name="wrist_2" pos="0 0 0"/>
                <body name="wrist_3_link" pos="0 0 0.09465" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                  <joint name="wrist_3" class="wrist_joint"/>
                  <inertial pos="0 0 0.08114" mass="0.1879" diaginertia="0.0001 0.0001 0.0001"/>
                  <geom name="wrist_3_geom" type="cylinder" size="0.038 0.01" pos="0 0 0.0723"/>
                  <site name="flange" pos="0 0 0.0823"/>
                  <body name="suction_gripper" pos="0 0 0.0823" gravcomp="1">
                    <inertial pos="0 0 0.05" mass="0.2" diaginertia="0.0002 0.0002 0.00005"/>
                    <geom name="gripper_body" type="cylinder" size="0.025 0.035" pos="0 0 0.035" rgba="0.15 0.15 0.15 1"/>
                    <geom name="suction_cup" type="cylinder" size="0.012 0.015" pos="0 0 0.085" rgba="0.1 0.4 0.9 1"/>
                    <site name="end_effector" pos="0 0 0.1" rgba="0 1 0 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="base" body2="shoulder_link"/>
    <exclude body1="base" body2="upper_arm_link"/>
    <exclude body1="wrist_1_link" body2="wrist_3_link"/>
    <exclude body1="wrist_1_link" body2="suction_gripper"/>
    <exclude body1="wrist_2_link" body2="suction_gripper"/>
  </contact>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" class="big_joint"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="big_joint"/>
    <position name="elbow" joint="elbow" class="big_joint"/>
    <position name="wrist_1" joint="wrist_1" class="wrist_joint"/>
    <position name="wrist_2" joint="wrist_2" class="wrist_joint"/>
    <position name="wrist_3" joint="wrist_3" class="wrist_joint"/>
  </actuator>
</mujoco>
