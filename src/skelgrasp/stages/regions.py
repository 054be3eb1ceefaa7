"""Stage 5, regions: each loop's object region, its centroid, and which regions are
objects (paper Sec. III-A 3, III-B 1, IV-D ii).

* ``flood`` (the paper): draw the loop, flood-fill from the mean loop pixel, and invert the
  mask when it covers more than half the image. A seed that falls outside a non-convex
  object (the paper's blower) fills the background instead, which the inversion only
  partly repairs.
* ``enclosed`` (default, ours): everything the closed loop encloses, independent of any
  seed. Pixels inside that are much deeper than the loop (the hole of a ring, the table
  seen through a handle) are not the object and are removed.
"""

from __future__ import annotations

import cv2
import numba as nb
import numpy as np

from ..config import DetectorConfig, RegionConfig
from ..core.columns import column_mean
from ..core.masks import fill_holes
from .loops import Loop

__all__ = ["box_window", "loop_region", "loop_window", "region_centroid"]


def loop_window(loop_rc: np.ndarray, shape: tuple[int, int]) -> tuple[slice, slice]:
    """The bounding box of a loop, one pixel larger on every side, as ``(rows, cols)``."""
    r0, r1, c0, c1 = _box_of(np.asarray(loop_rc, dtype=np.int64))
    return box_window(r0, r1, c0, c1, shape)


def box_window(r0: int, r1: int, c0: int, c1: int, shape: tuple[int, int]) -> tuple[slice, slice]:
    """Rows ``r0..r1`` and columns ``c0..c1`` (inclusive), one pixel larger on every
    side and clipped to ``shape``, as ``(rows, cols)`` slices."""
    return (
        slice(max(r0 - 1, 0), min(r1 + 2, shape[0])),
        slice(max(c0 - 1, 0), min(c1 + 2, shape[1])),
    )


@nb.njit(cache=True, nogil=True)
def _box_of(pixels_rc):  # pragma: no cover
    """``(min row, max row, min col, max col)`` of ``(N, 2)`` pixels, N >= 1."""
    r0 = r1 = pixels_rc[0, 0]
    c0 = c1 = pixels_rc[0, 1]
    for k in range(1, pixels_rc.shape[0]):
        r, c = pixels_rc[k, 0], pixels_rc[k, 1]
        r0, r1 = min(r0, r), max(r1, r)
        c0, c1 = min(c0, c), max(c1, c)
    return r0, r1, c0, c1


