"""Depth frames from ROS bags: ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 or mcap).

Reading is done by the ``rosbags`` library (``pip install 'skelgrasp[bag]'``), which
needs no ROS installation. A frame is one depth image on the depth topic, with the
intrinsics of the ``sensor_msgs/CameraInfo`` stamped at or just before it and,
optionally, the colour image whose stamp is nearest.

The depth topic holds a ``sensor_msgs/Image`` (``16UC1`` units, ``32FC1`` metres) or a
``sensor_msgs/CompressedImage`` as image_transport records it (``.../compressedDepth``,
PNG or RVL, and its quantized 32-bit variant); the colour topic an 8-bit ``Image`` or a
JPEG/PNG ``CompressedImage``. :mod:`skelgrasp.io.messages` decodes them. By default the
depth topic is the first raw depth ``Image`` by name, else the first ``compressedDepth``
one, and its CameraInfo is the one beside the image's base topic
(``/camera/depth/image_raw/compressedDepth`` -> ``/camera/depth/camera_info``).

Recordings of the RealSense Viewer (and of ``rs-record`` or any librealsense program)
use librealsense's own layout, recognised by their topic names: depth on
``/device_0/sensor_0/Depth_0/image/data`` (``mono16``, in the sensor's depth unit),
intrinsics on ``/device_0/sensor_0/Depth_0/info/camera_info``, the depth unit on
``/device_0/sensor_0/option/Depth Units/value`` (0.001 m when the recording has none),
colour on ``/device_0/sensor_1/Color_0/image/data``. The Viewer records each sensor's
own stream, so its colour is not registered to the depth: name it with
``color_topic`` only for the picture.
"""

from __future__ import annotations

import re
import sqlite3
import struct
from bisect import bisect_right
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..core.camera import check_depth
from ..core.errors import InputError
from .files import fit_color
from .frames import BadFrame, Frame
from .messages import (
    DEPTH_ENCODINGS,
    color_from_message,
    depth_from_message,
    intrinsics_from_camera_info,
    is_compressed,
    is_depth_message,
)
from .messages import depth_from_image as depth_from_image

__all__ = [
    "DEPTH_ENCODINGS",
    "depth_from_image",
    "read_bag",
]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
FLOAT32 = "std_msgs/msg/Float32"
IMAGE_TYPES = (IMAGE, COMPRESSED_IMAGE)
# image_transport's topics for one image: the base topic, then a transport's sub-topic.
_TRANSPORTS = ("compressedDepth", "compressed")
# librealsense's layout: /device_D/sensor_S/<Stream>_I/image/data
_REALSENSE = re.compile(r"^/device_(\d+)/sensor_(\d+)/([A-Za-z]+)_(\d+)/image/data$")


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


def _caught(errors: tuple[type[BaseException], ...]) -> tuple[type[BaseException], ...]:
    """What the reader and the deserializer raise on corrupt data (rosbags checks some of
    a ROS 1 bag's index and chunk records with ``assert``)."""
    return (
        *errors, OSError, EOFError, ValueError, KeyError, IndexError, sqlite3.Error, struct.error,
        AssertionError,
    )  # fmt: skip


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, AssertionError) and not str(exc):
        return "an inconsistent record (the reader's integrity check failed)"
    detail = " ".join(str(exc).split()) or type(exc).__name__
    return detail if len(detail) <= 200 else detail[:200] + " ..."


@contextmanager
def _reading(path: Path, errors: tuple[type[BaseException], ...]) -> Iterator[None]:
    """Turn the reader's exceptions on a corrupt bag into one :class:`InputError`."""
    try:
        yield
    except InputError:
        raise
    except _caught(errors) as exc:
        raise InputError(f"cannot read bag {str(path)!r}: {_one_line(exc)}") from None


def _topics_of(topics: dict[str, Any], *msgtypes: str) -> list[str]:
    return sorted(name for name, info in topics.items() if info.msgtype in msgtypes)


def _check_topic(topics: dict[str, Any], topic: str, msgtypes: tuple[str, ...], option: str):
    kinds = " or ".join(t.replace("/msg/", "/") for t in msgtypes)
    if topic not in topics:
        raise InputError(
            f"{option} {topic!r} is not in the bag; its {kinds} topics: "
            f"{_topics_of(topics, *msgtypes)}"
        )
    if topics[topic].msgtype not in msgtypes:
        raise InputError(f"{option} {topic!r} holds {topics[topic].msgtype}, not {kinds}")


def _first_message(reader: Any, topic_info: Any) -> Any:
    for conn, _, raw in reader.messages(connections=topic_info.connections):
        return reader.deserialize(raw, conn.msgtype)
    return None


