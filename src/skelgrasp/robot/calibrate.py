"""The work of ``skelgrasp calibrate handeye``: capture the views, find the board in
each, solve and check (:mod:`.handeye`), write the result.

A calibration folder holds one image per view (``000.png``, ...), ``poses.json`` with
each image's TCP pose (:func:`~.handeye.read_pairs_file`) and, when it was captured here,
``intrinsics.json`` (a ``sensor_msgs/CameraInfo``-style JSON with ``K``, ``D``,
``distortion_model``, ``width``, ``height``). Capturing writes such a folder, so a
capture can be solved again (another method, other limits) without moving the robot.

Colour sources for the capture have ``camera`` (a :class:`~skelgrasp.io.intrinsics.CameraFile`),
``capture_color() -> (H, W, 3) uint8 BGR`` and ``close()``: a RealSense (colour, with
the depth aligned to it as ``skelgrasp run`` uses it) or a ROS 1 image topic. The image
must be in the optical frame the depth is in, or the transform is the wrong camera's.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..core.camera import Intrinsics
from ..core.errors import InputError
from ..io.atomic import save_json, write_files
from ..io.intrinsics import CameraFile, read_camera_file
from .base import Arm
from .cameras import ros_fresh_message, ros_message
from .charuco import BoardSpec, board_pose
from .config import CellConfig
from .errors import RobotError, UnsafeMotion
from .handeye import (
    POSES_FILE,
    HandEyeLimits,
    HandEyeResult,
    check_motion,
    check_result,
    read_pairs_file,
    solve_hand_eye,
)

__all__ = [
    "CapturedView",
    "RealSenseColor",
    "RosColor",
    "calibrate_views",
    "capture_views",
    "load_folder",
    "write_capture",
    "write_result",
]

Log = Callable[[str], None]
INTRINSICS_FILE = "intrinsics.json"
# A move ends this close to its goal, or the robot is not where it was sent.
REACHED_MM, REACHED_DEG = 1.0, 0.5


@dataclass(frozen=True, eq=False)
class CapturedView:
    """One view: its name (the image's file name), the image (BGR) and the TCP pose."""

    name: str
    image: np.ndarray
    ee_to_base: np.ndarray


# ---- colour sources -------------------------------------------------------------------


def camera_file(intr: Intrinsics, distortion=(), model: str = "") -> CameraFile:
    return CameraFile(intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height, model,
                      tuple(float(c) for c in distortion))  # fmt: skip


class RealSenseColor:
    """The colour stream of a RealSense (``skelgrasp[realsense]``): the optical frame the
    depth is aligned to. A capture drops ``flush_frames`` framesets first, which were
    queued or exposed while the arm moved."""

    def __init__(self, *, serial: str | None = None, camera=None, flush_frames: int = 5) -> None:
        from ..io.realsense import RealSenseCamera

        self._frames: Any = (camera or RealSenseCamera.open(serial)).frames()
        self.flush_frames = flush_frames
        first = next(self._frames)
        self.camera = camera_file(first.intrinsics)

    def capture_color(self) -> np.ndarray:
        for _ in range(self.flush_frames):
            next(self._frames)
        color = next(self._frames).color
        if color is None:  # the source yields colour with every frame; guard the contract
            raise InputError("the RealSense frame has no colour image")
        return color

    def close(self) -> None:
        self._frames.close()


class RosColor:
    """One image per capture from a ROS 1 topic (raw or compressed, as
    :func:`skelgrasp.io.messages.color_from_message` reads it), intrinsics and distortion
    from a ``sensor_msgs/CameraInfo`` topic. ``rospy`` and ``sensor_msgs`` are imported
    here (see docs/robot.md); tests pass a stand-in ``rospy`` and message classes."""

    def __init__(
        self, image_topic: str, info_topic: str, *, timeout_s: float = 5.0,
        rospy: Any = None, messages: tuple[Any, Any, Any] | None = None,
    ) -> None:  # fmt: skip
        if rospy is None or messages is None:
            try:
                import rospy as ros
                from sensor_msgs.msg import CameraInfo, CompressedImage, Image
            except ImportError:
                raise InputError("camera.source ros needs rospy and sensor_msgs (the ROS 1 "
                                 "Python packages; see docs/robot.md)") from None  # fmt: skip
            rospy, messages = ros, (Image, CompressedImage, CameraInfo)
            if not rospy.core.is_initialized():
                rospy.init_node("skelgrasp_calibrate", anonymous=True, disable_signals=True)
        from ..io.messages import intrinsics_from_camera_info

        image, compressed, info_kind = messages
        self._rospy, self.timeout_s = rospy, timeout_s
        self.image_topic = image_topic
        self._kind = compressed if image_topic.rstrip("/").endswith("/compressed") else image
        info = ros_message(rospy, info_topic, info_kind, timeout_s)
        dist = getattr(info, "d", None)
        dist = getattr(info, "D", ()) if dist is None else dist
        self.camera = camera_file(intrinsics_from_camera_info(info), dist,
                                  str(getattr(info, "distortion_model", "") or ""))  # fmt: skip

    def capture_color(self) -> np.ndarray:
        """The first image stamped after the call."""
        from ..io.messages import color_from_message

        msg = ros_fresh_message(self._rospy, self.image_topic, self._kind, self.timeout_s)
        return color_from_message(msg)

    def close(self) -> None:
        pass


# ---- capture --------------------------------------------------------------------------


def capture_views(
    arm: Arm,
    source: Any,
    cfg: CellConfig,
    *,
    log: Log,
    sleep: Callable[[float], None] = time.sleep,
) -> list[CapturedView]:
    """Move to each of ``cfg.calibration.poses`` in turn by a linear move, wait
    ``settle_s``, read the TCP pose and take an image.

    Before the first motion, as before a ``skelgrasp run``: the controller's TCP offset
    must agree with ``arm.tcp_offset`` (the transform is relative to that TCP), the
    speeds must be under the ceilings of ``motion``, the arm must be out of any safety
    stop and inside the workspace (a straight line between two poses in the box stays in
    it). Before each motion the safety state is read again; after it the TCP the robot
    reports must be the pose sent, to within 1 mm and 0.5 degrees. Any of these failing
    is a :class:`RobotError` and no further motion.
    """
    from .loop import check_tcp_offset

    settings = cfg.calibration
    if settings is None:
        raise InputError("the config has no calibration.poses to capture at (or give --from)")
    tips = check_tcp_offset(arm, cfg)
    why = cfg.motion.limits.violation(linear_speed_m_s=settings.speed_m_s,
                                      linear_accel_m_s2=settings.accel_m_s2)  # fmt: skip
    if why:
        raise UnsafeMotion(f"not starting the capture: calibration speed: {why}")
    why = cfg.workspace.violation(arm.tcp_pose(), tcp_to_fingertips=tips)
    if why:
        raise UnsafeMotion(f"not starting the capture: the TCP is outside the workspace: {why}; "
                           "bring it to the view pose first")  # fmt: skip
    views = []
    for i, pose in enumerate(settings.poses):
        why = arm.safety_fault() or cfg.workspace.violation(pose, tcp_to_fingertips=tips)
        if why:
            raise UnsafeMotion(f"capture stopped before calibration pose {i}: {why}")
        log(f"  arm   move_linear calibration pose {i} {_xyz(pose)} at {settings.speed_m_s:g} m/s")
        arm.move_linear(pose, speed_m_s=settings.speed_m_s, accel_m_s2=settings.accel_m_s2)
        sleep(settings.settle_s)
        ee_to_base = arm.tcp_pose()
        off_mm = 1000.0 * float(np.linalg.norm(ee_to_base[:3, 3] - pose[:3, 3]))
        cos = (np.trace(pose[:3, :3].T @ ee_to_base[:3, :3]) - 1.0) / 2.0
        off_deg = math.degrees(math.acos(min(1.0, max(-1.0, cos))))
        if off_mm > REACHED_MM or off_deg > REACHED_DEG:
            raise RobotError(
                f"calibration pose {i}: the arm reports a TCP {off_mm:.1f} mm and "
                f"{off_deg:.2f} deg from the pose it was sent to; capture stopped"
            )
        views.append(CapturedView(f"{i:03d}.png", source.capture_color(), ee_to_base))
    return views


def _xyz(pose: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.4f}" for v in pose[:3, 3]) + "] m"


