"""Plane geometry of the support fit: evenly spaced samples of the view, RANSAC (MSAC)
planes, the surface normal of a plane's inliers, the levels along a normal, and the
frame a plane defines.

:mod:`.support` fits the support with these, and :mod:`.bin_floor` a bin's floor.
"""

from __future__ import annotations

import itertools

import numba as nb
import numpy as np

from ..config import SupportConfig
from ..core.camera import Intrinsics
from ..core.columns import column_mean

__all__ = ["ransac_plane"]


@nb.njit(cache=True, nogil=True)
def _sample_region(depth, r0, r1, c0, c1, step, count, fx, fy, cx, cy):  # pragma: no cover
    """Every ``step``-th of the ``count`` valid pixels of ``depth[r0:r1, c0:c1]``, in
    raster order: their camera-frame points ``(N, 3)`` and flat indices. The points
    are float64, ``((c - cx) / fx * z, (r - cy) / fy * z, z)``."""
    w = depth.shape[1]
    m = (count + step - 1) // step
    idx = np.empty(m, dtype=np.int64)
    points = np.empty((m, 3))
    seen = 0
    pick = 0
    k = 0
    for r in range(r0, r1):
        for c in range(c0, c1):
            z = depth[r, c]
            if z > 0:
                if seen == pick:
                    z64 = np.float64(z)
                    idx[k] = r * w + c
                    points[k, 0] = (c - cx) / fx * z64
                    points[k, 1] = (r - cy) / fy * z64
                    points[k, 2] = z64
                    k += 1
                    pick += step
                seen += 1
    return points, idx


