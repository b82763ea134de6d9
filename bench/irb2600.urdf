<?xml version="1.0"?>
<!-- ABB IRB 2600-12/1.85 stand-in for the PyBullet peer pipeline (bench/).
     Kinematics from the OPW parameters of DESIGN.md §2: a1=0.150, a2=-0.115,
     b=0, c1=0.445, c2=0.900, c3=0.795, c4=0.085. Zero pose = OPW zero pose
     (upper arm vertical, forearm horizontal along +x, flange facing +x).
     Base frame at the top of a 0.30 m pedestal. Collision geometry: boxes and
     capsules; visuals are the same shapes. tool0 has z along the flange
     normal; tcp = tool0 + 0.16 m along z (centre of a grasped brick). The
     gripper (body box + two fingers closing across the brick's 113 mm side)
     is part of tool0. -->
<robot name="irb2600_stand_in">
  <material name="orange"><color rgba="0.95 0.45 0.1 1"/></material>
  <material name="grey"><color rgba="0.4 0.4 0.45 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>

  <link name="base_link">
    <inertial><mass value="50"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- pedestal -->
    <visual><origin xyz="0 0 -0.15"/><geometry><box size="0.50 0.50 0.30"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 -0.15"/><geometry><box size="0.50 0.50 0.30"/></geometry></collision>
    <!-- foot of the robot -->
    <visual><origin xyz="0 0 0.10"/><geometry><box size="0.36 0.36 0.20"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0 0 0.10"/><geometry><box size="0.36 0.36 0.20"/></geometry></collision>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.14159265" upper="3.14159265" effort="1000" velocity="3.054"/>
  </joint>
  <link name="link_1">
    <inertial><mass value="30"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.05 0 0.33"/><geometry><box size="0.32 0.30 0.26"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0.05 0 0.33"/><geometry><box size="0.32 0.30 0.26"/></geometry></collision>
  </link>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.150 0 0.445"/><axis xyz="0 1 0"/>
    <limit lower="-1.65806279" upper="2.70526034" effort="1000" velocity="3.054"/>
  </joint>
  <link name="link_2">
    <inertial><mass value="20"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.45"/><geometry><capsule radius="0.09" length="0.90"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0 0 0.45"/><geometry><capsule radius="0.09" length="0.90"/></geometry></collision>
  </link>

  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 0 0.900"/><axis xyz="0 1 0"/>
    <limit lower="-3.14159265" upper="1.30899694" effort="1000" velocity="3.054"/>
  </joint>
  <link name="link_3">
    <inertial><mass value="15"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- elbow housing, up to the forearm axis 0.115 above joint 3 -->
    <visual><origin xyz="0 0 0.0575"/><geometry><box size="0.20 0.20 0.115"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0 0 0.0575"/><geometry><box size="0.20 0.20 0.115"/></geometry></collision>
    <!-- inner forearm, along +x -->
    <visual><origin xyz="0.15 0 0.115" rpy="0 1.57079633 0"/><geometry><capsule radius="0.08" length="0.30"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0.15 0 0.115" rpy="0 1.57079633 0"/><geometry><capsule radius="0.08" length="0.30"/></geometry></collision>
  </link>

  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0.30 0 0.115"/><axis xyz="1 0 0"/>
    <limit lower="-6.98131701" upper="6.98131701" effort="1000" velocity="6.283"/>
  </joint>
  <link name="link_4">
    <inertial><mass value="8"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- outer forearm up to the wrist centre (c3 = 0.795 from joint 3) -->
    <visual><origin xyz="0.2475 0 0" rpy="0 1.57079633 0"/><geometry><capsule radius="0.065" length="0.395"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0.2475 0 0" rpy="0 1.57079633 0"/><geometry><capsule radius="0.065" length="0.395"/></geometry></collision>
  </link>

  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0.495 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.09439510" upper="2.09439510" effort="1000" velocity="6.283"/>
  </joint>
  <link name="link_5">
    <inertial><mass value="3"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0.02 0 0"/><geometry><box size="0.10 0.12 0.10"/></geometry><material name="orange"/></visual>
    <collision><origin xyz="0.02 0 0"/><geometry><box size="0.10 0.12 0.10"/></geometry></collision>
  </link>

  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0.085 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-6.98131701" upper="6.98131701" effort="1000" velocity="8.727"/>
  </joint>
  <link name="link_6">
    <inertial><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>

  <joint name="flange" type="fixed">
    <parent link="link_6"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 1.57079633 0"/>
  </joint>
  <link name="tool0">
    <inertial><mass value="1.5"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- gripper body 160 x 90 x 100 mm, fingers 12 x 50 x 80 mm at 0.10-0.18 m -->
    <visual><origin xyz="0 0 0.05"/><geometry><box size="0.16 0.09 0.10"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.05"/><geometry><box size="0.16 0.09 0.10"/></geometry></collision>
    <visual><origin xyz="-0.0625 0 0.14"/><geometry><box size="0.012 0.05 0.08"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="-0.0625 0 0.14"/><geometry><box size="0.012 0.05 0.08"/></geometry></collision>
    <visual><origin xyz="0.0625 0 0.14"/><geometry><box size="0.012 0.05 0.08"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0.0625 0 0.14"/><geometry><box size="0.012 0.05 0.08"/></geometry></collision>
  </link>

  <joint name="tcp_joint" type="fixed">
    <parent link="tool0"/><child link="tcp"/>
    <origin xyz="0 0 0.16"/>
  </joint>
  <link name="tcp">
    <inertial><mass value="0.001"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
</robot>
