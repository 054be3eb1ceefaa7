cmake_minimum_required(VERSION 3.0.2)
project(skelgrasp_ros)
# skelgrasp itself is a Python package: pip install skelgrasp (see docs/robot.md).
find_package(catkin REQUIRED COMPONENTS message_generation geometry_msgs sensor_msgs std_msgs)
add_message_files(FILES Grasp.msg)
add_service_files(FILES DetectGrasps.srv)
generate_messages(DEPENDENCIES geometry_msgs sensor_msgs std_msgs)
catkin_package(CATKIN_DEPENDS message_runtime geometry_msgs sensor_msgs std_msgs visualization_msgs)
catkin_install_python(PROGRAMS scripts/skelgrasp_node
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY launch msg srv DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