def _draw_loop(loop_rc: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    barrier = np.zeros(shape, dtype=np.uint8)
    pts = np.ascontiguousarray(loop_rc[:, ::-1], dtype=np.int32).reshape(-1, 1, 2)  # (u, v)
    cv2.polylines(barrier, [pts], isClosed=True, color=1, thickness=1)
    return barrier


def loop_region(
    loop_rc: np.ndarray,
    depth: np.ndarray,
    config: RegionConfig = RegionConfig(),
    *,
    is_rim: bool = True,
    layer_jump_m: float = 0.01,
) -> np.ndarray:
    """Object region of one closed loop.

    Parameters
    ----------
    loop_rc : (N, 2) int
        Loop pixels in walk order, as ``(row, col)``.
    depth : (H, W) float32
        z-depth in metres, 0 where invalid.
    config : RegionConfig
    is_rim : bool
        ``enclosed`` only. A rim loop runs on the object; a loop around it (``False``)
        runs on the surface the object stands on, and only pixels nearer than that
        surface by ``layer_jump_m`` are the object.
    layer_jump_m : float

    Returns
    -------
    (H, W) bool
        The region mask.
    """
    shape = depth.shape
    barrier = _draw_loop(loop_rc, shape)
    if config.method == "flood":
        seed_r, seed_c = np.round(column_mean(loop_rc)).astype(int)
        filled = barrier.copy()
        flood_mask = np.zeros((shape[0] + 2, shape[1] + 2), dtype=np.uint8)
        cv2.floodFill(filled, flood_mask, (int(seed_c), int(seed_r)), 2, 0, 0, 4)
        region = (filled == 2) | (barrier == 1)
        if region.sum() > region.size / 2:
            region = filled != 2
        return region
    # Everything the loop encloses lies in its bounding box: fill there only.
    rows, cols = loop_window(loop_rc, shape)
    inside = fill_holes(barrier[rows, cols].astype(bool))
    loop_depth = depth[loop_rc[:, 0], loop_rc[:, 1]]
    loop_depth = loop_depth[loop_depth > 0]
    if len(loop_depth):
        d = depth[rows, cols]
        if is_rim:
            inside &= ~(d > float(np.max(loop_depth)) + config.hole_depth_m)
        else:
            inside &= (d > 0) & (d < float(np.median(loop_depth)) - layer_jump_m)
    region = np.zeros(shape, dtype=bool)
    region[rows, cols] = inside
    return region


def region_centroid(region: np.ndarray) -> tuple[float, float]:
    """Mean pixel of a region as ``(u, v)`` (column, row)."""
    m = cv2.moments(np.ascontiguousarray(region, dtype=np.uint8), binaryImage=True)
    if m["m00"] == 0:
        return np.nan, np.nan
    return m["m10"] / m["m00"], m["m01"] / m["m00"]


EDGE_BAND_CELLS = 3  # a rim loop runs this far inside its object's edge, at most


def reach_the_edges(
    accepted: list[tuple[Loop, np.ndarray, Window]], footprint: np.ndarray, band: int
) -> list[tuple[Loop, np.ndarray, Window]]:
    """Grow each region over the footprint cells within ``band`` cells that no other
    region holds: a loop walked on the boundary band's rim runs inside the object's
    edge, and the grasp's object run (so its opening) must reach the edge."""
    if not accepted:
        return accepted
    kernel = np.ones((2 * band + 1, 2 * band + 1), np.uint8)
    held = np.zeros(footprint.shape, dtype=bool)
    for _, region, _ in accepted:
        held |= region
    free = footprint & ~held
    rows, cols = footprint.shape
    out = []
    for loop, region, _ in accepted:
        # Grow the region in its bounding box, ``band`` cells larger.
        c, r, w, h = cv2.boundingRect(region.view(np.uint8))
        near = (slice(max(r - band, 0), min(r + h + band, rows)),
                slice(max(c - band, 0), min(c + w + band, cols)))  # fmt: skip
        grown = region.copy()
        grown[near] |= (cv2.dilate(region[near].view(np.uint8), kernel) > 0) & free[near]
        # Its window: the grown cells' box, one cell larger (as loop_window).
        gc, gr, gw, gh = cv2.boundingRect(np.ascontiguousarray(grown[near]).view(np.uint8))
        top, left = near[0].start + gr, near[1].start + gc
        window = box_window(top, top + gh - 1, left, left + gw - 1, grown.shape)
        out.append((loop, grown, window))
    return out


def inside_grid(shape: tuple[int, int], reach: int) -> np.ndarray:
    """Cells whose score disc lies wholly in the grid (the others lack neighbours)."""
    rows, cols = shape
    inside = np.zeros(shape, dtype=bool)
    inside[reach : rows - reach, reach : cols - reach] = True
    return inside


def components_touching(mask: np.ndarray, seeds: np.ndarray) -> np.ndarray | None:
    """The 8-connected components of ``mask`` that hold a ``seeds`` cell."""
    if not (mask & seeds).any():
        return None
    _, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    touching = np.unique(labels[mask & seeds])
    return np.isin(labels, touching[touching > 0])


Window = tuple[slice, slice]


def accept_regions(
    loops: list[Loop],
    depth: np.ndarray,
    config: DetectorConfig,
    above: np.ndarray | None,
    cut: np.ndarray | None,
    regions: list[np.ndarray | None] | None = None,
) -> list[tuple[Loop, np.ndarray, Window]]:
    """The object region of each loop that passes the region checks, in loop order.

    ``regions`` may give a loop's region ready made (None: from the loop). Regions that
    mostly overlap earlier ones are duplicates (the surround of an object, its footprint
    after its rim) and are dropped.
    """
    accepted: list[tuple[Loop, np.ndarray, Window]] = []
    taken = np.zeros(depth.shape, dtype=bool)
    max_px = config.region.max_region_fraction * depth.size
    enclosed = config.region.method == "enclosed"
    for k, loop in enumerate(loops):
        if len(accepted) == config.loops.max_objects:
            break
        given = None if regions is None else regions[k]
        region = given.copy() if given is not None else loop_region(
            loop.pixels_rc,
            depth,
            config.region,
            is_rim=loop.is_rim,
            layer_jump_m=config.loops.layer_jump_m,
        )  # fmt: skip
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


def _touches_border(region: np.ndarray, border_px: int) -> bool:
    if border_px <= 0:
        return False
    b = border_px
    return bool(
        region[:b].any() or region[-b:].any() or region[:, :b].any() or region[:, -b:].any()
    )


def cut_by_the_view(footprint: np.ndarray, border: np.ndarray, margin_cells: int):
    """The parts of the footprint that the image border (``border`` cells) or the grid's
    edge cuts (the points beyond the edge were far from the support): the workspace
    stops short of both by its wall margin, so only what reaches them is cut. None when
    nothing is."""
    edge = ~inside_grid(footprint.shape, margin_cells)
    return components_touching(footprint, border | edge)
