"""The view camera's pose of a round: straight down, or tilted towards the bin.

A tilted camera (``CameraConfig.max_tilt_rad > 0``, ``bin`` scenario) keeps the straight
camera's distance to the point it looks at, the point on the table top below the bin's
centre, and is turned about a horizontal axis through that point. The pose is the one
the scene's MuJoCo camera is built from and the one the detector is given as
``cam_to_base``, so the two cannot disagree. MuJoCo renders z-depth along the optical
axis whatever the pose.

Frames: ``cam_to_world (4, 4)`` maps the optical frame (x right, y down, z forward, the
detector's camera frame) to the world (z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import CameraConfig

__all__ = [
    "CameraPose",
    "camera_tilt_rad",
    "matrix_from_axis_angle",
    "mujoco_camera_attrs",
    "round_camera",
    "tilted_cam_to_world",
]

_STREAM = 0xCA3  # the tilt's random stream, apart from the objects' and the walls'


@dataclass(frozen=True, eq=False)
class CameraPose:
    """A round's camera: ``cam_to_world (4, 4)``, its tilt from straight down and the
    horizontal axis it was turned about (``axis_yaw_rad`` from world +x towards +y),
    both in radians."""

    cam_to_world: np.ndarray
    tilt_rad: float = 0.0
    axis_yaw_rad: float = 0.0


def matrix_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation ``(3, 3)`` by ``angle_rad`` about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = (float(v) for v in axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1.0 - math.cos(angle_rad)) * (k @ k)


def tilted_cam_to_world(
    camera: CameraConfig, target_m, tilt_rad: float, axis_yaw_rad: float
) -> np.ndarray:
    """The straight camera turned by ``tilt_rad`` about the horizontal axis at
    ``axis_yaw_rad`` through ``target_m`` (world xyz), at ``camera.height_m`` from it and
    looking at it. ``tilt_rad = 0`` with the target at the origin is
    :attr:`CameraConfig.cam_to_world`."""
    straight = camera.cam_to_world
    axis = np.array([math.cos(axis_yaw_rad), math.sin(axis_yaw_rad), 0.0])
    turn = matrix_from_axis_angle(axis, tilt_rad)
    pose = np.eye(4)
    pose[:3, :3] = turn @ straight[:3, :3]
    pose[:3, 3] = np.asarray(target_m, dtype=np.float64) + turn @ np.array(
        [0.0, 0.0, camera.height_m]
    )
    return pose


def round_camera(
    seed: int, round_index: int, camera: CameraConfig, target_xy_m=(0.0, 0.0)
) -> CameraPose:
    """The camera of round ``round_index``: straight when ``camera.max_tilt_rad`` is 0, else
    tilted by a seeded angle in ``[0, max_tilt_rad]`` about a seeded horizontal axis,
    aimed at ``target_xy_m`` on the table top. Its own random stream: the objects and the
    walls do not depend on the tilt."""
    if camera.max_tilt_rad <= 0:
        return CameraPose(camera.cam_to_world)
    rng = np.random.default_rng(np.random.SeedSequence([seed, round_index, _STREAM]))
    tilt = float(rng.uniform(0.0, camera.max_tilt_rad))
    axis_yaw = float(rng.uniform(-math.pi, math.pi))
    target = (float(target_xy_m[0]), float(target_xy_m[1]), 0.0)
    return CameraPose(tilted_cam_to_world(camera, target, tilt, axis_yaw), tilt, axis_yaw)


def camera_tilt_rad(cam_to_world: np.ndarray) -> float:
    """Angle between the optical axis of ``cam_to_world`` and straight down, radians."""
    return math.acos(float(np.clip(-cam_to_world[2, 2], -1.0, 1.0)))


def mujoco_camera_attrs(cam_to_world: np.ndarray) -> str:
    """MJCF ``pos`` and ``xyaxes`` of a camera whose optical frame is ``cam_to_world``
    (MuJoCo's camera looks along its -z with +y up: optical +y is MuJoCo's -y)."""
    rot, pos = cam_to_world[:3, :3], cam_to_world[:3, 3]
    # 17 digits: MuJoCo's camera is the pose to the last bit, as the detector is told;
    # + 0.0 writes -0.0 as 0.
    fmt = lambda values: " ".join(f"{float(v) + 0.0:.17g}" for v in values)  # noqa: E731
    return f'pos="{fmt(pos)}" xyaxes="{fmt(rot[:, 0])} {fmt(-rot[:, 1])}"'
