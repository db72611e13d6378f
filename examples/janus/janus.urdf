<?xml version="1.0"?>
<!-- The vision system of the Janus robot (paper, section 4): two links in series on two
     revolute joints, a pan about the vertical axis and a tilt about the horizontal one, with a
     stereo pair of cameras at the far end. Dimensions and masses are estimates for an
     aluminium pan-tilt head with two small industrial cameras (about 150 g each); the paper
     gives none. The joint ranges admit Table 2's moves (up to 4 rad). -->
<robot name="janus">
  <link name="world"/>  <!-- the base is bolted down: a fixed joint to the world -->
  <joint name="world_to_base" type="fixed"><parent link="world"/><child link="base_link"/></joint>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.04"/>
      <mass value="2.0"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.006"/>
    </inertial>
  </link>

  <joint name="pan" type="revolute">
    <parent link="base_link"/>
    <child link="pan_link"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-5.0" upper="5.0" effort="15" velocity="10"/>
  </joint>

  <!-- U-shaped bracket carrying the tilt motor on one side -->
  <link name="pan_link">
    <inertial>
      <origin xyz="0.0 0.02 0.06"/>
      <mass value="0.8"/>
      <inertia ixx="0.0015" ixy="0" ixz="0" iyy="0.0012" iyz="0" izz="0.0010"/>
    </inertial>
  </link>

  <joint name="tilt" type="revolute">
    <parent link="pan_link"/>
    <child link="tilt_link"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-5.0" upper="5.0" effort="15" velocity="10"/>
  </joint>

  <!-- camera bar: its centre of mass ahead of and above the tilt axis, so gravity loads it -->
  <link name="tilt_link">
    <inertial>
      <origin xyz="0.02 0 0.02"/>
      <mass value="0.4"/>
      <inertia ixx="0.0008" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0008"/>
    </inertial>
  </link>

  <joint name="left_camera_mount" type="fixed">
    <parent link="tilt_link"/>
    <child link="left_camera"/>
    <origin xyz="0.05 0.06 0.03" rpy="0 0 0"/>
  </joint>
  <link name="left_camera">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="0.00004" ixy="0" ixz="0" iyy="0.00006" iyz="0" izz="0.00006"/>
    </inertial>
  </link>

  <joint name="right_camera_mount" type="fixed">
    <parent link="tilt_link"/>
    <child link="right_camera"/>
    <origin xyz="0.05 -0.06 0.03" rpy="0 0 0"/>
  </joint>
  <link name="right_camera">
    <inertial>
      <origin xyz="0.02 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="0.00004" ixy="0" ixz="0" iyy="0.00006" iyz="0" izz="0.00006"/>
    </inertial>
  </link>
</robot>
