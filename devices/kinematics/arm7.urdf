<?xml version="1.0"?>
<!--
  arm7: a generic 7-DoF anthropomorphic arm for dexloop's simulated rig.

  It is not a model of any product: a spherical shoulder (yaw, pitch, roll), an elbow (pitch) and a
  spherical wrist (yaw, pitch, roll), with a 0.30 m upper arm, a 0.28 m forearm and 0.10 m from the
  wrist centre to the flange where the hand is mounted. Only the kinematics are described; there is
  no inertia or geometry.

  Frames: base_link sits at the shoulder centre, +x forward, +y left, +z up. At zero position the arm
  points straight forward along +x and every joint frame is aligned with base_link.
    shoulder_yaw    about +z   swings the arm left (+) / right (-)
    shoulder_pitch  about +y   lowers (+) / raises (-) the arm
    shoulder_roll   about +x   turns the upper arm about its own axis
    elbow_pitch     about -y   bends the forearm upwards, 0 = straight (a singularity)
    wrist_yaw       about +z   (forearm frame)
    wrist_pitch     about +y   (singular at +-pi/2, kept out of range)
    wrist_roll      about +x   turns the flange about its own axis
  The same file serves both arms; their mounts in the world are in the rig file (devices/sim.toml).
  Limits (rad) are typical of human-scale collaborative arms.
-->
<robot name="arm7">
  <link name="base_link"/>
  <link name="shoulder_yaw_link"/>
  <link name="shoulder_pitch_link"/>
  <link name="upper_arm_link"/>
  <link name="forearm_link"/>
  <link name="wrist_yaw_link"/>
  <link name="wrist_pitch_link"/>
  <link name="wrist_roll_link"/>
  <link name="flange"/>

  <joint name="shoulder_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_yaw_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.57" upper="1.57" effort="60" velocity="2.0"/>
  </joint>

  <joint name="shoulder_pitch" type="revolute">
    <parent link="shoulder_yaw_link"/>
    <child link="shoulder_pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="1.57" effort="60" velocity="2.0"/>
  </joint>

  <joint name="shoulder_roll" type="revolute">
    <parent link="shoulder_pitch_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.57" upper="1.57" effort="40" velocity="2.5"/>
  </joint>

  <!-- Upper arm: 0.30 m from the shoulder centre to the elbow. -->
  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0.30 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.5" effort="40" velocity="2.5"/>
  </joint>

  <!-- Forearm: 0.28 m from the elbow to the wrist centre. -->
  <joint name="wrist_yaw" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_yaw_link"/>
    <origin xyz="0.28 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.2" effort="15" velocity="3.0"/>
  </joint>

  <joint name="wrist_pitch" type="revolute">
    <parent link="wrist_yaw_link"/>
    <child link="wrist_pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.3" upper="1.3" effort="15" velocity="3.0"/>
  </joint>

  <joint name="wrist_roll" type="revolute">
    <parent link="wrist_pitch_link"/>
    <child link="wrist_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.8" upper="2.8" effort="10" velocity="3.5"/>
  </joint>

  <!-- Wrist centre to the tool flange where the hand is mounted. -->
  <joint name="flange_joint" type="fixed">
    <parent link="wrist_roll_link"/>
    <child link="flange"/>
    <origin xyz="0.10 0 0" rpy="0 0 0"/>
  </joint>
</robot>
