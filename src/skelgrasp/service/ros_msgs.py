"""ROS message <-> numpy conversions, without importing ROS.

Functions take and return plain attributes (``msg.encoding``, ``msg.data``, ``msg.K``),
so they work on real ``sensor_msgs`` messages and on any object with the same fields;
this keeps them testable where ROS is not installed. Depth encodings: ``16UC1`` is
millimetres, ``32FC1`` metres (REP 118); 0 and NaN are invalid pixels. Reading an image
or a camera info is :mod:`skelgrasp.io.messages`, re-exported here.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.errors import InputError
from ..io.messages import DEPTH_ENCODINGS, depth_from_image, intrinsics_from_camera_info
from ..stream import Stream, StreamState

__all__ = [
    "DEPTH_ENCODINGS",
    "Found",
    "depth_from_image",
    "detect_messages",
    "grasp_boxes",
    "image_fields_from_depth",
    "intrinsics_from_camera_info",
    "plain_message",
    "pose_fields_from_matrix",
]


def image_fields_from_depth(depth_m: np.ndarray, encoding: str = "32FC1") -> dict[str, Any]:
    """The fields of a ``sensor_msgs/Image`` holding ``depth_m`` (H, W) metres."""
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise InputError(f"depth must be (H, W), got shape {depth.shape}")
    if encoding == "32FC1":
        raw = depth.astype("<f4")
    elif encoding == "16UC1":
        raw = np.round(np.nan_to_num(depth, nan=0.0) * 1000.0).clip(0, 65535).astype("<u2")
    else:
        raise InputError(f"encoding must be 16UC1 or 32FC1, got {encoding!r}")
    h, w = depth.shape
    return {"height": h, "width": w, "encoding": encoding, "is_bigendian": 0,
            "step": w * raw.itemsize, "data": raw.tobytes()}  # fmt: skip


def pose_fields_from_matrix(pose: np.ndarray) -> dict[str, tuple[float, ...]]:
    """``{"position": (x, y, z), "orientation": (x, y, z, w)}`` of a 4x4 pose, the field
    order of ``geometry_msgs/Pose``."""
    pose = np.asarray(pose, dtype=np.float64)
    quat = Rotation.from_matrix(pose[:3, :3]).as_quat()  # (x, y, z, w)
    return {
        "position": tuple(float(v) for v in pose[:3, 3]),
        "orientation": tuple(float(v) for v in quat),
    }


def grasp_boxes(det: Any, finger_width_m: float, *, base: bool = False) -> list[dict[str, Any]]:
    """The fields of one ``visualization_msgs/Marker`` box per grasp, best first: the
    ``pose`` (:func:`pose_fields_from_matrix` of the gripper pose, in the camera frame or,
    with ``base``, the base frame), ``scale`` (opening x finger width x 5 mm) and the
    ``color`` (r, g, b, a): green for the best grasp, orange for the others."""
    boxes = []
    for i, g in enumerate(det.grasps):
        boxes.append({
            "pose": pose_fields_from_matrix(g.pose_base if base else g.pose_cam),
            "scale": (float(g.opening_m), float(finger_width_m), 0.005),
            "color": (0.1, 0.9, 0.1, 0.8) if i == 0 else (0.9, 0.6, 0.1, 0.5),
        })  # fmt: skip
    return boxes


class Found(NamedTuple):
    """What a node needs of a detection: its grasps, the reason when there is none, the
    JSON of ``skelgrasp detect --json``, whether the support was kept from the frame
    before (False on the camera path), the detection's milliseconds and the state its
    stream goes on from; small, so a worker process sends it back cheaply
    (:mod:`skelgrasp.service.pool`)."""

    grasps: tuple[Any, ...]
    reason: str | None
    json: str
    kept: bool
    detect_ms: float
    state: StreamState


def plain_message(msg: Any) -> Any:
    """A ROS message as a namespace of its fields (nested messages too): picklable, and
    read by the decoders of :mod:`skelgrasp.io.messages` like the message itself."""
    if hasattr(msg, "get_fields_and_field_types"):  # ROS 2 (rosidl)
        names = list(msg.get_fields_and_field_types())
    elif hasattr(msg, "_type") and hasattr(msg, "__slots__"):  # ROS 1 (genpy)
        names = list(msg.__slots__)
    else:
        return msg
    return SimpleNamespace(**{name: plain_message(getattr(msg, name)) for name in names})


def detect_messages(
    depth_msg: Any,
    info_msg: Any,
    color_msg: Any,
    config: Any,
    cam_to_base: np.ndarray | None = None,
    state: StreamState | None = None,
) -> Found:
    """The detection of a depth ``Image`` or ``CompressedImage``, its ``CameraInfo`` and
    an optional colour image, as both ROS nodes run it (in a worker of their pool).

    With ``state`` (an earlier frame's ``Found.state``) the frame is the next of that
    :class:`~skelgrasp.stream.Stream`: its support is kept while the frame agrees with
    it, and its grasp held; without, a lone frame (:func:`~skelgrasp.detect`'s answer).

    Raises
    ------
    InputError
        On a message that cannot be decoded or sizes that disagree.
    """
    from ..io.files import fit_color
    from ..io.messages import color_from_message, depth_from_message
    from ..io.output import detection_json

    intr = intrinsics_from_camera_info(info_msg)
    depth = depth_from_message(depth_msg, shape=intr.shape)
    if depth.shape != intr.shape:
        raise InputError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]} but the camera info says "
            f"{intr.width}x{intr.height}"
        )
    rgb = None
    if color_msg is not None:
        rgb = fit_color(color_from_message(color_msg), depth.shape)[:, :, ::-1].copy()
    stream = Stream(config=config, cam_to_base=cam_to_base, state=state)
    det = stream.detect(depth, intr, color=rgb)
    kept = det.support is not None and det.support.kept
    return Found(det.grasps, det.reason, detection_json(det), kept, det.timings_ms["total"],
                 stream.state)  # fmt: skip
