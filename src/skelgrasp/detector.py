"""The detector: a depth image (or a cloud) in, ranked grasps and every intermediate out.

Orchestration only: each step below is a function of :mod:`skelgrasp.scene` or
:mod:`skelgrasp.stages`, and this module wires them together, in the paper's order.

With ``DetectorConfig.plan_in="support"`` (the default):

1. scene: the support (:func:`~skelgrasp.scene.support.find_support`), the height map
   over the workspace and the support settled on it
   (:func:`~skelgrasp.scene.heightmap.build_heightmap`), the objects' footprint;
2. stages: boundary score near the footprint, cleanup, then closed loops; beside them,
   on a helper thread, the footprint's edges, cores and outlines, and the heights the
   fingers meet in the cells the camera did not see (:mod:`~.scene.shadows`, for the
   selection); regions; then per
   object skeleton, candidates, selection and ranking (the objects shared by both
   threads; the results do not depend on it);
3. grasps: each object's best candidate as a pose in the camera, support and base frames
   (:mod:`skelgrasp.grasps`).

The stages see the height map as a depth image ``TOP_M - height``, as if seen by an
orthographic camera straight above (the paper's view pose), so the highest object is
the nearest. With ``plan_in="camera"`` the same stages run in the camera image, on the
height above each pixel's local background (:mod:`skelgrasp.scene.background`).
"""

from __future__ import annotations

import itertools
import time
from functools import partial
from typing import Any

import numpy as np

from .config import DetectorConfig
from .core.camera import DEPTH_RANGE_M, Intrinsics, check_depth, pixels_for, points_from_depth
from .core.errors import InputError
from .core.threads import run_beside
from .core.timing import StageTimer
from .core.transforms import check_transform
from .grasps import make_grasp, make_grasp_on_support
from .result import Detection, Grasp, ObjectRegion, no_grasp_reason
from .scene.background import image_footprint
from .scene.heightmap import TOP_M, HeightMap, build_heightmap
from .scene.shadows import tested_heights
from .scene.splat import splat_cloud
from .scene.support import Support, find_support
from .scene.workspace import check_workspace_mask
from .stages.boundary import (
    boundary_score_cloud,
    check_cloud,
    heightmap_boundary,
    image_boundary,
)
from .stages.candidates import every_angle_candidates, roundness, strategy_candidates
from .stages.cleanup import clean_boundary, inside_view
from .stages.edges import check_color, cut_image_footprint, split_footprint, wants_edges
from .stages.loops import Loop, find_loops, ordered_loops
from .stages.ranking import best_grasps, ranking_terms
from .stages.regions import (
    EDGE_BAND_CELLS,
    Window,
    accept_regions,
    cut_by_the_view,
    inside_grid,
    reach_the_edges,
    region_centroid,
)
from .stages.selection import (
    CandidateSet,
    evaluate_candidates,
    inside_workspace,
    joined_candidates,
)
from .stages.skeleton import skeletonize

__all__ = ["detect", "detect_cloud"]


