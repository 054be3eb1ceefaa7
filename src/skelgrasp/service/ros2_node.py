"""``skelgrasp ros2``: the vision node for ROS 2 (Jazzy), through rclpy.

The node ``skelgrasp`` subscribes to a depth image (``sensor_msgs/Image``, ``16UC1`` in
millimetres or ``32FC1`` in metres; or image_transport's ``.../compressedDepth``
``sensor_msgs/CompressedImage``), its ``sensor_msgs/CameraInfo`` and optionally a colour
image (raw, or a JPEG/PNG ``.../compressed`` topic), and for every frame publishes

* ``/skelgrasp/grasps`` (``geometry_msgs/PoseArray``): every object's best grasp, best
  first, stamped with the depth image's stamp and frame, or in the base frame with
  ``--cam-to-base``; a pose's position is the grasp's ``position_cam_m`` (its
  ``position_base_m``) and its orientation the gripper frame (x closing, z approach);
* ``/skelgrasp/markers`` (``visualization_msgs/MarkerArray``): one box per grasp.

It serves ``/skelgrasp/detect`` (``std_srvs/srv/Trigger``): a detection on the latest
frame, answering ``success`` and, in ``message``, the JSON of ``skelgrasp detect --json``
(or ``error: ...`` when there is no frame yet or the frame is bad).

The CameraInfo in effect is the latest one received (camera drivers publish it with
every frame); a colour image is paired with a depth frame when their stamps are within
``COLOR_SLOP_S``. Callbacks run one at a time on rclpy's single-threaded executor, so
detections never overlap. The detector options are ROS parameters with the names of the
command-line options (``gripper_opening_m``, ``strategy``, ``plan_in``, ...), set from
the command line or ``--ros-args -p NAME:=VALUE``, and changeable at run time
(``ros2 param set``); a value the command line would refuse is refused.

The frames are a stream (:class:`~skelgrasp.stream.Stream`): each frame is handed the
support of the frame before, kept while the frame agrees with it and fitted anew when
the camera or the table moves, and the grasp is held. The node keeps the stream's state
and hands it to the worker with each frame, so a replaced worker loses nothing. A
changed parameter starts the stream afresh; ``--no-stream`` (the parameter ``stream``)
detects each frame on its own.

Needs the ROS 2 Jazzy wheels: ``pip install 'skelgrasp[ros2]'`` (no ROS installation).
"""

from __future__ import annotations

import argparse
import json
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import InputError
from ..stream import StreamState
from .pool import (
    DEFAULT_MEMORY_MB,
    DEFAULT_TIMEOUT_S,
    WORKER_START_S,
    DetectionPool,
    OverLimit,
)
from .ros_msgs import Found, detect_messages, grasp_boxes, plain_message, pose_fields_from_matrix
from .streams import FrameTimes

__all__ = ["FramePairing", "GraspNode2", "add_arguments", "detector_argv", "run"]


#: A colour image belongs to the depth frame stamped within this many seconds of it.
COLOR_SLOP_S = 0.05
NODE_NAME = "skelgrasp"
_INSTALL = "the ROS 2 node needs rclpy and the message packages: pip install 'skelgrasp[ros2]'"


def _stamp_s(msg: Any) -> float:
    return float(msg.header.stamp.sec) + float(msg.header.stamp.nanosec) * 1e-9


class FramePairing:
    """Pairs each depth image with the latest CameraInfo and, when a colour topic is
    used, the colour image nearest in time (within ``slop_s``).

    :meth:`depth`, :meth:`info` and :meth:`color` take messages as they arrive and
    return ``(depth, info, color)`` when a frame is complete, else None. A depth image
    whose colour has not arrived yet waits (the latest such one only) until it does.
    """

    def __init__(self, *, use_color: bool, slop_s: float = COLOR_SLOP_S, keep: int = 8) -> None:
        self.use_color, self.slop_s = use_color, slop_s
        self.latest_info: Any = None
        self._colors: deque[Any] = deque(maxlen=keep)
        self._waiting: Any = None

    def info(self, msg: Any) -> tuple[Any, Any, Any] | None:
        self.latest_info = msg
        return self._complete()

    def color(self, msg: Any) -> tuple[Any, Any, Any] | None:
        self._colors.append(msg)
        return self._complete()

    def depth(self, msg: Any) -> tuple[Any, Any, Any] | None:
        self._waiting = msg
        return self._complete()

    def _complete(self) -> tuple[Any, Any, Any] | None:
        depth, info = self._waiting, self.latest_info
        if depth is None or info is None:
            return None
        color = None
        if self.use_color:
            t = _stamp_s(depth)
            near = [c for c in self._colors if abs(_stamp_s(c) - t) <= self.slop_s]
            if not near:
                return None
            color = min(near, key=lambda c: abs(_stamp_s(c) - t))
        self._waiting = None
        return depth, info, color


