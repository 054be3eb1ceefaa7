"""The support surface (table or bin floor) and each point's height above it (ours).

The paper's score finds depth edges where an object occludes what lies behind it. Where
the camera sees an object's front meet the table, the corner is concave with no depth
jump, the score stays low there, and the boundary loop stays open; an object barely
taller than the 2 cm radius is outlined only in part. With the height of every pixel
above its surroundings, the footprint of everything standing on the support is known,
and its outer contour is a closed loop (:func:`skelgrasp.stages.loops.footprint_loops`).

Two ways to get the height (``SupportConfig.method``):

* ``background`` (default): a grey closing of the depth image over a window larger than
  any object removes the objects and leaves the surface they stand on, however it is
  tilted or curved (:func:`height_above_background`);
* ``plane``: the dominant plane by RANSAC on a fixed, evenly spaced sample of the valid
  points (deterministic), refined by least squares on its inliers
  (:func:`fit_support_plane`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config import DetectorConfig, SupportConfig
from ..core.camera import Intrinsics, pixels_for
from ..core.masks import border_components

__all__ = ["SupportPlane", "fit_support_plane", "height_above_background"]


class SupportPlane(NamedTuple):
    """Plane ``normal · p + offset = 0`` in the camera frame, normal towards the camera.

    Attributes
    ----------
    normal : (3,) float64
    offset : float
    inlier_fraction : float
        Share of the valid points within ``inlier_m`` of the plane.
    height_m : (H, W) float32
        Height of every pixel's point above the plane (towards the camera); 0 where invalid.
    """

    normal: np.ndarray
    offset: float
    inlier_fraction: float
    height_m: np.ndarray


def _plane_from(points: np.ndarray) -> tuple[np.ndarray, float]:
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[2]
    if normal[2] > 0:  # point towards the camera (negative z)
        normal = -normal
    return normal, float(-normal @ centre)


def fit_support_plane(
    points_cam: np.ndarray, config: SupportConfig = SupportConfig()
) -> SupportPlane | None:
    """The dominant plane of an organized cloud ``points_cam (H, W, 3)``, or None when no
    plane holds ``min_inlier_fraction`` of the valid points."""
    valid = points_cam[:, :, 2] > 0
    pts = points_cam[valid].astype(np.float64)
    if len(pts) < 3:
        return None
    step = max(1, len(pts) // config.sample_points)
    sample = pts[::step]
    rng = np.random.default_rng(config.seed)
    best_count, best = -1, None
    for _ in range(config.iterations):
        tri = sample[rng.choice(len(sample), 3, replace=False)]
        normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        norm = np.linalg.norm(normal)
        if norm < 1e-12:
            continue
        normal /= norm
        count = int(np.sum(np.abs((sample - tri[0]) @ normal) <= config.inlier_m))
        if count > best_count:
            best_count, best = count, (normal, tri[0])
    if best is None:
        return None
    normal, origin = best
    inliers = sample[np.abs((sample - origin) @ normal) <= config.inlier_m]
    normal, offset = _plane_from(inliers)
    fraction = float(np.mean(np.abs(pts @ normal + offset) <= config.inlier_m))
    if fraction < config.min_inlier_fraction:
        return None
    height = np.where(valid, points_cam.astype(np.float64) @ normal + offset, 0.0)
    return SupportPlane(normal, offset, fraction, height.astype(np.float32))


def height_above_background(depth: np.ndarray, window_px: int) -> np.ndarray:
    """Height of each pixel above the local background, by a grey closing of the depth.

    The closing (max filter, then min filter) with a ``window_px`` square removes every
    near structure smaller than the window, leaving the surface objects stand on, however
    it is tilted or curved. Returns
    ``(H, W)`` float32 metres along the viewing direction, 0 where invalid.
    """
    import cv2

    valid = depth > 0
    # A 5x5 median first: the closing's max filter would otherwise follow the noise peaks.
    smooth = cv2.medianBlur(np.where(valid, depth, np.float32(0)).astype(np.float32), 5)
    # The background is smooth: close a 4x subsampled image, then interpolate it back.
    # Sampling every 4th pixel from the 3rd aligns the grids to within half a pixel.
    step = 4 if window_px >= 16 and min(depth.shape) >= 16 else 1
    coarse = smooth[step // 2 :: step, step // 2 :: step]
    size = max(3, window_px // step) | 1
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (size, size))
    background = cv2.morphologyEx(coarse, cv2.MORPH_CLOSE, kernel)
    if step > 1:
        background = cv2.resize(
            background, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_LINEAR
        )
    return np.where(valid & (smooth > 0), background - smooth, 0.0).astype(np.float32)


def support_height(
    depth: np.ndarray,
    points_cam: np.ndarray,
    intrinsics: Intrinsics,
    config: DetectorConfig,
    median_z: float,
) -> np.ndarray | None:
    if config.support.method == "plane":
        plane = fit_support_plane(points_cam, config.support)
        return None if plane is None else plane.height_m
    size_m = config.support.background_window_m
    window = int(round(pixels_for(size_m, intrinsics.fx, median_z, most_px=max(depth.shape)))) | 1
    return height_above_background(depth, window)


def image_footprint(
    depth: np.ndarray,
    points_cam: np.ndarray,
    intrinsics: Intrinsics,
    config: DetectorConfig,
    median_z: float,
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """The camera path's objects: ``(above, cut, level)``, or Nones without a support.

    ``above``: the pixels more than ``min_height_m`` above the support or background,
    and no more than ``plan.max_height_m`` above a support plane;
    ``cut``: those of them on parts that reach the image border (often the robot);
    ``level``: with ``clearance_along="support"``, a depth-like image of the height
    (``TOP_M - height``, larger = lower) for the clearance test.
    """
    height = support_height(depth, points_cam, intrinsics, config, median_z)
    if height is None:
        return None, None, None
    above = (depth > 0) & (height > config.support.min_height_m)
    if config.support.method == "plane":  # a local background's height is no height limit
        above &= height <= config.plan.max_height_m
    cut = border_components(above, config.region.border_px)
    level = None
    if config.selection.clearance_along == "support":
        level = np.where(depth > 0, _LEVEL_TOP_M - height, 0).astype(np.float32)
    return above, cut, level


_LEVEL_TOP_M = 10.0  # any height above the support stays below this