def detect(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    config: DetectorConfig = DetectorConfig(),
    cam_to_base: np.ndarray | None = None,
    workspace_mask: np.ndarray | None = None,
    color: np.ndarray | None = None,
    support: Support | None = None,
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
        Camera pose in the robot base frame; adds ``*_base`` fields to every grasp. With
        ``config.plan.table_z_m`` it also gives the support (base z up).
    workspace_mask : (H, W) bool array, optional
        Support planning: image pixels that belong to the workspace (as GraspNet's
        ``workspace_mask.png``).
    color : (H, W, 3) uint8 array, optional
        RGB image registered to the depth, for the colour edges (``config.edges.color``);
        another size with the same aspect ratio is resized to the depth's.
    support : Support, optional
        Support planning, in a stream of frames of one view: an earlier frame's
        ``Detection.support``. It is kept while this frame agrees with it
        (:func:`~skelgrasp.scene.support.find_support` with ``previous``;
        ``Detection.support.kept``), so the plane and the grid's cells stay put, and
        fitted anew otherwise.
        :class:`skelgrasp.stream.Stream` does this frame by frame.

    Returns
    -------
    Detection
        Ranked grasps, one per object, nearest (highest) object first among those
        whose grasp scores at least ``config.ranking.confident_score``, then the others
        (:func:`~skelgrasp.stages.ranking.object_order`), and all intermediates.

    Raises
    ------
    InputError
        On a bad depth image, a size mismatch, a bad transform, workspace mask or
        colour image, or (support planning) a scene where no support plane is found.
    """
    timer = StageTimer()
    start = time.perf_counter()
    depth = check_depth(depth, intrinsics)
    cam_to_base = None if cam_to_base is None else check_transform(cam_to_base, "cam_to_base")
    mask = check_workspace_mask(workspace_mask, depth.shape)
    rgb = None if color is None else check_color(color, depth.shape)
    if support is not None and not isinstance(support, Support):
        raise InputError(f"support must be a Detection's support, got {type(support).__name__}")
    if config.plan_in == "support":
        return _detect_on_support(
            depth, intrinsics, config, cam_to_base, mask, timer, start, rgb, support
        )
    with timer.stage("boundary"):
        score = image_boundary(depth, intrinsics, config.boundary)
    return _detect_from_score(depth, intrinsics, score, config, cam_to_base, timer, start, rgb)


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
    image stages run as for a depth image. With ``plan_in="support"`` the splatted
    depth goes through the support path of :func:`detect`.
    """
    timer = StageTimer()
    start = time.perf_counter()
    pts = check_cloud(points_cam)
    pts = pts[pts[:, 2] >= DEPTH_RANGE_M[0]]
    if len(pts) == 0:
        raise InputError(
            f"the point cloud has no point in front of the camera (z >= {DEPTH_RANGE_M[0]:g} m)"
        )
    cam_to_base = None if cam_to_base is None else check_transform(cam_to_base, "cam_to_base")
    on_support = config.plan_in == "support"  # the score comes from the height map's points
    with timer.stage("boundary"):
        if on_support:
            score_pts = np.zeros(len(pts), dtype=np.float32)
        else:
            score_pts, _ = boundary_score_cloud(pts, radius_m=config.boundary.radius_m)
    with timer.stage("splat"):
        depth, score = splat_cloud(pts, score_pts, intrinsics)
    if not (depth > 0).any():
        raise InputError("no point of the cloud projects into the image of the intrinsics")
    if on_support:
        return _detect_on_support(depth, intrinsics, config, cam_to_base, None, timer, start)
    return _detect_from_score(depth, intrinsics, score, config, cam_to_base, timer, start)


def _detect_from_score(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    score: np.ndarray,
    config: DetectorConfig,
    cam_to_base: np.ndarray | None,
    timer: StageTimer,
    start: float,
    color: np.ndarray | None = None,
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
            above, cut, level = image_footprint(depth, points_cam, intrinsics, config, median_z)
    split: list[Loop] = []
    edges = None
    if wants_edges(config, color):
        with timer.stage("edges"):
            # Edges between touching objects join the boundary and cut the footprint.
            half = pixels_for(config.edges.crease_window_m, intrinsics.fx, median_z, most_px=8)
            edges, above, split = cut_image_footprint(
                points_cam, above, half_px=max(1, round(half)), config=config.edges,
                loop_config=config.loops, min_px=config.region.min_region_px, color=color,
            )  # fmt: skip
            boundary = boundary | edges
    with timer.stage("loops"):
        loops, curves = find_loops(
            boundary,
            points_cam,
            config.loops,
            focal_px=max(intrinsics.fx, intrinsics.fy),
            footprint=above,
            median_depth_m=median_z,
        )
        loops = split + loops  # the parts that edges split first: a loop may hold both

    with timer.stage("regions"):
        accepted = accept_regions(loops, depth, config, above, cut)
    objects = [
        _object(i, loop, region, win, depth, intrinsics, config, level, timer)
        for i, (loop, region, win) in enumerate(accepted)
    ]

    grasps = best_grasps(
        objects,
        config,
        lambda obj, i, rank: make_grasp(
            obj, i, intrinsics, cam_to_base, rank, depth=depth, config=config
        ),
    )
    reason = None if grasps else no_grasp_reason(boundary, loops, objects)
    return _detection(
        config, timer, start, grasps, objects, reason, depth=depth, intrinsics=intrinsics,
        boundary_score=score, boundary_raw=raw, boundary=boundary, curves=curves, edges=edges,
    )  # fmt: skip


def _detect_on_support(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    config: DetectorConfig,
    cam_to_base: np.ndarray | None,
    workspace_mask: np.ndarray | None,
    timer: StageTimer,
    start: float,
    color: np.ndarray | None = None,
    previous: Support | None = None,
) -> Detection:
    """The stages on a height map over the support (see the module docstring)."""
    plan = config.plan
    with timer.stage("support"):
        support = find_support(depth, intrinsics, config.support, plan, cam_to_base,
                               workspace_mask, previous=previous)  # fmt: skip
    with timer.stage("heightmap"):
        hm, support = build_heightmap(
            depth, intrinsics, support, plan, config.support,
            border_px=config.region.border_px, cam_to_base=cam_to_base,
            workspace_mask_px=workspace_mask,
        )  # fmt: skip
    cell = hm.cell_m
    depth_g = np.where(hm.known, TOP_M - hm.height_m, 0).astype(np.float32)
    with timer.stage("footprint"):
        sup = config.support
        footprint = hm.footprint(sup.min_height_m, sup.thin_height_m, sup.thin_noise_factor)
        cut = cut_by_the_view(footprint, hm.border, int(np.ceil(plan.wall_margin_m / cell)) + 3)
    stands = bool(footprint.any())
    if stands:
        # What the footprint splits into (edges, cores, outlines) does not need the
        # boundary: on the helper thread it runs beside the boundary score and the walk.
        branch, tracing = StageTimer(), StageTimer()
        job = run_beside(split_footprint, hm, depth_g, footprint, config, color, branch)
        # Then what the fingers meet in unseen cells, which only the selection needs.
        unseen = run_beside(_heights_to_test, hm, config, tracing)
    with timer.stage("boundary"):
        score, reach = heightmap_boundary(hm, footprint, config.boundary)
    with timer.stage("cleanup"):
        raw = score > config.boundary.threshold
        if config.cleanup.enabled:
            raw &= inside_grid(hm.shape, reach)
        boundary = clean_boundary(raw, config.cleanup)
    edges = None
    if stands:
        with timer.stage("loops"):
            walked, curves = find_loops(boundary, hm.cell_points(depth_g), config.loops,
                                        focal_px=1.0 / cell, median_depth_m=1.0)  # fmt: skip
        edges, cores, outlines = job.result()
        timer.merge(branch)
        with timer.stage("regions"):
            loops, given = ordered_loops(walked, cores, outlines)
            accepted = accept_regions(loops, depth_g, config, footprint, cut, given)
            accepted = reach_the_edges(accepted, footprint, EDGE_BAND_CELLS)
    else:
        loops, curves, accepted = [], np.zeros(hm.shape, dtype=bool), []
    level = None
    if stands:
        tested = unseen.result()
        timer.merge(tracing)
        if accepted:
            level = (TOP_M - tested).astype(np.float32)
    objects = _objects_on_two_threads(
        accepted, depth_g, intrinsics, config, level, timer, 1.0 / cell, hm.workspace
    )
    support_to_cam = support.support_to_cam

    def make(obj: ObjectRegion, i: int, rank: dict[str, Any] | None) -> Grasp:
        return make_grasp_on_support(
            obj, i, hm, support_to_cam, intrinsics, cam_to_base, config, rank
        )

    grasps = best_grasps(objects, config, make)
    if grasps:
        reason = None
    elif not stands:
        reason = (
            "the workspace holds no valid point"
            if not (hm.workspace & hm.known).any()
            else "nothing stands above the support in the workspace"
        )
    else:
        reason = no_grasp_reason(boundary | footprint, loops, objects)
    return _detection(
        config, timer, start, grasps, objects, reason, depth=depth, intrinsics=intrinsics,
        boundary_score=score, boundary_raw=raw, boundary=boundary, curves=curves, edges=edges,
        plan_in="support", support=support, heightmap=hm,
    )  # fmt: skip


def _detection(
    config: DetectorConfig,
    timer: StageTimer,
    start: float,
    grasps: list[Grasp],
    objects: list[ObjectRegion],
    reason: str | None,
    **stages: Any,
) -> Detection:
    """The result record: the grasps, the objects, the stages' outputs and the times."""
    timer.ms["total"] = (time.perf_counter() - start) * 1e3
    return Detection(grasps=tuple(grasps), objects=tuple(objects), strategy=config.strategy,
                     timings_ms=dict(timer.ms), reason=reason, **stages)  # fmt: skip


def _heights_to_test(hm: HeightMap, config: DetectorConfig, timer: StageTimer) -> np.ndarray:
    """The heights the selection tests the cells at: unseen ones by the shadow model."""
    with timer.stage("heightmap"):
        if config.plan.shadows == "solid":
            return hm.hidden_m
        return tested_heights(hm, config.support.min_height_m)


def _objects_on_two_threads(
    accepted: list[tuple[Loop, np.ndarray, Window]],
    depth: np.ndarray,
    intrinsics: Intrinsics,
    config: DetectorConfig,
    level: np.ndarray | None,
    timer: StageTimer,
    px_per_m: float,
    workspace: np.ndarray | None = None,
) -> list[ObjectRegion]:
    """:func:`_object` of every accepted region, in order; this thread and the helper
    take the next one in turn (objects are independent: each reads the shared maps
    only). The stage timings of both threads add up."""
    objects: list[ObjectRegion | None] = [None] * len(accepted)
    order = itertools.count()  # next() is atomic: each object is taken once

    def take(stage_timer: StageTimer) -> None:
        while (i := next(order)) < len(accepted):
            loop, region, win = accepted[i]
            objects[i] = _object(
                i, loop, region, win, depth, intrinsics, config, level, stage_timer, px_per_m,
                workspace,
            )

    helper_timer = StageTimer()
    job = run_beside(take, helper_timer) if len(accepted) > 1 else None
    take(timer)
    if job is not None:
        job.result()
        timer.merge(helper_timer)
    return [obj for obj in objects if obj is not None]


def _object(
    object_id: int,
    loop: Loop,
    region: np.ndarray,
    win: Window,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    config: DetectorConfig,
    level: np.ndarray | None,
    timer: StageTimer,
    px_per_m: float | None = None,
    workspace: np.ndarray | None = None,
) -> ObjectRegion:
    """Centroid, skeleton and evaluated candidates of one object region; on the height
    map no grasp centre lies outside ``workspace``."""
    part = region[win]
    # The later stages work in the window, in its own pixel coordinates.
    offset = np.array([win[1].start or 0, win[0].start or 0], dtype=np.float64)
    u, v = region_centroid(part)
    centroid = (u + offset[0], v + offset[1])
    with timer.stage("skeleton"):
        skeleton = np.zeros_like(region)
        skeleton[win] = skeletonize(part, config.skeleton)
    with timer.stage("candidates"):
        round_ = roundness(part)
        centres, angles = strategy_candidates(config, part, skeleton[win], (u, v), round_)
        centres = centres + offset
    with timer.stage("selection"):
        # On the height map the support lies at TOP_M: thin objects on it can be grasped.
        support = None if px_per_m is None else (TOP_M, config.support.min_height_m)
        evaluate = partial(
            evaluate_candidates, region=region, depth=depth, intrinsics=intrinsics,
            centroid_uv=centroid, gripper=config.gripper, config=config.selection,
            level=level, px_per_m=px_per_m, support=support,
        )  # fmt: skip
        cands = inside_workspace(evaluate(centres, angles), workspace)
        if _wants_fallback(config, cands):
            centres, angles = every_angle_candidates(skeleton[win], (u, v), config)
            more = inside_workspace(evaluate(centres + offset, angles), workspace)
            cands = joined_candidates(cands, more)
    with timer.stage("ranking"):
        terms = ranking_terms(
            cands, region=region, skeleton=skeleton, level=depth if level is None else level,
            centroid_uv=centroid, gripper=config.gripper, selection=config.selection,
            candidates=config.candidates, config=config.ranking,
        )  # fmt: skip
    return ObjectRegion(object_id, loop, region, centroid, skeleton, cands, terms, round_)


def _wants_fallback(config: DetectorConfig, cands: CandidateSet) -> bool:
    fallback = config.strategy == "skeleton" and config.candidates.every_angle_fallback
    return fallback and not cands.valid.any()