def _detector_parser() -> argparse.ArgumentParser:
    from ..options import OptionParser, add_detector_options

    parser = OptionParser(prog="skelgrasp ros2", add_help=False)
    add_detector_options(parser)
    return parser


def _detector_actions() -> list[argparse.Action]:
    return [a for a in _detector_parser()._actions if a.option_strings]


def detector_argv(values: dict[str, Any]) -> list[str]:
    """The detector options as command-line words, from ``{dest: value}`` (ROS
    parameters named like the options' ``dest``); None leaves an option at its default."""
    argv: list[str] = []
    for action in _detector_actions():
        value = values.get(action.dest)
        if value is None or value is False or value == [] or value == "":
            continue
        flag = action.option_strings[0]
        if action.nargs == 0:  # a switch: --paper, --no-palm-check
            argv.append(flag)
        elif isinstance(value, (list, tuple)) and isinstance(action, argparse._AppendAction):
            for item in value:
                argv += [flag, str(item)]
        elif isinstance(value, (list, tuple)):  # --palm-m 0.14,0.05
            argv += [flag, ",".join(str(v) for v in value)]
        else:
            argv += [flag, str(value)]
    return argv


def _config(values: dict[str, Any]):
    from ..options import config_from_args

    args = _detector_parser().parse_args(detector_argv(values))
    return config_from_args(args)


