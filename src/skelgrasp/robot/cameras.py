"""Where the loop's depth frames come from: files, a RealSense, or a ROS topic.

A camera source has ``intrinsics``, ``capture() -> depth (H, W) float32 metres`` (or
``None`` when a finite source is used up) and ``close()``. The simulated camera lives in
:mod:`skelgrasp.robot.sim`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError
from .errors import ConnectionLost, DeviceTimeout

__all__ = ["FilesCamera", "RealSenseCamera", "RosTopicCamera"]


class FilesCamera:
    """Depth frames read from files in order, one per capture (any ``detect --depth``
    format); ``None`` after the last."""

    def __init__(self, paths: list[Path], intrinsics: Intrinsics, *, depth_scale: float) -> None:
        from ..io import load_depth

        if not paths:
            raise InputError("camera.files matched no depth file")
        self.intrinsics = intrinsics
        # Read every frame now: a corrupt file is a config error, found before anything moves.
        self._frames = [
            load_depth(p, intrinsics=intrinsics, depth_scale=depth_scale) for p in paths
        ]
        self.paths = list(paths)
        self._next = 0

    def capture(self) -> np.ndarray | None:
        if self._next >= len(self._frames):
            return None
        self._next += 1
        return self._frames[self._next - 1]

    def close(self) -> None:
        pass


class RealSenseCamera:
    """An Intel RealSense through ``pyrealsense2`` (extra ``skelgrasp[realsense]``):
    depth aligned to colour, intrinsics of the colour stream, z in metres."""

    def __init__(self, *, serial: str | None = None, width: int = 640, height: int = 480) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise InputError(
                "camera.source realsense needs pyrealsense2: pip install 'skelgrasp[realsense]'"
            ) from None
        self._rs = rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(str(serial))
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, 30)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.bgr8, 30)
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as exc:
            raise ConnectionLost(f"RealSense: cannot start the camera: {exc}") from None
        self._scale = profile.get_device().first_depth_sensor().get_depth_scale()
        self._align = rs.align(rs.stream.color)
        i = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.intrinsics = Intrinsics(i.fx, i.fy, i.ppx, i.ppy, i.width, i.height)

    def capture(self) -> np.ndarray | None:
        try:
            frames = self._align.process(self._pipe.wait_for_frames(5000))
        except RuntimeError as exc:
            raise DeviceTimeout(f"RealSense: no frame: {exc}") from None
        raw = np.asanyarray(frames.get_depth_frame().get_data())
        return raw.astype(np.float32) * np.float32(self._scale)

    def close(self) -> None:
        self._pipe.stop()


class RosTopicCamera:
    """One synchronized depth image and camera info from ROS 1 topics per capture
    (needs ``rospy``, see docs/robot.md)."""

    def __init__(self, depth_topic: str, info_topic: str, *, timeout_s: float = 5.0) -> None:
        try:
            import rospy
            from sensor_msgs.msg import CameraInfo, Image
        except ImportError:
            raise InputError(
                "camera.source ros needs rospy and sensor_msgs (the ROS 1 Python packages; "
                "see docs/robot.md)"
            ) from None
        from ..service.ros_msgs import depth_from_image, intrinsics_from_camera_info

        self._rospy, self._image, self._info = rospy, Image, CameraInfo
        self._depth_from_image = depth_from_image
        self.depth_topic, self.info_topic, self.timeout_s = depth_topic, info_topic, timeout_s
        if not rospy.core.is_initialized():
            rospy.init_node("skelgrasp_run", anonymous=True, disable_signals=True)
        info = self._wait(info_topic, CameraInfo)
        self.intrinsics = intrinsics_from_camera_info(info)

    def _wait(self, topic: str, kind):
        try:
            return self._rospy.wait_for_message(topic, kind, timeout=self.timeout_s)
        except self._rospy.ROSException as exc:
            raise DeviceTimeout(
                f"ROS: nothing on {topic} within {self.timeout_s} s: {exc}"
            ) from None

    def capture(self) -> np.ndarray | None:
        return self._depth_from_image(self._wait(self.depth_topic, self._image))

    def close(self) -> None:
        pass
