<?xml version="1.0"?>
<!--
  Kinova Mico, 6 degrees of freedom, non-spherical wrist, 3-finger hand (m1n6s300),
  reduced to its kinematic chain for hilbench.

  Written for this project. The joint origins, axes and limits below restate the kinematic
  figures Kinova publishes in its own m1n6s300 robot description (the m1n6s200 description has
  the same joint properties). pi is taken as 3.1415926535897931, the value Kinova's description
  uses. Nothing else is carried over: there are no meshes, no inertias and no transmissions,
  because the bench only needs the kinematics.

  Frames: `root` and `base` coincide; base z points up, away from the mounting surface.
  `end_effector` sits 0.16 m beyond the wrist on the last joint axis; its +z is the approach
  direction (out of the tool face). A joint value here equals the Kinova API joint angle
  converted from degrees to radians, with no offset.

  Limits: joints 1, 4, 5 and 6 turn endlessly (continuous). Joints 2 and 3 (shoulder and
  elbow) are revolute with stops at 50..310 deg and 35..325 deg. The velocity limits are the
  actuator maxima, 36 deg/s for the three large actuators (joints 1-3) and 48 deg/s for the
  three small ones (joints 4-6); efforts are in N m.
-->
<robot name="mico">
  <link name="root"/>
  <link name="base"/>
  <link name="link_1"/>
  <link name="link_2"/>
  <link name="link_3"/>
  <link name="link_4"/>
  <link name="link_5"/>
  <link name="link_6"/>
  <link name="end_effector"/>

  <joint name="joint_base" type="fixed">
    <parent link="root"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- shoulder yaw, large actuator -->
  <joint name="joint_1" type="continuous">
    <parent link="base"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.15675" rpy="0 3.1415926535897931 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="40" velocity="0.6283185307179586"/>
  </joint>

  <!-- shoulder pitch, large actuator: 50 .. 310 deg -->
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0.0016 -0.11875" rpy="-1.5707963267948966 0 3.1415926535897931"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.8726646259971648" upper="5.410520681182422" effort="80" velocity="0.6283185307179586"/>
  </joint>

  <!-- elbow, large actuator: 35 .. 325 deg -->
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 -0.290 0" rpy="0 3.1415926535897931 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.6108652381980153" upper="5.672320068981571" effort="40" velocity="0.6283185307179586"/>
  </joint>

  <!-- forearm roll, small actuator -->
  <joint name="joint_4" type="continuous">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0.1231 -0.0086" rpy="-1.5707963267948966 0 3.1415926535897931"/>
    <axis xyz="0 0 1"/>
    <limit effort="20" velocity="0.8377580409572782"/>
  </joint>

  <!-- first 60 deg wrist joint, small actuator -->
  <joint name="joint_5" type="continuous">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 -0.03703 -0.06414" rpy="1.0471975511965976 0 3.1415926535897931"/>
    <axis xyz="0 0 1"/>
    <limit effort="20" velocity="0.8377580409572782"/>
  </joint>

  <!-- second 60 deg wrist joint (hand roll), small actuator -->
  <joint name="joint_6" type="continuous">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 -0.03703 -0.06414" rpy="1.0471975511965976 0 3.1415926535897931"/>
    <axis xyz="0 0 1"/>
    <limit effort="20" velocity="0.8377580409572782"/>
  </joint>

  <!-- tool frame: +z is the approach direction -->
  <joint name="joint_end_effector" type="fixed">
    <parent link="link_6"/>
    <child link="end_effector"/>
    <origin xyz="0 0 -0.1600" rpy="3.1415926535897931 0 1.5707963267948966"/>
  </joint>
</robot>
