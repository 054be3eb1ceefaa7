"""Stage 3, edges: crease and colour edges that separate touching objects (ours; not in
the paper).

The paper's boundary score (eq. 1-4) marks depth steps. Two objects that touch at about
the same height have none between them, so one closed loop surrounds both and the
skeleton puts the grasp on their junction. Two more cues can separate them:

* **crease edges**: a jump of the surface normal between neighbouring surface patches
  (two box tops meeting at a groove). Only concave creases (valleys) count: a convex
  one is an object's own edge or ridge. The normal of every cell or pixel is
  the least-squares plane over a small window, computed once per frame; a crease is a
  cell where the normals of the two windows either side of it (along a row, a column or
  a diagonal) differ by more than the normals one window further out do: the *jump* of
  the normal, not its smooth change over a curved surface (a cylinder lying down has
  none);
* **colour edges**: Canny edges of the Lab colour image's chroma (a, b; and L when
  ``EdgeConfig.color_lightness``), when a colour image registered to the depth is given.

Edges are kept only inside the objects' footprint, thinned to one-cell curves (which
block every 4-connected path across them), and only the edge curves that reach the
footprint's outline in two places (a cut across it) are kept: a printed label or a
texture inside an object closes no cut between objects and is dropped. On the height
map :func:`skelgrasp.stages.loops.core_loops` then cuts the footprint along the kept curves;
in the camera image they join the boundary and cut the footprint
(:func:`split_outlines`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import cv2
import numba as nb
import numpy as np

from ..config import DetectorConfig, EdgeConfig, LoopConfig
from ..core.errors import InputError
from ..core.images import fit_color
from ..core.timing import StageTimer
from .loops import Core, Loop, core_loops, footprint_loops
from .skeleton import thin

if TYPE_CHECKING:
    from ..scene.heightmap import HeightMap

__all__ = [
    "check_color",
    "color_edges",
    "cut_image_footprint",
    "heightmap_edges",
    "image_edges",
    "normal_jump",
    "normal_jump_reference",
    "normals_from_cloud",
    "normals_from_heightmap",
    "separating_edges",
    "split_outlines",
]

# Directions along which the normal's jump is measured: along a row, a column, both
# diagonals, as (d_row, d_col).
_DIRECTIONS = np.array([[0, 1], [1, 0], [1, 1], [1, -1]], dtype=np.int64)


def check_color(color: object, shape: tuple[int, int]) -> np.ndarray:
    """A colour image as ``(H, W, 3)`` uint8 RGB at the depth's ``shape = (H, W)``.

    Another size with the depth's aspect ratio is resized (:func:`skelgrasp.io.fit_color`);
    anything else is an :class:`InputError`.
    """
    arr = np.asarray(color)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise InputError(
            f"colour image must be an (H, W, 3) uint8 RGB array, got shape {arr.shape} "
            f"and dtype {arr.dtype}"
        )
    if min(arr.shape[:2]) < 1:
        raise InputError(f"colour image is empty: shape {arr.shape}")
    return np.ascontiguousarray(fit_color(arr, shape))


def normals_from_heightmap(
    height_m: np.ndarray, known: np.ndarray, *, cell_m: float, half_cells: int
) -> tuple[np.ndarray, np.ndarray]:
    """Unit surface normals of a height map, from a least-squares plane per window.

    Parameters
    ----------
    height_m : (R, C) float
        Height of each cell, metres.
    known : (R, C) bool
        Cells with a height.
    cell_m : float
        Cell size, metres.
    half_cells : int
        The plane of a cell is fitted over the ``(2 k + 1)^2`` cells around it.

    Returns
    -------
    normals : (R, C, 3) float32
        ``(x, y, z)`` with x along columns, y along rows, z up; 0 where not valid.
    valid : (R, C) bool
        Cells whose whole window is known.
    """
    k = int(half_cells)
    size = 2 * k + 1
    offsets = np.arange(-k, k + 1, dtype=np.float32)
    # On a full window the cross terms of the normal equations vanish, and the slope is
    # sum(x h) / sum(x^2): a ramp along one axis times a box along the other.
    ramp = offsets / np.float32(size * float((offsets**2).sum()) * cell_m)
    box = np.ones(size, dtype=np.float32)
    h = np.where(known, height_m, 0).astype(np.float32)
    border = cv2.BORDER_CONSTANT
    # sepFilter2D correlates: the result at c is sum_j kernel[j] * h[c + j].
    gx = cv2.sepFilter2D(h, cv2.CV_32F, ramp, box, borderType=border)
    gy = cv2.sepFilter2D(h, cv2.CV_32F, box, ramp, borderType=border)
    kernel = np.ones((size, size), np.uint8)
    valid = cv2.erode(known.astype(np.uint8), kernel, borderValue=0).astype(bool)
    inv = 1.0 / np.sqrt(gx * gx + gy * gy + np.float32(1))
    normals = np.stack([-gx * inv, -gy * inv, inv], axis=-1)
    normals[~valid] = 0
    return normals, valid


def normals_from_cloud(points_cam: np.ndarray, *, half_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of an organized cloud ``points_cam (H, W, 3)`` (z = 0: invalid).

    The normal of a pixel is the cross product of the differences, along the row and the
    column, of averaged points either side of it, turned towards the camera (negative
    z). The points are averaged over ``(2 m + 1)^2`` windows with ``m = k // 2``, taken
    ``k - m`` pixels either side: the normal depends on the points within ``k`` pixels
    (``half_px``), like a window of :func:`normals_from_heightmap`. Returns ``(normals (H, W, 3)
    float32, valid (H, W) bool)``; valid where the pixel and the four windows are.
    """
    k = int(half_px)
    m = k // 2  # points averaged over (2 m + 1)^2, differences 2 s apart: span k = m + s
    size = 2 * m + 1
    s = k - m
    valid_px = points_cam[:, :, 2] > 0
    kernel = np.ones((size, size), np.uint8)
    full = cv2.erode(valid_px.astype(np.uint8), kernel, borderValue=0).astype(bool)
    valid = np.zeros_like(full)
    valid[s:-s, s:-s] = (
        full[s:-s, 2 * s :] & full[s:-s, : -2 * s] & full[2 * s :, s:-s] & full[: -2 * s, s:-s]
    )
    valid &= valid_px
    mean = cv2.blur(points_cam.astype(np.float32), (size, size), borderType=cv2.BORDER_CONSTANT)
    # Differences of the averaged points along the row (du) and the column (dv).
    du = np.zeros_like(mean)
    dv = np.zeros_like(mean)
    du[:, s:-s] = mean[:, 2 * s :] - mean[:, : -2 * s]
    dv[s:-s] = mean[2 * s :] - mean[: -2 * s]
    ux, uy, uz = du[:, :, 0], du[:, :, 1], du[:, :, 2]
    vx, vy, vz = dv[:, :, 0], dv[:, :, 1], dv[:, :, 2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    valid &= length > 0
    # Towards the camera: the normal's z is negative.
    sign = np.where(nz > 0, -1, 1)
    scale = np.where(valid, sign / np.where(length > 0, length, 1), 0).astype(np.float32)
    normals = np.stack([nx * scale, ny * scale, nz * scale], axis=-1)
    return normals, valid


@nb.njit(cache=True, nogil=True)
def _dot(normals: np.ndarray, r0: int, c0: int, r1: int, c1: int) -> float:
    dot = 0.0
    for i in range(3):
        dot += np.float64(normals[r0, c0, i]) * np.float64(normals[r1, c1, i])
    return min(1.0, max(-1.0, dot))


@nb.njit(cache=True, nogil=True)
def _angle(normals: np.ndarray, r0: int, c0: int, r1: int, c1: int) -> float:
    return math.acos(_dot(normals, r0, c0, r1, c1))


@nb.njit(cache=True, nogil=True, parallel=True)
def _jump_kernel(
    normals: np.ndarray,
    valid: np.ndarray,
    wanted: np.ndarray,
    step: int,
    dirs: np.ndarray,
    above: float,
) -> np.ndarray:
    h, w = valid.shape
    out = np.zeros((h, w), dtype=np.float32)
    # A direction whose normals either side differ by at most ``above`` has a jump of at
    # most that: its normals' dot product (acos falls) shows it, with a margin for
    # rounding, before any acos.
    skip_dot = math.cos(above) + 1e-9 if above > 0.0 else 2.0
    half = (h + 1) // 2
    for k in nb.prange(h):  # each cell on its own: rows on every thread
        # Even rows, then odd ones: each thread's share spans the whole footprint.
        r = 2 * k if k < half else 2 * (k - half) + 1
        for c in range(w):
            if not wanted[r, c]:
                continue
            best = 0.0
            for d in range(dirs.shape[0]):
                dr = dirs[d, 0] * step
                dc = dirs[d, 1] * step
                ok = True
                for m in (-3, -1, 1, 3):
                    rr = r + m * dr
                    cc = c + m * dc
                    if rr < 0 or rr >= h or cc < 0 or cc >= w or not valid[rr, cc]:
                        ok = False
                        break
                if not ok:
                    continue
                # Concave only (a valley: the normals either side lean towards each
                # other); a convex crease is an object's own edge or ridge.
                lean = 0.0
                for i in range(2):
                    step_i = dc if i == 0 else dr
                    lean += (
                        np.float64(normals[r + dr, c + dc, i])
                        - np.float64(normals[r - dr, c - dc, i])
                    ) * step_i
                if lean >= 0.0:
                    continue
                dot = _dot(normals, r - dr, c - dc, r + dr, c + dc)
                if dot >= skip_dot:
                    continue
                across = math.acos(dot)
                before = _angle(normals, r - 3 * dr, c - 3 * dc, r - dr, c - dc)
                after = _angle(normals, r + dr, c + dc, r + 3 * dr, c + 3 * dc)
                jump = across - max(before, after)
                if jump > best:
                    best = jump
            out[r, c] = best
    return out


def normal_jump(
    normals: np.ndarray,
    valid: np.ndarray,
    *,
    step: int,
    wanted: np.ndarray | None = None,
    above: float = 0.0,
) -> np.ndarray:
    """The jump of the normal at every cell, radians, ``(H, W)`` float32.

    Along each of four directions (row, column, two diagonals), the angle between the
    normals ``step`` cells before and after a cell, less the larger of the angles
    between each of those and the normal ``2 step`` cells further out; the largest over
    the directions, and 0 where no direction has all four normals valid. A plane or a
    smoothly curved surface gives about 0 (the change is the same one window further),
    a crease of angle ``a`` gives about ``a`` within ``step`` cells of it. Only concave
    creases count (a valley, where the two normals lean towards each other, as between
    two touching objects); a convex one (an object's own edge or ridge) gives 0.

    ``normals (H, W, 3)`` have x along columns and y along rows (either z sign, as long
    as it is the same everywhere: :func:`normals_from_heightmap` points up,
    :func:`normals_from_cloud` towards the camera, and both lean the same way).

    ``wanted`` (bool, optional) limits the cells computed; the others are 0. With
    ``above`` (radians), only jumps larger than it are measured: a cell whose jump is
    at most ``above`` may read less (down to 0), so ``jump > above`` is exact and costs
    less where the surface is smooth.
    """
    wanted = np.ones(valid.shape, dtype=bool) if wanted is None else wanted
    return _jump_kernel(
        np.ascontiguousarray(normals, dtype=np.float32),
        np.ascontiguousarray(valid, dtype=np.bool_),
        np.ascontiguousarray(wanted, dtype=np.bool_),
        int(step),
        _DIRECTIONS,
        float(above),
    )


def normal_jump_reference(normals: np.ndarray, valid: np.ndarray, *, step: int) -> np.ndarray:
    """Slow reference of :func:`normal_jump`: shifted whole arrays, one direction at a time."""
    h, w = valid.shape
    pad = 3 * step + 1
    n = np.pad(normals.astype(np.float64), ((pad, pad), (pad, pad), (0, 0)))
    ok = np.pad(valid, pad)

    def at(m: int, dr: int, dc: int) -> tuple[np.ndarray, np.ndarray]:
        rows = slice(pad + m * dr, pad + m * dr + h)
        cols = slice(pad + m * dc, pad + m * dc + w)
        return n[rows, cols], ok[rows, cols]

    def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.arccos(np.clip((a * b).sum(axis=-1), -1.0, 1.0))

    out = np.zeros((h, w))
    for dr, dc in _DIRECTIONS * step:
        (n3, v3), (n1, v1) = at(-3, dr, dc), at(-1, dr, dc)
        (p1, w1), (p3, w3) = at(1, dr, dc), at(3, dr, dc)
        jump = angle(n1, p1) - np.maximum(angle(n3, n1), angle(p1, p3))
        concave = (p1[..., 0] - n1[..., 0]) * dc + (p1[..., 1] - n1[..., 1]) * dr < 0
        out = np.maximum(out, np.where(v3 & v1 & w1 & w3 & concave, jump, 0))
    return out.astype(np.float32)


def color_edges(color: np.ndarray, config: EdgeConfig) -> np.ndarray:
    """Canny edges of each Lab channel of ``color (H, W, 3)`` uint8 RGB, OR-ed: ``(H, W)``
    bool (only a and b without ``config.color_lightness``)."""
    img = color
    if config.color_blur_px > 0:
        size = 2 * config.color_blur_px + 1
        img = cv2.GaussianBlur(img, (size, size), 0)
    lab = cv2.cvtColor(img, cv2.COLOR_RGB2LAB)
    out = np.zeros(color.shape[:2], dtype=bool)
    for ch in range(0 if config.color_lightness else 1, 3):
        out |= cv2.Canny(lab[:, :, ch], config.color_low, config.color_high, L2gradient=True) > 0
    return out


def separating_edges(edges: np.ndarray, footprint: np.ndarray, *, reach_px: int) -> np.ndarray:
    """The cut that edge curves make across a footprint, ``(H, W)`` bool.

    ``edges`` is restricted to ``footprint`` and thinned to one-cell curves; a curve
    (8-connected component) is kept when it comes within ``reach_px`` of a cell outside
    the footprint in two separate places, as a cut across the footprint does: a curve
    wholly inside an object (a printed label, a texture), or one that meets the outline
    once (a crack), is dropped. Only the curves' parts farther than ``reach_px`` from
    the outside count, so that edges along the outline do not join them all into one.
    Near the outline a crease fades (the normals' windows reach over the object's
    edge), so the footprint cells within ``reach_px`` of both a kept curve and the
    outside join the cut, closing the gap to the outline.
    """
    curves = thin(edges & footprint)
    if not curves.any():
        return curves
    square = np.ones((2 * reach_px + 1, 2 * reach_px + 1), np.uint8)
    outside = cv2.dilate((~footprint).astype(np.uint8), square, borderValue=1).astype(bool)
    # Edges along the outline itself (an object's colour against the table, the foot of
    # its walls) would join every curve into one: only the curves inside the band count.
    inner = curves & ~outside
    n, labels = cv2.connectedComponents(inner.astype(np.uint8), connectivity=8)
    # A curve that runs across the footprint meets the band at both its ends: two
    # separate clusters of band cells beside it.
    beside = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int64)
    touch = footprint & outside & (beside > 0)
    _, places = cv2.connectedComponents(touch.astype(np.uint8), connectivity=8)
    pairs = np.unique(np.stack([beside[touch], places[touch]]), axis=1)
    reaching = np.bincount(pairs[0], minlength=n) >= 2
    reaching[0] = False
    kept = reaching[labels]
    near_kept = cv2.dilate(kept.astype(np.uint8), square).astype(bool)
    return kept | (footprint & outside & near_kept)


