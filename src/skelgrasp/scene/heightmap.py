"""The height map: the frame re-gridded over the support, as if seen from straight above.

Every valid pixel's point in the support frame (z along the normal, away from the
surface) is binned into square cells of ``PlanConfig.cell_m``; a cell keeps its highest
point (what a gripper coming from above meets first). Cells with no point are
*unknown*; each gets the highest height the camera could not have seen there
(:func:`hidden_heights`): behind an object, that is nearly the object's own height. Only
the grasps' selection needs those, so they are traced when first asked for: the
detector asks on its helper thread, beside the boundary score.

:func:`build_heightmap` grids the frame (:func:`grid_frame`), lets the support settle on
the grid (:func:`.support.settle_support`: a plane, or a smooth surface) and marks the
workspace (:func:`.workspace.workspace_cells`).

Grid coordinates: column ``u`` runs along the support frame's +x, row ``v`` along its
-y, so that a camera looking down sees the grid the right way round.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numba as nb
import numpy as np

from ..config import PlanConfig, SupportConfig
from ..core.bounds import check_size
from ..core.camera import Intrinsics
from .grid import Grid
from .support import Support, settle_support
from .workspace import _box_extent, _view_edge, workspace_cells

__all__ = ["TOP_M", "HeightMap", "build_heightmap", "grid_frame", "hidden_heights"]

#: Height above the support of the height map's virtual orthographic camera: the stages
#: see ``TOP_M - height`` as depth, so the highest object is nearest (the paper's start
#: rule for a camera looking straight down). Any height stays below it.
TOP_M = 10.0


@dataclass(frozen=True, eq=False)
class HeightMap:
    """An orthographic height map over the support, in the support frame.

    Attributes
    ----------
    height_m : (R, C) float32
        Height of each cell's highest point above the support; 0 where unknown.
    known : (R, C) bool
        Cells that hold at least one point.
    background_m : (R, C) float32
        The local background under each cell: the grey opening of the height map over
        ``PlanConfig.smooth_window_m``. Objects are what rises above it; in a pile that
        is the top layer, as each object's neighbours below it are background.
    cell_m : float
    x0_m, y1_m : float
        Support-frame x of the grid's left edge and y of its top edge: cell
        ``(row, col)`` has its centre at ``(x0 + (col + 0.5) cell, y1 - (row + 0.5) cell)``.
    source_px : (R, C) int64
        Flat camera pixel index (``row * W + col``) of each cell's highest point; -1
        where unknown.
    border : (R, C) bool
        Cells holding a point seen within the border band of the camera image.
    workspace : (R, C) bool
        Cells inside the workspace.
    z_limits_m : (float, float)
        Heights (support frame) outside which nothing is an object.
    sight_height_m : (R, C) float32
        The heights over the support plane that lines of sight cross: ``height_m``
        plus ``taken_m``.
    camera_cell : (float, float, float)
        Grid ``(u, v)`` of the camera centre, and its height.
    taken_m : (R, C) float32, optional
        The smooth support taken off the heights (``Support.model == "smooth"``).
    """

    height_m: np.ndarray
    known: np.ndarray
    background_m: np.ndarray
    cell_m: float
    x0_m: float
    y1_m: float
    source_px: np.ndarray
    border: np.ndarray
    workspace: np.ndarray
    z_limits_m: tuple[float, float]
    sight_height_m: np.ndarray
    camera_cell: tuple[float, float, float]
    taken_m: np.ndarray | None = None

    @cached_property
    def hidden_m(self) -> np.ndarray:
        """``(R, C)`` float32: for unknown cells, the highest height the camera could not
        have seen there (:func:`hidden_heights`, on the lines of sight over the plane,
        less ``taken_m``); equal to ``height_m`` where known. Traced on first use."""
        reach = int(np.ceil(_HIDDEN_REACH_M / self.cell_m))
        hidden = hidden_heights(self.sight_height_m, self.known, self.camera_cell, reach)
        if self.taken_m is None:
            return hidden
        return (hidden - self.taken_m).astype(np.float32)

    @property
    def shape(self) -> tuple[int, int]:
        rows, cols = self.height_m.shape
        return rows, cols

    def cell_to_support(self, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """Support-frame ``(x, y)`` of grid coordinates ``(u, v)`` (``(..., 2)``)."""
        u = np.asarray(u_px, dtype=np.float64)
        v = np.asarray(v_px, dtype=np.float64)
        return np.stack(
            [self.x0_m + (u + 0.5) * self.cell_m, self.y1_m - (v + 0.5) * self.cell_m], -1
        )

    def support_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Grid ``(u, v)`` of support-frame ``(x, y)`` points (``(..., 2)``)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack(
            [
                (xy[..., 0] - self.x0_m) / self.cell_m - 0.5,
                (self.y1_m - xy[..., 1]) / self.cell_m - 0.5,
            ],
            -1,
        )

    def cells_of_pixels(
        self, depth: np.ndarray, intrinsics: Intrinsics, cam_to_support: np.ndarray
    ) -> np.ndarray:
        """The grid cell of every camera pixel's 3-D point.

        Parameters
        ----------
        depth : (H, W) float
            z-depth in metres, 0 where invalid (the frame the map was built from).
        intrinsics : Intrinsics
        cam_to_support : (4, 4) float64
            The support frame of the map (``Support.cam_to_support``).

        Returns
        -------
        (H, W) int64
            Flat cell index ``row * C + col`` of the cell each valid pixel's point falls
            in, -1 for invalid pixels and points outside the grid. Binned like the map
            itself: a pixel lands in the cell :attr:`source_px` names for it.
        """
        rx = (np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx
        ry = (np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy
        z = np.asarray(depth, dtype=np.float64)
        px, py = rx[None, :] * z, ry[:, None] * z
        rot, trans = cam_to_support[:3, :3], cam_to_support[:3, 3]
        qx = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * z + trans[0]
        qy = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * z + trans[1]
        fj = (qx - self.x0_m) * (1.0 / self.cell_m)
        fi = (self.y1_m - qy) * (1.0 / self.cell_m)
        rows, cols = self.shape
        inside = (z > 0) & (fj >= 0) & (fi >= 0) & (fj < cols) & (fi < rows)
        cells = np.full(z.shape, -1, dtype=np.int64)
        cells[inside] = fi[inside].astype(np.int64) * cols + fj[inside].astype(np.int64)
        return cells

    def footprint(
        self, min_height_m: float, thin_height_m: float | None = None, noise_factor: float = 0.0
    ) -> np.ndarray:
        """The cells of objects ``(R, C)`` bool: known cells more than ``min_height_m``
        above their local background, within the workspace's heights, in the workspace.

        With ``thin_height_m``, also each 8-connected part of the cells more than the
        thin threshold above the background of which less than half are such cells and
        which the workspace's edge does not cut: a thin object (a pen, a card, with its
        clip or hinge), whole. The thin threshold is ``thin_height_m`` or
        ``noise_factor`` times the support's noise (:meth:`support_noise_m`), whichever
        is higher; at ``min_height_m`` or above there are no thin objects. A part of
        which half or more rises above ``min_height_m`` (a taller object and its low
        rim) keeps the footprint it had without it.
        """
        z_lo, z_hi = self.z_limits_m
        rise = self.height_m - self.background_m
        inside = self.known & self.workspace & (self.height_m > z_lo) & (self.height_m <= z_hi)
        above = inside & (rise > min_height_m)
        if thin_height_m is None:
            return above
        thin_m = max(thin_height_m, noise_factor * self.support_noise_m(min_height_m))
        if thin_m >= min_height_m:
            return above
        low = (inside & (rise > thin_m)).astype(np.uint8)
        n, labels = cv2.connectedComponents(low, connectivity=8)
        cells = np.bincount(labels.ravel(), minlength=n)
        tall = np.bincount(labels[above], minlength=n)
        thin = tall < _THIN_SHARE * cells
        thin[0] = False  # the background label
        # A thin part that the workspace's edge cuts is more likely a support's edge (a
        # table's rim, a bin's foot) than an object: only whole ones count.
        inner = cv2.erode(self.workspace.astype(np.uint8), np.ones((3, 3), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0)  # fmt: skip
        thin[labels[self.workspace & ~inner.astype(bool)]] = False
        return above | thin[labels]

    def support_noise_m(self, band_m: float) -> float:
        """The support's noise: the robust spread (1.4826 x the median absolute
        deviation) of the heights over the local background, on every fourth row and
        column of the workspace's known cells within ``band_m`` of it; 0 without any."""
        rise = (self.height_m - self.background_m)[::4, ::4]
        near = self.known[::4, ::4] & self.workspace[::4, ::4] & (np.abs(rise) < band_m)
        if not near.any():
            return 0.0
        values = rise[near]
        return float(1.4826 * np.median(np.abs(values - np.median(values))))

    def cell_points(self, depth_like: np.ndarray) -> np.ndarray:
        """The cells as an organized cloud ``(R, C, 3)`` float32: ``x = col * cell``,
        ``y = row * cell`` and ``z = depth_like`` (the stages' ``TOP_M - height``)."""
        rows, cols = self.shape
        points = np.empty((rows, cols, 3), dtype=np.float32)
        points[:, :, 0] = np.arange(cols, dtype=np.float32)[None, :] * np.float32(self.cell_m)
        points[:, :, 1] = np.arange(rows, dtype=np.float32)[:, None] * np.float32(self.cell_m)
        points[:, :, 2] = depth_like
        return points

    def to_dict(self) -> dict[str, object]:
        rows, cols = self.shape
        return {
            "cell_m": self.cell_m,
            "rows": int(rows),
            "cols": int(cols),
            "x0_m": round(float(self.x0_m), 6),
            "y1_m": round(float(self.y1_m), 6),
            "known_fraction": round(float(self.known.mean()), 4),
            "workspace_cells": int(self.workspace.sum()),
        }


