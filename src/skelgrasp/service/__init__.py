"""Vision services: the detector behind a network interface.

:mod:`skelgrasp.service.http` is ``skelgrasp serve --http`` (``pip install
'skelgrasp[serve]'``); :mod:`skelgrasp.service.bench` is ``skelgrasp bench serve``;
:mod:`skelgrasp.service.ros_node` is the ROS 1 node (needs ``rospy``, see docs/robot.md)
and :mod:`skelgrasp.service.ros_msgs` its message conversions, which need no ROS;
:mod:`skelgrasp.service.ros2_node` is ``skelgrasp ros2``. :mod:`skelgrasp.service.pool`
runs their detections in worker processes, and :mod:`skelgrasp.service.streams` keeps
their streams' states between frames. Nothing here is imported by the core.
"""

__all__: list[str] = []