def heightmap_edges(
    height_m: np.ndarray,
    known: np.ndarray,
    source_px: np.ndarray,
    footprint: np.ndarray,
    *,
    cell_m: float,
    config: EdgeConfig,
    color: np.ndarray | None = None,
) -> np.ndarray:
    """Separating crease and colour edges on a height map's grid, ``(R, C)`` bool.

    ``source_px`` (flat camera pixel of each cell, -1 where unknown) carries the colour
    edges of the image onto the grid; ``footprint`` is the objects' cells.
    """
    edges = np.zeros(footprint.shape, dtype=bool)
    if not footprint.any():
        return edges
    half = max(1, int(round(config.crease_window_m / cell_m)))
    # Only the footprint's box and what its cells' normals and jumps reach beyond it.
    rows, cols = np.nonzero(footprint)
    pad = 4 * half + 8
    win = (
        slice(max(int(rows.min()) - pad, 0), int(rows.max()) + pad + 1),
        slice(max(int(cols.min()) - pad, 0), int(cols.max()) + pad + 1),
    )
    edges[win] = _heightmap_edges(
        height_m[win], known[win], source_px[win], footprint[win], half=half, cell_m=cell_m,
        config=config, color=color,
    )  # fmt: skip
    return edges


def _heightmap_edges(
    height_m: np.ndarray,
    known: np.ndarray,
    source_px: np.ndarray,
    footprint: np.ndarray,
    *,
    half: int,
    cell_m: float,
    config: EdgeConfig,
    color: np.ndarray | None,
) -> np.ndarray:
    edges = np.zeros(footprint.shape, dtype=bool)
    if config.crease:
        normals, valid = normals_from_heightmap(height_m, known, cell_m=cell_m, half_cells=half)
        jump = normal_jump(
            normals, valid, step=half + 1, wanted=footprint, above=config.crease_angle_rad
        )
        edges |= jump > config.crease_angle_rad
    reach = 2 * half + 1  # the normals' windows beside a cell, and the cell
    seen = footprint & (source_px >= 0)
    if config.color and color is not None and seen.any():
        # Only the image around the footprint's pixels, which is all the cells sample.
        width = color.shape[1]
        px = source_px[seen]
        rows, cols = px // width, px % width
        pad = 2 * config.color_blur_px + 4
        r0, c0 = max(int(rows.min()) - pad, 0), max(int(cols.min()) - pad, 0)
        r1, c1 = int(rows.max()) + pad + 1, int(cols.max()) + pad + 1
        on_image = color_edges(np.ascontiguousarray(color[r0:r1, c0:c1]), config)
        # A one-pixel edge would fall between the pixels that cells sample: widen it.
        on_image = cv2.dilate(on_image.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        edges[seen] |= on_image[rows - r0, cols - c0]
    if not edges.any():
        return edges
    return separating_edges(edges, footprint, reach_px=reach)


def image_edges(
    points_cam: np.ndarray,
    footprint: np.ndarray,
    *,
    half_px: int,
    config: EdgeConfig,
    color: np.ndarray | None = None,
) -> np.ndarray:
    """Separating crease and colour edges in the camera image, ``(H, W)`` bool.

    ``points_cam (H, W, 3)`` is the organized cloud, ``footprint`` the objects' pixels,
    ``half_px`` the normal's window half-size in pixels.
    """
    edges = np.zeros(footprint.shape, dtype=bool)
    if config.crease:
        normals, valid = normals_from_cloud(points_cam, half_px=half_px)
        jump = normal_jump(
            normals, valid, step=half_px + 1, wanted=footprint, above=config.crease_angle_rad
        )
        edges |= jump > config.crease_angle_rad
    if config.color and color is not None:
        edges |= color_edges(color, config)
    if not edges.any():
        return edges
    return separating_edges(edges, footprint, reach_px=2 * half_px + 1)


def split_outlines(
    whole: np.ndarray,
    cut: np.ndarray,
    depth: np.ndarray,
    config: LoopConfig,
    *,
    min_px: int,
) -> list[Loop]:
    """Outlines of the parts that edges split off a footprint (camera path).

    ``whole`` is the footprint, ``cut`` the footprint less the (widened) edges, both
    ``(H, W)`` bool. A component of ``whole`` that falls apart into two or more
    components of ``cut`` of at least ``min_px`` pixels gives the outer contour of each
    of those, nearest the camera first (``depth`` z-depth, metres).
    """
    n, parts, stats, _ = cv2.connectedComponentsWithStats(cut.astype(np.uint8), connectivity=8)
    big = stats[:, cv2.CC_STAT_AREA] >= min_px
    big[0] = False
    if big.sum() < 2:
        return []
    _, parents = cv2.connectedComponents(whole.astype(np.uint8), connectivity=8)
    parent = np.zeros(n, dtype=np.int64)
    parent[parts.ravel()] = parents.ravel()
    counts = np.bincount(parent[big], minlength=int(parents.max()) + 1)
    split = big & (counts[parent] >= 2)
    loops = footprint_loops(split[parts], depth, config)
    return sorted(loops, key=lambda loop: loop.start_depth_m)


def cut_image_footprint(
    points_cam: np.ndarray,
    footprint: np.ndarray | None,
    *,
    half_px: int,
    config: EdgeConfig,
    loop_config: LoopConfig,
    min_px: int,
    color: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None, list[Loop]]:
    """The camera path's edges: ``(edges, cut footprint, split outlines)``.

    ``edges (H, W)`` bool are :func:`image_edges` within ``footprint`` (all valid pixels
    when it is None); the footprint less the edges, widened to block 8-connected paths;
    and the :func:`split_outlines` of the parts the edges split off it.
    """
    valid = points_cam[:, :, 2] > 0
    edges = image_edges(
        points_cam, valid if footprint is None else footprint, half_px=half_px,
        config=config, color=color,
    )  # fmt: skip
    if footprint is None:
        return edges, None, []
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    cut = footprint & ~cv2.dilate(edges.astype(np.uint8), cross).astype(bool)
    return (
        edges,
        cut,
        split_outlines(footprint, cut, points_cam[:, :, 2], loop_config, min_px=min_px),
    )


class FootprintSplit(NamedTuple):
    """What a footprint splits into, without the boundary."""

    edges: np.ndarray | None  # crease and colour edges (None: not wanted)
    cores: list[Core]
    outlines: list[Loop]


def split_footprint(
    hm: HeightMap,
    depth_g: np.ndarray,
    footprint: np.ndarray,
    config: DetectorConfig,
    color: np.ndarray | None,
    timer: StageTimer,
) -> FootprintSplit:
    """The footprint's edges, the cores they split it into, and its outlines."""
    edges = None
    if wants_edges(config, color):
        with timer.stage("edges"):
            edges = heightmap_edges(
                hm.height_m, hm.known, hm.source_px, footprint, cell_m=hm.cell_m,
                config=config.edges, color=color,
            )  # fmt: skip
    with timer.stage("loops"):
        cores = core_loops(
            footprint, hm.height_m, hm.known, depth_g, jump_m=config.loops.layer_jump_m,
            min_core_px=config.region.min_region_px, cut=edges,
        )  # fmt: skip
        outlines = footprint_loops(footprint, depth_g, config.loops)
    return FootprintSplit(edges, cores, outlines)


def wants_edges(config: DetectorConfig, color: np.ndarray | None) -> bool:
    """Whether crease or colour edges cut the footprint (colour needs an image)."""
    return config.edges.crease or (config.edges.color and color is not None)
