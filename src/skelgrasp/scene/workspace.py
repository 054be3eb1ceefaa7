"""The workspace: the height map's cells where objects may be.

A box (``PlanConfig.workspace_box``, in the base frame with ``cam_to_base``, else the
support frame), a mask of the camera image, or by default the support's extent: the
convex hull of the cells that lie on the support, shrunk by ``wall_margin_m``. It leaves
out what is below the support (the floor beyond a table's edge) and a bin's walls (they
rise at the border of its floor). What the image border or the view's edge cuts (often
the robot) is marked here and dropped by the detector.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..config import PlanConfig, SupportConfig
from ..core.camera import Intrinsics
from ..core.columns import column_max, column_min
from ..core.errors import InputError
from ..core.masks import component_areas, fill_holes
from ..core.transforms import invert_transform
from .bin_floor import _WALL_MIN_M

if TYPE_CHECKING:
    from .grid import Grid
    from .support import Support

__all__ = ["workspace_cells"]


_BIN_MAX_M = 3.0  # larger floors are not a bin's
_PATCH_GAP_M = 0.05  # pieces of the support closer than this (along x or y) are one


def _view_edge(
    intrinsics: Intrinsics,
    support: Support,
    x0: float,
    y1: float,
    cell: float,
    shape: tuple[int, int],
    width_cells: int,
) -> np.ndarray:
    """Cells along the edge of the camera's view on the support: the image border's
    rays meet the support plane there. Something that reaches them is cut by the image
    border even where the border pixels themselves hold no depth."""
    w, h = intrinsics.width, intrinsics.height
    step = 8
    us = np.arange(0, w, step, dtype=np.float64)
    vs = np.arange(0, h, step, dtype=np.float64)
    ring = np.concatenate([
        np.stack([us, np.zeros_like(us)], 1),
        np.stack([np.full_like(vs, w - 1), vs], 1),
        np.stack([us[::-1], np.full_like(us, h - 1)], 1),
        np.stack([np.zeros_like(vs), vs[::-1]], 1),
    ])  # fmt: skip
    rays = np.stack(
        [(ring[:, 0] - intrinsics.cx) / intrinsics.fx, (ring[:, 1] - intrinsics.cy) / intrinsics.fy,
         np.ones(len(ring))], 1,
    )  # fmt: skip
    rot, origin = support.cam_to_support[:3, :3], support.cam_to_support[:3, 3]
    dirs = rays @ rot.T  # in the support frame, from the camera at ``origin``
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origin[2] / dirs[:, 2]
    ok = np.isfinite(t) & (t > 0)
    edge = np.zeros(shape, dtype=np.uint8)
    cols = (origin[0] + t * dirs[:, 0] - x0) / cell - 0.5
    rows = (y1 - (origin[1] + t * dirs[:, 1])) / cell - 0.5
    pts = np.column_stack([cols, rows])
    # Runs of two or more consecutive hits in front of the camera form the edge (within
    # int32); the whole ring is closed.
    far = 4 * max(shape)
    ok &= (np.abs(cols) < far) & (np.abs(rows) < far)
    if ok.all():
        runs = [np.round(pts).astype(np.int32)]
    else:
        step_in = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(step_in == 1), np.flatnonzero(step_in == -1)
        runs = [np.round(pts[a:b]).astype(np.int32) for a, b in zip(starts, ends) if b - a >= 2]
    cv2.polylines(edge, runs, bool(ok.all()), 1, 2 * width_cells + 1)
    return edge.astype(bool)


def _inside_walls(height: np.ndarray, known: np.ndarray) -> np.ndarray | None:
    """What a closed ring of walls (cells ``_WALL_MIN_M`` above the floor) encloses, or
    None when the walls do not close (a bin cut by the view)."""
    walls = known & (height > _WALL_MIN_M)
    inside = fill_holes(walls) & ~walls
    return inside if inside.sum() > 0.05 * known.sum() else None


def _support_hull(
    height: np.ndarray, known: np.ndarray, inlier_m: float, cell_m: float = 0.0025
) -> np.ndarray:
    """The support's extent: the convex hull of its main piece.

    The cells on the support, closed over ``_PATCH_GAP_M`` (the floor seen between the
    objects of a pile joins up), form pieces; the largest and those at least a quarter
    of its size (a bin's floor cut in two by a long object) are the support. A stray
    patch at the support's height (a robot's base plate, the floor of another room) is
    not.
    """
    on = (known & (np.abs(height) <= inlier_m)).astype(np.uint8)
    hull = np.zeros(height.shape, dtype=np.uint8)
    if not on.any():
        return hull.astype(bool)
    k = max(1, int(round(_PATCH_GAP_M / cell_m / 2)))
    # A square (separable, fast): pieces within the gap along either axis join.
    kernel = np.ones((2 * k + 1, 2 * k + 1), np.uint8)
    joined = cv2.morphologyEx(on, cv2.MORPH_CLOSE, kernel)
    labels, counts = component_areas(joined, connectivity=8)
    area = counts.astype(np.float64)
    area[0] = 0
    keep = area >= max(20.0, 0.25 * area.max())
    pieces = (keep[labels] & (on > 0)).astype(np.uint8)
    contours, _ = cv2.findContours(pieces, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if contours:
        cv2.fillConvexPoly(hull, cv2.convexHull(np.concatenate(contours)), 1)
    return hull.astype(bool)


def _shrink(mask: np.ndarray, cells: float) -> np.ndarray:
    k = int(round(cells))
    if k <= 0 or not mask.any():
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    return cv2.erode(mask.astype(np.uint8), kernel, borderValue=0).astype(bool)


def _box_extent(
    box: tuple[float, ...], support: Support, cam_to_base: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Support-frame ``(x, y)`` bounds of a workspace box's corners."""
    xs, ys, zs = box[0:2], box[2:4], box[4:6]
    corners = np.array([[x, y, z] for x in xs for y in ys for z in zs], dtype=np.float64)
    if cam_to_base is not None:
        b2s = support.cam_to_support @ invert_transform(cam_to_base)
        corners = corners @ b2s[:3, :3].T + b2s[:3, 3]
    return column_min(corners[:, :2]), column_max(corners[:, :2])


