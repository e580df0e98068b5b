<?xml version="1.0"?>
<!--
  hand20: a generic 20-DoF right hand for dexloop's simulated rig, human-sized (about 20 cm from the
  wrist to the middle fingertip). It carries the published Wuji hand joint names, index order and
  limits (rad); its link lengths are plausible human proportions, not a model of the product.

  Hand frame (link `palm`): origin at the wrist centre, +z from the wrist towards the fingertips,
  +x out of the palm (the side the fingers flex towards), +y towards the thumb. The left hand is the
  mirror image of this one across the x-z plane (y negated); joint angles mean the same on both.

  Joint names finger{1..5}_joint{1..4}; finger1 is the thumb.
    fingers 2-5 (index, middle, ring, little):
      joint1  MCP flexion       about +y, + flexes towards the palm      -0.16 .. 1.56
      joint2  MCP abduction     about -x, + tilts towards the thumb      -0.37 .. 0.37
      joint3  PIP flexion       about +y                                 -0.48 .. 1.55
      joint4  DIP flexion       about +y                                 -0.47 .. 1.57
      In the tree the MCP is abduction (joint2) first, then flexion (joint1), at the same point.
    thumb (finger1), in its own frame (z along the thumb, x towards the palm side):
      joint1  CMC abduction     about +y, + lifts the thumb off the palm  0.0475 .. 1.6033
      joint2  CMC flexion       about +x, + swings it across the palm   -0.1387 .. 0.9324
      joint3  MCP flexion       about +x                                -0.4642 .. 1.5623
      joint4  IP flexion        about +x                                -0.4699 .. 1.5568
  Each finger hangs off a fixed `finger{n}_base` link at the carpus and ends in a fixed
  `finger{n}_tip` link at the fingertip.
