<?xml version="1.0" encoding="utf-8"?>
<!--
  sulpes_arm_3dof: a 3-DOF planar shoulder-elbow-wrist upper-limb exoskeleton with the patient's
  arm, in the world x-z plane (x forward, z up, gravity -z), joint axes -y as in sulpes_arm.urdf.
    upper arm: l1 = 0.28 m, m1 = 2.8 kg, lc1 = 0.14 m, I1 = 0.0183 kg m^2
    forearm:   l2 = 0.25 m, m2 = 1.0 kg, lc2 = 0.11 m, I2 = 0.0052 kg m^2
    hand:      l3 = 0.09 m to the handle, m3 = 0.6 kg, lc3 = 0.06 m, I3 = 0.0008 kg m^2
  The planar circle task has two dimensions, so the wrist is redundant; the IK resolves it with a
  posture term.  SEA attributes are documented in docs/urdf.md.  The wrist drive is scaled to
  the hand's small inertia (M33 ~ 0.003 kg m^2): its numbers are those of the elbow drive times
  the inertia ratio of about 0.11, so the wrist loop has the elbow loop's time constants.
-->
<robot name="sulpes_arm_3dof" xmlns:sulpes="urn:sulpes:urdf:1">

  <material name="exo_grey"><color rgba="0.55 0.58 0.62 1"/></material>
  <material name="skin"><color rgba="0.93 0.76 0.62 1"/></material>
  <material name="drive_blue"><color rgba="0.15 0.35 0.75 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.05" length="0.08"/></geometry>
      <material name="drive_blue"/>
    </visual>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0" upper="1.5" effort="200" velocity="3.0"/>
  </joint>

  <link name="upper_arm">
    <inertial>
      <origin xyz="0.14 0 0" rpy="0 0 0"/>
      <mass value="2.8"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.0183" iyz="0" izz="0.0183"/>
    </inertial>
    <visual>
      <origin xyz="0.14 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.035" length="0.28"/></geometry>
      <material name="skin"/>
    </visual>
    <visual>
      <origin xyz="0.28 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.07"/></geometry>
      <material name="drive_blue"/>
    </visual>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.28 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.7" effort="150" velocity="3.0"/>
  </joint>

  <link name="forearm">
    <inertial>
      <origin xyz="0.11 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0007" ixy="0" ixz="0" iyy="0.0052" iyz="0" izz="0.0052"/>
    </inertial>
    <visual>
      <origin xyz="0.125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.25"/></geometry>
      <material name="skin"/>
    </visual>
    <visual>
      <origin xyz="0.25 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.03" length="0.05"/></geometry>
      <material name="drive_blue"/>
    </visual>
  </link>

  <joint name="wrist" type="revolute">
    <parent link="forearm"/>
    <child link="hand"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.2" upper="1.2" effort="20" velocity="3.0"/>
  </joint>

  <link name="hand">
    <inertial>
      <origin xyz="0.06 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0008" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0.045 0 0" rpy="0 0 0"/>
      <geometry><box size="0.09 0.03 0.06"/></geometry>
      <material name="skin"/>
    </visual>
  </link>

  <joint name="handle_joint" type="fixed">
    <parent link="hand"/>
    <child link="handle"/>
    <origin xyz="0.09 0 0" rpy="0 0 0"/>
  </joint>

  <link name="handle">
    <visual>
      <geometry><sphere radius="0.02"/></geometry>
      <material name="exo_grey"/>
    </visual>
  </link>

  <sulpes:sea joint="shoulder" motor_inertia="1.0" motor_damping="0.5"
              stiffness="30" damping="2" torque_limit="200"/>
  <sulpes:sea joint="elbow" motor_inertia="0.8" motor_damping="0.3"
              stiffness="30" damping="2" torque_limit="150"/>
  <sulpes:sea joint="wrist" motor_inertia="0.09" motor_damping="0.034"
              stiffness="3.4" damping="0.23" torque_limit="20"/>

  <sulpes:end_effector frame="handle" xyz="0 0 0"/>
</robot>
