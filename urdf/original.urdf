<?xml version="1.0"?>
<!-- Original model (paper Fig. 3): femur welded to the world, tibia on a revolute knee.
     Frames: x anterior, z up. The femur frame sits at the hip; the knee 0.42 m below it.
     Knee angle 0 = straight leg, positive = flexion (the foot moves posteriorly). -->
<robot name="original">
  <link name="femur">
    <inertial>
      <origin xyz="0 0 -0.21"/>
      <mass value="1.0"/>
      <inertia ixx="0.01493" iyy="0.01493" izz="0.00045" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.21"/>
      <geometry><cylinder radius="0.03" length="0.42"/></geometry>
      <material name="bone"><color rgba="0.9 0.87 0.78 1"/></material>
    </visual>
  </link>
  <link name="tibia">
    <inertial>
      <origin xyz="0 0 -0.21"/>
      <mass value="1.0"/>
      <inertia ixx="0.01493" iyy="0.01493" izz="0.00045" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.21"/>
      <geometry><cylinder radius="0.025" length="0.42"/></geometry>
      <material name="bone"><color rgba="0.9 0.87 0.78 1"/></material>
    </visual>
  </link>
  <joint name="knee" type="revolute">
    <parent link="femur"/>
    <child link="tibia"/>
    <origin xyz="0 0 -0.42" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="2.443461" effort="10000" velocity="100"/>
  </joint>
</robot>
