"""Depth frames from ROS bags: ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 or mcap).

Reading is done by the ``rosbags`` library (``pip install 'skelgrasp[bag]'``), which
needs no ROS installation. A frame is one ``sensor_msgs/Image`` on the depth topic, with
the intrinsics of the ``sensor_msgs/CameraInfo`` stamped at or just before it and,
optionally, the colour image whose stamp is nearest.

Depth encodings (REP 118): ``16UC1`` is millimetres (``depth_scale`` metres per unit,
0.001 by default), ``32FC1`` is metres; 0 and NaN are invalid. Intrinsics are taken from
CameraInfo's ``K`` (fx, fy, cx, cy) and its width and height; distortion is ignored, as
depth images from ROS drivers are rectified.
"""

from __future__ import annotations

import sqlite3
import struct
from bisect import bisect_right
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from .camera import Intrinsics, check_depth
from .errors import InputError
from .frames import Frame

__all__ = [
    "DEPTH_ENCODINGS",
    "color_from_image",
    "depth_from_image",
    "intrinsics_from_camera_info",
    "read_bag",
]

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
#: Image encodings read as depth: 16-bit integer units, or float metres.
DEPTH_ENCODINGS = ("16UC1", "32FC1")
# encoding -> (numpy dtype, channels, channel order as cv2 wants BGR)
_PIXELS: dict[str, tuple[str, int]] = {
    "16UC1": ("u2", 1),
    "32FC1": ("f4", 1),
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "8UC3": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
}
_COLOR_ENCODINGS = ("rgb8", "bgr8", "8UC3", "rgba8", "bgra8", "mono8", "8UC1")


def _pixels(msg: Any, what: str) -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image`` as ``(H, W, C)`` in native byte order."""
    if msg.encoding not in _PIXELS:
        raise InputError(f"{what} image encoding {msg.encoding!r} is not supported")
    dtype, channels = _PIXELS[msg.encoding]
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = width * channels * dt.itemsize
    raw = msg.data
    # rosbags gives a numpy array; a rospy (genpy) message gives bytes.
    if isinstance(raw, (bytes, bytearray, memoryview)):
        data = np.frombuffer(raw, dtype=np.uint8)
    else:
        data = np.asarray(raw, dtype=np.uint8).reshape(-1)
    if height == 0 or width == 0 or step < row_bytes or data.size < height * step:
        raise InputError(
            f"{what} image is malformed: {width}x{height} {msg.encoding} with step {step} "
            f"needs {height * max(step, row_bytes)} bytes, got {data.size}"
        )
    rows = np.ascontiguousarray(data[: height * step].reshape(height, step)[:, :row_bytes])
    return rows.view(dt).reshape(height, width, channels).astype(dt.newbyteorder("="))


def depth_from_image(msg: Any, *, depth_scale: float = 0.001) -> np.ndarray:
    """Depth ``(H, W)`` float32 metres from a ``16UC1`` or ``32FC1`` ``sensor_msgs/Image``.

    ``16UC1`` units become ``units * depth_scale`` metres exactly as a 16-bit PNG or an
    integer ``.npy`` does in :func:`skelgrasp.io.load_depth`.
    """
    if msg.encoding not in DEPTH_ENCODINGS:
        raise InputError(
            f"depth image encoding {msg.encoding!r} is not supported; expected one of "
            f"{list(DEPTH_ENCODINGS)}"
        )
    raw = _pixels(msg, "depth")[:, :, 0]
    if raw.dtype == np.uint16:
        return raw.astype(np.float32) * np.float32(depth_scale)
    return raw


def color_from_image(msg: Any) -> np.ndarray:
    """Colour ``(H, W, 3)`` uint8 BGR from an 8-bit ``sensor_msgs/Image``."""
    import cv2

    if msg.encoding not in _COLOR_ENCODINGS:
        raise InputError(
            f"colour image encoding {msg.encoding!r} is not supported; expected one of "
            f"{list(_COLOR_ENCODINGS)}"
        )
    px = _pixels(msg, "colour")
    if px.shape[2] == 1:
        return np.ascontiguousarray(np.repeat(px, 3, axis=2))
    codes = {"rgb8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR}
    if msg.encoding in codes:
        return cv2.cvtColor(px, codes[msg.encoding])
    return np.ascontiguousarray(px)


def intrinsics_from_camera_info(msg: Any) -> Intrinsics:
    """Intrinsics from a ``sensor_msgs/CameraInfo`` (``K`` in ROS 1, ``k`` in ROS 2)."""
    k = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64)
    if k.shape != (9,) or not np.any(k):
        raise InputError("CameraInfo has no camera matrix K (is the camera calibrated?)")
    return Intrinsics(
        fx=k[0], fy=k[4], cx=k[2], cy=k[5], width=int(msg.width), height=int(msg.height)
    )


def _stamp_ns(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _import_rosbags() -> tuple[Any, Any, tuple[type[BaseException], ...]]:
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.rosbag1 import ReaderError as Reader1Error
        from rosbags.rosbag2 import ReaderError as Reader2Error
        from rosbags.serde import SerdeError
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise InputError(
            "reading bags needs the rosbags library: pip install 'skelgrasp[bag]'"
        ) from None
    errors: tuple[type[BaseException], ...] = (
        AnyReaderError, Reader1Error, Reader2Error, SerdeError,
    )  # fmt: skip
    try:  # rosbags reads sqlite3 bags through apsw
        import apsw

        errors += (apsw.Error,)
    except ImportError:
        pass
    return AnyReader, get_typestore(Stores.LATEST), errors


def _bag_path(path: Path) -> Path:
    """A ROS 2 bag is a folder; accept its ``.db3`` / ``.mcap`` file too."""
    if path.is_file() and path.suffix in (".db3", ".mcap"):
        if (path.parent / "metadata.yaml").is_file():
            return path.parent
    return path


@contextmanager
def _reading(path: Path, errors: tuple[type[BaseException], ...]) -> Iterator[None]:
    """Turn the reader's exceptions on a corrupt bag into one :class:`InputError`."""
    caught: tuple[type[BaseException], ...] = (
        *errors, OSError, EOFError, ValueError, KeyError, IndexError, sqlite3.Error, struct.error,
    )  # fmt: skip
    try:
        yield
    except InputError:
        raise
    except caught as exc:
        detail = " ".join(str(exc).split()) or type(exc).__name__
        if len(detail) > 200:
            detail = detail[:200] + " ..."
        raise InputError(f"cannot read bag {str(path)!r}: {detail}") from None


