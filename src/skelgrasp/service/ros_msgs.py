"""ROS message <-> numpy conversions, without importing ROS.

Functions take and return plain attributes (``msg.encoding``, ``msg.data``, ``msg.K``),
so they work on real ``sensor_msgs`` messages and on any object with the same fields;
this keeps them testable where ROS is not installed. Depth encodings: ``16UC1`` is
millimetres, ``32FC1`` metres (REP 118); 0 and NaN are invalid pixels.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import Intrinsics
from ..errors import InputError

__all__ = [
    "DEPTH_ENCODINGS",
    "depth_from_image",
    "image_fields_from_depth",
    "intrinsics_from_camera_info",
    "pose_fields_from_matrix",
]

DEPTH_ENCODINGS = {"16UC1": (np.uint16, 0.001), "mono16": (np.uint16, 0.001),
                   "32FC1": (np.float32, 1.0)}  # fmt: skip


def depth_from_image(msg: Any) -> np.ndarray:
    """``(H, W)`` float32 z-depth in metres from a ``sensor_msgs/Image`` (16UC1 or 32FC1)."""
    encoding = str(msg.encoding)
    if encoding not in DEPTH_ENCODINGS:
        raise InputError(
            f"depth image encoding must be one of {', '.join(DEPTH_ENCODINGS)}, got {encoding!r}"
        )
    dtype, scale = DEPTH_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dtype).itemsize
    data = bytes(msg.data)
    if height <= 0 or width <= 0 or step < width * itemsize or len(data) < step * height:
        raise InputError(
            f"depth image of {height}x{width} with step {step} needs {step * height} bytes, "
            f"got {len(data)}"
        )
    wire = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    rows = np.frombuffer(data, dtype=np.uint8, count=step * height).reshape(height, step)
    raw = rows[:, : width * itemsize].copy().view(wire)
    depth = raw.reshape(height, width).astype(np.float32) * np.float32(scale)
    depth[~np.isfinite(depth)] = 0.0
    return depth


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


def intrinsics_from_camera_info(msg: Any) -> Intrinsics:
    """Pinhole intrinsics from a ``sensor_msgs/CameraInfo`` (``K`` row-major 3x3; ROS 2's
    lower-case ``k`` works too). Distortion is ignored: pass rectified images."""
    k = getattr(msg, "K", None)
    if k is None:
        k = getattr(msg, "k", None)
    values = np.asarray(k if k is not None else (), dtype=np.float64)
    if values.shape != (9,):
        raise InputError(f"CameraInfo K must hold 9 numbers, got {values.size}")
    if not values[0] > 0 or not values[4] > 0:
        raise InputError("CameraInfo K has no focal length (is the camera calibrated?)")
    return Intrinsics(
        float(values[0]), float(values[4]), float(values[2]), float(values[5]),
        int(msg.width), int(msg.height),
    )  # fmt: skip


def pose_fields_from_matrix(pose: np.ndarray) -> dict[str, tuple[float, ...]]:
    """``{"position": (x, y, z), "orientation": (x, y, z, w)}`` of a 4x4 pose, the field
    order of ``geometry_msgs/Pose``."""
    pose = np.asarray(pose, dtype=np.float64)
    quat = Rotation.from_matrix(pose[:3, :3]).as_quat()  # (x, y, z, w)
    return {
        "position": tuple(float(v) for v in pose[:3, 3]),
        "orientation": tuple(float(v) for v in quat),
    }
