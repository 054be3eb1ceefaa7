"""ROS message conversions, tested without ROS on objects with the messages' fields (the
image and camera-info readers are the bag reader's, used here the way the node uses them)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skelgrasp.core.errors import InputError
from skelgrasp.robot.poses import top_down_pose
from skelgrasp.service.ros_msgs import (
    depth_from_image,
    image_fields_from_depth,
    intrinsics_from_camera_info,
    pose_fields_from_matrix,
)


def _image(**fields):
    return SimpleNamespace(**fields)


def test_16uc1_is_millimetres_and_respects_the_row_step():
    # 2 x 3 pixels, rows padded to 8 bytes: 1000 mm, 0 (invalid), 65535 mm / 1, 2, 3 mm.
    rows = [np.array([1000, 0, 65535], "<u2").tobytes() + b"\xff\xff",
            np.array([1, 2, 3], "<u2").tobytes() + b"\xff\xff"]  # fmt: skip
    msg = _image(encoding="16UC1", height=2, width=3, step=8, is_bigendian=0, data=b"".join(rows))
    depth = depth_from_image(msg)
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth, [[1.0, 0.0, 65.535], [0.001, 0.002, 0.003]], rtol=1e-6)


def test_big_endian_32fc1_keeps_invalid_pixels_invalid():
    data = np.array([[0.5, np.nan], [0.0, 1.25]], ">f4").tobytes()
    msg = _image(encoding="32FC1", height=2, width=2, step=8, is_bigendian=1, data=data)
    np.testing.assert_array_equal(depth_from_image(msg), [[0.5, np.nan], [0.0, 1.25]])


@pytest.mark.parametrize("encoding", ["32FC1", "16UC1"])
def test_round_trip(encoding):
    depth = np.random.default_rng(0).uniform(0.3, 2.0, (5, 7)).astype(np.float32)
    back = depth_from_image(_image(**image_fields_from_depth(depth, encoding)))
    tol = 0.0005 if encoding == "16UC1" else 0.0
    np.testing.assert_allclose(back, depth, atol=tol + 1e-7)


def test_bad_images_are_input_errors():
    with pytest.raises(InputError, match="encoding 'rgb8' is not supported"):
        depth_from_image(_image(encoding="rgb8", height=1, width=1, step=3, is_bigendian=0,
                                data=b"abc"))  # fmt: skip
    with pytest.raises(InputError, match="needs 16 bytes, got 8"):
        depth_from_image(_image(encoding="32FC1", height=2, width=2, step=8, is_bigendian=0,
                                data=bytes(8)))  # fmt: skip


def test_camera_info_k_to_intrinsics():
    info = SimpleNamespace(K=[525.0, 0, 319.5, 0, 524.0, 239.5, 0, 0, 1], width=640, height=480)
    intr = intrinsics_from_camera_info(info)
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (
        525.0, 524.0, 319.5, 239.5, 640, 480,
    )  # fmt: skip
    ros2 = SimpleNamespace(k=[600.0, 0, 100, 0, 600.0, 80, 0, 0, 1], width=200, height=160)
    assert intrinsics_from_camera_info(ros2).fx == 600.0
    with pytest.raises(InputError, match="no camera matrix K"):
        intrinsics_from_camera_info(SimpleNamespace(K=[0.0] * 9, width=640, height=480))


def test_pose_fields_quaternion_is_xyzw():
    fields = pose_fields_from_matrix(top_down_pose((0.1, 0.2, 0.3), 0.0))
    assert fields["position"] == (0.1, 0.2, 0.3)
    np.testing.assert_allclose(np.abs(fields["orientation"]), [1, 0, 0, 0], atol=1e-12)
    rot = Rotation.from_quat(fields["orientation"]).as_matrix()
    np.testing.assert_allclose(rot[:, 2], [0, 0, -1], atol=1e-12)


# -- the ROS 2 node's pairing and parameters, without ROS ------------------------------


def _stamped(t: float, name: str = ""):
    from types import SimpleNamespace

    sec = int(t)
    return SimpleNamespace(name=name, header=SimpleNamespace(
        stamp=SimpleNamespace(sec=sec, nanosec=round((t - sec) * 1e9))))  # fmt: skip


def test_frame_pairing_waits_for_the_info_and_the_nearest_colour():
    from skelgrasp.service.ros2_node import FramePairing

    plain = FramePairing(use_color=False)
    assert plain.depth(_stamped(1.0, "d1")) is None  # no CameraInfo yet
    depth, info, color = plain.info(_stamped(1.0, "i1"))
    assert (depth.name, info.name, color) == ("d1", "i1", None)
    assert plain.info(_stamped(1.1, "i2")) is None  # that depth is used already
    assert plain.depth(_stamped(1.2, "d2"))[1].name == "i2"  # the latest info

    paired = FramePairing(use_color=True, slop_s=0.05)
    paired.info(_stamped(0.0, "i"))
    assert paired.color(_stamped(1.00, "c1")) is None
    assert paired.color(_stamped(1.03, "c2")) is None
    assert paired.depth(_stamped(1.04, "d"))[2].name == "c2"  # the nearest within 50 ms
    assert paired.depth(_stamped(2.0, "late")) is None  # its colour has not come
    assert paired.color(_stamped(1.5, "far")) is None
    assert paired.color(_stamped(2.02, "c3"))[0].name == "late"


def test_ros_parameters_become_the_command_lines_options():
    from skelgrasp.cli.app import _build_parser
    from skelgrasp.options import config_from_args
    from skelgrasp.service.ros2_node import _config, detector_argv

    values = {"strategy": "pca", "paper": False, "gripper_opening_m": 0.08,
              "palm_m": [0.12, 0.04], "no_palm_check": True, "weight": ["width_fraction=2"],
              "workspace": None}  # fmt: skip
    argv = detector_argv(values)
    assert argv == ["--strategy", "pca", "--gripper-opening-m", "0.08", "--palm-m", "0.12,0.04",
                    "--no-palm-check", "--weight", "width_fraction=2"]  # fmt: skip
    cli = config_from_args(_build_parser().parse_args(["demo", *argv]))
    assert _config(values) == cli
    assert cli.gripper.max_opening_m == 0.08 and not cli.selection.palm_check


# -- the ROS 1 node's topic stream, without ROS ------------------------------------------


def test_the_ros1_nodes_topic_frames_are_a_stream_and_its_service_requests_alone(demo):
    from skelgrasp.service.ros_node import GraspNode

    intr = demo.intrinsics
    info = SimpleNamespace(width=intr.width, height=intr.height,
                           K=[intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1])  # fmt: skip
    still = SimpleNamespace(**image_fields_from_depth(demo.depth, "32FC1"))
    moved = np.where(demo.depth > 0, demo.depth + 0.05, 0)  # the table 5 cm further away
    shifted = SimpleNamespace(**image_fields_from_depth(moved, "32FC1"))
    node = GraspNode(None, None, None, strategy="skeleton")
    topic = [node.detect(still, info, in_stream=True) for _ in range(2)]
    assert [f.kept for f in topic] == [False, True]
    assert [g.to_dict() for g in topic[1].grasps] == [g.to_dict() for g in topic[0].grasps]
    assert node.detect(still, info).kept is False  # a service request: a frame alone
    assert node.detect(still, info, in_stream=True).kept is True  # the stream went on
    assert [node.detect(shifted, info, in_stream=True).kept for _ in range(2)] == [False, True]
    counts = node.frames.to_dict()
    assert (counts["kept"], counts["fitted"]) == (3, 3)

    alone = GraspNode(None, None, None, strategy="skeleton", stream=False)  # ~stream: false
    assert [alone.detect(still, info, in_stream=True).kept for _ in range(2)] == [False, False]