def _default_depth_topic(reader: Any, topics: dict[str, Any]) -> str:
    """The first raw depth ``Image`` by name, else the first compressed depth one, else a
    librealsense recording's depth stream."""
    images = _topics_of(topics, *IMAGE_TYPES)
    raw: list[str] = []
    compressed: list[str] = []
    for topic in images:
        msg = _first_message(reader, topics[topic])
        if msg is not None and is_depth_message(msg):
            (compressed if is_compressed(msg) else raw).append(topic)
    realsense = [t for t in images if _realsense_stream(t) == "Depth"]
    if raw or compressed or realsense:
        return (raw or compressed or realsense)[0]
    raise InputError(
        f"the bag has no depth image topic (a sensor_msgs/Image with an encoding in "
        f"{list(DEPTH_ENCODINGS)}, or a compressedDepth sensor_msgs/CompressedImage); "
        f"its image topics: {images}"
    )


def _realsense_stream(topic: str) -> str | None:
    """The stream's name (``Depth``, ``Color``, ...) of a librealsense image topic."""
    match = _REALSENSE.match(topic)
    return match.group(3) if match else None


def _base_topic(image_topic: str) -> str:
    """The image topic an image_transport sub-topic belongs to."""
    base, _, last = image_topic.rpartition("/")
    return base if last in _TRANSPORTS and base else image_topic


def _default_info_topic(topics: dict[str, Any], depth_topic: str) -> str:
    infos = _topics_of(topics, CAMERA_INFO)
    if _realsense_stream(depth_topic) is not None:
        preferred = depth_topic[: -len("/image/data")] + "/info/camera_info"
        if preferred in infos:
            return preferred
    namespace = _base_topic(depth_topic).rsplit("/", 1)[0]
    beside = [t for t in infos if t.rsplit("/", 1)[0] == namespace]
    if not beside:
        raise InputError(
            f"no sensor_msgs/CameraInfo topic beside {depth_topic!r} (in {namespace + '/'!r}); "
            f"CameraInfo topics: {infos}; name one with --info-topic"
        )
    preferred = f"{namespace}/camera_info"
    return preferred if preferred in beside else beside[0]


def _recorded_depth_unit(reader: Any, topics: dict[str, Any], depth_topic: str) -> float | None:
    """A librealsense recording's depth unit in metres, from its sensor's option topic."""
    match = _REALSENSE.match(depth_topic)
    if match is None:
        return None
    topic = f"/device_{match.group(1)}/sensor_{match.group(2)}/option/Depth Units/value"
    if topic not in topics or topics[topic].msgtype != FLOAT32:
        return None
    msg = _first_message(reader, topics[topic])
    unit = None if msg is None else float(msg.data)
    if unit is None or not (unit > 0 and np.isfinite(unit)):
        raise InputError(f"the recording's depth unit on {topic!r} is {unit!r}, not positive")
    return unit


def read_bag(
    path: str | Path,
    *,
    depth_topic: str | None = None,
    info_topic: str | None = None,
    color_topic: str | None = None,
    index: int | None = 0,
    depth_scale: float | None = None,
    errors: str = "raise",
) -> Iterator[Frame | BadFrame]:
    """Depth frames of a bag, in the order they were recorded.

    Parameters
    ----------
    path : path
        A ROS 1 ``.bag`` file, or a ROS 2 bag folder (or its ``.db3`` / ``.mcap`` file).
    depth_topic : str, optional
        ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` topic; default: see the
        module's docstring.
    info_topic : str, optional
        ``sensor_msgs/CameraInfo`` topic; default: the one beside the depth topic.
    color_topic : str, optional
        Colour ``Image`` or ``CompressedImage`` topic; default: no colour. An image of
        another size with the depth's aspect ratio is resized to the depth's.
    index : int or None
        Yield only the frame at this position (from 0); ``None`` yields every frame.
    depth_scale : float, optional
        Metres per unit of 16-bit depth; default: a librealsense recording's own depth
        unit, else 0.001.
    errors : {"raise", "report"}
        What a frame that cannot be decoded does: raise its :class:`InputError`, or
        yield a :class:`~skelgrasp.io.frames.BadFrame` in its place and go on.

    Raises
    ------
    InputError
        Missing or corrupt bag, missing or wrong topic, index out of range, unsupported
        encoding, a depth image whose size disagrees with its CameraInfo.
    """
    path = _bag_path(Path(path))
    if not path.exists():
        raise InputError(f"bag {str(path)!r} does not exist")
    if depth_scale is not None and not depth_scale > 0:
        raise InputError(f"depth scale must be positive, got {depth_scale!r}")
    if index is not None and index < 0:
        raise InputError(f"frame index must be >= 0, got {index}")
    if errors not in ("raise", "report"):
        raise InputError(f"errors must be 'raise' or 'report', got {errors!r}")
    any_reader, typestore, reader_errors = _import_rosbags()
    topics = _Topics(depth_topic, info_topic, color_topic)
    return _frames(path, any_reader, typestore, reader_errors, topics, index, depth_scale,
                   errors == "report")  # fmt: skip


