"""Stage 4, loops: closed loops of boundary points (paper Sec. III-A 2).

The paper walks from the boundary point nearest the camera to its nearest neighbour,
removes visited points, backtracks at dead ends, and stops when the walk returns to its
start. We keep that walk and add what it needs to work on real frames:

* the boundary band is several pixels wide and, at a depth edge, has two layers (the
  object's rim and the table around it) that touch in the image but not in 3-D, joined
  by the object's visible side walls. Points are split into the rim layer and the rest
  (:func:`layer_masks`), and each layer is thinned to one-pixel curves,
  so the walk follows a curve instead of filling a band;
* the nearest neighbour must lie within ``link_radius_m`` (the paper's has no limit, so a
  walk could jump to another object);
* the walk is repeated from the nearest remaining point until no point is left, giving
  every loop in the frame, nearest first.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numba as nb
import numpy as np

from ..config import LoopConfig
from ..core.camera import pixels_for
from ..core.masks import component_areas
from ..core.threads import share_with_helper
from .skeleton import thin

__all__ = [
    "Core",
    "Loop",
    "core_loops",
    "find_loops",
    "footprint_loops",
    "layer_masks",
    "link_components",
]


class Loop(NamedTuple):
    """One closed loop.

    Attributes
    ----------
    pixels_rc : (N, 2) int64
        Loop pixels in walk order, as ``(row, col)``.
    start_depth_m : float
        z-depth of the loop's start, the loop point nearest the camera.
    is_rim : bool
        True when most loop points lie on an object's rim (the near side of a depth
        edge); False when the loop runs on the surface around an object.
    """

    pixels_rc: np.ndarray
    start_depth_m: float
    is_rim: bool


def layer_masks(
    boundary: np.ndarray, depth: np.ndarray, *, window_px: int, jump_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Split boundary points into the two sides of a depth edge.

    Within a square window of ``window_px`` half-size, a point with a neighbour deeper by
    more than ``jump_m`` is on the near side of a depth edge (an object's rim or the wall
    below it); every other boundary point (the surface around an object, noise, the
    image border) forms the second layer. Missing pixels count as deeper: a depth sensor
    loses pixels in the shadow beside an object's rim.

    Returns ``(rim, rest)``, two ``(H, W)`` bool masks.
    """
    valid = depth > 0
    size = (2 * window_px + 1, 2 * window_px + 1)
    kernel = np.ones(size, dtype=np.uint8)
    far = cv2.dilate(np.where(valid, depth, np.float32(1e6)).astype(np.float32), kernel)
    deeper = far > depth + jump_m
    rim = boundary & valid & deeper
    rest = boundary & valid & ~deeper
    return rim, rest


@nb.njit(cache=True, nogil=True)
def _link_components(mask: np.ndarray, points: np.ndarray, link2: float) -> tuple[np.ndarray, int]:
    """Label 8-connected mask pixels whose 3-D distance is at most sqrt(link2)."""
    h, w = mask.shape
    labels = np.zeros((h, w), dtype=np.int32)
    stack = np.empty((h * w, 2), dtype=np.int64)
    n = 0
    for r0 in range(h):
        for c0 in range(w):
            if not mask[r0, c0] or labels[r0, c0] != 0:
                continue
            n += 1
            labels[r0, c0] = n
            stack[0, 0] = r0
            stack[0, 1] = c0
            top = 1
            while top > 0:
                top -= 1
                r = stack[top, 0]
                c = stack[top, 1]
                for rr in range(max(r - 1, 0), min(r + 2, h)):
                    for cc in range(max(c - 1, 0), min(c + 2, w)):
                        if not mask[rr, cc] or labels[rr, cc] != 0:
                            continue
                        d2 = 0.0
                        for k in range(3):
                            d = np.float64(points[rr, cc, k]) - np.float64(points[r, c, k])
                            d2 += d * d
                        if d2 <= link2:
                            labels[rr, cc] = n
                            stack[top, 0] = rr
                            stack[top, 1] = cc
                            top += 1
    return labels, n


def link_components(
    mask: np.ndarray, points_cam: np.ndarray, *, link_radius_m: float
) -> tuple[np.ndarray, int]:
    """Label the 3-D connected components of a boundary mask: ``(labels (H, W), n)``."""
    mask = np.ascontiguousarray(mask, dtype=np.bool_)
    return _link_components(mask, points_cam, float(link_radius_m) ** 2)


