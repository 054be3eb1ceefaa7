"""A bin's floor: walls standing around a plane's inliers, and the lowest such floor
parallel to the fitted plane (above the table, or below a flat box's top).

A bin's floor is a plane whose own patch (where its inliers are, not the stray points of
a parallel surface's noise) has walls on most sides within a few centimetres of its
outline; a large box's top on a table has the lower table all around it instead, and
one on a bin's floor has the floor, lower, inside the same walls. Used by
:func:`.support.find_support`.
"""

from __future__ import annotations

import math

import cv2
import numba as nb
import numpy as np

from ..config import PlanConfig, SupportConfig
from .plane import _frame_from_plane, _on_patch, _own_patch, _settled_level, _settled_refit

__all__: list[str] = []


_WALL_MIN_M = 0.03  # a bin's wall rises at least this far above its floor
_WALL_RING_M = 0.04  # and stands within this of the floor's edge
_BIN_CELL_M = 0.01  # grid of the wall test
_BIN_MAX_M = 3.0  # larger floors are not a bin's


_PATCH_GAP_M = 0.05  # pieces of the support closer than this (along x or y) are one


_DIP_MAX_FRACTION = 0.05  # a floor's outline holds at most this many points below it


# A floor inside walls needs only this share of the sample (the walls are its evidence):
# objects and flat boxes may hide the rest of it.
_FLOOR_MIN_FRACTION = 0.02
_BIN_MIN_M = 0.15  # a bin's floor spans at least this along x and y
_FLOOR_LEVELS = 8  # levels tried, lowest first


