<?xml version="1.0"?>
<!-- KUKA LWR IV by standard Denavit-Hartenberg parameters (TPM paper, section IV):
     T_{i-1,i} = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), a_i = 0,
     alpha = (+pi/2, -pi/2, -pi/2, +pi/2, +pi/2, -pi/2, 0), d = (0, 0, 0.4, 0, 0.39, 0, 0.078) m.
     Link "link_i" is DH frame i-1 turned by q_i; frame "dh_i" = link_i * Tz(d_i) Rx(alpha_i) is DH frame i.
     The root link "dh0" is DH frame 0 at the shoulder; the end-effector is "dh7", pointing axis its z axis.
     Collision geometry: each cylinder is read as a capsule of the same radius and length.
     Limits (KUKA LWR 4+ data sheet): ranges +-170 deg (A1, A3, A5, A7), +-120 deg (A2, A4, A6); speeds
     110, 110, 128, 128, 204, 184, 184 deg/s; torques 176, 176, 100, 100, 100 Nm (A1-A5) and 30 Nm for A6, A7
     (the lower of the figures published for them). The data sheet gives no joint acceleration: the live scenario
     chooses one (assets/scenarios/lwr-teleop.json, saturation). -->
<robot name="kuka_lwr4">
  <material name="orange"><color rgba="1.0 0.5 0.1 1"/></material>
  <material name="grey"><color rgba="0.6 0.6 0.65 1"/></material>
  <link name="dh0">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 -0.155" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.31"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 -0.155" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.31"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="dh0"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="176" velocity="1.9198"/>
  </joint>
  <link name="link1">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="dh1_fixed" type="fixed">
    <parent link="link1"/><child link="dh1"/>
    <origin xyz="0 0 0.0" rpy="1.5707963267948966 0 0"/>
  </joint>
  <link name="dh1"/>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="176" velocity="1.9198"/>
  </joint>
  <link name="link2">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="dh2_fixed" type="fixed">
    <parent link="link2"/><child link="dh2"/>
    <origin xyz="0 0 0.0" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="dh2"/>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 0 0.0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="100" velocity="2.2340"/>
  </joint>
  <link name="link3">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.2" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.4"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0 0 0.2" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.4"/></geometry></collision>
  </link>
  <joint name="dh3_fixed" type="fixed">
    <parent link="link3"/><child link="dh3"/>
    <origin xyz="0 0 0.4" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="dh3"/>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0 0 0.4" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="100" velocity="2.2340"/>
  </joint>
  <link name="link4">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="dh4_fixed" type="fixed">
    <parent link="link4"/><child link="dh4"/>
    <origin xyz="0 0 0.0" rpy="1.5707963267948966 0 0"/>
  </joint>
  <link name="dh4"/>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="100" velocity="3.5604"/>
  </joint>
  <link name="link5">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.195" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.39"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0 0 0.195" rpy="0 0 0"/><geometry><cylinder radius="0.06" length="0.39"/></geometry></collision>
  </link>
  <joint name="dh5_fixed" type="fixed">
    <parent link="link5"/><child link="dh5"/>
    <origin xyz="0 0 0.39" rpy="1.5707963267948966 0 0"/>
  </joint>
  <link name="dh5"/>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.39" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="30" velocity="3.2114"/>
  </joint>
  <link name="link6">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="dh6_fixed" type="fixed">
    <parent link="link6"/><child link="dh6"/>
    <origin xyz="0 0 0.0" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="dh6"/>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0 0 0.0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="30" velocity="3.2114"/>
  </joint>
  <link name="link7">
    <inertial><mass value="1.0"/><origin xyz="0 0 0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.039" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.078"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0.039" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.078"/></geometry></collision>
  </link>
  <joint name="dh7_fixed" type="fixed">
    <parent link="link7"/><child link="dh7"/>
    <origin xyz="0 0 0.078" rpy="0.0 0 0"/>
  </joint>
  <link name="dh7"/>
</robot>
