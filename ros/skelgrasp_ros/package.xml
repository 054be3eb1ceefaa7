<?xml version="1.0"?>
<package format="2">
  <name>skelgrasp_ros</name>
  <version>0.1.0</version>
  <description>ROS 1 vision node of skelgrasp: the DetectGrasps service and a topic mode.</description>
  <maintainer email="skelgrasp@users.noreply.github.com">skelgrasp developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>catkin</buildtool_depend>
  <build_depend>message_generation</build_depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>std_msgs</depend>
  <depend>visualization_msgs</depend>
  <exec_depend>message_runtime</exec_depend>
  <exec_depend>message_filters</exec_depend>
  <exec_depend>rospy</exec_depend>
</package>