class GraspNode2:
    """The rclpy node; see the module docstring."""

    def __init__(
        self,
        rclpy: Any,
        *,
        depth_topic: str,
        info_topic: str,
        color_topic: str | None,
        cam_to_base: np.ndarray | None,
        base_frame: str,
        detector: dict[str, Any],
        pool: DetectionPool | None = None,
        stream: bool = True,
    ) -> None:
        from geometry_msgs.msg import Pose, PoseArray
        from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image
        from std_srvs.srv import Trigger
        from visualization_msgs.msg import Marker, MarkerArray

        self.node = Node(NODE_NAME)
        self._Pose, self._PoseArray = Pose, PoseArray
        self._Marker, self._MarkerArray = Marker, MarkerArray
        self._SetParametersResult = SetParametersResult
        self.cam_to_base, self.base_frame = cam_to_base, base_frame
        self.pool = pool
        self._names = list(detector)
        for name, value in detector.items():
            self.node.declare_parameter(name, value, ParameterDescriptor(dynamic_typing=True))
        self.node.declare_parameter("stream", stream)
        self.config = _config(self._parameters())
        self.streaming = bool(self.node.get_parameter("stream").value)  # or --ros-args -p
        self.state = StreamState()  # what the stream's next frame starts from
        self.frames = FrameTimes()
        self.node.add_on_set_parameters_callback(self._on_parameters)

        self.pairing = FramePairing(use_color=color_topic is not None)
        self.latest: tuple[Any, Any, Any] | None = None
        self._latest_det: tuple[Any, Any] | None = None  # (frame, its detection)
        qos = qos_profile_sensor_data
        n = self.node
        n.create_subscription(_image_type(depth_topic, Image, CompressedImage), depth_topic,
                              lambda m: self._frame(self.pairing.depth(m)), qos)  # fmt: skip
        n.create_subscription(CameraInfo, info_topic,
                              lambda m: self._frame(self.pairing.info(m)), qos)  # fmt: skip
        if color_topic is not None:
            n.create_subscription(_image_type(color_topic, Image, CompressedImage), color_topic,
                                  lambda m: self._frame(self.pairing.color(m)), qos)  # fmt: skip
        self.grasps_pub = n.create_publisher(PoseArray, "~/grasps", 10)
        self.markers_pub = n.create_publisher(MarkerArray, "~/markers", 10)
        n.create_service(Trigger, "~/detect", self._on_detect)

    # -- parameters ----------------------------------------------------------------------

    def _parameters(self, changed: tuple[Any, ...] | list[Any] = ()) -> dict[str, Any]:
        values = {name: self.node.get_parameter(name).value for name in self._names}
        values.update({p.name: p.value for p in changed if p.name in values})
        return values

    def _on_parameters(self, params: list[Any]) -> Any:
        if not any(p.name in self._names or p.name == "stream" for p in params):
            return self._SetParametersResult(successful=True)  # not the detector's
        try:
            config = _config(self._parameters(params))
        except InputError as exc:
            return self._SetParametersResult(successful=False, reason=str(exc))
        self.config = config
        self.streaming = next((p.value for p in params if p.name == "stream"), self.streaming)
        self.state = StreamState()  # the stream starts afresh with the new detector
        self._latest_det = None
        return self._SetParametersResult(successful=True)

    # -- frames --------------------------------------------------------------------------

    def detect(self, frame: tuple[Any, Any, Any]) -> Found:
        """The detection of one ``(depth, info, color)`` frame, the stream's next unless
        the node detects each frame on its own; in the pool's worker, within its limits,
        when the node has one.

        Raises
        ------
        InputError, OverLimit, RuntimeError
            A bad frame; one past the time or memory limit; a worker that died.
        """
        if self._latest_det is not None and self._latest_det[0] is frame:
            return self._latest_det[1]
        depth, info, color = (plain_message(m) for m in frame)
        args = (depth, info, color, self.config, self.cam_to_base,
                self.state if self.streaming else None)  # fmt: skip
        if self.pool is None:
            det = detect_messages(*args)
        else:
            det = self.pool.run(detect_messages, *args)
        if self.streaming:
            self.state = det.state
        self.frames.add(det.kept, det.detect_ms)
        self._latest_det = (frame, det)
        return det

    def _frame(self, frame: tuple[Any, Any, Any] | None) -> None:
        if frame is None:
            return
        self.latest = frame
        try:
            det = self.detect(frame)
        except (InputError, OverLimit, RuntimeError) as exc:
            self.node.get_logger().warning(f"skipped a frame: {exc}")
            return
        self.publish(det, frame[0].header)

    def _header(self, image_header: Any) -> Any:
        if self.cam_to_base is None:
            return image_header
        header = type(image_header)()
        header.stamp, header.frame_id = image_header.stamp, self.base_frame
        return header

    def publish(self, det: Any, image_header: Any) -> None:
        """The grasps as a PoseArray and boxes as a MarkerArray, best first."""
        base = self.cam_to_base is not None
        header = self._header(image_header)
        poses = self._PoseArray(header=header)
        for g in det.grasps:
            fields = pose_fields_from_matrix(g.pose_base if base else g.pose_cam)
            position = g.position_base_m if base else g.position_cam_m
            pose = self._Pose()
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
            q = pose.orientation
            q.x, q.y, q.z, q.w = fields["orientation"]
            poses.poses.append(pose)
        markers = self._MarkerArray()
        clear = self._Marker(header=header, action=self._Marker.DELETEALL)
        markers.markers.append(clear)
        for i, (pose, box) in enumerate(
            zip(poses.poses, grasp_boxes(det, self.config.gripper.finger_width_m, base=base))
        ):
            m = self._Marker(header=header, ns=NODE_NAME, id=i, type=self._Marker.CUBE,
                             action=self._Marker.ADD, pose=pose)  # fmt: skip
            m.scale.x, m.scale.y, m.scale.z = box["scale"]
            m.color.r, m.color.g, m.color.b, m.color.a = box["color"]
            markers.markers.append(m)
        self.grasps_pub.publish(poses)
        self.markers_pub.publish(markers)

    def _on_detect(self, request: Any, response: Any) -> Any:
        if self.latest is None:
            response.success, response.message = False, "error: no frame received yet"
            return response
        try:
            det = self.detect(self.latest)
        except (InputError, OverLimit, RuntimeError) as exc:
            response.success, response.message = False, f"error: {exc}"
            return response
        response.success, response.message = True, det.json
        return response


def _image_type(topic: str, image: Any, compressed: Any) -> Any:
    """image_transport's naming: ``.../compressed`` and ``.../compressedDepth`` are
    ``CompressedImage`` topics."""
    last = topic.rstrip("/").rsplit("/", 1)[-1]
    return compressed if last in ("compressed", "compressedDepth") else image


