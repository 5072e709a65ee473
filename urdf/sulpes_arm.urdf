<?xml version="1.0" encoding="utf-8"?>
<!--
  sulpes_arm: 2-DOF shoulder-elbow upper-limb exoskeleton with the patient's arm, moving in the
  world x-z plane (x forward, z up, gravity -z).  Numbers follow SPEC section 2:
    l1 = l2 = 0.30 m, lc1 = 0.15 m, lc2 = 0.12 m, m1 = 3.0 kg, m2 = 1.2 kg,
    I1 = 0.0225 kg m^2, I2 = 0.009 kg m^2 (about each link's centre of mass, joint axis).
  Masses and inertias are those of patient arm + exoskeleton link together.

  Conventions: a joint angle is zero with the link pointing forward (+x) and positive towards up
  (+z), so the joint axes are -y.  The elbow angle is relative to the upper arm, flexion positive.

  SEA drives are declared with <sulpes:sea> elements (namespace urn:sulpes:urdf:1, documented in docs/urdf.md).  Parsers that do not know
  the namespace (Pinocchio/urdfdom, yourdfpy, ROS tools) ignore them.  Attributes, all SI and on
  the joint (output) side of any gear:
    joint           name of the actuated joint it drives
    motor_inertia   J_m, motor inertia reflected to the joint side      [kg m^2]   (> 0)
    motor_damping   B_m, motor viscous friction reflected to the joint  [N m s/rad] (>= 0)
    stiffness       K_s, spring stiffness                                [N m/rad]  (> 0)
    damping         B_s, spring damping                                  [N m s/rad] (>= 0)
    torque_limit    motor torque saturation |tau_m| <= limit             [N m]      (> 0)
  <sulpes:end_effector frame="..." xyz="..."/> names the task point: a frame of this file and an
  offset in that frame [m].
-->
<robot name="sulpes_arm" xmlns:sulpes="urn:sulpes:urdf:1">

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
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.0225" iyz="0" izz="0.0225"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.035" length="0.30"/></geometry>
      <material name="skin"/>
    </visual>
    <visual>
      <origin xyz="0.3 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.04" length="0.07"/></geometry>
      <material name="drive_blue"/>
    </visual>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.7" effort="150" velocity="3.0"/>
  </joint>

  <link name="forearm">
    <inertial>
      <origin xyz="0.12 0 0" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.009" iyz="0" izz="0.009"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.30"/></geometry>
      <material name="skin"/>
    </visual>
  </link>

  <joint name="hand_joint" type="fixed">
    <parent link="forearm"/>
    <child link="hand"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
  </joint>

  <link name="hand">
    <visual>
      <geometry><sphere radius="0.03"/></geometry>
      <material name="exo_grey"/>
    </visual>
  </link>

  <!-- SEA drives (SPEC section 2: J_m, B_m assumed; K_s, B_s from the paper).  The torque limits
       are an assumption of this model (the paper states none).  Case 1 never reaches them; in
       case 2 the noise-driven command (std about 50-60 N m, SPEC pitfall 6) touches the
       elbow's limit now and then, and the metrics count those samples. -->
  <sulpes:sea joint="shoulder" motor_inertia="1.0" motor_damping="0.5"
              stiffness="30" damping="2" torque_limit="200"/>
  <sulpes:sea joint="elbow" motor_inertia="0.8" motor_damping="0.3"
              stiffness="30" damping="2" torque_limit="150"/>

  <sulpes:end_effector frame="hand" xyz="0 0 0"/>
</robot>
