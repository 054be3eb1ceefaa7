"""``skelgrasp ros2`` against a real rclpy client on this machine (the ROS 2 Jazzy wheels).

The node runs in a subprocess; the test process is the client: it publishes a depth
frame, its CameraInfo and colour, and reads the PoseArray, the markers and the Trigger
service's JSON, each checked against the same frame through the library and
``skelgrasp detect --json``. Both use a ROS domain of their own, on this host only.
"""

from __future__ import annotations

import json
import os
import select
import statistics
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="the ROS 2 wheels: pip install 'skelgrasp[ros2]'")

from geometry_msgs.msg import PoseArray  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from fakes.image_transport import compressed_color, compressed_depth  # noqa: E402
from skelgrasp import detect  # noqa: E402
from skelgrasp.cli import main  # noqa: E402
from skelgrasp.service.ros_msgs import image_fields_from_depth  # noqa: E402

DOMAIN = str(20 + os.getpid() % 180)
# Generous: the whole suite on two busy cores once took a node past 30 s to answer.
WAIT_S = 120.0
START_S = 330.0


@pytest.fixture(scope="module")
def ros_env():
    # 640x480 float frames (1.2 MB) exceed Fast DDS's default shared-memory segment and go
    # over UDP fragments, which a loaded machine drops; LARGE_DATA carries them over
    # shared memory and TCP.
    env = dict(os.environ, ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               FASTDDS_BUILTIN_TRANSPORTS="LARGE_DATA")
    names = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTDDS_BUILTIN_TRANSPORTS")
    saved = {k: os.environ.get(k) for k in names}
    os.environ.update(ROS_DOMAIN_ID=DOMAIN, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                      FASTDDS_BUILTIN_TRANSPORTS="LARGE_DATA")
    rclpy.init()
    client = rclpy.create_node("skelgrasp_test_client")
    yield env, client
    client.destroy_node()
    rclpy.shutdown()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


class Node:
    """``skelgrasp ros2 ARGS`` in a subprocess, ready when it prints its name."""

    def __init__(self, env, tmp_path, *args: str) -> None:
        self.log = open(tmp_path / "node.log", "w+")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "skelgrasp.cli", "ros2", *args],
            env=env, stdout=subprocess.PIPE, stderr=self.log, text=True,
        )  # fmt: skip
        # The node says ready once its detection worker has loaded (up to 300 s).
        ready, _, _ = select.select([self.proc.stdout], [], [], START_S)
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith('{"ready"'):
            self.stop()
            self.log.seek(0)
            pytest.fail(f"the node did not start: {line!r} {self.log.read()[-2000:]}")

    def stop(self) -> str:
        """Stop the node; what it printed after its ready line (its stop line)."""
        if self.proc.stdout.closed:
            return ""
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        out = self.proc.stdout.read()
        self.proc.stdout.close()
        self.log.close()
        return out


@pytest.fixture
def node_factory(ros_env, tmp_path):
    env, _ = ros_env
    nodes = []

    def start(*args: str) -> Node:
        nodes.append(Node(env, tmp_path, *args))
        return nodes[-1]

    yield start
    for n in nodes:
        n.stop()


def _info(intr, stamp, frame_id="camera_depth_optical_frame") -> CameraInfo:
    info = CameraInfo(width=intr.width, height=intr.height)
    info.k = [intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0]
    info.header.stamp, info.header.frame_id = stamp, frame_id
    return info


def _depth(depth, stamp, frame_id="camera_depth_optical_frame") -> Image:
    msg = Image(**image_fields_from_depth(depth, "32FC1"))
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    return msg