@nb.njit(cache=True, nogil=True)
def _label_extents(labels, n):  # pragma: no cover
    """Rows and columns spanned by each label 1..n: ``(r0, r1, c0, c1)``, r1/c1 past the
    end; r0 = -1 for a label that does not occur."""
    r0 = np.full(n + 1, -1, dtype=np.int64)
    r1 = np.zeros(n + 1, dtype=np.int64)
    c0 = np.zeros(n + 1, dtype=np.int64)
    c1 = np.zeros(n + 1, dtype=np.int64)
    rows, cols = labels.shape
    for r in range(rows):
        for c in range(cols):
            k = labels[r, c]
            if k <= 0:
                continue
            if r0[k] < 0:
                r0[k], r1[k], c0[k], c1[k] = r, r + 1, c, c + 1
            else:
                r1[k] = r + 1
                c0[k] = min(c0[k], c)
                c1[k] = max(c1[k], c + 1)
    return r0, r1, c0, c1


def label_boxes(labels: np.ndarray) -> list[tuple[slice, slice] | None]:
    """The bounding box of each label 1..max as ``(rows, cols)`` slices, None for a
    missing label: ``scipy.ndimage.find_objects`` without scipy on the detection path."""
    n = int(labels.max(initial=0))
    if n <= 0:
        return []
    r0, r1, c0, c1 = _label_extents(np.ascontiguousarray(labels), n)
    return [
        None if r0[k] < 0 else (slice(int(r0[k]), int(r1[k])), slice(int(c0[k]), int(c1[k])))
        for k in range(1, n + 1)
    ]


def thin_components(labels: np.ndarray) -> np.ndarray:
    """Thin every labelled component on its own, so touching layers are not merged."""
    curves = np.zeros(labels.shape, dtype=bool)
    for label, window in enumerate(label_boxes(labels), start=1):
        if window is not None:
            curves[window] |= thin(labels[window] == label)
    return curves


