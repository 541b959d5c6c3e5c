<?xml version="1.0"?>
<!-- UR10 written by cofc-drake's models/ur10/make_ur10_urdf.py from Universal Robots'
     published DH, mass and centre-of-mass figures; inertias are solid-cylinder
     approximations; reflected rotor inertia 0.1 kg m^2 per joint (estimated).
     Geometry from primitives only. -->
<robot name="ur10" xmlns:drake="http://drake.mit.edu">
  <link name="base_link">
    <inertial><mass value="4.0"/><inertia ixx="0.0061" ixy="0" ixz="0" iyy="0.0061" iyz="0" izz="0.0113"/></inertial>
    <visual><origin xyz="0 0 0.02" rpy="0 0 0"/><geometry><cylinder radius="0.09" length="0.04"/></geometry><material name="ur_base"><color rgba="0.25 0.25 0.28 1"/></material></visual>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_pan_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" velocity="2.094395" effort="330.0"/>
  </joint>
  <link name="shoulder_pan_link">
    <inertial>
      <origin xyz="0.021 -0.027 0.1273" rpy="0 0 0"/>
      <mass value="7.1"/>
      <inertia ixx="0.0232969" ixy="0" ixz="0" iyy="0.0232969" iyz="0" izz="0.0199687"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.165"/></geometry>
      <material name="ur_joint"><color rgba="0.1 0.45 0.75 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.165"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.06365" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1273"/></geometry>
      <material name="ur_link"><color rgba="0.78 0.8 0.82 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.06365" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1273"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_pan_link"/>
    <child link="shoulder_lift_link"/>
    <origin xyz="0 0 0.1273" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" velocity="2.094395" effort="330.0"/>
  </joint>
  <link name="shoulder_lift_link">
    <inertial>
      <origin xyz="-0.232 0 0.158" rpy="0 0 0"/>
      <mass value="12.7"/>
      <inertia ixx="0.0357187" ixy="0" ixz="0" iyy="0.414252" iyz="0" izz="0.414252"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.165"/></geometry>
      <material name="ur_joint"><color rgba="0.1 0.45 0.75 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.165"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.306 0 0" rpy="0 1.57079632679 3.14159265359"/>
      <geometry><cylinder radius="0.06" length="0.612"/></geometry>
      <material name="ur_link"><color rgba="0.78 0.8 0.82 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.306 0 0" rpy="0 1.57079632679 3.14159265359"/>
      <geometry><cylinder radius="0.06" length="0.612"/></geometry>
    </collision>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="shoulder_lift_link"/>
    <child link="elbow_link"/>
    <origin xyz="-0.612 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" velocity="3.141593" effort="150.0"/>
  </joint>
  <link name="elbow_link">
    <inertial>
      <origin xyz="-0.3323 0 0.068" rpy="0 0 0"/>
      <mass value="4.27"/>
      <inertia ixx="0.007686" ixy="0" ixz="0" iyy="0.120388" iyz="0" izz="0.120388"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.132"/></geometry>
      <material name="ur_joint"><color rgba="0.1 0.45 0.75 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.132"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.28615 0 0" rpy="0 1.57079632679 3.14159265359"/>
      <geometry><cylinder radius="0.048" length="0.5723"/></geometry>
      <material name="ur_link"><color rgba="0.78 0.8 0.82 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.28615 0 0" rpy="0 1.57079632679 3.14159265359"/>
      <geometry><cylinder radius="0.048" length="0.5723"/></geometry>
    </collision>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="elbow_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.5723 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" velocity="3.141593" effort="56.0"/>
  </joint>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 -0.018 0.170941" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.00549194" ixy="0" ixz="0" iyy="0.00549194" iyz="0" izz="0.002025"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
      <material name="ur_joint"><color rgba="0.1 0.45 0.75 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.0819705" rpy="0 0 0"/>
      <geometry><cylinder radius="0.036" length="0.163941"/></geometry>
      <material name="ur_link"><color rgba="0.78 0.8 0.82 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.0819705" rpy="0 0 0"/>
      <geometry><cylinder radius="0.036" length="0.163941"/></geometry>
    </collision>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.163941" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" velocity="3.141593" effort="56.0"/>
  </joint>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0.018 0.1087" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.00324358" ixy="0" ixz="0" iyy="0.00324358" iyz="0" izz="0.002025"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
      <material name="ur_joint"><color rgba="0.1 0.45 0.75 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.05785" rpy="0 0 0"/>
      <geometry><cylinder radius="0.036" length="0.1157"/></geometry>
      <material name="ur_link"><color rgba="0.78 0.8 0.82 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.05785" rpy="0 0 0"/>
      <geometry><cylinder radius="0.036" length="0.1157"/></geometry>
    </collision>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.1157" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" velocity="3.141593" effort="56.0"/>
  </joint>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 0.0662" rpy="0 0 0"/>
      <mass value="0.365"/>
      <inertia ixx="0.000443348" ixy="0" ixz="0" iyy="0.000443348" iyz="0" izz="0.000369562"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
      <material name="ur_joint"><color rgba="0.1 0.45 0.75 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.0461" rpy="0 0 0"/>
      <geometry><cylinder radius="0.036" length="0.0922"/></geometry>
      <material name="ur_link"><color rgba="0.78 0.8 0.82 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.0461" rpy="0 0 0"/>
      <geometry><cylinder radius="0.036" length="0.0922"/></geometry>
    </collision>
  </link>
  <joint name="tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0922" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
  <transmission type="SimpleTransmission" name="shoulder_pan_transmission">
    <actuator name="shoulder_pan_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
    <joint name="shoulder_pan_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="shoulder_lift_transmission">
    <actuator name="shoulder_lift_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
    <joint name="shoulder_lift_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="elbow_transmission">
    <actuator name="elbow_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
    <joint name="elbow_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_1_transmission">
    <actuator name="wrist_1_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
    <joint name="wrist_1_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_2_transmission">
    <actuator name="wrist_2_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
    <joint name="wrist_2_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_3_transmission">
    <actuator name="wrist_3_motor">
      <drake:rotor_inertia value="0.1"/>
      <drake:gear_ratio value="1.0"/>
    </actuator>
    <joint name="wrist_3_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