def _spin_until(client, done, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        rclpy.spin_once(client, timeout_sec=0.05)
    assert done(), "timed out waiting for the node"


class Frames:
    """Publishers of one frame's topics, and what the node sends back."""

    def __init__(self, client, depth_topic, info_topic, color_topic=None) -> None:
        self.client = client
        depth_type = CompressedImage if depth_topic.endswith("compressedDepth") else Image
        self.pubs = [client.create_publisher(depth_type, depth_topic, 10),
                     client.create_publisher(CameraInfo, info_topic, 10)]  # fmt: skip
        if color_topic is not None:
            self.pubs.append(client.create_publisher(CompressedImage, color_topic, 10))
        self.grasps: list[PoseArray] = []
        self.markers: list[MarkerArray] = []
        self.subs = [
            client.create_subscription(PoseArray, "/skelgrasp/grasps", self.grasps.append, 10),
            client.create_subscription(MarkerArray, "/skelgrasp/markers", self.markers.append,
                                       10),
        ]  # fmt: skip
        _spin_until(client, lambda: all(p.get_subscription_count() > 0 for p in self.pubs))

    def send(self, *msgs) -> float:
        """Publish the messages (depth, info[, colour]); returns the time sent."""
        t = time.perf_counter()
        for pub, msg in zip(self.pubs, msgs):
            pub.publish(msg)
        return t

    def round_trip(self, *msgs) -> tuple[PoseArray, float]:
        """Send a frame until the node answers it (the node's subscriptions are best
        effort, as for a camera, so a sample may be lost); returns the answer and the
        milliseconds from the last send to it."""
        stamp = msgs[0].header.stamp

        def answer():
            return next((g for g in self.grasps if g.header.stamp == stamp), None)

        deadline = time.monotonic() + WAIT_S
        while answer() is None and time.monotonic() < deadline:
            sent = self.send(*msgs)
            resend = time.monotonic() + 2.0
            while answer() is None and time.monotonic() < resend:
                rclpy.spin_once(self.client, timeout_sec=0.01)
        assert answer() is not None, "no answer from the node"
        return answer(), (time.perf_counter() - sent) * 1000.0

    def close(self) -> None:
        for p in self.pubs:
            self.client.destroy_publisher(p)
        for s in self.subs:
            self.client.destroy_subscription(s)


def _trigger(client) -> Trigger.Response:
    cli = client.create_client(Trigger, "/skelgrasp/detect")
    assert cli.wait_for_service(timeout_sec=WAIT_S)
    future = cli.call_async(Trigger.Request())
    _spin_until(client, future.done)
    client.destroy_client(cli)
    return future.result()


def _without_timing(doc):
    return {k: v for k, v in doc.items() if k != "timing_ms"}


def test_round_trip_latency_and_the_services_json(ros_env, node_factory, demo, tmp_path, capsys):
    _, client = ros_env
    depth, intr = demo.depth.astype(np.float32), demo.intrinsics
    # Detected here first, so that every kernel the frame needs is in numba's cache
    # before the node's worker starts: a worker compiling them on its first frame may
    # run past the node's time limit on a busy machine, and be replaced, frame by frame.
    ref = detect(depth, intr)
    assert ref.grasps, "the demo frame has grasps"
    node = node_factory("--depth-topic", "/cam/depth", "--info-topic", "/cam/info")
    frames = Frames(client, "/cam/depth", "/cam/info")

    latencies = []
    for _ in range(8):
        stamp = client.get_clock().now().to_msg()
        poses, ms = frames.round_trip(_depth(depth, stamp), _info(intr, stamp))
        latencies.append(ms)
    assert poses.header.frame_id == "camera_depth_optical_frame"
    assert len(poses.poses) == len(ref.grasps)
    for pose, g in zip(poses.poses, ref.grasps):
        p = pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], g.position_cam_m, atol=1e-12)
        from scipy.spatial.transform import Rotation

        q = pose.orientation
        rot = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        np.testing.assert_allclose(rot, g.pose_cam[:3, :3], atol=1e-9)
    markers = frames.markers[-1].markers
    assert markers[0].action == 3 and [m.action for m in markers[1:]] == [0] * len(ref.grasps)
    assert markers[1].scale.x == pytest.approx(ref.grasps[0].opening_m)

    res = _trigger(client)
    assert res.success
    np.save(tmp_path / "d.npy", depth)
    (tmp_path / "cam.json").write_text(json.dumps(intr.to_dict()))
    assert main(["detect", "--depth", str(tmp_path / "d.npy"), "--intrinsics",
                 str(tmp_path / "cam.json"), "--json", str(tmp_path / "want.json")]) == 0
    want = json.loads((tmp_path / "want.json").read_text())
    got = json.loads(res.message)
    # The eight frames were a stream: the last kept the first one's support, and answers
    # as the frame alone would but for that.
    assert got["support"].pop("kept") is True and want["support"].pop("kept") is False
    assert _without_timing(got) == _without_timing(want)
    frames.close()
    # Its stop line: the first frame fitted the support, the others (a frame the client
    # sent again included) kept it.
    stopped = json.loads(node.stop().strip().splitlines()[-1])
    assert stopped["frames"]["fitted"] == 1 and stopped["frames"]["kept"] >= 7
    with capsys.disabled():  # shown in CI's log, not only on failure
        print(f"\nROS 2 frame -> PoseArray latency (640x480 32FC1, rclpy client, same "
              f"machine): first {latencies[0]:.1f} ms, next {len(latencies) - 1} median "
              f"{statistics.median(latencies[1:]):.1f} ms")  # fmt: skip


def test_trigger_before_any_frame_says_so(ros_env, node_factory):
    _, client = ros_env
    node_factory("--depth-topic", "/none/depth", "--info-topic", "/none/info")
    res = _trigger(client)
    assert not res.success and res.message == "error: no frame received yet"


