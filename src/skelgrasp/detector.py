"""The whole detector: depth (or a cloud) in, ranked grasps and every intermediate out.

Stages, in the paper's order (Fig. 3), each in its own module:

1. :mod:`~skelgrasp.boundary` score, thresholded, then :mod:`~skelgrasp.cleanup`;
2. :mod:`~skelgrasp.contour` closed loops, nearest the camera first;
3. :mod:`~skelgrasp.region` object regions and centroids, :mod:`~skelgrasp.skeleton`;
4. :mod:`~skelgrasp.candidates` per strategy, :mod:`~skelgrasp.selection` validity and choice.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import cv2
import numpy as np

from .boundary import boundary_score, boundary_score_cloud, boundary_score_pruned, check_cloud
from .camera import DEPTH_RANGE_M, Intrinsics, check_depth, pixels_for, points_from_depth
from .candidates import centroid_candidates, pca_candidates, skeleton_candidates
from .cleanup import clean_boundary, inside_view
from .config import DetectorConfig
from .contour import Loop, find_loops
from .errors import InputError
from .region import loop_region, loop_window, region_centroid
from .result import Detection, Grasp, ObjectRegion
from .selection import REASONS, CandidateSet, evaluate_candidates
from .skeleton import skeletonize
from .splat import splat_cloud
from .support import fit_support_plane, height_above_background
from .transforms import check_transform, gripper_pose

__all__ = ["detect", "detect_cloud"]


_LEVEL_TOP_M = 10.0  # any height above the support stays below this


class _Timer:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        yield
        self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - start) * 1e3


def detect(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    config: DetectorConfig = DetectorConfig(),
    cam_to_base: np.ndarray | None = None,
) -> Detection:
    """Detect top-down grasps in one z-depth image.

    Parameters
    ----------
    depth : (H, W) or (H, W, 1) array
        z-depth in metres; 0, NaN and inf mark invalid pixels.
    intrinsics : Intrinsics
        Camera model; its size must match ``depth``.
    config : DetectorConfig
        All thresholds and the strategy (``skeleton``, ``centroid`` or ``pca``).
    cam_to_base : (4, 4) array, optional
        Camera pose in the robot base frame; adds ``*_base`` fields to every grasp.

    Returns
    -------
    Detection
        Ranked grasps, one per object, nearest object first, and all intermediates.

    Raises
    ------
    InputError
        On a bad depth image, a size mismatch or a bad transform.
    """
    timer = _Timer()
    start = time.perf_counter()
    depth = check_depth(depth, intrinsics)
    cam_to_base = None if cam_to_base is None else check_transform(cam_to_base, "cam_to_base")
    with timer.stage("boundary"):
        if config.boundary.method == "exact":
            score, _ = boundary_score(depth, intrinsics, radius_m=config.boundary.radius_m)
        else:
            score, _ = boundary_score_pruned(
                depth,
                intrinsics,
                radius_m=config.boundary.radius_m,
                threshold=config.boundary.threshold,
            )
    return _detect_from_score(depth, intrinsics, score, config, cam_to_base, timer, start)


def detect_cloud(
    points_cam: np.ndarray,
    intrinsics: Intrinsics,
    *,
    config: DetectorConfig = DetectorConfig(),
    cam_to_base: np.ndarray | None = None,
) -> Detection:
    """Detect grasps in an unorganized cloud ``points_cam (N, 3)`` (camera frame, metres).

    The boundary score is computed on the cloud itself (uniform grid, exact). The points
    are then splatted into the image of ``intrinsics`` (nearest point wins), and the
    image stages run as for a depth image.
    """
    timer = _Timer()
    start = time.perf_counter()
    pts = check_cloud(points_cam)
    pts = pts[pts[:, 2] >= DEPTH_RANGE_M[0]]
    if len(pts) == 0:
        raise InputError(
            f"the point cloud has no point in front of the camera (z >= {DEPTH_RANGE_M[0]:g} m)"
        )
    cam_to_base = None if cam_to_base is None else check_transform(cam_to_base, "cam_to_base")
    with timer.stage("boundary"):
        score_pts, _ = boundary_score_cloud(pts, radius_m=config.boundary.radius_m)
    with timer.stage("splat"):
        depth, score = splat_cloud(pts, score_pts, intrinsics)
    if not (depth > 0).any():
        raise InputError("no point of the cloud projects into the image of the intrinsics")
    return _detect_from_score(depth, intrinsics, score, config, cam_to_base, timer, start)


def _strategy_candidates(
    config: DetectorConfig, region: np.ndarray, skeleton: np.ndarray, centroid: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    def skeleton_and_axis() -> tuple[np.ndarray, np.ndarray]:
        centres, angles = skeleton_candidates(skeleton, config.candidates)
        if not config.candidates.with_principal_axis:
            return centres, angles
        axis_centres, axis_angles = pca_candidates(region, config.candidates)
        return np.concatenate([centres, axis_centres]), np.concatenate([angles, axis_angles])

    makers: dict[str, Callable[[], tuple[np.ndarray, np.ndarray]]] = {
        "skeleton": skeleton_and_axis,
        "centroid": lambda: centroid_candidates(centroid, config.candidates),
        "pca": lambda: pca_candidates(region, config.candidates),
    }
    return makers[config.strategy]()


def _detect_from_score(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    score: np.ndarray,
    config: DetectorConfig,
    cam_to_base: np.ndarray | None,
    timer: _Timer,
    start: float,
) -> Detection:
    points_cam = points_from_depth(depth, intrinsics)
    median_z = float(np.median(depth[depth > 0]))  # sizes the support and layer windows
    with timer.stage("cleanup"):
        raw = score > config.boundary.threshold
        if config.cleanup.enabled:
            fx, fy, r = intrinsics.fx, intrinsics.fy, config.boundary.radius_m
            raw = raw & inside_view(depth, fx, fy, r)
        boundary = clean_boundary(raw, config.cleanup)
    above = cut = level = None
    if config.support.enabled:
        with timer.stage("support"):
            height = _support_height(depth, points_cam, intrinsics, config, median_z)
            if height is not None:
                above = (depth > 0) & (height > config.support.min_height_m)
                cut = _border_components(above, config.region.border_px)
                if config.selection.clearance_along == "support":
                    # Clearance in height above the support: depth-like, larger = lower.
                    level = np.where(depth > 0, _LEVEL_TOP_M - height, 0).astype(np.float32)
    with timer.stage("loops"):
        loops, curves = find_loops(
            boundary,
            points_cam,
            config.loops,
            focal_px=max(intrinsics.fx, intrinsics.fy),
            footprint=above,
            median_depth_m=median_z,
        )

    with timer.stage("regions"):
        accepted = _accept_regions(loops, depth, config, above, cut)
    objects = [
        _object(i, loop, region, win, depth, intrinsics, config, level, timer)
        for i, (loop, region, win) in enumerate(accepted)
    ]

    grasps = []
    for obj in objects:
        order = obj.candidates.ranking(config.selection.opening_weight)
        if len(order):
            grasps.append(_make_grasp(obj, int(order[0]), intrinsics, cam_to_base))
    timer.ms["total"] = (time.perf_counter() - start) * 1e3
    return Detection(
        grasps=tuple(grasps),
        objects=tuple(objects),
        depth=depth,
        intrinsics=intrinsics,
        boundary_score=score,
        boundary_raw=raw,
        boundary=boundary,
        curves=curves,
        strategy=config.strategy,
        timings_ms=dict(timer.ms),
        reason=None if grasps else _no_grasp_reason(boundary, loops, objects),
    )


def _support_height(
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


_Window = tuple[slice, slice]


def _accept_regions(
    loops: list[Loop],
    depth: np.ndarray,
    config: DetectorConfig,
    above: np.ndarray | None,
    cut: np.ndarray | None,
) -> list[tuple[Loop, np.ndarray, _Window]]:
    """The object region of each loop that passes the region checks, in loop order.

    Regions that mostly overlap earlier ones are duplicates (the surround of an object,
    its footprint after its rim) and are dropped.
    """
    accepted: list[tuple[Loop, np.ndarray, _Window]] = []
    taken = np.zeros(depth.shape, dtype=bool)
    max_px = config.region.max_region_fraction * depth.size
    enclosed = config.region.method == "enclosed"
    for loop in loops:
        if len(accepted) == config.loops.max_objects:
            break
        region = loop_region(
            loop.pixels_rc,
            depth,
            config.region,
            is_rim=loop.is_rim,
            layer_jump_m=config.loops.layer_jump_m,
        )
        # The enclosed region lies in the loop's box; the paper's flood fill may not.
        win = loop_window(loop.pixels_rc, depth.shape) if enclosed else (slice(None), slice(None))
        if above is not None and enclosed:
            region[win] &= above[win]
        part = region[win]
        area = int(part.sum())
        if area < config.region.min_region_px or area > max_px:
            continue
        if _touches_border(region, config.region.border_px):
            continue
        limit = config.region.max_overlap * area
        if cut is not None and (part & cut[win]).sum() > limit:
            continue  # part of something the image border cuts (often the robot)
        if (part & taken[win]).sum() > limit:
            continue
        taken[win] |= part
        accepted.append((loop, region, win))
    return accepted


def _object(
    object_id: int,
    loop: Loop,
    region: np.ndarray,
    win: _Window,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    config: DetectorConfig,
    level: np.ndarray | None,
    timer: _Timer,
) -> ObjectRegion:
    """Centroid, skeleton and evaluated candidates of one object region."""
    part = region[win]
    # The later stages work in the window, in its own pixel coordinates.
    offset = np.array([win[1].start or 0, win[0].start or 0], dtype=np.float64)
    u, v = region_centroid(part)
    centroid = (u + offset[0], v + offset[1])
    with timer.stage("skeleton"):
        skeleton = np.zeros_like(region)
        skeleton[win] = skeletonize(part, config.skeleton)
    with timer.stage("candidates"):
        centres, angles = _strategy_candidates(config, part, skeleton[win], (u, v))
        centres = centres + offset
    with timer.stage("selection"):
        cands = evaluate_candidates(
            centres,
            angles,
            region=region,
            depth=depth,
            intrinsics=intrinsics,
            centroid_uv=centroid,
            gripper=config.gripper,
            config=config.selection,
            level=level,
        )
    return ObjectRegion(object_id, loop, region, centroid, skeleton, cands)


def _border_components(mask: np.ndarray, border_px: int) -> np.ndarray | None:
    """The 8-connected components of ``mask`` that reach the image border."""
    if border_px <= 0:
        return None
    _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    b = border_px
    edge = np.concatenate(
        [labels[:b].ravel(), labels[-b:].ravel(), labels[:, :b].ravel(), labels[:, -b:].ravel()]
    )
    touching = np.unique(edge[edge > 0])
    return np.isin(labels, touching)


def _touches_border(region: np.ndarray, border_px: int) -> bool:
    if border_px <= 0:
        return False
    b = border_px
    return bool(
        region[:b].any() or region[-b:].any() or region[:, :b].any() or region[:, -b:].any()
    )


def _no_grasp_reason(boundary: np.ndarray, loops: list, objects: list[ObjectRegion]) -> str:
    if not boundary.any():
        return "no boundary points"
    if not loops:
        return "no closed boundary loop"
    if not objects:
        return "no loop encloses an object region of plausible size"
    counts = np.zeros(len(REASONS), dtype=np.int64)
    for obj in objects:
        counts += np.bincount(obj.candidates.reason.astype(np.int64), minlength=len(REASONS))
    if counts.sum() == 0:
        return "no grasp candidate"
    worst = REASONS[int(np.argmax(counts[1:])) + 1]
    return f"no valid candidate (most were rejected as {worst})"


def _deproject(u: float, v: float, z: float, intr: Intrinsics) -> np.ndarray:
    return np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z])


def _make_grasp(
    obj: ObjectRegion, i: int, intr: Intrinsics, cam_to_base: np.ndarray | None
) -> Grasp:
    c: CandidateSet = obj.candidates
    u, v = (float(x) for x in c.centres_uv[i])
    angle = float(c.angles_rad[i])
    z = float(c.surface_depth_m[i])
    position = _deproject(u, v, z, intr)
    ahead = _deproject(u + np.cos(angle), v + np.sin(angle), z, intr)
    closing = (ahead - position) / np.linalg.norm(ahead - position)
    approach = np.array([0.0, 0.0, 1.0])
    pose_cam = gripper_pose(position, closing, approach)
    extra: dict[str, object] = {}
    if cam_to_base is not None:
        pose_base = cam_to_base @ pose_cam
        extra = {
            "pose_base": pose_base,
            "position_base_m": pose_base[:3, 3].copy(),
            "yaw_base_rad": float(np.arctan2(pose_base[1, 0], pose_base[0, 0])),
        }
    return Grasp(
        u_px=u,
        v_px=v,
        angle_rad=angle,
        length_px=float(c.length_px[i]),
        breadth_px=float(c.breadth_px[i]),
        opening_px=float(c.opening_px[i]),
        opening_m=float(c.opening_m[i]),
        position_cam_m=position,
        grasp_depth_m=float(c.grasp_depth_m[i]),
        closing_cam=closing,
        approach_cam=approach,
        yaw_cam_rad=float(np.arctan2(closing[1], closing[0])),
        object_id=obj.object_id,
        centroid_distance_px=float(c.centroid_distance_px[i]),
        pose_cam=pose_cam,
        **extra,  # type: ignore[arg-type]
    )