@nb.njit(cache=True, nogil=True)
def _walk_all(
    curve: np.ndarray,
    points: np.ndarray,
    starts: np.ndarray,
    link2: float,
    window: int,
    min_points: int,
    max_loops: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour walks with backtracking, one from each unused start."""
    h, w = curve.shape
    available = curve.copy()
    path = np.empty((starts.shape[0], 2), dtype=np.int64)
    out = np.empty((starts.shape[0], 2), dtype=np.int64)
    offsets = np.zeros(max_loops + 1, dtype=np.int64)
    n_loops = 0
    n_out = 0
    for s in range(starts.shape[0]):
        sr = starts[s, 0]
        sc = starts[s, 1]
        if not available[sr, sc]:
            continue
        available[sr, sc] = False
        path[0, 0] = sr
        path[0, 1] = sc
        top = 1
        closed = False
        while top > 0:
            r = path[top - 1, 0]
            c = path[top - 1, 1]
            if top >= min_points:
                d2 = 0.0
                for k in range(3):
                    d = np.float64(points[r, c, k]) - np.float64(points[sr, sc, k])
                    d2 += d * d
                if d2 <= link2:
                    closed = True
                    break
            best = -1.0
            br = -1
            bc = -1
            for rr in range(max(r - window, 0), min(r + window + 1, h)):
                for cc in range(max(c - window, 0), min(c + window + 1, w)):
                    if not available[rr, cc]:
                        continue
                    d2 = 0.0
                    for k in range(3):
                        d = np.float64(points[rr, cc, k]) - np.float64(points[r, c, k])
                        d2 += d * d
                    if d2 <= link2 and (best < 0.0 or d2 < best):
                        best = d2
                        br = rr
                        bc = cc
            if br < 0:
                top -= 1  # dead end: backtrack
                continue
            available[br, bc] = False
            path[top, 0] = br
            path[top, 1] = bc
            top += 1
        if closed:
            for i in range(top):
                out[n_out + i, 0] = path[i, 0]
                out[n_out + i, 1] = path[i, 1]
            n_out += top
            n_loops += 1
            offsets[n_loops] = n_out
            if n_loops == max_loops:
                break
    return out[:n_out], offsets[: n_loops + 1]


def _walk_curves(
    curves: np.ndarray,
    rim_curves: np.ndarray,
    points_cam: np.ndarray,
    config: LoopConfig,
    limit: int,
) -> list[Loop]:
    """All loops the walk closes on one set of curves, each start nearest the camera."""
    rows, cols = np.nonzero(curves)
    if len(rows) == 0:
        return []
    z = points_cam[rows, cols, 2]
    # Nearest first; np.nonzero gives raster order, so the stable sort keeps it for ties.
    order = np.argsort(z, kind="stable")
    starts = np.stack([rows[order], cols[order]], axis=1).astype(np.int64)
    link2 = float(config.link_radius_m) ** 2
    flat, offsets = _walk_all(
        curves, points_cam, starts, link2, config.link_window_px, config.min_loop_points, limit
    )
    loops = []
    for a, b in zip(offsets[:-1], offsets[1:]):
        pix = flat[a:b]
        on_rim = float(rim_curves[pix[:, 0], pix[:, 1]].mean())
        loops.append(Loop(pix, float(points_cam[pix[0, 0], pix[0, 1], 2]), on_rim >= 0.5))
    return loops


def footprint_loops(footprint: np.ndarray, depth: np.ndarray, config: LoopConfig) -> list[Loop]:
    """The outer contour of every component of a footprint mask, as loops (ours).

    A footprint outline is closed in the image by construction but not in 3-D (it runs
    along a wall's foot on one side of an object and along its top edge on the other),
    so it is traced with OpenCV's border following rather than walked.
    """
    contours, _ = cv2.findContours(
        footprint.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    loops = []
    for contour in contours:
        pix = contour[:, 0, ::-1].astype(np.int64)  # (u, v) -> (row, col)
        if len(pix) < config.min_loop_points:
            continue
        z = depth[pix[:, 0], pix[:, 1]]
        z = z[z > 0]
        if len(z):
            loops.append(Loop(pix, float(z.min()), True))
    return loops


def _thin_both(rim: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both layers thinned, one on this thread and one on the helper when it is free."""
    masks, thinned = (rim, rest), [rim, rest]

    def one(k: int) -> None:
        thinned[k] = thin(masks[k])

    share_with_helper(one, 2)
    return thinned[0], thinned[1]


def find_loops(
    boundary: np.ndarray,
    points_cam: np.ndarray,
    config: LoopConfig = LoopConfig(),
    *,
    focal_px: float,
    footprint: np.ndarray | None = None,
    median_depth_m: float | None = None,
    max_loops: int | None = None,
) -> tuple[list[Loop], np.ndarray]:
    """Every closed loop of a boundary mask, the nearest to the camera first.

    Parameters
    ----------
    boundary : (H, W) bool
        Boundary mask (after cleanup), ``[row, col]``.
    points_cam : (H, W, 3) float32
        Organized cloud in the camera frame, metres; z = 0 where invalid.
    config : LoopConfig
    focal_px : float
        Focal length in pixels, to size the layer window.
    footprint : (H, W) bool, optional
        Pixels standing above the support surface (:mod:`skelgrasp.scene.background`); the outer
        contour of each of its components is a loop too.
    median_depth_m : float, optional
        Median valid depth of the frame, if the caller has it (else computed here).
    max_loops : int, optional
        Stop after this many loops (default: ``4 * config.max_objects``, since region
        checks drop duplicates later).

    Returns
    -------
    loops : list of Loop
    curves : (H, W) bool
        The thinned boundary curves the walks ran on.
    """
    depth = points_cam[:, :, 2]
    median_z = median_depth_m
    if median_z is None:
        valid_z = depth[depth > 0]
        median_z = float(np.median(valid_z)) if len(valid_z) else 1.0
    reach_px = pixels_for(config.layer_window_m, focal_px, median_z, most_px=max(depth.shape))
    window_px = max(1, math.ceil(reach_px))
    rim, rest = layer_masks(boundary, depth, window_px=window_px, jump_m=config.layer_jump_m)
    if config.layer_split == "linked":
        labels, _ = link_components(boundary, points_cam, link_radius_m=config.link_radius_m)
        curves = thin_components(labels)
        rim_curves = curves & rim
    else:
        rim_curves, rest_curves = _thin_both(rim, rest)
        curves = rim_curves | rest_curves
    limit = 4 * config.max_objects if max_loops is None else max_loops
    loops = _walk_curves(curves, rim_curves, points_cam, config, limit)
    if footprint is not None:
        loops += footprint_loops(footprint, depth, config)
        loops.sort(key=lambda loop: loop.start_depth_m)
    return loops, curves


class Core(NamedTuple):
    """One object of a footprint, from :func:`core_loops`.

    Attributes
    ----------
    loop : Loop
        The outer contour of its cells.
    region : (H, W) bool
        Its cells.
    split : bool
        True when the ``cut`` curves (crease or colour edges) split it from an object it
        touches at about the same height.
    """

    loop: Loop
    region: np.ndarray
    split: bool


def core_loops(
    footprint: np.ndarray,
    height: np.ndarray,
    known: np.ndarray,
    depth: np.ndarray,
    *,
    jump_m: float,
    min_core_px: int,
    cut: np.ndarray | None = None,
) -> list[Core]:
    """Objects of a footprint split where one meets a higher one (ours, support planning).

    In a pile the footprint is one component, and the walk closes few loops through the
    network of boundary curves. Where an object lies against a higher one, its cells
    next to the step have a neighbour (within two cells) higher by more than ``jump_m``;
    without them the footprint falls apart into one core per object. An object on its
    own keeps its whole top; objects that touch at the same height stay one, unless the
    ``cut`` cells (one-cell curves of crease or colour edges, :mod:`skelgrasp.stages.edges`)
    run between them. Each core then takes back the cut cells within three cells that
    lie nearer to it than to any other core. Returns the grown cores: the outer contour
    of each, its cells, and whether ``cut`` split it from another core.
    """
    top = np.where(known, height, np.float32(-1e3)).astype(np.float32)
    higher = cv2.dilate(top, np.ones((5, 5), np.uint8)) > top + jump_m
    uncut = footprint & ~higher
    cores = (uncut if cut is None else uncut & ~cut).astype(np.uint8)
    labels, area = component_areas(cores, connectivity=4)
    n = len(area)
    keep = area >= min_core_px
    keep[0] = False
    if not keep.any():
        return []
    labels = np.where(keep[labels], labels, 0).astype(np.int32)
    split = np.zeros(n, dtype=bool)
    if cut is not None:
        # Kept cores that lie in one component of the footprint without the cut.
        _, parents = cv2.connectedComponents(uncut.astype(np.uint8), connectivity=4)
        first = np.zeros(n, dtype=np.int64)
        first[labels.ravel()] = parents.ravel()  # any cell's parent: a core has one
        counts = np.bincount(first[keep], minlength=int(parents.max()) + 1)
        split = keep & (counts[first] > 1)
    # The cut band (an object's own side walls seen obliquely, the low side of a step)
    # goes back to the nearest core, so that a region reaches its object's edge.
    grown = _grow_to_nearest(labels, footprint, _CORE_GROWTH_CELLS)
    out = []
    for label, window in enumerate(label_boxes(grown), start=1):
        if window is None or not keep[label]:
            continue
        part = grown[window] == label
        loops = footprint_loops(part, depth[window], LoopConfig(min_loop_points=1))
        if loops:
            region = np.zeros(footprint.shape, dtype=bool)
            region[window] = part
            corner = np.array([window[0].start, window[1].start], dtype=np.int64)
            loop = max(loops, key=lambda lp: len(lp.pixels_rc))  # its main piece's outline
            out.append(Core(loop._replace(pixels_rc=loop.pixels_rc + corner), region,
                            bool(split[label])))  # fmt: skip
    return out


_CORE_GROWTH_CELLS = 3  # a core takes back the cut cells this near to it


@nb.njit(cache=True, nogil=True, parallel=True)
def _grow_to_nearest(labels, mask, reach):  # pragma: no cover
    """Each ``mask`` cell without a label takes the label of the nearest labelled cell
    within Euclidean distance ``reach`` (ties: the first in raster order of the
    offsets); labelled cells keep theirs; cells off the mask get 0."""
    rows, cols = labels.shape
    out = np.zeros_like(labels)
    r2 = reach * reach
    half = (rows + 1) // 2
    for k in nb.prange(rows):  # each cell on its own; even rows, then odd ones
        i = 2 * k if k < half else 2 * (k - half) + 1
        for j in range(cols):
            if not mask[i, j]:
                continue
            if labels[i, j] != 0:
                out[i, j] = labels[i, j]
                continue
            best = r2 + 1
            for a in range(max(i - reach, 0), min(i + reach + 1, rows)):
                for b in range(max(j - reach, 0), min(j + reach + 1, cols)):
                    d2 = (a - i) * (a - i) + (b - j) * (b - j)
                    if labels[a, b] != 0 and d2 < best:
                        best = d2
                        out[i, j] = labels[a, b]
    return out


def ordered_loops(
    walked: list[Loop], cores: list[Core], outlines: list[Loop]
) -> tuple[list[Loop], list[np.ndarray | None]]:
    """The height map's loops in the order their regions are tried, with each one's
    ready-made region (None: from the loop): the cores that edges split from a neighbour
    first (a walked loop would hold both), then walked loops and cores by height,
    highest first; the footprint's outlines only fill in what they left."""

    def by_height(pair: tuple[Loop, np.ndarray | None]) -> float:
        return pair[0].start_depth_m

    given: list[tuple[Loop, np.ndarray | None]] = [(lp, None) for lp in walked]
    given += [(c.loop, c.region) for c in cores if not c.split]
    split = [(c.loop, c.region) for c in cores if c.split]
    given = sorted(split, key=by_height) + sorted(given, key=by_height)
    given += sorted(((lp, None) for lp in outlines), key=by_height)
    return [lp for lp, _ in given], [r for _, r in given]