def test_compressed_depth_and_colour(ros_env, node_factory, demo):
    _, client = ros_env
    node_factory("--depth-topic", "/cc/depth/compressedDepth", "--info-topic", "/cc/info",
                 "--color-topic", "/cc/color/compressed")  # fmt: skip
    frames = Frames(client, "/cc/depth/compressedDepth", "/cc/info", "/cc/color/compressed")
    depth, intr = demo.depth.astype(np.float32), demo.intrinsics
    stamp = client.get_clock().now().to_msg()
    packed = CompressedImage()
    packed.format, data = compressed_depth(depth, "32FC1")
    packed.data = data
    packed.header.stamp = stamp
    color = CompressedImage()
    color.format, color.data = compressed_color(demo.color, codec="png")
    color.header.stamp = stamp
    poses, _ = frames.round_trip(packed, _info(intr, stamp), color)

    from types import SimpleNamespace

    from skelgrasp.io.messages import depth_from_compressed

    decoded = depth_from_compressed(SimpleNamespace(format=packed.format, data=data))
    ref = detect(decoded, intr, color=demo.color[:, :, ::-1].copy())
    assert len(poses.poses) == len(ref.grasps) > 0
    p = poses.poses[0].position
    np.testing.assert_allclose([p.x, p.y, p.z], ref.grasps[0].position_cam_m, atol=1e-12)
    frames.close()


def test_base_frame_and_parameters(ros_env, node_factory, demo, tmp_path):
    _, client = ros_env
    (tmp_path / "tf.json").write_text(json.dumps(demo.cam_to_world.tolist()))
    node_factory("--depth-topic", "/pb/depth", "--info-topic", "/pb/info", "--cam-to-base",
                 str(tmp_path / "tf.json"), "--base-frame", "world", "--gripper-opening-m",
                 "0.08")  # fmt: skip
    frames = Frames(client, "/pb/depth", "/pb/info")
    depth, intr = demo.depth.astype(np.float32), demo.intrinsics

    def round_trip(**options):
        from skelgrasp import DetectorConfig

        ref = detect(depth, intr, cam_to_base=demo.cam_to_world,
                     config=DetectorConfig().with_options(**options))  # fmt: skip
        stamp = client.get_clock().now().to_msg()
        return frames.round_trip(_depth(depth, stamp), _info(intr, stamp))[0], ref

    poses, ref = round_trip(gripper__max_opening_m=0.08)
    assert poses.header.frame_id == "world" and len(poses.poses) == len(ref.grasps) > 0
    p = poses.poses[0].position
    np.testing.assert_allclose([p.x, p.y, p.z], ref.grasps[0].position_base_m, atol=1e-12)

    setter = client.create_client(SetParameters, "/skelgrasp/set_parameters")
    assert setter.wait_for_service(timeout_sec=WAIT_S)

    def set_param(name, value):
        param = Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                          double_value=value))  # fmt: skip
        future = setter.call_async(SetParameters.Request(parameters=[param]))
        _spin_until(client, future.done)
        return future.result().results[0]

    refused = set_param("gripper_opening_m", -1.0)
    assert not refused.successful and "positive" in refused.reason
    assert set_param("gripper_opening_m", 0.05).successful
    poses, ref = round_trip(gripper__max_opening_m=0.05)
    assert len(poses.poses) == len(ref.grasps)
    for pose, g in zip(poses.poses, ref.grasps):
        p = pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], g.position_base_m, atol=1e-12)
    frames.close()


def test_bad_options_are_one_error_line(tmp_path, capsys):
    assert main(["ros2", "--depth-topic", "/d", "--info-topic", "/i",
                 "--gripper-opening-m", "-1"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err


def test_the_nodes_frames_are_a_stream_restarted_by_a_parameter(ros_env, demo):
    """GraspNode2's detection called on the messages directly, without DDS traffic: the
    second frame keeps the support, a table 5 cm further away fits it anew, a changed
    parameter starts the stream afresh, a refused one does not, and ``stream`` false
    detects each frame alone."""
    import argparse

    from rclpy.parameter import Parameter

    from skelgrasp.service.ros2_node import GraspNode2, _detector_values, add_arguments

    _, client = ros_env
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--depth-topic", "/direct/depth", "--info-topic", "/direct/info"])
    node = GraspNode2(rclpy, depth_topic=args.depth_topic, info_topic=args.info_topic,
                      color_topic=None, cam_to_base=None, base_frame="base_link",
                      detector=_detector_values(args), stream=args.stream)  # fmt: skip
    intr = demo.intrinsics
    moved = np.where(demo.depth > 0, demo.depth + 0.05, 0).astype(np.float32)

    def kept(depth) -> bool:
        stamp = client.get_clock().now().to_msg()
        found = node.detect((_depth(depth.astype(np.float32), stamp), _info(intr, stamp), None))
        assert json.loads(found.json)["support"]["kept"] is found.kept
        return found.kept

    def set_param(name, value) -> bool:
        return node.node.set_parameters([Parameter(name, value=value)])[0].successful

    try:
        assert [kept(demo.depth) for _ in range(2)] == [False, True]
        assert [kept(moved) for _ in range(2)] == [False, True]
        assert set_param("gripper_opening_m", 0.08)
        assert [kept(moved) for _ in range(2)] == [False, True]
        assert not set_param("gripper_opening_m", -1.0) and kept(moved)
        assert set_param("stream", False)
        assert [kept(moved) for _ in range(2)] == [False, False]
        counts = node.frames.to_dict()
        assert (counts["kept"], counts["fitted"]) == (4, 5)
    finally:
        node.node.destroy_node()
