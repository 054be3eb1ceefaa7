"""The ROS 1 node against a real rosmaster: the service called from rospy, the topic mode.

Needs Debian's ROS 1 packages (``.ci/run`` installs them); skipped elsewhere. The node
and the client run in subprocesses with this interpreter and Debian's dist-packages
appended to the path (the ROS Python packages are pure Python), so both use the same
skelgrasp and numpy as the in-process reference detection.
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DIST = "/usr/lib/python3/dist-packages"
NODE = ROOT / "ros" / "skelgrasp_ros" / "scripts" / "skelgrasp_node"
CLIENT = Path(__file__).with_name("fakes") / "ros_client.py"
FAKES = Path(__file__).with_name("fakes")
BOOT = (
    f"import runpy, sys; sys.path.insert(0, {str(FAKES)!r}); import ros1_first; "
    "sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"
)


def _missing() -> str | None:
    for what, ok in (
        ("rospy", (Path(DIST) / "rospy").is_dir()),
        ("rosmaster", (Path("/usr/bin/rosmaster")).exists()),
        ("genpy", (Path(DIST) / "genpy").is_dir()),
        ("message_filters", (Path(DIST) / "message_filters").is_dir()),
        ("sensor_msgs definitions", Path("/usr/share/sensor_msgs/msg").is_dir()),
        ("visualization_msgs", (Path(DIST) / "visualization_msgs").is_dir()),
    ):
        if not ok:
            return what
    return None


pytestmark = pytest.mark.skipif(
    _missing() is not None,
    reason=f"ROS 1 is not installed ({_missing()} missing): apt install python3-rospy "
    "python3-rosmaster python3-genpy python3-message-filters ros-std-msgs ros-geometry-msgs "
    "ros-sensor-msgs python3-sensor-msgs python3-geometry-msgs python3-visualization-msgs",
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    """A rosmaster on a free port; yields the environment its clients need."""
    home = tmp_path_factory.mktemp("ros")
    port = _free_port()
    env = dict(os.environ)
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}",
        ROS_IP="127.0.0.1",
        ROS_HOME=str(home),
        ROS_LOG_DIR=str(home / "log"),
        SKELGRASP_ROS_GEN_DIR=str(home / "gen"),
        PYTHONPATH=os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")]),
    )
    env.pop("ROS_HOSTNAME", None)
    master = subprocess.Popen(
        ["/usr/bin/rosmaster", "--core", "-p", str(port)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.1)
    else:
        master.kill()
        pytest.fail("rosmaster did not start")
    yield env
    master.terminate()
    master.wait(10)


def _run_node(ros_env, log_name: str, *args: str):
    """The node in a subprocess with ROS arguments ``args``, stopped afterwards."""
    log = open(Path(ros_env["ROS_HOME"]) / log_name, "w")  # noqa: SIM115
    proc = subprocess.Popen(
        [sys.executable, "-c", BOOT, str(NODE), *args],
        env=ros_env, stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    yield proc
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)
    log.close()


@pytest.fixture(scope="module")
def node(ros_env):
    yield from _run_node(ros_env, "node.log", "_mode:=both", "_max_memory_mb:=300")


@pytest.fixture(scope="module")
def compressed_node(ros_env):
    """A second node, reading compressedDepth and compressed colour topics."""
    yield from _run_node(ros_env, "node_c.log", "__name:=skelgrasp_c", "_mode:=topic",
                         "_depth_transport:=compressedDepth", "_color:=true",
                         "_color_transport:=compressed")  # fmt: skip


@pytest.fixture(scope="module")
def frame(tmp_path_factory, demo):
    import cv2

    folder = tmp_path_factory.mktemp("frame")
    np.save(folder / "depth.npy", demo.depth.astype(np.float32))
    cv2.imwrite(str(folder / "color.png"), demo.color)
    i = demo.intrinsics
    (folder / "intr.json").write_text(json.dumps(
        {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy, "width": i.width, "height": i.height}
    ))  # fmt: skip
    return folder


def _client(env, mode: str, frame: Path, n: int = 1) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", BOOT, str(CLIENT), mode, str(frame / "depth.npy"),
         str(frame / "intr.json"), str(n)],
        env=env, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _reference(demo, depth: np.ndarray):
    from skelgrasp import detect

    return detect(depth, demo.intrinsics)


def test_service_returns_the_grasps_of_detect(ros_env, node, frame, demo, capsys):
    res = _client(ros_env, "service", frame, n=6)
    ref = _reference(demo, np.load(frame / "depth.npy"))
    assert ref.grasps, "the demo frame has grasps"
    assert len(res["grasps"]) == len(ref.grasps)
    for got, want in zip(res["grasps"], ref.grasps):
        np.testing.assert_allclose(got["position"], want.pose_cam[:3, 3], atol=1e-9)
        assert got["opening_m"] == pytest.approx(want.opening_m, abs=1e-12)
        assert got["frame_id"] == "camera_depth_optical_frame"
        assert got["score"] == pytest.approx(1 / (1 + want.centroid_distance_px))
        assert got["relies_on_unseen"] == want.relies_on_unseen
    # The orientation is the grasp's rotation as a unit quaternion (x, y, z, w).
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(ref.grasps[0].pose_cam[:3, :3]).as_quat()
    assert abs(abs(float(np.dot(res["grasps"][0]["orientation"], q))) - 1) < 1e-9
    assert res["reason"] == ""
    assert res["bad_reason"].startswith("error: depth image encoding 'rgb8' is not supported")
    # Hostile frames are answered with an error, and the next frame as before.
    assert res["tiny_focal_reason"].startswith("error: the workspace needs a ")
    assert res["huge_map_reason"].startswith("error: the detection needed more than 300 MB")
    assert res["after_tiny_focal"] == res["after_huge_map"] == res["grasps"]
    lat, det = res["latency_ms"], res["detect_ms"]
    with capsys.disabled():  # shown in CI's log, not only on failure
        print(
            f"\nROS service call latency (640x480 32FC1, rospy client): first call "
            f"{lat[0]:.1f} ms; next {len(lat) - 1} calls median {statistics.median(lat[1:]):.1f}"
            f" ms, of which detect() in the node {statistics.median(det[1:]):.1f} ms"
        )


def test_service_accepts_16uc1_millimetres(ros_env, node, frame, demo):
    res = _client(ros_env, "service16", frame)
    depth_mm = np.round(np.load(frame / "depth.npy") * 1000.0) / 1000.0
    ref = _reference(demo, depth_mm.astype(np.float32))
    assert [g["u_px"] for g in res["grasps"]] == pytest.approx([g.u_px for g in ref.grasps])


def test_topic_mode_publishes_the_best_grasp_and_markers(ros_env, node, frame, demo):
    res = _client(ros_env, "topic", frame)
    ref = _reference(demo, np.load(frame / "depth.npy"))
    assert res["position"] is not None, "no pose on ~best_grasp"
    np.testing.assert_allclose(res["position"], ref.grasps[0].pose_cam[:3, 3], atol=1e-9)
    assert res["frame_id"] == "camera_depth_optical_frame"
    actions = [m[0] for m in res["markers"]]
    assert actions[0] == 3  # DELETEALL, then one ADD box per grasp
    assert actions[1:] == [0] * len(ref.grasps)
    assert res["markers"][1][2] == pytest.approx(ref.grasps[0].opening_m)


def test_topic_mode_reads_compressed_depth_and_colour(ros_env, compressed_node, frame, demo):
    from types import SimpleNamespace

    import cv2

    from fakes.image_transport import compressed_depth
    from skelgrasp import detect
    from skelgrasp.io.messages import depth_from_compressed

    res = _client(ros_env, "topic-compressed", frame)
    fmt, data = compressed_depth(np.load(frame / "depth.npy"), "32FC1")
    depth = depth_from_compressed(SimpleNamespace(format=fmt, data=data))
    rgb = cv2.imread(str(frame / "color.png"))[:, :, ::-1].copy()
    ref = detect(depth, demo.intrinsics, color=rgb)
    assert ref.grasps and res["position"] is not None, "no pose on ~best_grasp"
    np.testing.assert_allclose(res["position"], ref.grasps[0].pose_cam[:3, 3], atol=1e-9)
    assert len(res["markers"]) == 1 + len(ref.grasps)


def test_a_stream_setting_other_than_true_or_false_is_refused(ros_env):
    out = subprocess.run(
        [sys.executable, "-c", BOOT, str(NODE), "__name:=skelgrasp_bad", "_stream:=maybe"],
        env=ros_env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2
    assert "~stream true or false" in out.stdout + out.stderr


@pytest.mark.skipif(not Path("/usr/bin/roslaunch").exists(), reason="roslaunch not installed")
def test_the_launch_file_starts_the_node_with_its_remappings(tmp_path):
    env = dict(os.environ, ROS_PACKAGE_PATH=str(ROOT / "ros"), ROS_HOME=str(tmp_path))
    out = subprocess.run(
        ["/usr/bin/roslaunch", "--args", "/skelgrasp", "skelgrasp_ros", "skelgrasp.launch",
         "depth:=/cam/depth", "info:=/cam/info"],
        env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    args = out.stdout.split()
    assert str(NODE) in args
    assert {"depth:=/cam/depth", "camera_info:=/cam/info", "__name:=skelgrasp"} <= set(args)


def test_the_loops_ros_camera_source_reads_depth_and_intrinsics(ros_env, frame, demo):
    res = _client(ros_env, "camera", frame)
    assert res["max_abs_diff"] == 0.0
    assert res["shape"] == [demo.intrinsics.height, demo.intrinsics.width]
    i = demo.intrinsics
    assert res["intrinsics"] == [i.fx, i.fy, i.cx, i.cy, i.width, i.height]


def test_processes_generating_the_interfaces_at_once_each_get_a_whole_package(tmp_path):
    """A node and its client start together and both generate the message classes into
    the same cache: each must import a complete package (genpy writes files in place)."""
    code = (
        f"import sys; sys.path.insert(0, {str(FAKES)!r}); import ros1_first\n"
        "from pathlib import Path\n"
        "from skelgrasp.service.ros_node import generate_interfaces\n"
        f"home = generate_interfaces(Path({str(ROOT / 'ros' / 'skelgrasp_ros')!r}), "
        f"Path({str(tmp_path / 'gen')!r}))\n"
        "sys.path.insert(0, str(home))\n"
        "import skelgrasp_ros.msg, skelgrasp_ros.srv\n"
        "print(home)\n"
    )
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(4)
    ]
    results = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [err[-2000:] for _, err in results]
    homes = {out.strip() for out, _ in results}
    assert len(homes) == 1  # one key for one set of definitions
    home = Path(homes.pop())
    assert not list(home.glob(".generating-*"))  # no scratch folder left behind
