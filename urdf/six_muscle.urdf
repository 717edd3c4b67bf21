<?xml version="1.0"?>
<!-- Six-muscle model (paper Fig. 3, Almanzor et al. 2024): pelvis welded to the world, femur on a
     revolute hip, tibia on a revolute knee. Frames: x anterior, z up.
     Hip angle positive = flexion (the knee moves anteriorly): axis -y. Knee as in the original model. -->
<robot name="six_muscle">
  <link name="pelvis">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="1.0"/>
      <inertia ixx="0.002" iyy="0.002" izz="0.002" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><box size="0.16 0.12 0.12"/></geometry>
      <material name="bone"><color rgba="0.9 0.87 0.78 1"/></material>
    </visual>
  </link>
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
  <joint name="hip" type="revolute">
    <parent link="pelvis"/>
    <child link="femur"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.221730" upper="1.221730" effort="10000" velocity="100"/>
  </joint>
  <joint name="knee" type="revolute">
    <parent link="femur"/>
    <child link="tibia"/>
    <origin xyz="0 0 -0.42" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="2.443461" effort="10000" velocity="100"/>
  </joint>
</robot>
