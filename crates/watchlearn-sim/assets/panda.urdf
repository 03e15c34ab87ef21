<?xml version="1.0"?>
<!-- Franka Emika Panda, written from Franka's published modified-DH table and datasheet joint limits
     (position, velocity, torque). Geometry is primitive (cylinders, boxes, spheres) approximating the
     links, for collision and rendering.
     DH convention (Craig): T_i = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i). RotZ and TransZ commute, so
     each joint origin is RotX(alpha) TransX(a) TransZ(d): xyz = (a, -d sin(alpha), d cos(alpha)), rpy = (alpha, 0, 0).
     Table (a, d, alpha): J1 (0, 0.333, 0), J2 (0, 0, -pi/2), J3 (0, 0.316, pi/2), J4 (0.0825, 0, pi/2),
     J5 (-0.0825, 0.384, -pi/2), J6 (0, 0, pi/2), J7 (0.088, 0, pi/2), flange (0, 0.107, 0); hand -pi/4 about z,
     TCP 0.1034 m along the hand's z. -->
<robot name="panda">
  <material name="panda_white"><color rgba="0.93 0.93 0.92 1"/></material>
  <material name="panda_grey"><color rgba="0.22 0.23 0.25 1"/></material>
  <link name="panda_link0">
    <visual><origin xyz="0 0 0.07" rpy="0 0 0"/><geometry><cylinder radius="0.075" length="0.14"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 0.07" rpy="0 0 0"/><geometry><cylinder radius="0.075" length="0.14"/></geometry></collision>
    <visual><origin xyz="-0.03 0 0.01" rpy="0 0 0"/><geometry><box size="0.2 0.16 0.02"/></geometry><material name="panda_grey"/></visual>
    <collision><origin xyz="-0.03 0 0.01" rpy="0 0 0"/><geometry><box size="0.2 0.16 0.02"/></geometry></collision>
  </link>
  <link name="panda_link1">
    <visual><origin xyz="0 0 -0.1" rpy="0 0 0"/><geometry><cylinder radius="0.062" length="0.2"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 -0.1" rpy="0 0 0"/><geometry><cylinder radius="0.062" length="0.2"/></geometry></collision>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.062"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.062"/></geometry></collision>
  </link>
  <link name="panda_link2">
    <visual><origin xyz="0 -0.07 0" rpy="1.5707963268 0 0"/><geometry><cylinder radius="0.062" length="0.18"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 -0.07 0" rpy="1.5707963268 0 0"/><geometry><cylinder radius="0.062" length="0.18"/></geometry></collision>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.062"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.062"/></geometry></collision>
  </link>
  <link name="panda_link3">
    <visual><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><cylinder radius="0.058" length="0.14"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><cylinder radius="0.058" length="0.14"/></geometry></collision>
    <visual><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.09 0.09 0.1"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.09 0.09 0.1"/></geometry></collision>
  </link>
  <link name="panda_link4">
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="panda_grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <visual><origin xyz="-0.04 0.06 0" rpy="0 0 0"/><geometry><box size="0.09 0.12 0.1"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="-0.04 0.06 0" rpy="0 0 0"/><geometry><box size="0.09 0.12 0.1"/></geometry></collision>
  </link>
  <link name="panda_link5">
    <visual><origin xyz="0 0 -0.16" rpy="0 0 0"/><geometry><cylinder radius="0.052" length="0.25"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 -0.16" rpy="0 0 0"/><geometry><cylinder radius="0.052" length="0.25"/></geometry></collision>
    <visual><origin xyz="0 0 -0.03" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 -0.03" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry></collision>
  </link>
  <link name="panda_link6">
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.1"/></geometry><material name="panda_grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision>
    <visual><origin xyz="0.05 0 0" rpy="0 0 0"/><geometry><box size="0.1 0.08 0.08"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0.05 0 0" rpy="0 0 0"/><geometry><box size="0.1 0.08 0.08"/></geometry></collision>
  </link>
  <link name="panda_link7">
    <visual><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.1"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.1"/></geometry></collision>
    <visual><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><box size="0.06 0.06 0.02"/></geometry><material name="panda_grey"/></visual>
    <collision><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><box size="0.06 0.06 0.02"/></geometry></collision>
  </link>
  <link name="panda_link8"/>
  <link name="panda_hand">
    <visual><origin xyz="0 0 0.0325" rpy="0 0 0"/><geometry><box size="0.06 0.2 0.065"/></geometry><material name="panda_white"/></visual>
    <collision><origin xyz="0 0 0.0325" rpy="0 0 0"/><geometry><box size="0.06 0.2 0.065"/></geometry></collision>
    <visual><origin xyz="0 0 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.02"/></geometry><material name="panda_grey"/></visual>
    <collision><origin xyz="0 0 0.01" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.02"/></geometry></collision>
  </link>
  <link name="panda_leftfinger">
    <visual><origin xyz="0 0.0075 0.025" rpy="0 0 0"/><geometry><box size="0.02 0.015 0.05"/></geometry><material name="panda_grey"/></visual>
    <collision><origin xyz="0 0.0075 0.025" rpy="0 0 0"/><geometry><box size="0.02 0.015 0.05"/></geometry></collision>
  </link>
  <link name="panda_rightfinger">
    <visual><origin xyz="0 -0.0075 0.025" rpy="0 0 0"/><geometry><box size="0.02 0.015 0.05"/></geometry><material name="panda_grey"/></visual>
    <collision><origin xyz="0 -0.0075 0.025" rpy="0 0 0"/><geometry><box size="0.02 0.015 0.05"/></geometry></collision>
  </link>
  <link name="panda_hand_tcp"/>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981634"/>
  </joint>
  <joint name="panda_finger_joint_left" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="100"/>
  </joint>
  <joint name="panda_finger_joint_right" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="100"/>
  </joint>
  <joint name="panda_hand_tcp_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_hand_tcp"/>
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
  </joint>
</robot>
