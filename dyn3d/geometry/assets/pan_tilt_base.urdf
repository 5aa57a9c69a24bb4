<?xml version="1.0"?>
<!-- dyn3d: a mobile base with a pan-tilt camera head.
     The base moves in the floor plane through three virtual joints (x, y, yaw) from the world
     frame, so one joint vector describes the whole ego-pose. Links follow ROS body axes
     (x forward, y left, z up); camera_optical_frame has OpenCV axes (x right, y down, z forward)
     via the standard fixed rotation rpy = (-pi/2, 0, -pi/2). Camera height at zero tilt: 1.35 m. -->
<robot name="dyn3d_pan_tilt_base">
  <link name="world"/>
  <link name="base_x_link"/>
  <link name="base_y_link"/>
  <link name="base_link"/>
  <link name="mast_link"/>
  <link name="pan_link"/>
  <link name="tilt_link"/>
  <link name="camera_link"/>
  <link name="camera_optical_frame"/>

  <joint name="base_x" type="prismatic">
    <parent link="world"/>
    <child link="base_x_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="100" velocity="1.5"/>
  </joint>
  <joint name="base_y" type="prismatic">
    <parent link="base_x_link"/>
    <child link="base_y_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-100" upper="100" effort="100" velocity="1.5"/>
  </joint>
  <joint name="base_yaw" type="revolute">
    <parent link="base_y_link"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1000" upper="1000" effort="100" velocity="2.0"/>
  </joint>
  <joint name="mast" type="fixed">
    <parent link="base_link"/>
    <child link="mast_link"/>
    <origin xyz="0.10 0 1.25" rpy="0 0 0"/>
  </joint>
  <joint name="pan" type="revolute">
    <parent link="mast_link"/>
    <child link="pan_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="10" velocity="3.0"/>
  </joint>
  <joint name="tilt" type="revolute">
    <parent link="pan_link"/>
    <child link="tilt_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.785" upper="1.047" effort="10" velocity="3.0"/>
  </joint>
  <joint name="camera_mount" type="fixed">
    <parent link="tilt_link"/>
    <child link="camera_link"/>
    <origin xyz="0.04 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="camera_optical" type="fixed">
    <parent link="camera_link"/>
    <child link="camera_optical_frame"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
  </joint>
</robot>
