"""Vision services: the detector behind a network interface.

:mod:`skelgrasp.service.http` is ``skelgrasp serve --http`` (``pip install
'skelgrasp[serve]'``); :mod:`skelgrasp.service.bench` is ``skelgrasp bench serve``;
:mod:`skelgrasp.service.ros_node` is the ROS 1 node (needs ``rospy``, see docs/robot.md)
and :mod:`skelgrasp.service.ros_msgs` its message conversions, which need no ROS.
Nothing here is imported by the core.
"""

__all__: list[str] = []