def write_capture(folder: Path, views: Sequence[CapturedView], camera: CameraFile) -> None:
    """Write a calibration folder: the images, ``poses.json`` and ``intrinsics.json``,
    all or nothing."""
    import cv2

    if not folder.is_dir():
        raise InputError(f"folder {str(folder)!r} does not exist")
    files: dict[Path, bytes] = {}
    for view in views:
        ok, png = cv2.imencode(".png", view.image)
        if not ok:
            raise InputError(f"cannot encode the image of {view.name}")
        files[folder / view.name] = png.tobytes()
    k = [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0]
    intrinsics = {
        "width": camera.width, "height": camera.height, "K": k,
        "D": list(camera.distortion), "distortion_model": camera.distortion_model,
    }  # fmt: skip
    poses = {
        "skelgrasp_version": __version__, "intrinsics": INTRINSICS_FILE,
        "pairs": [{"image": v.name, "ee_to_base": v.ee_to_base.tolist()} for v in views],
    }  # fmt: skip
    files[folder / INTRINSICS_FILE] = (json.dumps(intrinsics, indent=2) + "\n").encode()
    files[folder / POSES_FILE] = (json.dumps(poses, indent=2) + "\n").encode()
    write_files(files)


def load_folder(folder: Path, intrinsics: Path | None) -> tuple[list[CapturedView], CameraFile]:
    """The views of a calibration folder and its camera (``intrinsics`` overrides the
    file ``poses.json`` names)."""
    from ..io.files import load_color

    pairs, named = read_pairs_file(folder)
    if intrinsics is None and named is None:
        raise InputError(f"{str(folder / POSES_FILE)!r} names no intrinsics file: give "
                         "--intrinsics")  # fmt: skip
    camera = read_camera_file(intrinsics if intrinsics is not None else folder / str(named))
    views = []
    for pair in pairs:
        image = load_color(folder / pair.name)
        views.append(CapturedView(pair.name, image, pair.ee_to_base))
    return views, camera