def _topics_of(topics: dict[str, Any], msgtype: str) -> list[str]:
    return sorted(name for name, info in topics.items() if info.msgtype == msgtype)


def _check_topic(topics: dict[str, Any], topic: str, msgtype: str, option: str) -> None:
    if topic not in topics:
        raise InputError(
            f"{option} {topic!r} is not in the bag; its {msgtype.replace('/msg/', '/')} "
            f"topics: {_topics_of(topics, msgtype)}"
        )
    if topics[topic].msgtype != msgtype:
        raise InputError(f"{option} {topic!r} holds {topics[topic].msgtype}, not {msgtype}")


def _first_message(reader: Any, topic_info: Any) -> Any:
    for conn, _, raw in reader.messages(connections=topic_info.connections):
        return reader.deserialize(raw, conn.msgtype)
    return None


def _default_depth_topic(reader: Any, topics: dict[str, Any]) -> str:
    images = _topics_of(topics, IMAGE)
    for topic in images:
        msg = _first_message(reader, topics[topic])
        if msg is not None and msg.encoding in DEPTH_ENCODINGS:
            return topic
    raise InputError(
        f"the bag has no sensor_msgs/Image topic with a depth encoding {list(DEPTH_ENCODINGS)}; "
        f"its image topics: {images}"
    )


def _default_info_topic(topics: dict[str, Any], depth_topic: str) -> str:
    namespace = depth_topic.rsplit("/", 1)[0]
    infos = _topics_of(topics, CAMERA_INFO)
    beside = [t for t in infos if t.rsplit("/", 1)[0] == namespace]
    if not beside:
        raise InputError(
            f"no sensor_msgs/CameraInfo topic beside {depth_topic!r} (in {namespace + '/'!r}); "
            f"CameraInfo topics: {infos}; name one with --info-topic"
        )
    preferred = f"{namespace}/camera_info"
    return preferred if preferred in beside else beside[0]