def _bin_floor(
    sample: np.ndarray,
    view: np.ndarray,
    normal: np.ndarray,
    offset: float,
    support: SupportConfig,
    plan: PlanConfig,
    *,
    below: bool = False,
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """The lowest bin floor parallel to the fitted plane ``(normal, offset)``, as
    ``(normal, offset, inliers of sample)``, or None.

    Among the levels of that normal that the sampled points form within
    ``extent_band_m`` above the plane (a bin standing on the table), or ``below`` it (a
    walled plane that may be a flat box's top inside the bin), the lowest whose own
    patch spans at least ``_BIN_MIN_M`` and which, refitted on that patch until it
    settles (:func:`.plane._settled_refit`), holds
    ``_FLOOR_MIN_FRACTION`` of the sample, with walls around it in the whole ``view``'s
    sample (:func:`_walls_around`). The lowest, not the most populated: large flat boxes
    on a bin's floor may hold more points than the floor between them, but the floor is
    what everything stands on."""
    above = sample @ normal + offset
    if below:
        cand = (above < -support.inlier_m) & (above > -plan.extent_band_m)
    else:
        cand = (above > support.inlier_m) & (above < plan.extent_band_m)
    least = max(3, int(np.ceil(_FLOOR_MIN_FRACTION * len(sample))))
    if cand.sum() < least:
        return None
    for level in _levels(above[cand], support.inlier_m, least):
        on = np.abs(above - level) <= support.inlier_m
        local, keep = _own_patch(sample, normal, offset - level, on)
        if _span(local[keep]) < _BIN_MIN_M:
            continue  # an object's top (the cheap test first: most levels are)
        n2, d2, on2, own = _settled_refit(sample, normal, (offset - level, on), support, keep)
        parallel = float(n2 @ normal) > np.cos(np.radians(5.0))
        if parallel and on2.sum() >= least and _walls_around(
            view, n2, d2, support.inlier_m, sample[own]
        ):
            return n2, d2, on2
    return None


def _levels(heights: np.ndarray, band: float, least: int) -> list[float]:
    """Up to ``_FLOOR_LEVELS`` levels that ``heights`` form, lowest first: the peaks of
    their histogram in bins half ``band`` wide that hold at least ``least`` heights
    within ``band``, each the mean of those heights (twice)."""
    lo = float(heights.min())
    bins = np.floor((heights - lo) / (band / 2)).astype(np.int64)
    counts = np.bincount(bins)
    # Heights within the band of a bin's centre: the bin and its neighbours.
    near = counts + np.pad(counts[1:], (0, 1)) + np.pad(counts[:-1], (1, 0))
    peak = (near >= least) & (near >= np.pad(near[1:], (0, 1))) & (near > np.pad(near[:-1], (1, 0)))
    return [
        _settled_level(heights, lo + (b + 0.5) * (band / 2), band)
        for b in np.flatnonzero(peak)[:_FLOOR_LEVELS]
    ]


def _span(patch_local: np.ndarray) -> float:
    """The smaller side of the box around a plane's patch (points in its own frame)."""
    if len(patch_local) < 3:
        return 0.0
    xy = patch_local[:, :2]
    return float(np.min(xy.max(axis=0) - xy.min(axis=0)))


def _walls_around(
    sample: np.ndarray,
    normal: np.ndarray,
    offset: float,
    inlier_m: float,
    floor: np.ndarray | None = None,
) -> bool:
    """Whether walls surround a plane's inliers: on most sides, sampled points within
    ``_WALL_RING_M`` outside their convex hull stand ``_WALL_MIN_M`` above the plane. A
    large box's top has the lower table all around it instead.

    ``floor`` (``(M, 3)``, camera frame): the plane's own patch in the fit's sample (the
    middle of the view), whose hull is then the floor's. Without it, the hull is that of
    the ``sample``'s inliers on their own patch; but a tilted view may show a second bin
    (a tote) whose floor is at the same level, and one hull over both floors holds the
    table between them."""
    frame = _frame_from_plane(normal, offset)
    local = sample @ frame[:3, :3].T + frame[:3, 3]
    if floor is None:
        on = _on_patch(local, np.abs(local[:, 2]) <= inlier_m)
    else:
        local = np.concatenate([floor @ frame[:3, :3].T + frame[:3, 3], local])
        on = np.arange(len(local)) < len(floor)
    if on.sum() < 3:
        return False
    near, cx, cy = _floor_grid(local, on, 2 * _WALL_RING_M, _BIN_CELL_M, _BIN_MAX_M)
    if len(near) == 0:
        return False  # no bin is this large
    local, on = local[near], on[near]
    pad = int(4 * _WALL_RING_M / _BIN_CELL_M)
    cols, rows = int(cx[on].max()) + 1 + pad, int(cy[on].max()) + 1 + pad
    hull = np.zeros((rows, cols), dtype=np.uint8)
    floor_cells = np.column_stack([cx[on], cy[on]]).astype(np.int32)
    cv2.fillConvexPoly(hull, cv2.convexHull(floor_cells), 1)
    k = int(round(_WALL_RING_M / _BIN_CELL_M))
    grown = cv2.dilate(hull, np.ones((2 * k + 1, 2 * k + 1), np.uint8))
    sides = _walled_sides(local, on, cx, cy, hull, grown, -2 * inlier_m, _WALL_MIN_M,
                          _DIP_MAX_FRACTION)  # fmt: skip
    return sides >= 6


@nb.njit(cache=True, nogil=True)
def _floor_grid(local, on, margin, cell, largest):  # pragma: no cover
    """The wall test's grid around a floor's points ``on`` (of ``local``, in the
    floor's frame): its corner is ``margin`` below their lowest x and y. Returns the
    points near it (within twice ``largest`` along x and y) and their cells; none
    where the floor spans more than ``largest`` from that corner."""
    lo0, lo1, hi0, hi1 = np.inf, np.inf, -np.inf, -np.inf
    for i in range(local.shape[0]):
        if on[i]:
            lo0, lo1 = min(lo0, local[i, 0]), min(lo1, local[i, 1])
            hi0, hi1 = max(hi0, local[i, 0]), max(hi1, local[i, 1])
    lo0, lo1 = lo0 - margin, lo1 - margin
    empty = np.empty(0, dtype=np.int64)
    if hi0 - lo0 > largest or hi1 - lo1 > largest:
        return empty, empty, empty
    near = np.empty(local.shape[0], dtype=np.int64)
    m = 0
    for i in range(local.shape[0]):
        if abs(local[i, 0] - lo0) < 2 * largest and abs(local[i, 1] - lo1) < 2 * largest:
            near[m] = i
            m += 1
    near = near[:m]
    cx = np.empty(m, dtype=np.int64)
    cy = np.empty(m, dtype=np.int64)
    for k in range(m):
        cx[k] = np.int64(np.floor((local[near[k], 0] - lo0) / cell))
        cy[k] = np.int64(np.floor((local[near[k], 1] - lo1) / cell))
    return near, cx, cy


@nb.njit(cache=True, nogil=True)
def _walled_sides(local, on, cx, cy, hull, grown, dip_m, wall_m, dip_fraction):  # pragma: no cover
    """How many of eight sectors around the floor's centre (the mean x, y of the points
    ``on``) hold a point of the ring (the cells of ``grown`` outside ``hull``) higher
    than ``wall_m``; 0 where more than ``dip_fraction`` of the points in the hull lie
    below ``dip_m``."""
    rows, cols = hull.shape
    n = local.shape[0]
    ring = np.zeros(n, dtype=np.bool_)
    within = dips = 0
    for i in range(n):
        if 0 <= cx[i] < cols and 0 <= cy[i] < rows:
            if hull[cy[i], cx[i]] > 0:
                within += 1
                if local[i, 2] < dip_m:
                    dips += 1
            else:
                ring[i] = grown[cy[i], cx[i]] > 0
    if within > 0 and dips / within > dip_fraction:
        return 0  # the surface dips below the plane inside its outline: curved, no floor
    # Walls on most sides: a wall may be thin, with the table beyond it.
    total = np.zeros(2)
    count = 0
    for i in range(n):
        if on[i]:
            total[0] += local[i, 0]
            total[1] += local[i, 1]
            count += 1
    centre = total / count
    walled = np.zeros(8, dtype=np.bool_)
    for i in range(n):
        if ring[i] and local[i, 2] > wall_m:
            angle = math.atan2(local[i, 1] - centre[1], local[i, 0] - centre[0])
            walled[min(max(int((angle + np.pi) / (2 * np.pi) * 8), 0), 7)] = True
    return walled.sum()