class _Topics:
    """The topics a frame is read from: as given, then completed from the bag."""

    def __init__(self, depth: str | None, info: str | None, color: str | None) -> None:
        self.depth, self.info, self.color = depth, info, color

    def resolve(self, reader: Any, topics: dict[str, Any]) -> None:
        if self.depth is None:
            self.depth = _default_depth_topic(reader, topics)
        _check_topic(topics, self.depth, IMAGE_TYPES, "--depth-topic")
        if self.info is None:
            self.info = _default_info_topic(topics, self.depth)
        _check_topic(topics, self.info, (CAMERA_INFO,), "--info-topic")
        if self.color is not None:
            _check_topic(topics, self.color, IMAGE_TYPES, "--color-topic")


def _frames(
    path: Path,
    any_reader: Any,
    typestore: Any,
    reader_errors: tuple[type[BaseException], ...],
    names: _Topics,
    index: int | None,
    depth_scale: float | None,
    report: bool,
) -> Iterator[Frame | BadFrame]:
    with _reading(path, reader_errors), any_reader([path], default_typestore=typestore) as reader:
        topics = reader.topics
        names.resolve(reader, topics)
        depth_topic = str(names.depth)
        count = topics[depth_topic].msgcount
        if index is not None and index >= count:
            raise InputError(
                f"frame index {index} is out of range: {depth_topic!r} has {count} frames"
            )
        if depth_scale is None:
            depth_scale = _recorded_depth_unit(reader, topics, depth_topic) or 0.001

        caught = _caught(reader_errors)
        infos = sorted(
            (_stamp_ns(msg), intrinsics_from_camera_info(msg))
            for msg in _decodable(reader, topics[str(names.info)], caught)
        )
        if not infos:
            raise InputError(f"--info-topic {names.info!r} has no message that decodes")
        info_stamps = [s for s, _ in infos]
        colors = _ColorIndex(reader, topics[names.color], caught) if names.color else None

        for i, (conn, _, raw) in enumerate(
            reader.messages(connections=topics[depth_topic].connections)
        ):
            if index is not None and i != index:
                continue
            stamp: int | None = None
            try:
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                    stamp = _stamp_ns(msg)
                except caught as exc:
                    raise InputError(f"cannot decode the message: {_one_line(exc)}") from None
                # The CameraInfo in effect: the last at or before the frame, else the first.
                intr = infos[max(bisect_right(info_stamps, stamp) - 1, 0)][1]
                depth = depth_from_message(msg, depth_scale=depth_scale, shape=intr.shape)
                depth = check_depth(depth, intr)
                color = colors.nearest(stamp, depth.shape) if colors is not None else None
            except InputError as exc:
                if not report:
                    raise
                yield BadFrame(index=i, stamp_ns=stamp, error=str(exc))
            else:
                yield Frame(depth_m=depth, intrinsics=intr, color=color, index=i, stamp_ns=stamp)
            if index is not None:
                return


def _decodable(reader: Any, topic_info: Any, caught: tuple[type[BaseException], ...]):
    """A topic's messages, deserialized, leaving out those that do not deserialize."""
    for conn, _, raw in reader.messages(connections=topic_info.connections):
        try:
            yield reader.deserialize(raw, conn.msgtype)
        except caught:
            continue


class _ColorIndex:
    """The colour topic's stamps, to fetch the image nearest in time to a depth frame."""

    def __init__(self, reader: Any, topic_info: Any, caught: tuple[type[BaseException], ...]):
        self._reader = reader
        self._connections = topic_info.connections
        self._caught = caught
        entries = []
        for conn, log_ns, raw in reader.messages(connections=self._connections):
            try:  # a colour message that does not deserialize is never the nearest
                entries.append((_stamp_ns(reader.deserialize(raw, conn.msgtype)), log_ns))
            except caught:
                continue
        if not entries:
            raise InputError("--color-topic has no message that decodes")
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
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
            except self._caught as exc:  # pragma: no cover - it deserialized when indexed
                raise InputError(f"cannot decode the colour message: {_one_line(exc)}") from None
            color = color_from_message(msg)
            return fit_color(color, (int(shape[0]), int(shape[1])))
        raise InputError("colour message vanished from the bag")  # pragma: no cover