-->
<robot name="hand20">
  <link name="palm"/>

  <!-- finger1: thumb. Metacarpal 0.045 m, proximal phalanx 0.032 m, distal phalanx 0.027 m. -->
  <link name="finger1_base"/>
  <link name="finger1_cmc"/>
  <link name="finger1_metacarpal"/>
  <link name="finger1_proximal"/>
  <link name="finger1_distal"/>
  <link name="finger1_tip"/>
  <joint name="finger1_base_joint" type="fixed">
    <parent link="palm"/>
    <child link="finger1_base"/>
    <origin xyz="0.01 0.012 0.012" rpy="0 0 0"/>
  </joint>
  <!-- CMC: the thumb frame is turned 0.6 rad about x so that it points radially and distally -->
  <joint name="finger1_joint1" type="revolute">
    <parent link="finger1_base"/>
    <child link="finger1_cmc"/>
    <origin xyz="0.008 0.016 0.016" rpy="-0.6 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0475" upper="1.6033" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger1_joint2" type="revolute">
    <parent link="finger1_cmc"/>
    <child link="finger1_metacarpal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.1387" upper="0.9324" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger1_joint3" type="revolute">
    <parent link="finger1_metacarpal"/>
    <child link="finger1_proximal"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.4642" upper="1.5623" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger1_joint4" type="revolute">
    <parent link="finger1_proximal"/>
    <child link="finger1_distal"/>
    <origin xyz="0 0 0.032" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.4699" upper="1.5568" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger1_tip_joint" type="fixed">
    <parent link="finger1_distal"/>
    <child link="finger1_tip"/>
    <origin xyz="0 0 0.027" rpy="0 0 0"/>
  </joint>

  <!-- finger2: index. Phalanges 0.045 / 0.026 / 0.022 m (proximal, middle, distal). -->
  <link name="finger2_base"/>
  <link name="finger2_knuckle"/>
  <link name="finger2_proximal"/>
  <link name="finger2_middle"/>
  <link name="finger2_distal"/>
  <link name="finger2_tip"/>
  <joint name="finger2_base_joint" type="fixed">
    <parent link="palm"/>
    <child link="finger2_base"/>
    <origin xyz="0 0.012 0.02" rpy="0 0 0"/>
  </joint>
  <!-- MCP abduction (joint2) comes first in the tree; MCP flexion (joint1) shares its origin -->
  <joint name="finger2_joint2" type="revolute">
    <parent link="finger2_base"/>
    <child link="finger2_knuckle"/>
    <origin xyz="0 0.013 0.075" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.37" upper="0.37" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger2_joint1" type="revolute">
    <parent link="finger2_knuckle"/>
    <child link="finger2_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.16" upper="1.56" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger2_joint3" type="revolute">
    <parent link="finger2_proximal"/>
    <child link="finger2_middle"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.48" upper="1.55" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger2_joint4" type="revolute">
    <parent link="finger2_middle"/>
    <child link="finger2_distal"/>
    <origin xyz="0 0 0.026" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.47" upper="1.57" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger2_tip_joint" type="fixed">
    <parent link="finger2_distal"/>
    <child link="finger2_tip"/>
    <origin xyz="0 0 0.022" rpy="0 0 0"/>
  </joint>

  <!-- finger3: middle. Phalanges 0.049 / 0.03 / 0.024 m (proximal, middle, distal). -->
  <link name="finger3_base"/>
  <link name="finger3_knuckle"/>
  <link name="finger3_proximal"/>
  <link name="finger3_middle"/>
  <link name="finger3_distal"/>
  <link name="finger3_tip"/>
  <joint name="finger3_base_joint" type="fixed">
    <parent link="palm"/>
    <child link="finger3_base"/>
    <origin xyz="0 0.004 0.02" rpy="0 0 0"/>
  </joint>
  <!-- MCP abduction (joint2) comes first in the tree; MCP flexion (joint1) shares its origin -->
  <joint name="finger3_joint2" type="revolute">
    <parent link="finger3_base"/>
    <child link="finger3_knuckle"/>
    <origin xyz="0 0.001 0.08" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.37" upper="0.37" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger3_joint1" type="revolute">
    <parent link="finger3_knuckle"/>
    <child link="finger3_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.16" upper="1.56" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger3_joint3" type="revolute">
    <parent link="finger3_proximal"/>
    <child link="finger3_middle"/>
    <origin xyz="0 0 0.049" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.48" upper="1.55" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger3_joint4" type="revolute">
    <parent link="finger3_middle"/>
    <child link="finger3_distal"/>
    <origin xyz="0 0 0.03" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.47" upper="1.57" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger3_tip_joint" type="fixed">
    <parent link="finger3_distal"/>
    <child link="finger3_tip"/>
    <origin xyz="0 0 0.024" rpy="0 0 0"/>
  </joint>

  <!-- finger4: ring. Phalanges 0.046 / 0.029 / 0.023 m (proximal, middle, distal). -->
  <link name="finger4_base"/>
  <link name="finger4_knuckle"/>
  <link name="finger4_proximal"/>
  <link name="finger4_middle"/>
  <link name="finger4_distal"/>
  <link name="finger4_tip"/>
  <joint name="finger4_base_joint" type="fixed">
    <parent link="palm"/>
    <child link="finger4_base"/>
    <origin xyz="0 -0.005 0.02" rpy="0 0 0"/>
  </joint>
  <!-- MCP abduction (joint2) comes first in the tree; MCP flexion (joint1) shares its origin -->
  <joint name="finger4_joint2" type="revolute">
    <parent link="finger4_base"/>
    <child link="finger4_knuckle"/>
    <origin xyz="0 -0.009 0.075" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.37" upper="0.37" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger4_joint1" type="revolute">
    <parent link="finger4_knuckle"/>
    <child link="finger4_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.16" upper="1.56" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger4_joint3" type="revolute">
    <parent link="finger4_proximal"/>
    <child link="finger4_middle"/>
    <origin xyz="0 0 0.046" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.48" upper="1.55" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger4_joint4" type="revolute">
    <parent link="finger4_middle"/>
    <child link="finger4_distal"/>
    <origin xyz="0 0 0.029" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.47" upper="1.57" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger4_tip_joint" type="fixed">
    <parent link="finger4_distal"/>
    <child link="finger4_tip"/>
    <origin xyz="0 0 0.023" rpy="0 0 0"/>
  </joint>

  <!-- finger5: little. Phalanges 0.036 / 0.022 / 0.021 m (proximal, middle, distal). -->
  <link name="finger5_base"/>
  <link name="finger5_knuckle"/>
  <link name="finger5_proximal"/>
  <link name="finger5_middle"/>
  <link name="finger5_distal"/>
  <link name="finger5_tip"/>
  <joint name="finger5_base_joint" type="fixed">
    <parent link="palm"/>
    <child link="finger5_base"/>
    <origin xyz="0 -0.013 0.02" rpy="0 0 0"/>
  </joint>
  <!-- MCP abduction (joint2) comes first in the tree; MCP flexion (joint1) shares its origin -->
  <joint name="finger5_joint2" type="revolute">
    <parent link="finger5_base"/>
    <child link="finger5_knuckle"/>
    <origin xyz="0 -0.018 0.065" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.37" upper="0.37" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger5_joint1" type="revolute">
    <parent link="finger5_knuckle"/>
    <child link="finger5_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.16" upper="1.56" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger5_joint3" type="revolute">
    <parent link="finger5_proximal"/>
    <child link="finger5_middle"/>
    <origin xyz="0 0 0.036" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.48" upper="1.55" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger5_joint4" type="revolute">
    <parent link="finger5_middle"/>
    <child link="finger5_distal"/>
    <origin xyz="0 0 0.022" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.47" upper="1.57" effort="1.5" velocity="6.0"/>
  </joint>
  <joint name="finger5_tip_joint" type="fixed">
    <parent link="finger5_distal"/>
    <child link="finger5_tip"/>
    <origin xyz="0 0 0.021" rpy="0 0 0"/>
  </joint>
</robot>
