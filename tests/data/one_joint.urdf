<?xml version="1.0"?>
<!-- One joint turning about the vertical axis: no gravity torque, so with Coulomb friction
     left out the plant is linear (the python-control test): its effort limit is beyond any
     torque the motor makes, and its stops beyond any motion of the tests. -->
<robot name="one_joint">
  <link name="base"/>
  <joint name="axis" type="revolute">
    <parent link="base"/>
    <child link="disc"/>
    <origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-100" upper="100" effort="1000" velocity="10"/>
  </joint>
  <link name="disc">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.004"/>
    </inertial>
  </link>
</robot>