# ---- solve ----------------------------------------------------------------------------


def calibrate_views(
    views: Iterable[CapturedView],
    camera: CameraFile,
    board: BoardSpec,
    *,
    setup: str,
    method: str = "park",
    limits: HandEyeLimits = HandEyeLimits(),
    min_corners: int = 6,
    log: Log = print,
) -> HandEyeResult:
    """Find the board in each view (a view without it is skipped, with a line), then
    solve and check; :class:`~.handeye.HandEyeRefused` when the views do not make a good
    enough calibration."""
    kept, board_to_cam = [], []
    for view in views:
        try:
            found = board_pose(view.image, camera, board, min_corners=min_corners)
        except InputError as exc:
            log(f"{view.name}: skipped: {exc}")
            continue
        log(f"{view.name}: {found.corners} corners, reprojection {found.reprojection_px:.2f} px")
        kept.append(view)
        board_to_cam.append(found.board_to_cam)
    ee_to_base = [v.ee_to_base for v in kept]
    check_motion(ee_to_base, limits)
    result = solve_hand_eye(ee_to_base, board_to_cam, [v.name for v in kept], setup=setup,
                            method=method)  # fmt: skip
    log(result.summary())
    check_result(result, limits)
    return result


def write_result(path: Path, result: HandEyeResult, board: BoardSpec) -> None:
    """The result file (atomically): ``matrix`` and the evidence for it."""
    save_json(path, {**result.to_dict(), "board": board.to_dict(),
                     "skelgrasp_version": __version__})  # fmt: skip
