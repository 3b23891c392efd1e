<?xml version="1.0"?>
<!-- Staubli TX-90, written for hfguide from the joint table in shared/REFERENCE.md
     (ROS-Industrial staubli_tx90_support, citing the TX90 family manual). Joint origins
     are relative to the previous joint frame at zero position; limits in radians, speeds
     in rad/s. Collision geometry: capsules, cylinders and spheres that enclose the arm
     roughly (not CAD). The flange is link_6's frame (J6 origin z 0.100); tool0 is fixed. -->
<robot name="staubli_tx90">
  <link name="base_link">
    <collision>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.12" length="0.30"/></geometry>
    </collision>
  </link>
  <link name="link_1">
    <!-- shoulder housing, from the base top to the J2 axis -->
    <collision>
      <origin xyz="0 0 -0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.11" length="0.16"/></geometry>
    </collision>
  </link>
  <link name="link_2">
    <!-- upper arm, J2 to J3: offset y 0.05 over 0.425 -->
    <collision>
      <origin xyz="0 0.025 0.2125" rpy="0 0 0"/>
      <geometry><capsule radius="0.075" length="0.25"/></geometry>
    </collision>
  </link>
  <link name="link_3">
    <!-- elbow -->
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.08"/></geometry>
    </collision>
  </link>
  <link name="link_4">
    <!-- forearm, J4 to J5 -->
    <collision>
      <origin xyz="0 0 0.25" rpy="0 0 0"/>
      <geometry><capsule radius="0.06" length="0.14"/></geometry>
    </collision>
  </link>
  <link name="link_5">
    <!-- wrist -->
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
  </link>
  <link name="link_6">
    <!-- flange disc, just inside the flange plane -->
    <collision>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.02"/></geometry>
    </collision>
  </link>
  <link name="tool0"/>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.478" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="318" velocity="6.98131701"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.050 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.26892803" upper="2.57436064" effort="166" velocity="6.98131701"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 0.050 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.53072742" upper="2.53072742" effort="76" velocity="7.50491578"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.71238898" upper="4.71238898" effort="34" velocity="9.42477796"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 0 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.00712864" upper="2.44346095" effort="29" velocity="8.29031395"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0 0.100" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.71238898" upper="4.71238898" effort="11" velocity="13.26450211"/>
  </joint>
  <joint name="joint_6-tool0" type="fixed">
    <parent link="link_6"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
