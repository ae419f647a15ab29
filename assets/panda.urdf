<?xml version="1.0"?>
<!-- Franka Emika Panda (FER) for robct: Franka's modified-DH chain as URDF joint origins,
     joint limits (position, velocity; acceleration and jerk as extra attributes that ROS's
     urdfdom ignores, so the file stays URDF version 1.0 for ROS tools), Franka's
     self-collision capsules with franka_ros' 0.03 m margin written as cylinder + two end
     spheres, the fixed flange (panda_link8, d = 0.107 m), the Franka Hand (rpy 0 0 -pi/4 on the
     flange; TCP 0.1034 m along hand z) and the CT sample holder as one fixed link "holder":
     the grasped base (block between the fingertips plus a stem) and the 40 mm x 56 mm
     cylinder. The holder frame (u, v, w) has its origin at the cylinder centre and w along the
     cylinder axis, pointing back towards the hand; w is tilted by 30 degrees from the
     flange axis (about the hand's y axis, the finger closing direction) so that a circle about
     w does not rest on joint 7 alone (joint 7 spans only 332 degrees).
     Units: metres, radians, rad/s, rad/s^2, rad/s^3, N m. -->
<robot name="panda" version="1.0">
  <link name="panda_link0">
    <collision name="link0">
      <origin xyz="-0.075 0 0.06" rpy="0 1.5707963267949 0"/>
      <geometry><cylinder radius="0.09" length="0.03"/></geometry>
    </collision>
    <collision name="link0">
      <origin xyz="-0.09 0 0.06"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
    <collision name="link0">
      <origin xyz="-0.06 0 0.06"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
  </link>
  <link name="panda_link1">
    <collision name="link1">
      <origin xyz="0 0 -0.1915" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.283"/></geometry>
    </collision>
    <collision name="link1">
      <origin xyz="0 0 -0.333"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
    <collision name="link1">
      <origin xyz="0 0 -0.05"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
  </link>
  <link name="panda_link2">
    <collision name="link2">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.12"/></geometry>
    </collision>
    <collision name="link2">
      <origin xyz="0 0 -0.06"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
    <collision name="link2">
      <origin xyz="0 0 0.06"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
  </link>
  <link name="panda_link3">
    <collision name="link3">
      <origin xyz="0 0 -0.145" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.15"/></geometry>
    </collision>
    <collision name="link3">
      <origin xyz="0 0 -0.22"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
    <collision name="link3">
      <origin xyz="0 0 -0.07"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
  </link>
  <link name="panda_link4">
    <collision name="link4">
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.12"/></geometry>
    </collision>
    <collision name="link4">
      <origin xyz="0 0 -0.06"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
    <collision name="link4">
      <origin xyz="0 0 0.06"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
  </link>
  <link name="panda_link5">
    <collision name="link5a">
      <origin xyz="0 0 -0.26" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.1"/></geometry>
    </collision>
    <collision name="link5a">
      <origin xyz="0 0 -0.31"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
    <collision name="link5a">
      <origin xyz="0 0 -0.21"/>
      <geometry><sphere radius="0.09"/></geometry>
    </collision>
    <collision name="link5b">
      <origin xyz="0 0.08 -0.13" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.14"/></geometry>
    </collision>
    <collision name="link5b">
      <origin xyz="0 0.08 -0.2"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
    <collision name="link5b">
      <origin xyz="0 0.08 -0.06"/>
      <geometry><sphere radius="0.055"/></geometry>
    </collision>
  </link>
  <link name="panda_link6">
    <collision name="link6">
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.08"/></geometry>
    </collision>
    <collision name="link6">
      <origin xyz="0 0 -0.07"/>
      <geometry><sphere radius="0.08"/></geometry>
    </collision>
    <collision name="link6">
      <origin xyz="0 0 0.01"/>
      <geometry><sphere radius="0.08"/></geometry>
    </collision>
  </link>
  <link name="panda_link7">
    <collision name="link7a">
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.14"/></geometry>
    </collision>
    <collision name="link7a">
      <origin xyz="0 0 -0.06"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <collision name="link7a">
      <origin xyz="0 0 0.08"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <collision name="link7b">
      <origin xyz="0.0424264068711929 0.0424264068711929 0.082" rpy="0 1.5707963267949 0.785398163397448"/>
      <geometry><cylinder radius="0.06" length="0.01"/></geometry>
    </collision>
    <collision name="link7b">
      <origin xyz="0.0388908729652601 0.0388908729652601 0.082"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision name="link7b">
      <origin xyz="0.0459619407771256 0.0459619407771256 0.082"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="panda_link8"/>
  <link name="panda_hand">
    <collision name="hand_a">
      <origin xyz="0 0 0.04" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.07" length="0.1"/></geometry>
    </collision>
    <collision name="hand_a">
      <origin xyz="0 -0.05 0.04"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <collision name="hand_a">
      <origin xyz="0 0.05 0.04"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <collision name="hand_b">
      <origin xyz="0 0 0.1" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.05" length="0.1"/></geometry>
    </collision>
    <collision name="hand_b">
      <origin xyz="0 -0.05 0.1"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision name="hand_b">
      <origin xyz="0 0.05 0.1"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <link name="holder">
    <!-- holder.stl (written by robct holder, mm, holder frame), one watertight solid: the
         notched tube (40 mm x 56 mm), the lid on its +w rim and the grasped stem, a
         0.025 x 0.02 x 0.0816 m box at xyz 0.0204 0 0.0633 m, rpy pi pi/6 0, cut by the lid's
         top face. -->
    <collision name="holder_mesh">
      <origin xyz="0 0 0"/>
      <geometry><mesh filename="holder.stl" scale="0.001 0.001 0.001"/></geometry>
    </collision>
  </link>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" acceleration="15" jerk="7500" effort="87"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" acceleration="7.5" jerk="3750" effort="87"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" acceleration="10" jerk="5000" effort="87"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" acceleration="12.5" jerk="6250" effort="87"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" acceleration="15" jerk="7500" effort="12"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" acceleration="20" jerk="10000" effort="12"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" acceleration="20" jerk="10000" effort="12"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.785398163397448"/>
  </joint>
  <joint name="holder_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="holder"/>
    <origin xyz="0.014 0 0.199248711305964" rpy="3.14159265358979 0.523598775598299 0"/>
  </joint>
</robot>
