<?xml version="1.0"?>
<!-- 23-DoF box humanoid (shared/spec/humanoid_box.md). Boxes of uniform density 1000 kg/m^3; the loader
     recomputes mass and inertia from the collision boxes. *_link links without geometry are the massless
     intermediate links of the multi-axis joints (abdomen, hips, ankles, shoulders). -->
<robot name="humanoid_box">
  <link name="torso">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="7.68"/>
      <inertia ixx="0.091136" ixy="0" ixz="0" iyy="0.034816" iyz="0" izz="0.074752"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.32 0.2"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.32 0.2"/></geometry>
    </collision>
  </link>
  <link name="head">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.352"/>
      <inertia ixx="0.0076832" ixy="0" ixz="0" iyy="0.006664" iyz="0" izz="0.006664"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.14 0.14"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.14 0.14"/></geometry>
    </collision>
  </link>
  <link name="lwaist">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.592"/>
      <inertia ixx="0.0101088" ixy="0" ixz="0" iyy="0.0062208" iyz="0" izz="0.0101088"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.18 0.12"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.12 0.18 0.12"/></geometry>
    </collision>
  </link>
  <link name="pelvis">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="6.048"/>
      <inertia ixx="0.04536" ixy="0" ixz="0" iyy="0.026208" iyz="0" izz="0.0389088"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.14 0.24 0.18"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.14 0.24 0.18"/></geometry>
    </collision>
  </link>
  <link name="right_thigh">
    <inertial>
      <origin xyz="0 0.005 -0.17" rpy="0 0 0"/>
      <mass value="4.896"/>
      <inertia ixx="0.05304" ixy="0" ixz="0" iyy="0.05304" iyz="0" izz="0.0117504"/>
    </inertial>
    <visual>
      <origin xyz="0 0.005 -0.17" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.34"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0.005 -0.17" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.34"/></geometry>
    </collision>
  </link>
  <link name="right_shin">
    <inertial>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.01510416667" ixy="0" ixz="0" iyy="0.01510416667" iyz="0" izz="0.004166666667"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <geometry><box size="0.1 0.1 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <geometry><box size="0.1 0.1 0.25"/></geometry>
    </collision>
  </link>
  <link name="right_foot">
    <inertial>
      <origin xyz="0.035 0.01 0" rpy="0 0 0"/>
      <mass value="1.75"/>
      <inertia ixx="0.003222916667" ixy="0" ixz="0" iyy="0.009479166667" iyz="0" izz="0.01197291667"/>
    </inertial>
    <visual>
      <origin xyz="0.035 0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.25 0.14 0.05"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.035 0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.25 0.14 0.05"/></geometry>
    </collision>
  </link>
  <link name="left_thigh">
    <inertial>
      <origin xyz="0 0.005 -0.17" rpy="0 0 0"/>
      <mass value="4.896"/>
      <inertia ixx="0.05304" ixy="0" ixz="0" iyy="0.05304" iyz="0" izz="0.0117504"/>
    </inertial>
    <visual>
      <origin xyz="0 0.005 -0.17" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.34"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0.005 -0.17" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.34"/></geometry>
    </collision>
  </link>
  <link name="left_shin">
    <inertial>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.01510416667" ixy="0" ixz="0" iyy="0.01510416667" iyz="0" izz="0.004166666667"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <geometry><box size="0.1 0.1 0.25"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.125" rpy="0 0 0"/>
      <geometry><box size="0.1 0.1 0.25"/></geometry>
    </collision>
  </link>
  <link name="left_foot">
    <inertial>
      <origin xyz="0.035 -0.01 0" rpy="0 0 0"/>
      <mass value="1.75"/>
      <inertia ixx="0.003222916667" ixy="0" ixz="0" iyy="0.009479166667" iyz="0" izz="0.01197291667"/>
    </inertial>
    <visual>
      <origin xyz="0.035 -0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.25 0.14 0.05"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.035 -0.01 0" rpy="0 0 0"/>
      <geometry><box size="0.25 0.14 0.05"/></geometry>
    </collision>
  </link>
  <link name="right_upper_arm">
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="1.92"/>
      <inertia ixx="0.015424" ixy="0" ixz="0" iyy="0.015424" iyz="0" izz="0.002048"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.3"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.3"/></geometry>
    </collision>
  </link>
  <link name="right_lower_arm">
    <inertial>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <mass value="0.864"/>
      <inertia ixx="0.0044064" ixy="0" ixz="0" iyy="0.0044064" iyz="0" izz="0.0005184"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.24"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.24"/></geometry>
    </collision>
  </link>
  <link name="right_hand">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.44"/>
      <inertia ixx="0.006528" ixy="0" ixz="0" iyy="0.005232" iyz="0" izz="0.00216"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.12 0.2"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.12 0.2"/></geometry>
    </collision>
  </link>
  <link name="left_upper_arm">
    <inertial>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <mass value="1.92"/>
      <inertia ixx="0.015424" ixy="0" ixz="0" iyy="0.015424" iyz="0" izz="0.002048"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.3"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.15" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.3"/></geometry>
    </collision>
  </link>
  <link name="left_lower_arm">
    <inertial>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <mass value="0.864"/>
      <inertia ixx="0.0044064" ixy="0" ixz="0" iyy="0.0044064" iyz="0" izz="0.0005184"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.24"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.12" rpy="0 0 0"/>
      <geometry><box size="0.06 0.06 0.24"/></geometry>
    </collision>
  </link>
  <link name="left_hand">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.44"/>
      <inertia ixx="0.006528" ixy="0" ixz="0" iyy="0.005232" iyz="0" izz="0.00216"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.12 0.2"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.06 0.12 0.2"/></geometry>
    </collision>
  </link>
  <link name="abdomen_z_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="right_hip_x_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="right_hip_z_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="right_ankle_y_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="left_hip_x_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="left_hip_z_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="left_ankle_y_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="right_shoulder1_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <link name="left_shoulder1_link">
    <inertial>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
  <joint name="abdomen_z" type="revolute">
    <parent link="torso"/>
    <child link="abdomen_z_link"/>
    <origin xyz="-0.01026 0 -0.125" rpy="0 -0.004 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.0472" upper="1.0472" effort="100" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="abdomen_y" type="revolute">
    <parent link="abdomen_z_link"/>
    <child link="lwaist"/>
    <origin xyz="0 0 -0.065" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="200" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="abdomen_x" type="revolute">
    <parent link="lwaist"/>
    <child link="pelvis"/>
    <origin xyz="0 0 -0.165" rpy="0 -0.004 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="200" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_hip_x" type="revolute">
    <parent link="pelvis"/>
    <child link="right_hip_x_link"/>
    <origin xyz="0 -0.1 -0.1" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.57" upper="1.57" effort="100" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_hip_z" type="revolute">
    <parent link="right_hip_x_link"/>
    <child link="right_hip_z_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.0472" upper="1.0472" effort="100" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_hip_y" type="revolute">
    <parent link="right_hip_z_link"/>
    <child link="right_thigh"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.57" upper="2.57" effort="250" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_knee" type="revolute">
    <parent link="right_thigh"/>
    <child link="right_shin"/>
    <origin xyz="0 0.01 -0.383" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.8" effort="250" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_ankle_y" type="revolute">
    <parent link="right_shin"/>
    <child link="right_ankle_y_link"/>
    <origin xyz="0 0 -0.31" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0472" upper="1.5772" effort="250" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_ankle_x" type="revolute">
    <parent link="right_ankle_y_link"/>
    <child link="right_foot"/>
    <origin xyz="0 0 -0.04" rpy="0 0 0"/>
    <axis xyz="0.894427191 0 0.4472135955"/>
    <limit lower="-1.0472" upper="1.0472" effort="100" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_hip_x" type="revolute">
    <parent link="pelvis"/>
    <child link="left_hip_x_link"/>
    <origin xyz="0 0.1 -0.1" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-1.57" upper="1.57" effort="100" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_hip_z" type="revolute">
    <parent link="left_hip_x_link"/>
    <child link="left_hip_z_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.0472" upper="1.0472" effort="100" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_hip_y" type="revolute">
    <parent link="left_hip_z_link"/>
    <child link="left_thigh"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.57" upper="2.57" effort="250" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_knee" type="revolute">
    <parent link="left_thigh"/>
    <child link="left_shin"/>
    <origin xyz="0 -0.01 -0.383" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="2.8" effort="250" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_ankle_y" type="revolute">
    <parent link="left_shin"/>
    <child link="left_ankle_y_link"/>
    <origin xyz="0 0 -0.31" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0472" upper="1.5772" effort="250" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_ankle_x" type="revolute">
    <parent link="left_ankle_y_link"/>
    <child link="left_foot"/>
    <origin xyz="0 0 -0.04" rpy="0 0 0"/>
    <axis xyz="-0.894427191 0 -0.4472135955"/>
    <limit lower="-1.0472" upper="1.0472" effort="100" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_shoulder1" type="revolute">
    <parent link="torso"/>
    <child link="right_shoulder1_link"/>
    <origin xyz="0 -0.24 0.06" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.57" upper="3.14" effort="150" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_shoulder2" type="revolute">
    <parent link="right_shoulder1_link"/>
    <child link="right_upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14" upper="2.57" effort="150" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_elbow" type="revolute">
    <parent link="right_upper_arm"/>
    <child link="right_lower_arm"/>
    <origin xyz="0 0 -0.3" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="2.57" effort="120" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="right_wrist" type="revolute">
    <parent link="right_lower_arm"/>
    <child link="right_hand"/>
    <origin xyz="0 0 -0.35" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="80" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_shoulder1" type="revolute">
    <parent link="torso"/>
    <child link="left_shoulder1_link"/>
    <origin xyz="0 0.24 0.06" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.57" upper="3.14" effort="150" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_shoulder2" type="revolute">
    <parent link="left_shoulder1_link"/>
    <child link="left_upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-3.14" upper="2.57" effort="150" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_elbow" type="revolute">
    <parent link="left_upper_arm"/>
    <child link="left_lower_arm"/>
    <origin xyz="0 0 -0.3" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="2.57" effort="120" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="left_wrist" type="revolute">
    <parent link="left_lower_arm"/>
    <child link="left_hand"/>
    <origin xyz="0 0 -0.35" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.0472" upper="1.0472" effort="80" velocity="10"/>
    <dynamics damping="1.0" friction="0.001"/>
  </joint>
  <joint name="head" type="fixed">
    <parent link="torso"/>
    <child link="head"/>
    <origin xyz="0 0 0.19" rpy="0 0 0"/>
  </joint>
</robot>