def _import_rclpy() -> Any:
    try:
        import rclpy
        from geometry_msgs.msg import PoseArray  # noqa: F401
        from sensor_msgs.msg import Image  # noqa: F401
        from std_srvs.srv import Trigger  # noqa: F401
        from visualization_msgs.msg import MarkerArray  # noqa: F401
    except ImportError:
        raise InputError(_INSTALL) from None
    return rclpy


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``skelgrasp ros2``."""
    from ..options import add_detector_options, positive_float

    parser.add_argument("--depth-topic", required=True,
                        help="depth sensor_msgs/Image, or a .../compressedDepth topic")
    parser.add_argument("--info-topic", required=True, help="its sensor_msgs/CameraInfo")
    parser.add_argument("--color-topic",
                        help="colour sensor_msgs/Image, or a .../compressed topic (none)")
    parser.add_argument("--cam-to-base", type=Path,
                        help="4x4 camera pose in the robot base: poses in the base frame")
    parser.add_argument("--base-frame", default="base_link",
                        help="frame_id of the poses with --cam-to-base (base_link)")
    parser.add_argument("--timeout-s", type=positive_float, default=DEFAULT_TIMEOUT_S,
                        help="a detection running longer is stopped and the frame skipped "
                        f"({DEFAULT_TIMEOUT_S:g})")
    parser.add_argument("--max-memory-mb", type=positive_float, default=DEFAULT_MEMORY_MB,
                        help="memory one detection may add to its worker process "
                        f"({DEFAULT_MEMORY_MB:g})")
    parser.add_argument("--no-stream", dest="stream", action="store_false",
                        help="detect each frame on its own, not keeping the support and "
                        "holding the grasp from frame to frame (parameter stream)")  # fmt: skip
    parser.add_argument("--ros-args", nargs=argparse.REMAINDER, default=None,
                        help="the rest goes to ROS (remappings, -p NAME:=VALUE)")
    add_detector_options(parser)  # fmt: skip


def _detector_values(args: argparse.Namespace) -> dict[str, Any]:
    """The detector options of the command line as ROS parameter values."""
    values: dict[str, Any] = {}
    for action in _detector_actions():
        value = getattr(args, action.dest)
        if isinstance(value, tuple):
            value = [float(v) for v in value]
        values[action.dest] = value if value != [] else None  # ROS has no empty untyped list
    return values


def run(args: argparse.Namespace) -> int:
    """Entry point of ``skelgrasp ros2``; spins until Ctrl-C or SIGTERM."""
    from ..io.files import load_transform

    rclpy = _import_rclpy()
    cam_to_base = load_transform(args.cam_to_base) if args.cam_to_base else None
    _config(_detector_values(args))  # refuse bad options before ROS starts
    ros_args = ["--ros-args", *args.ros_args] if args.ros_args is not None else []
    # Each frame is detected in a worker process within the limits (docs/robot.md).
    pool = DetectionPool(1, timeout_s=args.timeout_s, memory_mb=args.max_memory_mb)
    rclpy.init(args=["skelgrasp", *ros_args])
    node = None
    try:
        node = GraspNode2(
            rclpy, depth_topic=args.depth_topic, info_topic=args.info_topic,
            color_topic=args.color_topic, cam_to_base=cam_to_base, base_frame=args.base_frame,
            detector=_detector_values(args), pool=pool, stream=args.stream,
        )  # fmt: skip
        # Ready means able to answer: the worker has loaded (a cold numba cache takes a
        # minute or more), as the HTTP service's /ready says.
        if not pool.wait_ready(WORKER_START_S):
            node.node.get_logger().warning(
                f"no detection worker loaded in {WORKER_START_S:g} s; frames wait for one"
            )
        node.node.get_logger().info(
            f"ready: {args.depth_topic} -> {node.node.get_fully_qualified_name()}/grasps"
        )
        print(json.dumps({"ready": node.node.get_fully_qualified_name()}), flush=True)
        rclpy.spin(node.node)
    except KeyboardInterrupt:
        pass
    except Exception as exc:  # rclpy's ExternalShutdownException on SIGTERM, among others
        if type(exc).__name__ != "ExternalShutdownException":
            raise
    finally:
        pool.close()
        if rclpy.ok():
            rclpy.shutdown()
        if node is not None:  # the frames that kept the support apart from those fitted
            print(json.dumps({"stopped": NODE_NAME, "frames": node.frames.to_dict()}), flush=True)
    return 0