def _valid_samples(
    depth: np.ndarray, intrinsics: Intrinsics, n: int, regions: tuple[float, ...]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Evenly spaced samples of about ``n`` valid points ``(N, 3)`` of a depth image
    (camera frame, float64; deterministic), one per fraction of ``regions``: every
    ``count // n``-th of the ``count`` valid pixels, in raster order, of the centred
    ``region`` fraction of the image's width and height. Returns ``(points, flat pixel
    indices)`` per region."""
    h, w = depth.shape
    k = intrinsics
    valid = depth > 0
    samples = []
    for region in regions:
        r0, c0 = int(h * (1 - region) / 2), int(w * (1 - region) / 2)
        count = int(np.count_nonzero(valid[r0 : h - r0, c0 : w - c0]))
        step = max(1, count // max(n, 1))
        samples.append(
            _sample_region(depth, r0, h - r0, c0, w - c0, step, count, k.fx, k.fy, k.cx, k.cy)
        )
    return samples


@nb.njit(cache=True, nogil=True, parallel=True)
def _msac_costs(points, normals, offsets, t2):  # pragma: no cover
    """Sum over ``points`` of min(distance², t2) to each plane ``normals . p = offsets``,
    in a fixed order (the same on every run and thread count)."""
    cost = np.zeros(normals.shape[0])
    for h in nb.prange(normals.shape[0]):
        a, b, c, d = normals[h, 0], normals[h, 1], normals[h, 2], offsets[h]
        total = 0.0
        for i in range(points.shape[0]):
            e = a * points[i, 0] + b * points[i, 1] + c * points[i, 2] - d
            total += min(e * e, t2)
        cost[h] = total
    return cost


def ransac_plane(
    sample: np.ndarray, config: SupportConfig
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Dominant plane of ``sample (N, 3)``: ``(normal, offset, inlier mask)``, normal
    towards the camera (negative z), refined by least squares on the inliers.

    All ``config.iterations`` hypotheses are scored at once (MSAC: the sum of squared
    distances truncated at ``inlier_m``); the seed fixes them.
    """
    if len(sample) < 3:
        return None
    rng = np.random.default_rng(config.seed)
    tri = sample[rng.integers(0, len(sample), size=(config.iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-12
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    origins = tri[good, 0]
    # MSAC: the truncated squared distance, so a plane that fits its inliers tightly
    # beats one that bridges two surfaces a centimetre apart within the inlier band.
    pts = np.ascontiguousarray(sample, dtype=np.float64)
    cost = _msac_costs(pts, np.ascontiguousarray(normals), np.sum(normals * origins, axis=1),
                       float(config.inlier_m**2))  # fmt: skip
    best = int(np.argmin(cost))  # first best: deterministic
    inliers = np.abs(pts @ normals[best] - normals[best] @ origins[best]) <= config.inlier_m
    if np.count_nonzero(inliers) < 3:  # a band thinner than the points' rounding
        return None
    centre = column_mean(sample[inliers])
    _, _, vt = np.linalg.svd(sample[inliers] - centre, full_matrices=False)
    normal = vt[2] if vt[2][2] <= 0 else -vt[2]
    offset = float(-normal @ centre)
    return normal, offset, np.abs(sample @ normal + offset) <= config.inlier_m


_NORMAL_STEP_PX = 6  # pixel step of the local normals
_NORMAL_PIXELS = 1000  # about this many of them, evenly spaced
_NORMAL_CONE_RAD = np.radians(30.0)  # local normals this far from the plane's are dropped
_LEVEL_PEAKS = 8  # levels tried along the normal: the most populated bins
_BRIDGE_RAD = np.radians(1.0)  # a plane this far from its inliers' surface normal bridges two


@nb.njit(cache=True, nogil=True)
def _local_normals(depth, pixels, s, fx, fy, cx, cy, normal, min_dot):  # pragma: no cover
    """The unit local normals of :func:`_surface_normal` at the flat pixel indices
    ``pixels`` (those ``s`` pixels inside the image, with four valid neighbours),
    turned towards ``normal``, and only those within ``min_dot`` of it: the cross
    product of the steps between the points ``s`` pixels to either side along the
    columns and along the rows, the points deprojected as in :func:`_sample_region`
    and crossed as by ``np.cross``."""
    h, w = depth.shape
    out = np.empty((pixels.shape[0], 3))
    m = 0
    for p in pixels:
        r, c = p // w, p % w
        if r < s or r >= h - s or c < s or c >= w - s:
            continue
        z_r, z_l = np.float64(depth[r, c + s]), np.float64(depth[r, c - s])
        z_d, z_u = np.float64(depth[r + s, c]), np.float64(depth[r - s, c])
        if not (z_r > 0 and z_l > 0 and z_d > 0 and z_u > 0):
            continue
        du0 = (c + s - cx) / fx * z_r - (c - s - cx) / fx * z_l
        du1 = (r - cy) / fy * z_r - (r - cy) / fy * z_l
        du2 = z_r - z_l
        dv0 = (c - cx) / fx * z_d - (c - cx) / fx * z_u
        dv1 = (r + s - cy) / fy * z_d - (r - s - cy) / fy * z_u
        dv2 = z_d - z_u
        n0 = du1 * dv2 - du2 * dv1
        n1 = du2 * dv0 - du0 * dv2
        n2 = du0 * dv1 - du1 * dv0
        norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if not norm > 0:
            continue
        n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
        if n0 * normal[0] + n1 * normal[1] + n2 * normal[2] < 0:
            n0, n1, n2 = -n0, -n1, -n2
        if n0 * normal[0] + n1 * normal[1] + n2 * normal[2] >= min_dot:
            out[m, 0], out[m, 1], out[m, 2] = n0, n1, n2
            m += 1
    return out[:m]


def _surface_normal(
    depth: np.ndarray, intrinsics: Intrinsics, pixels: np.ndarray, normal: np.ndarray
) -> np.ndarray:
    """The surface normal at the flat pixel indices ``pixels`` (about
    ``_NORMAL_PIXELS`` of them, evenly spaced), towards the camera.

    A plane through a table and a bin's floor a centimetre above it (tilted by a degree
    or two) can hold more points than either alone, where both are partly hidden; its
    inliers still lie on the two surfaces, whose own normal is the table's. Each local
    normal is the cross product of the steps ``_NORMAL_STEP_PX`` pixels along the rows
    and columns; those farther than ``_NORMAL_CONE_RAD`` from ``normal`` (edges, invalid
    neighbours) are dropped, and ``normal`` is kept when too few remain. The result is
    the component-wise median of the rest, normalised: near an edge a local normal is
    tilted, and the median ignores those.
    """
    k = intrinsics
    pixels = np.ascontiguousarray(pixels[:: max(1, len(pixels) // _NORMAL_PIXELS)])
    local = _local_normals(depth, pixels, _NORMAL_STEP_PX, k.fx, k.fy, k.cx, k.cy,
                           normal, np.cos(_NORMAL_CONE_RAD))  # fmt: skip
    if len(local) < 3:
        return normal
    # The median of each component: robust to the normals of edges and corners.
    middle = np.array([np.median(local[:, k]) for k in range(3)])
    return middle / np.linalg.norm(middle)


def _best_level(
    points: np.ndarray, normal: np.ndarray, config: SupportConfig
) -> tuple[float, np.ndarray]:
    """The plane of the given ``normal`` that best fits ``points (N, 3)``: ``(offset,
    inliers)`` with ``normal . p + offset = 0``.

    MSAC over the centres of the ``_LEVEL_PEAKS`` most populated bins (half the inlier
    band wide) of the points' heights along the normal, then the offset is the mean of
    the inliers' (twice). Deterministic: ties go to the lower bin.
    """
    along = points @ normal
    band = config.inlier_m
    lo = float(along.min())
    with np.errstate(over="ignore"):  # a span of kilometres in a band of microns: inf
        span = (float(along.max()) - lo) / (band / 2)
    if span < max(_PATCH_MIN_CELLS, _PATCH_CELLS_PER_POINT * len(along)):
        counts = np.bincount(np.floor((along - lo) / (band / 2)).astype(np.int64))
        peaks = np.sort(np.argsort(-counts, kind="stable")[:_LEVEL_PEAKS])
    else:  # the same bins, counted without an entry for every empty one
        peaks = _most_populated(np.floor((along - lo) / (band / 2)), _LEVEL_PEAKS)
    levels = lo + (peaks + 0.5) * (band / 2)
    normals = np.repeat(normal[None, :], len(levels), axis=0)
    cost = _msac_costs(np.ascontiguousarray(points), normals, levels, float(band**2))
    level = _settled_level(along, float(levels[int(np.argmin(cost))]), band)
    return -level, np.abs(along - level) <= band


def _settled_level(along: np.ndarray, level: float, band: float) -> float:
    """``level`` moved to the mean of the heights ``along`` within ``band`` of it,
    twice (kept where none is)."""
    for _ in range(2):
        near = np.abs(along - level) <= band
        if near.any():
            level = float(along[near].mean())
    return level


def _most_populated(bins: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` most populated of the bins ``bins (N,)`` (non-negative whole numbers as
    floats), in increasing order, ties to the lower bin, empty bins last: what
    ``np.sort(np.argsort(-np.bincount(bins), kind="stable")[:k])`` gives, in memory of
    the points' number."""
    values, counts = np.unique(bins, return_counts=True)
    top = values[np.lexsort((values, -counts))[:k]]
    empty = (b for b in itertools.count() if not np.isin(b, values))
    return np.sort(np.concatenate([top, list(itertools.islice(empty, k - len(top)))]))


def _refit_on_patch(
    points: np.ndarray,
    normal: np.ndarray,
    level: tuple[float, np.ndarray],
    config: SupportConfig,
    keep: np.ndarray | None = None,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Least squares on the inliers of the plane ``(normal, level)`` that form its own
    patch (``keep``, else :func:`_own_patch`): ``(normal, offset, inliers of points)``."""
    offset, on = level
    if keep is None:
        keep = _own_patch(points, normal, offset, on)[1]
    if keep.sum() < 3:
        return normal, offset, on
    centre = column_mean(points[keep])
    _, _, vt = np.linalg.svd(points[keep] - centre, full_matrices=False)
    refit = vt[2] if vt[2][2] <= 0 else -vt[2]
    refit_offset = float(-refit @ centre)
    return refit, refit_offset, np.abs(points @ refit + refit_offset) <= config.inlier_m


def _settled_refit(
    points: np.ndarray,
    normal: np.ndarray,
    level: tuple[float, np.ndarray],
    config: SupportConfig,
    keep: np.ndarray | None = None,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """:func:`_refit_on_patch` (from the patch ``keep``, else the plane's own),
    repeated on the refitted plane's own patch until it settles (``_SETTLE_RAD``, at
    most ``_SETTLE_ROUNDS`` rounds): ``(normal, offset, inliers, patch)``. A floor's
    level taken along a plane that is a degree off it (one bridging a table and a bin's
    floor) holds the table's points along one side: the first refit leans towards
    them, and each round drops more of them (1.16, 0.83, 0.17, 0.02 degrees on a
    simulated bin)."""
    n, d, on = _refit_on_patch(points, normal, level, config, keep)
    for _ in range(_SETTLE_ROUNDS):
        _, keep = _own_patch(points, n, d, on)
        n2, d2, on2 = _refit_on_patch(points, n, (d, on), config, keep)
        settled = float(n2 @ n) >= np.cos(_SETTLE_RAD)
        n, d, on = n2, d2, on2
        if settled:
            break
    return n, d, on, keep


_SETTLE_ROUNDS = 4
_SETTLE_RAD = np.radians(0.05)


def _own_patch(
    points: np.ndarray, normal: np.ndarray, offset: float, on: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(local, keep)``: ``points`` in the frame of the plane ``normal . p + offset =
    0`` and, of its inliers ``on``, those that form its own patch (:func:`_on_patch`)."""
    frame = _frame_from_plane(normal, offset)
    local = points @ frame[:3, :3].T + frame[:3, 3]
    return local, _on_patch(local, on)


def _frame_from_plane(normal: np.ndarray, offset: float) -> np.ndarray:
    """``cam_to_support`` for the plane ``normal . p + offset = 0`` (normal towards the
    camera): z = normal, x = the camera's x projected onto the plane, origin = the foot
    of the camera centre."""
    z = normal / np.linalg.norm(normal)
    x = np.array([1.0, 0.0, 0.0]) - z * z[0]
    if np.linalg.norm(x) < 1e-6:  # the camera's x axis is along the normal
        x = np.array([0.0, 1.0, 0.0]) - z * z[1]
    x /= np.linalg.norm(x)
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    rot = np.array([x, y, z])  # rows: support axes in camera coordinates
    origin = -offset * z
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = -rot @ origin
    return pose


_PATCH_CELL_M = 0.03  # cells of the test for where a plane's inliers form its own patch


def _on_patch(local: np.ndarray, on: np.ndarray) -> np.ndarray:
    """The plane's inliers ``on`` that lie where most sampled points are inliers.

    A bin's floor stands about a centimetre above the table: the tails of the table's
    depth noise reach into the floor's inlier band, and those scattered table points
    would stretch the floor's hull over the whole table, walls included. On a grid of
    ``_PATCH_CELL_M`` cells (in the plane's own x, y) a cell belongs to the plane's
    patch when at least half of its sampled points are inliers.
    """
    if on.sum() < 3:
        return on
    return _patch_kernel(np.ascontiguousarray(local), on, _PATCH_CELL_M)


# The patch test counts points per cell on a dense grid over the points' extent while it
# holds at most this many cells per point (and at least the floor below, whatever the
# sample): a view of a few points spread over kilometres would need a grid of billions
# of cells. Beyond it the cells are counted on the sorted cell numbers: the same cells
# and counts, in memory of the points' number.
_PATCH_CELLS_PER_POINT = 64
_PATCH_MIN_CELLS = 65_536


@nb.njit(cache=True, nogil=True)
def _patch_kernel(local, on, cell):  # pragma: no cover
    """:func:`_on_patch`: the cells ``floor((x - min x) / cell)``, ``floor((y - min y) /
    cell)`` of the points ``local``, and of ``on`` those whose cell holds at least
    half inliers."""
    n = local.shape[0]
    x0, y0 = local[0, 0], local[0, 1]
    for i in range(1, n):
        x0, y0 = min(x0, local[i, 0]), min(y0, local[i, 1])
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    for i in range(n):
        cx[i] = np.int64(np.floor((local[i, 0] - x0) / cell))
        cy[i] = np.int64(np.floor((local[i, 1] - y0) / cell))
    span = cy.max() + 1
    key = cx * span + cy
    if float(cx.max() + 1) * float(span) > max(_PATCH_CELLS_PER_POINT * n, _PATCH_MIN_CELLS):
        # Number the occupied cells in the order of their keys instead.
        order = np.argsort(key)
        dense = np.empty(n, dtype=np.int64)
        rank = 0
        for j in range(n):
            if j > 0 and key[order[j]] != key[order[j - 1]]:
                rank += 1
            dense[order[j]] = rank
        key = dense
    count = np.zeros(key.max() + 1, dtype=np.int64)
    inliers = np.zeros_like(count)
    for i in range(n):
        count[key[i]] += 1
        if on[i]:
            inliers[key[i]] += 1
    keep = np.empty(n, dtype=np.bool_)
    for i in range(n):
        keep[i] = on[i] and 2 * inliers[key[i]] >= count[key[i]]
    return keep
