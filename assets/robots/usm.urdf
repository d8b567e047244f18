<?xml version="1.0"?>
<!-- Underwater swimming manipulator (set-based paper, section IV), planar: five links, four joints about z.
     The base frame "base" is at the back of the tail link; joint i sits at the end of link i;
     "head_tip" (end of link 5) is the end-effector. Load with a planar root joint (x_b, y_b, psi_b).
     Collision geometry: each cylinder (along x) is read as a capsule of the same radius and length. -->
<robot name="swimming_manipulator">
  <material name="yellow"><color rgba="0.95 0.8 0.1 1"/></material>
  <link name="base">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.2535 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.507"/></geometry><material name="yellow"/></visual>
    <collision><origin xyz="0.2535 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.507"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/><child link="link2"/>
    <origin xyz="0.507 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.75" upper="1.75" effort="50" velocity="1.0"/>
  </joint>
  <link name="link2">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.344 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.688"/></geometry><material name="yellow"/></visual>
    <collision><origin xyz="0.344 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.688"/></geometry></collision>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.688 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.75" upper="1.75" effort="50" velocity="1.0"/>
  </joint>
  <link name="link3">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.4155 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.831"/></geometry><material name="yellow"/></visual>
    <collision><origin xyz="0.4155 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.831"/></geometry></collision>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.831 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.75" upper="1.75" effort="50" velocity="1.0"/>
  </joint>
  <link name="link4">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.344 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.688"/></geometry><material name="yellow"/></visual>
    <collision><origin xyz="0.344 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.688"/></geometry></collision>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.688 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.75" upper="1.75" effort="50" velocity="1.0"/>
  </joint>
  <link name="link5">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.237 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.474"/></geometry><material name="yellow"/></visual>
    <collision><origin xyz="0.237 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.09" length="0.474"/></geometry></collision>
  </link>
  <joint name="head_tip_fixed" type="fixed">
    <parent link="link5"/><child link="head_tip"/>
    <origin xyz="0.474 0 0" rpy="0 0 0"/>
  </joint>
  <link name="head_tip"/>
</robot>