_GRID_PARTS = 2  # bands of image rows gridded in parallel, then merged in order


@nb.njit(cache=True, nogil=True, parallel=True)
def _grid_points(
    depth, rx, ry, rot, trans, x0, y1, cell, rows, cols, border_px, stride
):  # pragma: no cover
    """Bin the points of every ``stride``-th pixel of ``depth`` into the grid; each cell
    keeps its highest point (on a tie, the first in raster order).

    The image's rows are cut into ``_GRID_PARTS`` bands gridded in parallel; merging
    them in band order keeps the raster order's result, whatever the thread count.
    """
    h, w = depth.shape
    parts = _GRID_PARTS
    n = rows * cols
    height = np.full((parts, n), -np.inf, dtype=np.float32)
    source = np.full((parts, n), -1, dtype=np.int64)
    border = np.zeros((parts, n), dtype=np.bool_)
    inv = 1.0 / cell
    n_lines = (h + stride - 1) // stride
    n_cols = (w + stride - 1) // stride
    rx_cols = rx[::stride].copy()
    for part in nb.prange(parts):
        part_height, part_source, part_border = height[part], source[part], border[part]
        z_line = np.empty(n_cols, dtype=np.float64)
        top = np.empty(n_cols, dtype=np.float64)
        flat = np.empty(n_cols, dtype=np.int64)
        for line in range(part * n_lines // parts, (part + 1) * n_lines // parts):
            r = line * stride
            for k in range(n_cols):
                z_line[k] = depth[r, k * stride]
            # The line's points, cells and heights in a loop without branches (the
            # compiler vectorizes it), then each cell keeps its highest point.
            for k in range(n_cols):
                z = z_line[k]
                px = rx_cols[k] * z
                py = ry[r] * z
                qx = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * z + trans[0]
                qy = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * z + trans[1]
                top[k] = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * z + trans[2]
                fj = (qx - x0) * inv
                fi = (y1 - qy) * inv
                inside = (z > 0) & (fj >= 0) & (fi >= 0) & (fj < cols) & (fi < rows)
                fj = min(max(fj, 0.0), cols - 1.0)  # a defined conversion for any point
                fi = min(max(fi, 0.0), rows - 1.0)
                flat[k] = np.int64(fi) * cols + np.int64(fj) if inside else -1
            edge_row = r < border_px or r >= h - border_px
            for k in range(n_cols):
                q = flat[k]
                if q < 0:
                    continue
                c = k * stride
                if top[k] > part_height[q]:
                    part_height[q] = top[k]
                    part_source[q] = r * w + c
                if edge_row or c < border_px or c >= w - border_px:
                    part_border[q] = True
    for part in range(1, parts):
        for q in range(n):
            if height[part, q] > height[0, q]:
                height[0, q] = height[part, q]
                source[0, q] = source[part, q]
            border[0, q] |= border[part, q]
    shape = (rows, cols)
    return (
        height[0].reshape(shape).copy(),
        source[0].reshape(shape).copy(),
        border[0].reshape(shape).copy(),
    )


@nb.njit(cache=True, nogil=True)
def _fill_pinholes(height, known):  # pragma: no cover
    """Unknown cells between two seen cells (left and right, above and below, or across
    a diagonal) take the highest of their seen neighbours: the gaps a camera coarser
    than the grid leaves between its pixels, not shadows. Two passes close the
    crossings of such gaps."""
    rows, cols = height.shape
    out_h = height.copy()
    out_k = known.copy()
    for _ in range(2):
        src_h = out_h.copy()
        src_k = out_k.copy()
        for i in range(1, rows - 1):
            for j in range(1, cols - 1):
                if src_k[i, j]:
                    continue
                if not (
                    (src_k[i - 1, j] and src_k[i + 1, j])
                    or (src_k[i, j - 1] and src_k[i, j + 1])
                    or (src_k[i - 1, j - 1] and src_k[i + 1, j + 1])
                    or (src_k[i - 1, j + 1] and src_k[i + 1, j - 1])
                ):
                    continue
                top = -np.inf
                for a in range(i - 1, i + 2):
                    for b in range(j - 1, j + 2):
                        if src_k[a, b]:
                            top = max(top, src_h[a, b])
                out_h[i, j] = top
                out_k[i, j] = True
    return out_h, out_k


@nb.njit(cache=True, inline="always")
def ray_cell(i, j, di, dj, t):  # pragma: no cover
    """The cell ``(row, col)`` nearest the point ``t`` steps of ``(di, dj)`` from cell
    ``(i, j)``: how the line-of-sight walks over the grid round."""
    return int(np.floor(i + di * t + 0.5)), int(np.floor(j + dj * t + 0.5))


@nb.njit(cache=True, nogil=True, parallel=True)
def _hidden_heights(height, known, cam_u, cam_v, cam_h, top, max_steps):  # pragma: no cover
    rows, cols = height.shape
    out = height.copy()
    half = (rows + 1) // 2
    for k in nb.prange(rows):
        # Even rows, then odd ones: each thread's share of the rows spans the whole
        # map, so a shadow on one side of it does not fall to one thread alone.
        i = 2 * k if k < half else 2 * (k - half) + 1
        for j in range(cols):
            if known[i, j]:
                continue
            du = cam_u - j
            dv = cam_v - i
            dist = np.sqrt(du * du + dv * dv)
            best = -np.inf
            s = 1
            while s < min(dist, max_steps):
                t = s / dist
                if (top - t * cam_h) / (1.0 - t) <= best:
                    break  # nothing higher along the ray can hide more
                a, b = ray_cell(i, j, dv, du, t)
                if a < 0 or b < 0 or a >= rows or b >= cols:
                    break
                if known[a, b]:
                    hidden = (height[a, b] - t * cam_h) / (1.0 - t)
                    if hidden > best:
                        best = hidden
                s += 1
            out[i, j] = best if best > -np.inf else top
    return out


def hidden_heights(
    height_m: np.ndarray,
    known: np.ndarray,
    camera_cell: tuple[float, float, float],
    max_steps: int | None = None,
) -> np.ndarray:
    """Highest height each unknown cell may hold unseen, from the camera's line of sight.

    A point at height z in cell p is hidden when the ray from the camera to it passes
    below the surface somewhere on its way. Along that ray, at the fraction t of the
    horizontal way from p towards the camera's foot, the ray is at ``z + t (H - z)`` with
    H the camera's height; a known cell there of height h hides every z up to
    ``(h - t H) / (1 - t)``. The maximum over the ray is the cell's hidden height. A cell
    that nothing along its ray explains (a sensor dropout under the camera) gets the
    scene's highest height. ``camera_cell = (u, v, height_m)`` of the camera centre.
    ``max_steps`` cells bound each walk: a cell that no seen cell within them hides gets
    the highest height too (occupied: conservative).
    """
    if known.all():
        return height_m.copy()
    top = float(height_m[known].max()) if known.any() else 0.0
    u, v, cam_h = camera_cell
    steps = float(max_steps) if max_steps is not None else np.inf
    return _hidden_heights(height_m, known, float(u), float(v), float(cam_h), top, steps)


def _grid_extent(
    lo: np.ndarray, hi: np.ndarray, margin_m: float, cell_m: float, max_cells: int
) -> tuple[float, float, int, int]:
    # Cell edges on multiples of the cell in the support frame: the same support gives
    # the same cells, whatever part of it the view's sample saw.
    lo = np.floor((lo - margin_m) / cell_m) * cell_m
    hi = np.ceil((hi + margin_m) / cell_m) * cell_m
    cols = int(round((hi[0] - lo[0]) / cell_m))
    rows = int(round((hi[1] - lo[1]) / cell_m))
    check_size(
        float(rows) * cols, max_cells, unit="cells", hint="give a smaller --workspace, a larger "
        "--cell-m, or --cam-to-base with --table-z-m",
        needs=f"the workspace needs a {cols}x{rows} height map of {cell_m * 1000:.1f} mm cells",
    )  # fmt: skip
    return float(lo[0]), float(hi[1]), max(rows, 1), max(cols, 1)


# A part of the thin footprint is a thin object when fewer of its cells than this rise
# above the footprint's threshold (a pen's clip, a frame's hinge); otherwise it is a
# taller object's low rim, and the object keeps its footprint.
_THIN_SHARE = 0.5
_MAX_CELLS = 4_000_000
# A grid far larger than the view's pixels is a view the plane does not describe (a few
# points spread wide): it would hold almost nothing but unknown cells.
_CELLS_PER_PIXEL = 16
_HIDDEN_REACH_M = 0.3  # a line of sight is followed this far towards the camera
_MIN_CELLS = 250_000


def grid_frame(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    support: Support,
    plan: PlanConfig,
    *,
    border_px: int,
    cam_to_base: np.ndarray | None = None,
    workspace_mask_px: np.ndarray | None = None,
) -> Grid:
    """Grid the frame over its workspace: each cell's highest point above the support
    plane, the cells the camera saw, the hidden heights of the others, each cell's
    source pixel, the cells seen at the image border or the view's edge, and where the
    camera stands (for the hidden heights, :attr:`HeightMap.hidden_m`)."""
    rx = ((np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx).astype(np.float64)
    ry = ((np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy).astype(np.float64)
    rot = np.ascontiguousarray(support.cam_to_support[:3, :3])
    trans = np.ascontiguousarray(support.cam_to_support[:3, 3])
    box = plan.workspace_box
    if box is not None and workspace_mask_px is None:
        lo, hi = _box_extent(box, support, cam_to_base)
    else:
        lo, hi = support.extent_m
    pixels = int(np.count_nonzero(depth > 0))  # faster than on the floats
    limit = min(_MAX_CELLS, max(_MIN_CELLS, _CELLS_PER_PIXEL * pixels))
    x0, y1, rows, cols = _grid_extent(lo, hi, plan.margin_m, plan.cell_m, limit)
    # A camera finer than the grid is sampled: every stride-th pixel still leaves about
    # 1.5 pixels per cell on the support, and the pinhole fill closes the rest.
    pixel_m = abs(support.offset_m) / max(intrinsics.fx, intrinsics.fy)
    with np.errstate(over="ignore", divide="ignore"):  # a needle of a view: inf
        every = plan.cell_m / (1.5 * pixel_m) if pixel_m > 0 else 1.0
    # (A stride past the image's side samples the same single pixel as one as large.)
    stride = int(min(max(every, 1.0), max(depth.shape)))
    height, source, border = _grid_points(
        depth, rx, ry, rot, trans, x0, y1, plan.cell_m, rows, cols, max(border_px, stride), stride
    )
    known = np.isfinite(height)
    height = np.where(known, height, 0).astype(np.float32)
    border |= _view_edge(intrinsics, support, x0, y1, plan.cell_m, (rows, cols), max(border_px, 1))
    height, known = _fill_pinholes(height, known)

    cam = support.camera_support_m
    camera_cell = ((cam[0] - x0) / plan.cell_m - 0.5, (y1 - cam[1]) / plan.cell_m - 0.5, cam[2])
    return Grid(height, known, camera_cell, source, border, x0, y1, plan.cell_m)


def build_heightmap(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    support: Support,
    plan: PlanConfig,
    support_config: SupportConfig,
    *,
    border_px: int,
    cam_to_base: np.ndarray | None = None,
    workspace_mask_px: np.ndarray | None = None,
) -> tuple[HeightMap, Support]:
    """The frame's height map over its workspace, and the support settled on it (its
    model becomes ``"smooth"`` when the surface under the scene strays from the plane:
    :func:`.support.settle_support`)."""
    grid = grid_frame(depth, intrinsics, support, plan, border_px=border_px,
                      cam_to_base=cam_to_base, workspace_mask_px=workspace_mask_px)  # fmt: skip
    sight = grid.height_m  # lines of sight are straight over the plane
    support, grid, background, taken = settle_support(support, grid, plan, support_config)
    workspace, z_limits = workspace_cells(grid, support, plan, support_config,
                                          cam_to_base, workspace_mask_px)  # fmt: skip
    hm = HeightMap(
        height_m=grid.height_m,
        known=grid.known,
        background_m=np.where(grid.known, background, 0).astype(np.float32),
        cell_m=plan.cell_m,
        x0_m=grid.x0_m,
        y1_m=grid.y1_m,
        source_px=grid.source_px,
        border=grid.border,
        workspace=workspace,
        z_limits_m=z_limits,
        sight_height_m=sight,
        camera_cell=grid.camera_cell,
        taken_m=taken,
    )
    return hm, support
