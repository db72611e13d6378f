<?xml version="1.0"?>
<!-- A 7-joint serial arm (shoulder, elbow, wrist: alternating roll and pitch axes) of
     the size of a light collaborative robot; masses and inertias are rounded estimates of
     solid aluminium links. It exercises N = 7 and a 3-D, coupled inertia matrix. -->
<robot name="arm7">
  <link name="world"/>  <!-- the base is bolted down: a fixed joint to the world -->
  <joint name="world_to_base" type="fixed"><parent link="world"/><child link="base_link"/></joint>
  <link name="base_link"><inertial><mass value="5"/><inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.03"/></inertial></link>
  <joint name="joint1" type="revolute"><parent link="base_link"/><child link="link1"/><origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9" upper="2.9" effort="150" velocity="2"/></joint>
  <link name="link1"><inertial><origin xyz="0 0.01 0.1"/><mass value="4.0"/><inertia ixx="0.015833" ixy="0" ixz="0" iyy="0.015833" iyz="0" izz="0.005000"/></inertial></link>
  <joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.9" upper="2.9" effort="150" velocity="2"/></joint>
  <link name="link2"><inertial><origin xyz="0 0.01 0.05"/><mass value="4.0"/><inertia ixx="0.015833" ixy="0" ixz="0" iyy="0.015833" iyz="0" izz="0.005000"/></inertial></link>
  <joint name="joint3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9" upper="2.9" effort="150" velocity="2"/></joint>
  <link name="link3"><inertial><origin xyz="0 0.01 0.1"/><mass value="3.0"/><inertia ixx="0.011875" ixy="0" ixz="0" iyy="0.011875" iyz="0" izz="0.003750"/></inertial></link>
  <joint name="joint4" type="revolute"><parent link="link3"/><child link="link4"/><origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 -1 0"/><limit lower="-2.9" upper="2.9" effort="150" velocity="2"/></joint>
  <link name="link4"><inertial><origin xyz="0 0.01 0.05"/><mass value="2.7"/><inertia ixx="0.010688" ixy="0" ixz="0" iyy="0.010688" iyz="0" izz="0.003375"/></inertial></link>
  <joint name="joint5" type="revolute"><parent link="link4"/><child link="link5"/><origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9" upper="2.9" effort="150" velocity="2"/></joint>
  <link name="link5"><inertial><origin xyz="0 0.01 0.1"/><mass value="1.7"/><inertia ixx="0.006729" ixy="0" ixz="0" iyy="0.006729" iyz="0" izz="0.002125"/></inertial></link>
  <joint name="joint6" type="revolute"><parent link="link5"/><child link="link6"/><origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.9" upper="2.9" effort="150" velocity="2"/></joint>
  <link name="link6"><inertial><origin xyz="0 0.01 0.02"/><mass value="1.8"/><inertia ixx="0.002085" ixy="0" ixz="0" iyy="0.002085" iyz="0" izz="0.002250"/></inertial></link>
  <joint name="joint7" type="revolute"><parent link="link6"/><child link="link7"/><origin xyz="0 0 0.08" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9" upper="2.9" effort="150" velocity="2"/></joint>
  <link name="link7"><inertial><origin xyz="0 0.01 0.02"/><mass value="0.3"/><inertia ixx="0.000250" ixy="0" ixz="0" iyy="0.000250" iyz="0" izz="0.000375"/></inertial></link>
</robot>
