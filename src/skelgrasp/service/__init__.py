"""Vision services: skelgrasp's detector behind ROS 1 (and HTTP) interfaces.

:mod:`.ros_msgs` converts ROS messages to and from numpy without importing ROS;
:mod:`.ros_node` is the ROS 1 node (needs ``rospy``, see docs/robot.md).
"""

__all__: list[str] = []
