"""A rospy client for the node tests: ``ros_client.py MODE DEPTH.npy INTR.json N``.

Sends the depth frame (32FC1 metres, or 16UC1 millimetres with ``service16``) and prints
one JSON line: the grasps the node returned and the latency of each service call. Mode
``topic-compressed`` publishes the frame as image_transport's ``compressedDepth`` and
``color.png`` (beside the depth) as ``compressed`` PNG, to the node ``skelgrasp_c``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import rospy
from sensor_msgs.msg import CameraInfo, Image

from skelgrasp.service.ros_msgs import image_fields_from_depth
from skelgrasp.service.ros_node import load_interfaces

PACKAGE_DIR = Path(__file__).resolve().parents[2] / "ros" / "skelgrasp_ros"


def _messages(depth_path: str, intr_path: str, encoding: str) -> tuple[Image, CameraInfo]:
    depth = np.load(depth_path)
    intr = json.loads(Path(intr_path).read_text())
    image = Image(**image_fields_from_depth(depth, encoding))
    image.header.frame_id = "camera_depth_optical_frame"
    info = CameraInfo(width=intr["width"], height=intr["height"])
    info.K = [intr["fx"], 0, intr["cx"], 0, intr["fy"], intr["cy"], 0, 0, 1]
    info.header.frame_id = image.header.frame_id
    return image, info


def _grasps(grasps) -> list[dict]:
    return [
        {"position": [g.pose.pose.position.x, g.pose.pose.position.y, g.pose.pose.position.z],
         "orientation": [g.pose.pose.orientation.x, g.pose.pose.orientation.y,
                         g.pose.pose.orientation.z, g.pose.pose.orientation.w],
         "frame_id": g.pose.header.frame_id, "opening_m": g.opening_m, "score": g.score,
         "u_px": g.u_px, "v_px": g.v_px, "relies_on_unseen": bool(g.relies_on_unseen)}
        for g in grasps
    ]  # fmt: skip


def main() -> None:
    mode, depth_path, intr_path, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    _, srv = load_interfaces(PACKAGE_DIR)
    rospy.init_node("skelgrasp_test_client", anonymous=True, disable_signals=True)
    encoding = "16UC1" if mode == "service16" else "32FC1"
    image, info = _messages(depth_path, intr_path, encoding)
    out: dict = {}
    if mode == "camera":
        # The loop's ROS camera source, fed by latched publishers of this same node.
        from skelgrasp.robot.cameras import RosTopicCamera

        pub_d = rospy.Publisher("/cell_cam/depth", Image, queue_size=1, latch=True)
        # The source takes only an image stamped after its capture began (one exposed
        # while the arm moved is stale): this one is stamped as exposed a little later.
        image.header.stamp = rospy.Time.now() + rospy.Duration(2.0)
        pub_i = rospy.Publisher("/cell_cam/info", CameraInfo, queue_size=1, latch=True)
        pub_d.publish(image)
        pub_i.publish(info)
        cam = RosTopicCamera("/cell_cam/depth", "/cell_cam/info", timeout_s=30)
        depth = cam.capture()
        sent = np.load(depth_path)
        i = cam.intrinsics
        out = {"max_abs_diff": float(np.abs(depth - sent).max()), "shape": list(depth.shape),
               "intrinsics": [i.fx, i.fy, i.cx, i.cy, i.width, i.height]}  # fmt: skip
    elif mode.startswith("service"):
        rospy.wait_for_service("/skelgrasp/detect_grasps", timeout=60)
        call = rospy.ServiceProxy("/skelgrasp/detect_grasps", srv.DetectGrasps, persistent=True)
        latencies, detect_ms, res = [], [], None
        for _ in range(n):
            t0 = time.perf_counter()
            res = call(depth=image, info=info, color=Image())
            latencies.append((time.perf_counter() - t0) * 1000.0)
            detect_ms.append(res.detect_ms)
        bad = Image(**image_fields_from_depth(np.zeros((4, 4)), "32FC1"))
        bad.encoding = "rgb8"
        bad_res = call(depth=bad, info=info, color=Image())
        out = {"grasps": _grasps(res.grasps), "reason": res.reason, "latency_ms": latencies,
               "detect_ms": detect_ms, "bad_reason": bad_res.reason}  # fmt: skip
        if mode == "service":  # hostile frames between valid ones (tests/test_ros_node.py)
            for name, frame in _hostile_frames().items():
                out[f"{name}_reason"] = call(depth=frame[0], info=frame[1], color=Image()).reason
                out[f"after_{name}"] = _grasps(call(depth=image, info=info, color=Image()).grasps)
    else:
        from geometry_msgs.msg import PoseStamped
        from visualization_msgs.msg import MarkerArray

        got: dict = {}
        node = "/skelgrasp_c" if mode == "topic-compressed" else "/skelgrasp"
        rospy.Subscriber(f"{node}/best_grasp", PoseStamped, lambda m: got.setdefault("pose", m))
        rospy.Subscriber(f"{node}/markers", MarkerArray, lambda m: got.setdefault("markers", m))
        pub_i = rospy.Publisher("/camera_info", CameraInfo, queue_size=1, latch=True)
        images = [(rospy.Publisher("/depth", Image, queue_size=1, latch=True), image)]
        if mode == "topic-compressed":
            images = _compressed_publishers(depth_path, image.header)
        deadline = time.monotonic() + 60
        while len(got) < 2 and time.monotonic() < deadline:
            stamp = rospy.Time.now()
            info.header.stamp = stamp
            for pub, msg in images:
                msg.header.stamp = stamp
                pub.publish(msg)
            pub_i.publish(info)
            time.sleep(0.5)
        pose = got.get("pose")
        out = {
            "position": None if pose is None else
            [pose.pose.position.x, pose.pose.position.y, pose.pose.position.z],
            "frame_id": None if pose is None else pose.header.frame_id,
            "markers": None if "markers" not in got else
            [(m.action, m.type, m.scale.x) for m in got["markers"].markers],
        }  # fmt: skip
    print(json.dumps(out), flush=True)


def _hostile_frames() -> dict[str, tuple[Image, CameraInfo]]:
    """``tiny_focal``: 45x10 px of 0.5-3 m seen with fx = fy = 0.02 (its points span
    kilometres); ``huge_map``: a 640x480 table seen with fx = fy = 80 px, boxes all over
    it (a height map of 3.9 million cells, past the node's memory limit in the test)."""
    rng = np.random.default_rng(0)
    tiny = rng.uniform(0.5, 3.0, size=(45, 10)).astype(np.float32)
    wide = np.full((480, 640), 1.0, np.float32)
    for r in range(0, 456, 24):
        for c in range(0, 616, 24):
            wide[r + 2 : r + 22, c + 2 : c + 22] = 1.0 - rng.uniform(0.02, 0.08)
    frames = {}
    for name, depth, k in (("tiny_focal", tiny, (0.02, 5.0, 22.0)),
                           ("huge_map", wide, (80.0, 319.5, 239.5))):  # fmt: skip
        image = Image(**image_fields_from_depth(depth, "32FC1"))
        info = CameraInfo(width=depth.shape[1], height=depth.shape[0])
        info.K = [k[0], 0, k[1], 0, k[0], k[2], 0, 0, 1]
        frames[name] = (image, info)
    return frames


def _compressed_publishers(depth_path: str, header):
    import cv2
    from sensor_msgs.msg import CompressedImage

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from image_transport import compressed_color, compressed_depth

    depth = CompressedImage(header=header)
    depth.format, depth.data = compressed_depth(np.load(depth_path), "32FC1")
    color = CompressedImage(header=header)
    bgr = cv2.imread(str(Path(depth_path).with_name("color.png")))
    color.format, color.data = compressed_color(bgr, codec="png")
    return [
        (rospy.Publisher("/depth/compressedDepth", CompressedImage, queue_size=1, latch=True),
         depth),
        (rospy.Publisher("/color/compressed", CompressedImage, queue_size=1, latch=True), color),
    ]  # fmt: skip


if __name__ == "__main__":
    main()