def _box_cells(
    box: tuple[float, ...],
    support: Support,
    cam_to_base: np.ndarray | None,
    x0: float,
    y1: float,
    cell: float,
    shape: tuple[int, int],
) -> tuple[np.ndarray, tuple[float, float]]:
    rows, cols = shape
    u, v = np.meshgrid(np.arange(cols), np.arange(rows))
    x = x0 + (u + 0.5) * cell
    y = y1 - (v + 0.5) * cell
    if cam_to_base is None:
        inside = (x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])
        return inside, (box[4], box[5])
    s2b = cam_to_base @ support.support_to_cam
    bx = s2b[0, 0] * x + s2b[0, 1] * y + s2b[0, 3]
    by = s2b[1, 0] * x + s2b[1, 1] * y + s2b[1, 3]
    inside = (bx >= box[0]) & (bx <= box[1]) & (by >= box[2]) & (by <= box[3])
    # Heights: base z = s2b[2] . (x, y, h, 1); along the normal when base z is the normal.
    bz0 = float(np.median(s2b[2, 0] * x + s2b[2, 1] * y + s2b[2, 3]))
    scale = s2b[2, 2] if abs(s2b[2, 2]) > 1e-6 else 1.0
    return inside, ((box[4] - bz0) / scale, (box[5] - bz0) / scale)


def workspace_cells(
    grid: Grid,
    support: Support,
    plan: PlanConfig,
    support_config: SupportConfig,
    cam_to_base: np.ndarray | None = None,
    workspace_mask_px: np.ndarray | None = None,
) -> tuple[np.ndarray, tuple[float, float]]:
    """The workspace's cells ``(R, C)`` bool and the heights (support frame) outside
    which nothing is an object: from the mask, the box, or the support's extent; the
    heights from the box, else up to ``plan.max_height_m``."""
    height, known = grid.height_m, grid.known
    seen = known
    if support.walled:  # the floor inside the walls, not the table around the bin
        inside = _inside_walls(height, known)
        if inside is not None:
            seen = known & inside
    hull = _support_hull(height, seen, support_config.inlier_m, plan.cell_m)
    z_limits = (-np.inf, plan.max_height_m)
    box = plan.workspace_box
    if workspace_mask_px is not None:
        flat_mask = workspace_mask_px.reshape(-1)
        source = grid.source_px
        workspace = np.where(source >= 0, flat_mask[np.maximum(source, 0)], False)
        workspace = fill_holes(workspace)
    elif box is not None:
        workspace, z_limits = _box_cells(
            box, support, cam_to_base, grid.x0_m, grid.y1_m, plan.cell_m, grid.shape
        )
    else:
        workspace = _shrink(hull, plan.wall_margin_m / plan.cell_m)
    return workspace, z_limits


def check_workspace_mask(mask: object, shape: tuple[int, ...]) -> np.ndarray | None:
    if mask is None:
        return None
    arr = np.asarray(mask)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.shape != shape:
        raise InputError(f"workspace mask has shape {arr.shape}, but depth has {shape}")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise InputError(f"workspace mask must be numeric, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr != 0)
