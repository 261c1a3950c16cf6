<?xml version="1.0" ?>
<!-- Hand-written test fixture (not PartNet-derived), laid out like a PartNet-Mobility URDF:
     y-up link frames under a fixed base joint with rpy (pi/2, 0, -pi/2), meshes placed by
     visual origins, a revolute door, a prismatic drawer, and a helper link carrying a
     prismatic joint whose child knob turns on a continuous joint. The meshes (cabinet.obj,
     door.obj, drawer.obj, knob.obj) are generated into tmp_path by tests/assets/conftest.py. -->
<robot name="fixture_door_drawer">
  <link name="base"/>
  <link name="link_body">
    <visual name="body">
      <origin xyz="0 0 0"/>
      <geometry><mesh filename="textured_objs/cabinet.obj"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 0"/>
      <geometry><mesh filename="textured_objs/cabinet.obj"/></geometry>
    </collision>
  </link>
  <joint name="joint_body" type="fixed">
    <origin rpy="1.570796326794897 0 -1.570796326794897" xyz="0 0 0"/>
    <child link="link_body"/>
    <parent link="base"/>
  </joint>
  <link name="link_door">
    <visual name="door">
      <origin xyz="0.4 -0.1 -0.31"/>
      <geometry><mesh filename="textured_objs/door.obj"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.4 -0.1 -0.31"/>
      <geometry><mesh filename="textured_objs/door.obj"/></geometry>
    </collision>
  </link>
  <joint name="joint_door" type="revolute">
    <origin xyz="-0.4 0.1 0.31"/>
    <axis xyz="0 -1 0"/>
    <child link="link_door"/>
    <parent link="link_body"/>
    <limit lower="0.0" upper="1.5707963267948966"/>
  </joint>
  <link name="link_drawer">
    <visual name="drawer">
      <origin xyz="0 0 0"/>
      <geometry><mesh filename="textured_objs/drawer.obj"/></geometry>
    </visual>
  </link>
  <joint name="joint_drawer" type="prismatic">
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 2"/>
    <child link="link_drawer"/>
    <parent link="link_body"/>
    <limit lower="0" upper="0.3"/>
  </joint>
  <link name="link_knob_helper"/>
  <joint name="joint_knob_slide" type="prismatic">
    <origin xyz="0.2 0.35 0"/>
    <axis xyz="0 1 0"/>
    <child link="link_knob_helper"/>
    <parent link="link_body"/>
    <limit lower="-0.05" upper="-0.01"/>
  </joint>
  <link name="link_knob">
    <visual name="knob">
      <origin xyz="0 0 0"/>
      <geometry><mesh filename="textured_objs/knob.obj"/></geometry>
    </visual>
  </link>
  <joint name="joint_knob" type="continuous">
    <origin xyz="0 0 0"/>
    <axis xyz="0 1 0"/>
    <child link="link_knob"/>
    <parent link="link_knob_helper"/>
  </joint>
</robot>
