"""The ROS 1 vision node: the ``~detect_grasps`` service and a topic mode.

Service ``~detect_grasps`` (``skelgrasp_ros/DetectGrasps``): a depth image, its camera
info and an optional colour image in; every object's best grasp out, in the depth
image's frame, with a ``reason`` when there is none. A bad request (unknown encoding,
sizes that disagree) is answered with no grasp and the error as the reason, and the node
keeps serving.

Topic mode (``~mode: topic`` or ``both``): ``depth`` and ``camera_info`` are
synchronized by stamp; each pair publishes the best grasp on ``~best_grasp``
(``geometry_msgs/PoseStamped``) and every grasp on ``~markers``
(``visualization_msgs/MarkerArray``: one box per grasp, opening x finger width).
``~depth_transport: compressedDepth`` subscribes to image_transport's
``depth/compressedDepth`` (``sensor_msgs/CompressedImage``, PNG or RVL, 16-bit or
quantized 32-bit) instead of the raw ``depth``. ``~color: true`` adds the colour image
(``color``, or ``color/compressed`` with ``~color_transport: compressed``, JPEG or PNG),
synchronized by nearest stamp, for the colour edges. The topic frames are a stream
(:class:`~skelgrasp.stream.Stream`, ``~stream: true``): each is handed the support of
the frame before, kept while the frame agrees with it and fitted anew when the camera or
the table moves, and the grasp is held; ``~stream: false`` detects each on its own. A
service request is a frame on its own (its client may be any camera).

The message classes come from a catkin build of ``ros/skelgrasp_ros`` when there is
one; otherwise genpy generates them from the package's ``.msg``/``.srv`` files into a
cache folder (``$SKELGRASP_ROS_GEN_DIR``, default ``~/.cache/skelgrasp/ros``), which is
what a plain Debian ROS install (no catkin workspace) needs.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ..core.errors import InputError
from ..core.memory import keep_freed_memory
from ..stream import StreamState
from .pool import DEFAULT_MEMORY_MB, DEFAULT_TIMEOUT_S, DetectionPool, OverLimit
from .ros_msgs import Found, detect_messages, grasp_boxes, plain_message, pose_fields_from_matrix
from .streams import FrameTimes

__all__ = ["generate_interfaces", "load_interfaces", "main"]

PACKAGE = "skelgrasp_ros"
_DEPENDENCIES = ("std_msgs", "geometry_msgs", "sensor_msgs")


def _msg_dirs(package: str) -> list[str]:
    """Folders holding ``package``'s .msg files: ROS_PACKAGE_PATH, then the Debian and
    ROS-distribution locations."""
    roots = [p for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    roots += ["/usr/share", *sorted(str(p) for p in Path("/opt/ros").glob("*/share"))]
    return [str(Path(r) / package / "msg") for r in roots if (Path(r) / package / "msg").is_dir()]


def generate_interfaces(package_dir: Path, out_dir: Path) -> Path:
    """Generate the Python classes of ``package_dir``'s msg/ and srv/ into
    ``out_dir/KEY/skelgrasp_ros``, where KEY is a digest of the definitions; return
    ``out_dir/KEY`` (to put on ``sys.path``).

    The package is generated in a private folder and renamed into place, so that two
    processes generating at once (a node and its client) never import a half-written
    file: the first rename wins and the other process uses its package. Changed
    definitions get a new KEY, so an old package is never taken for them.
    """
    digest = hashlib.sha1()
    for path in sorted((package_dir / "msg").glob("*.msg")) + sorted(
        (package_dir / "srv").glob("*.srv")
    ):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    home = out_dir / digest.hexdigest()[:16]
    home.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".generating-", dir=home))
    try:
        _generate_package(package_dir, scratch)
        try:
            os.rename(scratch / PACKAGE, home / PACKAGE)
        except OSError:  # another process's complete package is there already
            pass
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    importlib.invalidate_caches()
    return home


def _generate_package(package_dir: Path, out_dir: Path) -> None:
    """genpy's classes of ``package_dir``'s msg/ and srv/ in ``out_dir/skelgrasp_ros``."""
    from genpy.generate_initpy import write_modules
    from genpy.generator import MsgGenerator, SrvGenerator

    search = {PACKAGE: [str(package_dir / "msg")]}
    for dep in _DEPENDENCIES:
        dirs = _msg_dirs(dep)
        if not dirs:
            deb = "ros-" + dep.replace("_", "-")
            raise InputError(
                f"cannot find the {dep} message definitions (Debian: apt install {deb})"
            )
        search[dep] = dirs
    root = out_dir / PACKAGE
    for kind, gen in (("msg", MsgGenerator()), ("srv", SrvGenerator())):
        files = sorted(str(p) for p in (package_dir / kind).glob(f"*.{kind}"))
        target = root / kind
        target.mkdir(parents=True, exist_ok=True)
        if gen.generate_messages(PACKAGE, files, str(target), search):
            raise InputError(f"genpy could not generate the {kind} files of {package_dir}")
        write_modules(str(target))
    (root / "__init__.py").write_text("")


def load_interfaces(package_dir: Path | None) -> tuple[Any, Any]:
    """The ``skelgrasp_ros.msg`` and ``skelgrasp_ros.srv`` modules (built or generated)."""
    try:
        return importlib.import_module(f"{PACKAGE}.msg"), importlib.import_module(f"{PACKAGE}.srv")
    except ImportError:
        if package_dir is None:
            raise
    cache = Path(os.environ.get("SKELGRASP_ROS_GEN_DIR", Path.home() / ".cache/skelgrasp/ros"))
    sys.path.insert(0, str(generate_interfaces(package_dir, cache)))
    for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
        del sys.modules[name]
    return importlib.import_module(f"{PACKAGE}.msg"), importlib.import_module(f"{PACKAGE}.srv")


class GraspNode:
    """Runs :func:`skelgrasp.detect` on ROS messages; see the module docstring."""

    def __init__(
        self,
        rospy: Any,
        msg: Any,
        srv: Any,
        *,
        strategy: str,
        pool: DetectionPool | None = None,
        stream: bool = True,
    ) -> None:
        from ..config import DetectorConfig

        self.rospy, self.msg, self.srv = rospy, msg, srv
        self.config = DetectorConfig(strategy)
        self.pool = pool
        self.streaming = stream
        # The topic stream's next frame starts from this. Two frames detected at once
        # (two workers) both start from it, and the one finishing last goes on.
        self.state = StreamState()
        self.frames = FrameTimes()

    def detect(
        self, depth_msg: Any, info_msg: Any, color_msg: Any = None, *, in_stream: bool = False
    ) -> Found:
        """Detect on a depth ``Image`` or ``CompressedImage``, its ``CameraInfo`` and an
        optional colour ``Image`` or ``CompressedImage``; with ``in_stream``, as the
        topic stream's next frame (unless ``~stream`` is false); in the pool's worker,
        within its limits, when the node has one.

        Raises
        ------
        InputError, OverLimit, RuntimeError
            A bad frame; one past the time or memory limit; a worker that died.
        """
        streaming = in_stream and self.streaming
        args = (plain_message(depth_msg), plain_message(info_msg), plain_message(color_msg),
                self.config, None, self.state if streaming else None)  # fmt: skip
        if self.pool is None:
            found = detect_messages(*args)
        else:
            found = self.pool.run(detect_messages, *args)
        if streaming:
            self.state = found.state
        self.frames.add(found.kept, found.detect_ms)
        return found

    def grasp_messages(self, det: Any, header: Any) -> list[Any]:
        out = []
        for g in det.grasps:
            m = self.msg.Grasp()
            m.pose.header = header
            f = pose_fields_from_matrix(g.pose_cam)
            p, q = m.pose.pose.position, m.pose.pose.orientation
            p.x, p.y, p.z = f["position"]
            q.x, q.y, q.z, q.w = f["orientation"]
            m.opening_m, m.grasp_depth_m = float(g.opening_m), float(g.grasp_depth_m)
            m.score = 1.0 / (1.0 + float(g.centroid_distance_px))
            m.u_px, m.v_px, m.angle_rad = float(g.u_px), float(g.v_px), float(g.angle_rad)
            m.object_id = int(g.object_id)
            m.relies_on_unseen = bool(g.relies_on_unseen)
            out.append(m)
        return out

    def handle_service(self, req: Any) -> Any:
        res = self.srv.DetectGraspsResponse()
        start = time.perf_counter()
        try:
            det = self.detect(req.depth, req.info)
        except (InputError, OverLimit, RuntimeError) as exc:
            res.reason = f"error: {exc}"
            self.rospy.logwarn("skelgrasp: bad request: %s", exc)
            return res
        res.grasps = self.grasp_messages(det, req.depth.header)
        res.reason = det.reason or ""
        res.detect_ms = (time.perf_counter() - start) * 1000.0
        return res

    def start_topics(
        self, *, depth_transport: str = "raw", color: bool = False, color_transport: str = "raw"
    ) -> None:
        import message_filters
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image
        from visualization_msgs.msg import Marker, MarkerArray

        rospy = self.rospy
        self._pose_pub = rospy.Publisher("~best_grasp", PoseStamped, queue_size=1)
        self._marker_pub = rospy.Publisher("~markers", MarkerArray, queue_size=1)
        self._Marker, self._MarkerArray = Marker, MarkerArray
        if depth_transport == "compressedDepth":
            depth_sub = message_filters.Subscriber("depth/compressedDepth", CompressedImage)
        else:
            depth_sub = message_filters.Subscriber("depth", Image)
        subs = [depth_sub, message_filters.Subscriber("camera_info", CameraInfo)]
        if color:
            subs.append(
                message_filters.Subscriber("color/compressed", CompressedImage)
                if color_transport == "compressed"
                else message_filters.Subscriber("color", Image)
            )
            # a colour camera's stamps are its own: the nearest within 50 ms
            self._sync = message_filters.ApproximateTimeSynchronizer(subs, 5, 0.05)
        else:
            self._sync = message_filters.TimeSynchronizer(subs, 5)
        self._sync.registerCallback(self.handle_frame)

    def handle_frame(self, depth_msg: Any, info_msg: Any, color_msg: Any = None) -> None:
        try:
            det = self.detect(depth_msg, info_msg, color_msg, in_stream=True)
        except (InputError, OverLimit, RuntimeError) as exc:
            self.rospy.logwarn("skelgrasp: skipped a frame: %s", exc)
            return
        grasps = self.grasp_messages(det, depth_msg.header)
        markers = self._MarkerArray()
        clear = self._Marker()
        clear.action = self._Marker.DELETEALL
        markers.markers.append(clear)
        for i, (m, fields) in enumerate(
            zip(grasps, grasp_boxes(det, self.config.gripper.finger_width_m))
        ):
            box = self._Marker()
            box.header = depth_msg.header
            box.ns, box.id = "skelgrasp", i
            box.type, box.action = self._Marker.CUBE, self._Marker.ADD
            box.pose = m.pose.pose
            box.scale.x, box.scale.y, box.scale.z = fields["scale"]
            box.color.r, box.color.g, box.color.b, box.color.a = fields["color"]
            markers.markers.append(box)
        self._marker_pub.publish(markers)
        if grasps:
            self._pose_pub.publish(grasps[0].pose)
        else:
            self.rospy.loginfo("skelgrasp: no grasp: %s", det.reason)


def main(argv: list[str] | None = None, *, package_dir: Path | None = None) -> int:
    """Run the node (``rosrun skelgrasp_ros skelgrasp_node``); blocks until shutdown."""
    keep_freed_memory()  # each frame's arrays reuse the last one's pages (see _memory)
    try:
        import rospy
    except ImportError:
        print("error: the ROS node needs rospy (see docs/robot.md)", file=sys.stderr)
        return 2
    try:
        msg, srv = load_interfaces(package_dir)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rospy.init_node("skelgrasp", argv=argv)
    mode = rospy.get_param("~mode", "service")
    strategy = rospy.get_param("~strategy", "skeleton")
    depth_transport = rospy.get_param("~depth_transport", "raw")
    color = bool(rospy.get_param("~color", False))
    color_transport = rospy.get_param("~color_transport", "raw")
    limits = [rospy.get_param("~timeout_s", DEFAULT_TIMEOUT_S),
              rospy.get_param("~max_memory_mb", DEFAULT_MEMORY_MB)]  # fmt: skip
    workers = rospy.get_param("~workers", 1)
    stream = rospy.get_param("~stream", True)
    if (
        mode not in ("service", "topic", "both")
        or strategy not in ("skeleton", "centroid", "pca")
        or depth_transport not in ("raw", "compressedDepth")
        or color_transport not in ("raw", "compressed")
        or not all(isinstance(v, (int, float)) and v > 0 for v in limits)
        or not (isinstance(workers, int) and workers >= 1)
        or not isinstance(stream, bool)
    ):
        rospy.logerr(
            "skelgrasp: ~mode must be service|topic|both, ~strategy skeleton|centroid|pca, "
            "~depth_transport raw|compressedDepth, ~color_transport raw|compressed, "
            "~timeout_s and ~max_memory_mb positive numbers, ~workers a whole number >= 1 "
            "and ~stream true or false"
        )
        return 2
    # Each frame is detected in a worker process within the limits (docs/robot.md).
    pool = DetectionPool(workers, timeout_s=float(limits[0]), memory_mb=float(limits[1]))
    rospy.on_shutdown(pool.close)
    node = GraspNode(rospy, msg, srv, strategy=strategy, pool=pool, stream=stream)
    rospy.on_shutdown(lambda: rospy.loginfo("skelgrasp: frames %s", node.frames.to_dict()))
    if mode in ("service", "both"):
        rospy.Service("~detect_grasps", srv.DetectGrasps, node.handle_service)
    if mode in ("topic", "both"):
        node.start_topics(
            depth_transport=depth_transport, color=color, color_transport=color_transport
        )
    rospy.loginfo("skelgrasp: ready (%s mode)", mode)
    rospy.spin()
    return 0