def read_bag(
    path: str | Path,
    *,
    depth_topic: str | None = None,
    info_topic: str | None = None,
    color_topic: str | None = None,
    index: int | None = 0,
    depth_scale: float = 0.001,
) -> Iterator[Frame]:
    """Depth frames of a bag, in the order they were recorded.

    Parameters
    ----------
    path : path
        A ROS 1 ``.bag`` file, or a ROS 2 bag folder (or its ``.db3`` / ``.mcap`` file).
    depth_topic : str, optional
        ``sensor_msgs/Image`` topic; default: the first (by name) whose first message has
        a depth encoding.
    info_topic : str, optional
        ``sensor_msgs/CameraInfo`` topic; default: the one in the depth topic's namespace.
    color_topic : str, optional
        Colour ``sensor_msgs/Image`` topic; default: no colour.
    index : int or None
        Yield only the frame at this position (from 0); ``None`` yields every frame.
    depth_scale : float
        Metres per unit of ``16UC1`` depth.

    Raises
    ------
    InputError
        Missing or corrupt bag, missing or wrong topic, index out of range, unsupported
        encoding, a depth image whose size disagrees with its CameraInfo.
    """
    path = _bag_path(Path(path))
    if not path.exists():
        raise InputError(f"bag {str(path)!r} does not exist")
    if not depth_scale > 0:
        raise InputError(f"depth scale must be positive, got {depth_scale!r}")
    if index is not None and index < 0:
        raise InputError(f"frame index must be >= 0, got {index}")
    any_reader, typestore, errors = _import_rosbags()
    return _frames(
        path, any_reader, typestore, errors, depth_topic, info_topic, color_topic, index,
        depth_scale,
    )  # fmt: skip


def _frames(
    path: Path,
    any_reader: Any,
    typestore: Any,
    errors: tuple[type[BaseException], ...],
    depth_topic: str | None,
    info_topic: str | None,
    color_topic: str | None,
    index: int | None,
    depth_scale: float,
) -> Iterator[Frame]:
    with _reading(path, errors), any_reader([path], default_typestore=typestore) as reader:
        topics = reader.topics
        if depth_topic is None:
            depth_topic = _default_depth_topic(reader, topics)
        _check_topic(topics, depth_topic, IMAGE, "--depth-topic")
        if info_topic is None:
            info_topic = _default_info_topic(topics, depth_topic)
        _check_topic(topics, info_topic, CAMERA_INFO, "--info-topic")
        if color_topic is not None:
            _check_topic(topics, color_topic, IMAGE, "--color-topic")
        count = topics[depth_topic].msgcount
        if index is not None and index >= count:
            raise InputError(
                f"frame index {index} is out of range: {depth_topic!r} has {count} frames"
            )

        infos = sorted(
            (_stamp_ns(msg), intrinsics_from_camera_info(msg))
            for msg in _messages(reader, topics[info_topic])
        )
        if not infos:
            raise InputError(f"--info-topic {info_topic!r} has no message")
        info_stamps = [s for s, _ in infos]
        colors = _ColorIndex(reader, topics[color_topic]) if color_topic else None

        for i, (conn, _, raw) in enumerate(
            reader.messages(connections=topics[depth_topic].connections)
        ):
            if index is not None and i != index:
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = _stamp_ns(msg)
            # The CameraInfo in effect: the last at or before the frame, else the first.
            intr = infos[max(bisect_right(info_stamps, stamp) - 1, 0)][1]
            depth = check_depth(depth_from_image(msg, depth_scale=depth_scale), intr)
            color = colors.nearest(stamp, depth.shape) if colors is not None else None
            yield Frame(depth_m=depth, intrinsics=intr, color=color, index=i, stamp_ns=stamp)
            if index is not None:
                return


def _messages(reader: Any, topic_info: Any) -> Iterator[Any]:
    for conn, _, raw in reader.messages(connections=topic_info.connections):
        yield reader.deserialize(raw, conn.msgtype)


class _ColorIndex:
    """The colour topic's stamps, to fetch the image nearest in time to a depth frame."""

    def __init__(self, reader: Any, topic_info: Any) -> None:
        self._reader = reader
        self._connections = topic_info.connections
        entries = []
        for conn, log_ns, raw in reader.messages(connections=self._connections):
            entries.append((_stamp_ns(reader.deserialize(raw, conn.msgtype)), log_ns))
        if not entries:
            raise InputError("--color-topic has no message")
        entries.sort()
        self._stamps = [s for s, _ in entries]
        self._log_ns = [t for _, t in entries]

    def nearest(self, stamp: int, shape: tuple[int, ...]) -> np.ndarray:
        j = bisect_right(self._stamps, stamp)
        near = min(
            (k for k in (j - 1, j) if 0 <= k < len(self._stamps)),
            key=lambda k: abs(self._stamps[k] - stamp),
        )
        log_ns = self._log_ns[near]
        for conn, _, raw in self._reader.messages(
            connections=self._connections, start=log_ns, stop=log_ns + 1
        ):
            color = color_from_image(self._reader.deserialize(raw, conn.msgtype))
            if color.shape[:2] != tuple(shape):
                raise InputError(
                    f"colour image is {color.shape[1]}x{color.shape[0]} but depth is "
                    f"{shape[1]}x{shape[0]}; record colour aligned to depth"
                )
            return color
        raise InputError("colour message vanished from the bag")  # pragma: no cover
