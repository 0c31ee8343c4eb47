<?xml version="1.0"?>
<!--
  seeker arm: planar two-link direct-drive arm moving in the horizontal plane.

  Frames: base at the origin, both joint axes along +z, links along +x at q = 0.
  Units: metres, kilograms, kg·m² (inertia about the link's centre of mass), N·m, rad/s.

  link1        aluminium tube 0.30 m, 1.2 kg (outer radius 25 mm, thin wall)
  elbow_motor  frameless direct-drive motor stator + housing, 2.0 kg, at the end of link 1
  link2        aluminium tube 0.45 m, 0.9 kg (outer radius 20 mm, thin wall)
  sensor       M18 inductive proximity sensor, 0.15 kg, at the tip of link 2, axis -z

  Joint effort limits are the drives' peak torques (drivers/config.py: rated torque x
  max_torque_permille / 1000 = 18 N·m shoulder, 9 N·m elbow); velocity limits are
  ArmConfig.max_joint_speed_rad_s. <dynamics damping> is the viscous friction [N·m·s/rad],
  <dynamics friction> the Coulomb friction [N·m]; Pinocchio reads both into
  model.damping / model.friction. The rotor inertia (armature) of each motor is not a
  URDF element: it is ArmConfig.armature_kgm2 and drivers.robot.load_robot writes it into
  model.armature.
-->
<robot name="seeker_arm">
  <link name="base_link"/>

  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="18.0" velocity="8.0"/>
    <dynamics damping="0.05" friction="0.15"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="1.2"/>
      <!-- thin tube: Ixx = m r², Iyy = Izz = m (L²/12 + r²/2) -->
      <inertia ixx="0.00075" ixy="0" ixz="0" iyy="0.009375" iyz="0" izz="0.009375"/>
    </inertial>
  </link>

  <joint name="elbow_motor_mount" type="fixed">
    <parent link="link1"/>
    <child link="elbow_motor"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
  </joint>

  <link name="elbow_motor">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <!-- solid cylinder r = 50 mm, h = 60 mm, axis z -->
      <inertia ixx="0.00185" ixy="0" ixz="0" iyy="0.00185" iyz="0" izz="0.0025"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="9.0" velocity="10.0"/>
    <dynamics damping="0.03" friction="0.08"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.225 0 0" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.00036" ixy="0" ixz="0" iyy="0.0153675" iyz="0" izz="0.0153675"/>
    </inertial>
  </link>

  <joint name="sensor_mount" type="fixed">
    <parent link="link2"/>
    <child link="sensor"/>
    <origin xyz="0.45 0 0" rpy="0 0 0"/>
  </joint>

  <link name="sensor">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.15"/>
      <!-- solid cylinder r = 9 mm, h = 60 mm, axis z -->
      <inertia ixx="0.0000480" ixy="0" ixz="0" iyy="0.0000480" iyz="0" izz="0.000006075"/>
    </inertial>
  </link>
</robot>
