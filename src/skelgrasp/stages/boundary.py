"""Stage 1, boundary: the score of every point (paper Sec. III-A 1, eq. (1)-(4)).

For a point p with neighbours n_1..n_k within ``radius_m``, the paper averages the dot
product of each unit direction unit(n_j - p) with their normalized sum R̂. Since
R̂ · Σ unit(n_j - p) = |Σ unit(n_j - p)|, eq. (4) is exactly

    s(p) = |Σ_j unit(n_j - p)| / k,

which needs one pass and no normalization. s is about 0 inside a surface (directions
cancel) and near 1 at an edge. A point with no neighbour scores 0.

Paths:

* organized, exact (:func:`boundary_score`): the neighbours of p are searched in the
  pixel rows that bound the 3-D sphere under perspective, and in each row in the
  columns that bound the sphere's slice, so none is missed. The kernel runs 16
  horizontally adjacent centres at once (one SIMD lane each), in float32;
* organized, pruned (:func:`boundary_score_pruned`): the same exact score, but only at
  points that a cheap screen on a decimated image cannot rule out. Everything it
  computes is exact; the screen is an approximation (see its docstring and
  ``docs/speed.md`` for the measured agreement);
* unorganized (:func:`boundary_score_cloud`): a uniform grid of cells of size
  ``radius_m``, exact;
* height map (:func:`boundary_score_heightmap`): the points of an orthographic height
  map, one per cell, exact. A neighbour's cell offset is fixed, so the kernel sweeps
  the disc of offsets for a block of listed cells at once (SIMD over the block); cells
  that :func:`flat_bound` or :func:`noise_bound` prove below the threshold are not
  listed.

The paper's k-d tree version (:func:`boundary_score_kdtree`) is the reference for the
tests and the speed benchmark. Departures: float32 arithmetic, so a neighbour at
distance r within ~1e-7 relative, and scores within ~1e-5 of the threshold, may differ
from the float64 reference.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import cv2
import numba as nb
import numpy as np

from ..config import BoundaryConfig

if TYPE_CHECKING:
    from ..scene.heightmap import HeightMap
from ..core.camera import DEPTH_RANGE_M, Intrinsics
from ..core.errors import InputError
from ..core.threads import share_with_helper

__all__ = [
    "boundary_score",
    "boundary_score_cloud",
    "boundary_score_heightmap",
    "boundary_score_kdtree",
    "boundary_score_pruned",
    "check_cloud",
]

# Fast-math without "contract": fusing rx * z - x into an FMA would make a point's
# distance to itself non-zero and count it as its own neighbour. Without "reassoc" too:
# with it, a kernel loaded from numba's cache gave scores 1 ulp off those of the same
# kernel freshly compiled, so results depended on whether the cache was warm.
_FASTMATH = {"nnan", "ninf", "nsz", "arcp", "afn"}
_LANES = 16  # centres scored together, one per SIMD lane
_INVALID = np.float32(1e10)  # depth of invalid pixels: farther than any radius
_RADIUS_SLACK = 1.0001  # window bounds use a slightly larger radius than the test
_SCREEN_STRIDE = 3  # decimation of the screen image
_SCREEN_MARGIN = 0.05  # screen threshold = threshold - margin
_SCREEN_DILATE_PX = 1  # candidates grow by this many full-resolution pixels
_SCREEN_MIN_HOT_PX = 2  # screen components smaller than this (decimated pixels) are noise


@nb.njit(cache=True, inline="always")
def _axis_range(
    lo_coord: float, hi_coord: float, z_near: float, z_far: float, focal: float, principal: float
) -> tuple[int, int]:
    """Pixel range ``[lo, hi]`` on one axis of points with coordinate in
    ``[lo_coord, hi_coord]`` and depth in ``[z_near, z_far]``.

    The ratio coordinate/depth (the pixel ray) is extremal at the corners of that box.
    One pixel of padding absorbs float32 rounding.
    """
    ray_lo = min(lo_coord / z_near, lo_coord / z_far)
    ray_hi = max(hi_coord / z_near, hi_coord / z_far)
    lo = int(math.floor(focal * ray_lo + principal)) - 1
    hi = int(math.ceil(focal * ray_hi + principal)) + 1
    return lo, hi


@nb.njit(cache=True, nogil=True, fastmath=_FASTMATH, error_model="numpy")
def _score_block(
    zimg: np.ndarray,
    rx: np.ndarray,
    ry: np.ndarray,
    v: int,
    us: int,
    width: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    radius: float,
    out_score: np.ndarray,
    out_count: np.ndarray,
) -> None:
    """Score the centres ``(v, us .. us + _LANES - 1)``, neighbours vectorized over them.

    ``zimg`` is the depth image with ``_LANES`` columns of padding on the left and
    ``2 * _LANES`` on the right, invalid pixels at ``_INVALID``; ``rx`` is padded alike.
    """
    lanes = _LANES
    height = zimg.shape[0]
    r2 = np.float32(radius * radius)
    rr = radius * _RADIUS_SLACK
    rr2 = rr * rr
    # rows 0-2: centre x, y, z; rows 3-6 and 7-10: sums of unit vectors x, y, z, count.
    st = np.zeros((11, lanes), dtype=np.float32)
    ry_c = ry[v]
    v0 = height
    v1 = -1
    for i in range(lanes):
        z = zimg[v, lanes + us + i]
        st[0, i] = rx[lanes + us + i] * z
        st[1, i] = ry_c * z
        st[2, i] = z
        if z < _INVALID:
            zd = np.float64(z)
            y = np.float64(st[1, i])
            lo, hi = _axis_range(y - rr, y + rr, max(zd - rr, 1e-6), zd + rr, fy, cy)
            v0 = min(v0, lo)
            v1 = max(v1, hi)
    v0 = max(v0, 0)
    v1 = min(v1, height - 1)
    # per-lane constants of the row-slice bound below
    cen = np.empty((6, lanes), dtype=np.float64)  # x, y, z, z_near, 1/z_near, 1/z_far
    for i in range(lanes):
        zd = np.float64(st[2, i])
        valid = zd < _INVALID
        cen[0, i] = st[0, i]
        cen[1, i] = st[1, i] if valid else 1e30  # an invalid lane's slice is always empty
        cen[2, i] = zd if valid else 1.0
        cen[3, i] = max(zd - rr, 1e-6) if valid else 1.0
        cen[4, i] = 1.0 / cen[3, i]
        cen[5, i] = 1.0 / (cen[2, i] + rr)
    for vv in range(v0, v1 + 1):
        a = np.float64(ry[vv])
        inv_a = 1.0 / (a * a + 1.0)
        d0 = 1 << 30
        d1 = -(1 << 30)
        for i in range(lanes):
            x = cen[0, i]
            y = cen[1, i]
            zd = cen[2, i]
            # Smallest (y, z)-distance m of a point on row vv's ray plane to the centre:
            # the slice of the sphere left for x has half-width sqrt(r^2 - m).
            zs = min(max((a * y + zd) * inv_a, cen[3, i]), zd + rr)
            m = (a * zs - y) ** 2 + (zs - zd) ** 2
            hx = math.sqrt(max(rr2 - m, 0.0))
            lo_c = x - hx
            hi_c = x + hx
            ray_lo = min(lo_c * cen[4, i], lo_c * cen[5, i])
            ray_hi = max(hi_c * cen[4, i], hi_c * cen[5, i])
            lo = int(math.floor(fx * ray_lo + cx)) - 1 - (us + i)
            hi = int(math.ceil(fx * ray_hi + cx)) + 1 - (us + i)
            empty = m > rr2
            d0 = min(d0, (1 << 30) if empty else lo)
            d1 = max(d1, -(1 << 30) if empty else hi)
        d0 = max(d0, -us - (lanes - 1))
        d1 = min(d1, width - 1 - us)
        if d1 < d0:
            continue
        zrow = zimg[vv]
        ry_v = ry[vv]
        # Two accumulator sets (even and odd du) halve the loop-carried latency; the
        # range grows by at most one column, tested like any other.
        for du in range(d0, d1 + 1, 2):
            base = lanes + us + du
            za = zrow[base : base + lanes]
            ra = rx[base : base + lanes]
            zb = zrow[base + 1 : base + 1 + lanes]
            rb = rx[base + 1 : base + 1 + lanes]
            for i in range(lanes):
                zz = za[i]
                dx = ra[i] * zz - st[0, i]
                dy = ry_v * zz - st[1, i]
                dz = zz - st[2, i]
                d2 = dx * dx + dy * dy + dz * dz
                inside = np.float32((d2 <= r2) & (d2 > np.float32(0.0)))
                w = inside / np.sqrt(max(d2, np.float32(1e-30)))
                st[3, i] += dx * w
                st[4, i] += dy * w
                st[5, i] += dz * w
                st[6, i] += inside
                zz = zb[i]
                dx = rb[i] * zz - st[0, i]
                dy = ry_v * zz - st[1, i]
                dz = zz - st[2, i]
                d2 = dx * dx + dy * dy + dz * dz
                inside = np.float32((d2 <= r2) & (d2 > np.float32(0.0)))
                w = inside / np.sqrt(max(d2, np.float32(1e-30)))
                st[7, i] += dx * w
                st[8, i] += dy * w
                st[9, i] += dz * w
                st[10, i] += inside
    for i in range(lanes):
        u = us + i
        if u < width and st[2, i] < _INVALID:
            k = st[6, i] + st[10, i]
            out_count[v, u] = np.int32(k)
            if k > 0:
                sx = st[3, i] + st[7, i]
                sy = st[4, i] + st[8, i]
                sz = st[5, i] + st[9, i]
                out_score[v, u] = math.sqrt(sx * sx + sy * sy + sz * sz) / k


@nb.njit(cache=True, nogil=True, parallel=True)
def _score_blocks(
    zimg: np.ndarray,
    rx: np.ndarray,
    ry: np.ndarray,
    width: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    radius: float,
    blocks: np.ndarray,
    out_score: np.ndarray,
    out_count: np.ndarray,
) -> None:
    for b in nb.prange(blocks.shape[0]):
        _score_block(
            zimg, rx, ry, blocks[b, 0], blocks[b, 1], width, fx, fy, cx, cy, radius,
            out_score, out_count,
        )  # fmt: skip


def _padded(depth: np.ndarray, fx: float, cx: float, fy: float, cy: float):
    """Kernel inputs: padded depth with invalid pixels far away, and the pixel rays."""
    height, width = depth.shape
    lanes = _LANES
    zimg = np.full((height, width + 3 * lanes + 2), _INVALID, dtype=np.float32)
    zimg[:, lanes : lanes + width] = np.where(depth > 0, depth, _INVALID)
    rx = np.zeros(width + 3 * lanes + 2, dtype=np.float32)
    # the same float32 rays as camera.points_from_depth, so x = rx * z agrees bit for bit
    rx[lanes : lanes + width] = ((np.arange(width, dtype=np.float64) - cx) / fx).astype(np.float32)
    ry = ((np.arange(height, dtype=np.float64) - cy) / fy).astype(np.float32)
    return zimg, rx, ry


@nb.njit(cache=True, nogil=True)
def _cover_blocks(mask: np.ndarray) -> np.ndarray:
    """Blocks ``(row, first col)`` of ``_LANES`` pixels covering every True of ``mask``.

    Each block starts at the first pixel of the row not covered yet, so a run of
    candidates costs ceil(run / lanes) blocks whatever its alignment.
    """
    height, width = mask.shape
    out = np.empty((height * ((width + _LANES - 1) // _LANES) + height, 2), dtype=np.int64)
    n = 0
    for v in range(height):
        u = 0
        while u < width:
            if mask[v, u]:
                out[n, 0] = v
                out[n, 1] = u
                n += 1
                u += _LANES
            else:
                u += 1
    return out[:n]


def _all_blocks(height: int, width: int) -> np.ndarray:
    v, b = np.mgrid[0:height, 0 : (width + _LANES - 1) // _LANES]
    return np.stack([v.ravel(), b.ravel() * _LANES], axis=1).astype(np.int64)


def _score_image(
    depth: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    radius_m: float,
    blocks: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    height, width = depth.shape
    zimg, rx, ry = _padded(depth, fx, cx, fy, cy)
    score = np.zeros((height, width), dtype=np.float32)
    count = np.zeros((height, width), dtype=np.int32)
    if blocks is None:
        blocks = _all_blocks(height, width)
    if len(blocks):
        _score_blocks(
            zimg, rx, ry, width, float(fx), float(fy), float(cx), float(cy), float(radius_m),
            blocks, score, count,
        )  # fmt: skip
    return score, count


def _check_radius(radius_m: float) -> float:
    if not (isinstance(radius_m, (int, float)) and math.isfinite(radius_m) and radius_m > 0):
        raise InputError(f"radius_m must be a positive number, got {radius_m!r}")
    return float(radius_m)


def boundary_score(
    depth: np.ndarray, intrinsics: Intrinsics, *, radius_m: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Exact boundary score of every pixel of a z-depth image.

    Parameters
    ----------
    depth : (H, W) float32
        z-depth in metres, invalid pixels 0 (see :func:`skelgrasp.core.camera.check_depth`).
    intrinsics : Intrinsics
        Camera model of ``depth``.
    radius_m : float
        Neighbourhood radius.

    Returns
    -------
    score : (H, W) float32
        s(p) in [0, 1]; 0 at invalid pixels and at points without neighbours.
    count : (H, W) int32
        Number of neighbours k of each point.
    """
    radius_m = _check_radius(radius_m)
    depth = np.asarray(depth, dtype=np.float32)
    return _score_image(depth, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, radius_m)


def screen_candidates(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    radius_m: float,
    threshold: float,
    stride: int = _SCREEN_STRIDE,
    margin: float = _SCREEN_MARGIN,
    dilate_px: int = _SCREEN_DILATE_PX,
    min_hot_px: int = _SCREEN_MIN_HOT_PX,
) -> np.ndarray:
    """Pixels whose score may exceed ``threshold``, from the score of a decimated image.

    The depth image is sampled every ``stride`` pixels (rows and columns), which keeps
    the geometry (the intrinsics scale exactly) but leaves 1/stride^2 of the neighbours.
    A pixel is a candidate when a sample within ``dilate_px`` pixels plus its own
    ``stride`` cell scores above ``threshold - margin``. Returns ``(H, W)`` bool.
    """
    height, width = depth.shape
    coarse = np.ascontiguousarray(depth[::stride, ::stride])
    c_score, _ = _score_image(
        coarse,
        intrinsics.fx / stride,
        intrinsics.fy / stride,
        intrinsics.cx / stride,
        intrinsics.cy / stride,
        radius_m,
    )
    import cv2

    hot = (c_score > threshold - margin).astype(np.uint8)
    if min_hot_px > 1:
        _, labels, stats, _ = cv2.connectedComponentsWithStats(hot, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= min_hot_px
        keep[0] = False
        hot = np.asarray(keep[labels], dtype=np.uint8)
    grow = int(math.ceil(dilate_px / stride))
    if grow > 0:
        kernel = np.ones((2 * grow + 1, 2 * grow + 1), dtype=np.uint8)
        hot = np.asarray(cv2.dilate(hot, kernel), dtype=np.uint8)
    full = np.repeat(np.repeat(hot, stride, axis=0), stride, axis=1)[:height, :width]
    return full.astype(bool) & (depth > 0)


def boundary_score_pruned(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    radius_m: float = 0.02,
    threshold: float = 0.35,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact score at every pixel that may be a boundary point, 0 elsewhere.

    A drop-in for :func:`boundary_score` when only ``score > threshold`` is used: a
    screen on a decimated image (:func:`screen_candidates`) picks the candidates, and
    the exact kernel scores them. A pixel the screen rules out gets score 0 and count
    -1. The labels agree with the exact score except where the screen misses a
    boundary point; ``skelgrasp bench speed`` measures the agreement (``docs/speed.md``).

    Returns
    -------
    score : (H, W) float32
    count : (H, W) int32
        Neighbour count at candidates, -1 at pixels not scored.
    """
    radius_m = _check_radius(radius_m)
    depth = np.asarray(depth, dtype=np.float32)
    cand = screen_candidates(depth, intrinsics, radius_m=radius_m, threshold=threshold)
    blocks = _cover_blocks(cand)
    score, count = _score_image(
        depth, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, radius_m, blocks
    )
    score[~cand] = 0.0
    count[~cand] = -1
    return score, count


@nb.njit(cache=True, nogil=True, parallel=True, fastmath=_FASTMATH, error_model="numpy")
def _score_grid(
    xs: np.ndarray,
    ys: np.ndarray,
    zs: np.ndarray,
    cell_start: np.ndarray,
    occupied: np.ndarray,
    dims: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Score of cell-sorted points ``(xs, ys, zs)`` (float32, each ``(N,)``).

    Cell ``c = (a * ny + b) * nz + k`` holds points ``cell_start[c]:cell_start[c + 1]``,
    so the cells ``(a, b, k - 1 .. k + 1)`` form one contiguous run. The points of one
    occupied cell share their 27 neighbour cells and are scored ``_LANES`` at a time,
    one per SIMD lane, against each candidate neighbour in turn.
    """
    lanes = _LANES
    n = xs.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    score = np.zeros(n, dtype=np.float32)
    count = np.zeros(n, dtype=np.int32)
    r2 = np.float32(radius * radius)
    for t in nb.prange(occupied.shape[0]):
        cell = occupied[t]
        ci = cell // (ny * nz)
        cj = (cell // nz) % ny
        ck = cell % nz
        for first in range(cell_start[cell], cell_start[cell + 1], lanes):
            m = min(lanes, cell_start[cell + 1] - first)
            st = np.zeros((7, lanes), dtype=np.float32)
            for i in range(lanes):
                j = first + min(i, m - 1)  # spare lanes repeat the last point
                st[0, i] = xs[j]
                st[1, i] = ys[j]
                st[2, i] = zs[j]
            for a in range(max(ci - 1, 0), min(ci + 2, nx)):
                for b in range(max(cj - 1, 0), min(cj + 2, ny)):
                    c0 = (a * ny + b) * nz + max(ck - 1, 0)
                    c1 = (a * ny + b) * nz + min(ck + 1, nz - 1)
                    for j in range(cell_start[c0], cell_start[c1 + 1]):
                        qx = xs[j]
                        qy = ys[j]
                        qz = zs[j]
                        for i in range(lanes):
                            dx = qx - st[0, i]
                            dy = qy - st[1, i]
                            dz = qz - st[2, i]
                            d2 = dx * dx + dy * dy + dz * dz
                            inside = np.float32((d2 <= r2) & (d2 > np.float32(0.0)))
                            w = inside / np.sqrt(max(d2, np.float32(1e-30)))
                            st[3, i] += dx * w
                            st[4, i] += dy * w
                            st[5, i] += dz * w
                            st[6, i] += inside
            for i in range(m):
                k = st[6, i]
                count[first + i] = np.int32(k)
                if k > 0:
                    score[first + i] = math.sqrt(st[3, i] ** 2 + st[4, i] ** 2 + st[5, i] ** 2) / k
    return score, count


_MAX_GRID_CELLS = 20_000_000


def check_cloud(points: object) -> np.ndarray:
    """Validate an unorganized cloud; return its valid rows as C-contiguous float64 ``(N, 3)``.

    A row is valid when it is finite and no coordinate is beyond the farthest depth a
    sensor measures (``camera.DEPTH_RANGE_M``; such points are in a wrong unit).
    """
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"a point cloud must have shape (N, 3), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise InputError(f"a point cloud must hold real numbers, got dtype {arr.dtype}")
    with np.errstate(invalid="ignore"):  # a signalling NaN stays NaN: dropped below
        arr = np.ascontiguousarray(arr, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        keep = (np.abs(arr) <= DEPTH_RANGE_M[1]).all(axis=1)  # NaN fails too
    arr = arr[keep]
    if len(arr) == 0:
        raise InputError(
            f"the point cloud has no finite point within {DEPTH_RANGE_M[1]:g} m of the camera"
        )
    return arr


def boundary_score_cloud(
    points: np.ndarray, *, radius_m: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Exact boundary score of an unorganized cloud ``(N, 3)`` with a uniform grid.

    Returns ``(score (N,), count (N,))`` like :func:`boundary_score`, in the input order.
    Falls back to a k-d tree when the bounding box would need more than 20 M grid cells.
    """
    radius_m = _check_radius(radius_m)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    lo = pts.min(axis=0)
    with np.errstate(over="ignore"):  # a huge extent: inf, and the k-d tree below
        cells = np.prod(np.floor((pts.max(axis=0) - lo) / radius_m) + 1)
    if not cells <= _MAX_GRID_CELLS:
        return boundary_score_kdtree(pts, radius_m=radius_m)
    cell_of = np.floor((pts - lo) / radius_m).astype(np.int64)
    dims = cell_of.max(axis=0) + 1
    flat = (cell_of[:, 0] * dims[1] + cell_of[:, 1]) * dims[2] + cell_of[:, 2]
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=int(np.prod(dims)))
    cell_start = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=cell_start[1:])
    # float32 offsets from the box corner keep the rounding at the cloud's own scale
    local = (pts[order] - lo).astype(np.float32)
    s_sorted, k_sorted = _score_grid(
        np.ascontiguousarray(local[:, 0]),
        np.ascontiguousarray(local[:, 1]),
        np.ascontiguousarray(local[:, 2]),
        cell_start,
        np.flatnonzero(counts).astype(np.int64),
        dims.astype(np.int64),
        radius_m,
    )
    score = np.empty_like(s_sorted)
    count = np.empty_like(k_sorted)
    score[order] = s_sorted
    count[order] = k_sorted
    return score, count


def boundary_score_kdtree(
    points: np.ndarray, *, radius_m: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's literal method: k-d tree radius search, then eq. (2)-(4) as written.

    Slow and obviously correct: the reference for the fast paths.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    tree = cKDTree(pts)
    neighbours = tree.query_ball_point(pts, r=radius_m)
    score = np.zeros(len(pts), dtype=np.float32)
    count = np.zeros(len(pts), dtype=np.int32)
    for i, idx in enumerate(neighbours):
        d = pts[np.asarray(idx, dtype=np.int64)] - pts[i]
        norms = np.linalg.norm(d, axis=1)
        d = d[norms > 0] / norms[norms > 0, None]  # eq. (1)-(2), the point itself left out
        k = len(d)
        count[i] = k
        if k == 0:
            continue
        resultant = d.sum(axis=0)  # eq. (3)
        r_hat = resultant / np.linalg.norm(resultant) if np.any(resultant) else resultant
        score[i] = float(np.sum(d @ r_hat) / k)  # eq. (4)
    return score, count


_UNKNOWN_HEIGHT = np.float32(-1e4)  # farther than any radius from every known height
_SHARED_CELLS = 4096  # cells per part of a shared score (a multiple of _LANES)


@nb.njit(cache=True, fastmath=_FASTMATH, error_model="numpy", inline="always")
def _add_run(acc, flat, first, centre, off_flat, off_r, off_c, cell32, r2):  # pragma: no cover
    """:func:`_add_gathered` for the ``_LANES`` consecutive cells from ``first``.

    The two loops differ only in how they read the neighbours; written apart (not
    through a shared helper, which measured 9 % slower), the compiler vectorizes this
    one's contiguous reads."""
    for o in range(off_flat.shape[0]):
        dx = np.float32(off_c[o]) * cell32
        dy = np.float32(off_r[o]) * cell32
        flat2 = dx * dx + dy * dy
        start = first + off_flat[o]
        for lane in range(_LANES):
            dz = flat[start + lane] - centre[lane]
            d2 = flat2 + dz * dz
            inside = np.float32(d2 <= r2)
            w = inside / np.sqrt(d2)
            acc[0, lane] += dx * w
            acc[1, lane] += dy * w
            acc[2, lane] += dz * w
            acc[3, lane] += inside


@nb.njit(cache=True, fastmath=_FASTMATH, error_model="numpy", inline="always")
def _add_gathered(acc, flat, idx, centre, off_flat, off_r, off_c, cell32, r2):  # pragma: no cover
    """Add each offset's unit vector (and 1 to the count) of the cells ``idx``, one per
    lane, for the neighbours within the radius."""
    for o in range(off_flat.shape[0]):
        dx = np.float32(off_c[o]) * cell32
        dy = np.float32(off_r[o]) * cell32
        flat2 = dx * dx + dy * dy
        step = off_flat[o]
        for lane in range(_LANES):
            dz = flat[idx[lane] + step] - centre[lane]
            d2 = flat2 + dz * dz
            inside = np.float32(d2 <= r2)
            w = inside / np.sqrt(d2)
            acc[0, lane] += dx * w
            acc[1, lane] += dy * w
            acc[2, lane] += dz * w
            acc[3, lane] += inside


@nb.njit(cache=True, nogil=True, parallel=True, fastmath=_FASTMATH, error_model="numpy")
def _score_cells(
    flat: np.ndarray,
    cells: np.ndarray,
    centres: np.ndarray,
    off_flat: np.ndarray,
    off_r: np.ndarray,
    off_c: np.ndarray,
    cell: float,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Score of a list of height-map cells: ``flat`` is the height map padded by unknown
    cells (float32, unknown = ``_UNKNOWN_HEIGHT``) and flattened, ``cells`` the flat
    indices of the cells to score there and ``centres`` their heights, ``off_flat`` the
    offsets' flat steps.

    ``_LANES`` cells are scored together, one per SIMD lane, each lane gathering its own
    neighbours: only the listed cells cost, however they are scattered. Each cell sums
    its offsets in a fixed order, so the result does not depend on the thread count or
    on which other cells are listed.
    """
    lanes = _LANES
    n = cells.shape[0]
    score = np.zeros(n, dtype=np.float32)
    count = np.zeros(n, dtype=np.int32)
    r2 = np.float32(radius * radius)
    cell32 = np.float32(cell)
    n_blocks = (n + lanes - 1) // lanes
    for b in nb.prange(n_blocks):
        k0 = b * lanes
        m = min(lanes, n - k0)
        idx = np.empty(lanes, dtype=np.int64)
        centre = np.empty(lanes, dtype=np.float32)
        for lane in range(lanes):
            k = k0 + min(lane, m - 1)  # a short last block repeats its last cell
            idx[lane] = cells[k]
            centre[lane] = centres[k]
        acc = np.zeros((4, lanes), dtype=np.float32)
        if m == lanes and idx[lanes - 1] - idx[0] == lanes - 1:
            # Consecutive cells (most blocks, where the boundary is dense): each
            # offset's neighbours are one contiguous run, read without a gather.
            _add_run(acc, flat, idx[0], centre, off_flat, off_r, off_c, cell32, r2)
        else:
            _add_gathered(acc, flat, idx, centre, off_flat, off_r, off_c, cell32, r2)
        for lane in range(m):
            k = acc[3, lane]
            if k > 0:
                score[k0 + lane] = (
                    math.sqrt(acc[0, lane] ** 2 + acc[1, lane] ** 2 + acc[2, lane] ** 2) / k
                )
                count[k0 + lane] = np.int32(k)
    return score, count


def heightmap_offsets(cell_m: float, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell offsets ``(rows, cols)`` whose in-plane distance is within ``radius_m``
    (the centre left out), in raster order."""
    reach = int(math.floor(radius_m / cell_m))
    r, c = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    keep = ((r * cell_m) ** 2 + (c * cell_m) ** 2 <= radius_m**2 * _RADIUS_SLACK) & (
        (r != 0) | (c != 0)
    )
    return r[keep].astype(np.int64), c[keep].astype(np.int64)


def flat_bound(cell_m: float, radius_m: float, spread_m: float) -> float:
    """An upper bound of the score of a height-map point whose every neighbour cell
    within ``radius_m`` holds a point, none higher or lower than it by ``spread_m``.

    The in-plane unit directions of the full disc of offsets cancel. A height
    difference of at most ``spread_m`` tilts each by at most that much (the z part is at
    most ``spread_m`` / distance, and the in-plane part shrinks by at most
    1 - d / sqrt(d² + spread²)), and may push the offsets nearer than ``radius_m`` by
    less than ``spread_m`` out of the sphere; the bound adds those worst cases.
    """
    off_r, off_c = heightmap_offsets(cell_m, radius_m)
    flat2 = (off_r * cell_m) ** 2 + (off_c * cell_m) ** 2
    rim = flat2 > radius_m**2 - spread_m**2
    d = np.sqrt(flat2)
    z = spread_m * np.sum(1.0 / d)
    planar = np.sum((1.0 - d / np.sqrt(flat2 + spread_m**2))[~rim]) + rim.sum()
    kept = len(flat2) - rim.sum()
    return math.inf if kept <= 0 else float(math.hypot(z, planar) / kept)


@functools.lru_cache(maxsize=16)
def flat_spread(cell_m: float, radius_m: float, threshold: float) -> float:
    """The largest spread (to 0.1 mm) whose :func:`flat_bound` stays below
    ``threshold``; 0 when none does."""
    spread = 0.0
    while flat_bound(cell_m, radius_m, spread + 1e-4) < threshold and spread < radius_m:
        spread += 1e-4
    return spread


def boundary_score_heightmap(
    height_m: np.ndarray,
    known: np.ndarray,
    *,
    cell_m: float,
    radius_m: float = 0.02,
    wanted: np.ndarray | None = None,
    threshold: float | None = None,
    shared: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact boundary score of the points of an orthographic height map.

    Cell ``(row, col)`` holds the point ``(col * cell_m, row * cell_m, height_m)``; cells
    that are not ``known`` hold no point. Only ``wanted`` cells (default: the known
    ones) are scored; the others score 0. With ``threshold``, a cell whose whole disc
    of neighbours is seen and whose :func:`flat_bound` or :func:`noise_bound` is below
    ``threshold`` is left at 0 too: its score is provably below the threshold, so the
    labels ``score > threshold`` are those of the full computation. ``shared`` scores
    the cells in parts of ``_SHARED_CELLS`` on this thread and the helper thread
    (:func:`~skelgrasp.core.threads.share_with_helper`); the scores are the same.
    Returns ``(score, count)``, both ``(R, C)``, like :func:`boundary_score`.
    """
    radius_m = _check_radius(radius_m)
    off_r, off_c = heightmap_offsets(cell_m, radius_m)
    pad = int(max(np.abs(off_r).max(initial=0), np.abs(off_c).max(initial=0)))
    rows, cols = height_m.shape
    padded = np.full((rows + 2 * pad, cols + 2 * pad), _UNKNOWN_HEIGHT, np.float32)
    padded[pad : pad + rows, pad : pad + cols] = np.where(known, height_m, _UNKNOWN_HEIGHT)
    want = known if wanted is None else known & wanted
    if threshold is not None:
        want = want & ~_provably_flat(height_m, known, off_r, off_c, pad, cell_m, radius_m,
                                      threshold)  # fmt: skip
    stride = padded.shape[1]
    ii, jj = np.nonzero(want)
    cells = (ii + pad) * stride + (jj + pad)
    flat = padded.reshape(-1)
    centres, steps = flat[cells], off_r * stride + off_c
    values = np.empty(len(cells), dtype=np.float32)
    counts = np.empty(len(cells), dtype=np.int32)

    def score_part(k: int) -> None:
        part = slice(k * _SHARED_CELLS, (k + 1) * _SHARED_CELLS)
        values[part], counts[part] = _score_cells(
            flat, cells[part], centres[part], steps, off_r, off_c, float(cell_m), radius_m
        )

    if shared:
        share_with_helper(score_part, -(-len(cells) // _SHARED_CELLS))
    else:
        values, counts = _score_cells(
            flat, cells, centres, steps, off_r, off_c, float(cell_m), radius_m
        )
    score = np.zeros((rows, cols), dtype=np.float32)
    count = np.zeros((rows, cols), dtype=np.int32)
    score[ii, jj] = values
    count[ii, jj] = counts
    return score, count


def noise_bound(
    cell_m: float, radius_m: float, max_step_m: np.ndarray, sum_sq_m2: np.ndarray
) -> np.ndarray:
    """An upper bound of the score of height-map points whose every neighbour cell
    within ``radius_m`` holds a point, from two statistics of their height differences
    ``dz_j`` to those neighbours: the largest ``max_step_m = max |dz_j|`` and the sum
    ``sum_sq_m2 = sum dz_j²``. Arrays broadcast.

    The offsets nearer than ``sqrt(r² - max_step²)`` are all inside the sphere, and
    their in-plane unit directions cancel in pairs; the ``m`` others (the rim, in or
    out) add at most 1 each. Each inner unit vector tilts from its in-plane direction by
    at most ``|dz_j| / d_j``, and ``sum |dz_j| / d_j <= sqrt(sum 1/d_j²) sqrt(sum dz_j²)``
    (Cauchy-Schwarz). So ``score <= (m + sqrt(sum 1/d²) sqrt(sum_sq)) / (K - m)`` for
    ``K`` offsets. Unlike :func:`flat_bound` it tolerates a few large steps, as depth
    noise makes them.
    """
    off_r, off_c = heightmap_offsets(cell_m, radius_m)
    flat2 = np.sort((off_r * cell_m) ** 2 + (off_c * cell_m) ** 2)
    total = len(flat2)
    # Margins for rounding: the exact kernel works in float32.
    step = np.asarray(max_step_m, dtype=np.float64) + 1e-6
    inner2 = radius_m**2 - step**2 - 1e-9
    rim = total - np.searchsorted(flat2, inner2, side="left")  # offsets with d² >= inner²
    tilt = math.sqrt(float(np.sum(1.0 / flat2))) * np.sqrt(np.maximum(sum_sq_m2, 0.0))
    with np.errstate(divide="ignore"):
        bound = (rim + tilt) / (total - rim)
    return np.where(rim < total, bound, np.inf)


@nb.njit(cache=True, nogil=True, parallel=True)
def _quiet_cells(
    h, candidate, step, half_widths, flat2_sorted, radius, sum_inv, limit
):  # pragma: no cover
    """:func:`noise_bound` below ``limit`` for each ``candidate`` cell (False elsewhere),
    ``sum_j (h_j - h_i)²`` over the disc taken from row prefix sums of ``h`` and ``h²``
    (``sum h_j² - 2 h_i sum h_j + K h_i²``; cells beyond the grid hold 0, the centre is
    left out). The disc's row ``dr`` spans ``|dc| <= half_widths[dr + pad]``;
    ``flat2_sorted`` holds the offsets' squared in-plane distances, ``sum_inv`` the sum
    of their inverses."""
    rows, cols = h.shape
    pad = (half_widths.shape[0] - 1) // 2
    p1 = np.zeros((rows, cols + 1))
    p2 = np.zeros((rows, cols + 1))
    for i in nb.prange(rows):
        for j in range(cols):
            p1[i, j + 1] = p1[i, j] + h[i, j]
            p2[i, j + 1] = p2[i, j] + h[i, j] * h[i, j]
    total = flat2_sorted.shape[0]
    root = math.sqrt(sum_inv)
    out = np.zeros((rows, cols), dtype=np.bool_)
    for i in nb.prange(rows):
        for j in range(cols):
            if not candidate[i, j]:
                continue
            s1 = 0.0
            s2 = 0.0
            for dr in range(-pad, pad + 1):
                a = i + dr
                if a < 0 or a >= rows:
                    continue
                w = half_widths[dr + pad]
                lo = max(j - w, 0)
                hi = min(j + w + 1, cols)
                s1 += p1[a, hi] - p1[a, lo]
                s2 += p2[a, hi] - p2[a, lo]
            c = h[i, j]
            sum_sq = (s2 - c * c) - 2.0 * c * (s1 - c) + total * c * c
            rim = total - np.searchsorted(flat2_sorted, _inner2(radius, step[i, j]))
            if rim < total:
                bound = (rim + root * math.sqrt(max(sum_sq, 0.0))) / (total - rim)
                out[i, j] = bound < limit
    return out


@nb.njit(cache=True, inline="always")
def _inner2(radius, step):  # pragma: no cover
    """Squared in-plane distance below which an offset is inside the sphere for any
    height step up to ``step`` (with margins for the float32 kernel's rounding)."""
    s = step + 1e-6
    return radius * radius - s * s - 1e-9


_SCORE_MARGIN = 1e-3  # the float32 kernel's rounding stays far below this


def _provably_flat(height_m, known, off_r, off_c, pad, cell_m, radius_m, threshold):
    """Cells whose score :func:`flat_bound` or :func:`noise_bound` keeps below
    ``threshold``."""
    import cv2

    disc = np.zeros((2 * pad + 1, 2 * pad + 1), dtype=np.uint8)
    disc[off_r + pad, off_c + pad] = 1
    disc[pad, pad] = 1
    h = height_m.astype(np.float32)
    # Outside the grid counts as unseen: the border's discs are never flat.
    border = dict(borderType=cv2.BORDER_CONSTANT, borderValue=1)
    unseen = cv2.dilate((~known).astype(np.uint8), disc, **border) > 0
    hi, lo = _disc_max_min(h, known, disc)
    spread = flat_spread(cell_m, radius_m, threshold)
    seen = known & ~unseen
    flat = seen & (hi - h <= spread) & (h - lo <= spread) if spread > 0 else seen & False
    # The noise bound for the seen cells that the flat bound leaves: first on every
    # ``_PROBE_ROWS``-th row; the rest only where it clears enough of them to pay.
    half_widths = disc.sum(axis=1).astype(np.int64) // 2  # the disc's rows
    flat2 = np.sort((off_r * cell_m) ** 2 + (off_c * cell_m) ** 2)
    h64 = np.where(known, h, 0).astype(np.float64)
    step = np.maximum(hi - h, h - lo).astype(np.float64)
    args = (half_widths, flat2, float(radius_m), float(np.sum(1.0 / flat2)),
            float(threshold - _SCORE_MARGIN))  # fmt: skip
    left = seen & ~flat
    probe = np.zeros_like(left)
    probe[::_PROBE_ROWS] = left[::_PROBE_ROWS]
    quiet = _quiet_cells(h64, probe, step, *args)
    if quiet.sum() >= _PROBE_MIN_CLEARED * max(int(probe.sum()), 1):
        quiet |= _quiet_cells(h64, left & ~probe, step, *args)
    return flat | quiet


_HEIGHT_STEP_M = 1e-4  # quantum of the disc's highest and lowest heights


def _disc_max_min(h: np.ndarray, known: np.ndarray, disc: np.ndarray) -> tuple[np.ndarray, ...]:
    """Highest and lowest known height over the ``disc`` around every cell (float32),
    rounded outwards to ``_HEIGHT_STEP_M``: 16-bit morphology is twice as fast as on
    floats, and the rounding only widens the spread the bounds see (no known cell
    within the disc: -inf and inf become the grid's extreme heights, never tested)."""
    import cv2

    if not known.any():
        return np.zeros_like(h), np.zeros_like(h)
    up, down, base = _quantized(h, known, _HEIGHT_STEP_M)
    return _rescaled(cv2.dilate(up, disc), cv2.erode(down, disc), base, _HEIGHT_STEP_M)


@nb.njit(cache=True, nogil=True)
def _quantized(h, known, step):  # pragma: no cover
    """The known heights ``h`` (float32) above the lowest, in float32 arithmetic:
    clipped to 6.5 m (16 bits of ``step``) and divided by ``step``, rounded up and
    down (unknown cells: 0 up, 65535 down). Returns ``(up, down, lowest)``."""
    lowest, highest = np.float32(np.inf), np.float32(-np.inf)
    for i in range(h.shape[0]):
        for j in range(h.shape[1]):
            if known[i, j]:
                lowest, highest = min(lowest, h[i, j]), max(highest, h[i, j])
    base = np.float64(lowest)
    top = np.float32(min(np.float64(highest) - base, 6.5))
    zero, step32 = np.float32(0.0), np.float32(step)
    up = np.zeros(h.shape, dtype=np.uint16)
    down = np.full(h.shape, 65535, dtype=np.uint16)
    for i in range(h.shape[0]):
        for j in range(h.shape[1]):
            if known[i, j]:
                q = min(max(h[i, j] - lowest, zero), top) / step32
                up[i, j] = np.uint16(np.ceil(q))
                down[i, j] = np.uint16(np.floor(q))
    return up, down, base


@nb.njit(cache=True, nogil=True)
def _rescaled(up, down, base, step):  # pragma: no cover
    """Heights (float32) of the quantized ``up`` and ``down``: ``q * step + base``,
    widened by one more ``step`` for float32 rounding."""
    step32, base32 = np.float32(step), np.float32(base)
    hi = np.empty(up.shape, dtype=np.float32)
    lo = np.empty(up.shape, dtype=np.float32)
    for i in range(up.shape[0]):
        for j in range(up.shape[1]):
            hi[i, j] = (np.float32(up[i, j]) * step32 + base32) + step32
            lo[i, j] = (np.float32(down[i, j]) * step32 + base32) - step32
    return hi, lo


# The noise bound costs about as much per cell as a third of the score; it is worth
# computing everywhere where it clears at least this share of the probed cells.
_PROBE_ROWS = 4
_PROBE_MIN_CLEARED = 0.3


# Proving cells below the threshold pays where at least this share of the cells to score
# is open (seen, off the footprint) ...
_MIN_OPEN_SHARE = 0.4
# ... and at most this share of neighbouring cells differ by over half the flat bound's
# spread: beyond it only the noise bound clears cells, at about what scoring them costs.
_MAX_ROUGH_SHARE = 0.3


def pruning_threshold(
    height: np.ndarray,
    known: np.ndarray,
    footprint: np.ndarray,
    near: np.ndarray,
    kernel: np.ndarray,
    config: BoundaryConfig,
    cell_m: float,
) -> float | None:
    """The threshold, which lets the boundary score skip the cells it proves below it,
    or None where that costs more than it saves. Either way the labels are the same.

    The proof is skipped
    - where fewer than ``_MIN_OPEN_SHARE`` of the ``known & near`` cells to score have
      their whole ``kernel`` of neighbours seen and off the footprint (a full bin): only
      such a cell is likely provable;
    - where more than ``_MAX_ROUGH_SHARE`` of the horizontally neighbouring known cells
      (on every fourth row) differ by over half the flat bound's spread (depth noise).
    """
    open_ = cv2.erode((known & ~footprint).view(np.uint8), kernel, borderValue=0)
    scored = int(np.count_nonzero(known & near))
    if np.count_nonzero(open_.view(bool) & near) < _MIN_OPEN_SHARE * max(scored, 1):
        return None
    h, k = height[::4], known[::4]
    steps = np.abs(np.diff(h, axis=1))[k[:, 1:] & k[:, :-1]]
    spread = flat_spread(cell_m, config.radius_m, config.threshold)
    if np.count_nonzero(steps > spread / 2) > _MAX_ROUGH_SHARE * steps.size:
        return None
    return config.threshold


def cells_near_objects(footprint: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """The cells to score: those with a footprint cell in their ``kernel`` (a square
    that holds the score's disc).

    Objects are what rises above the support in the workspace, so only such a cell can
    lie on an object's boundary. The others score 0: the support's noise, a bin's walls
    and the workspace's edge are not objects, and the walk does not run over them.
    """
    return cv2.dilate(np.ascontiguousarray(footprint).view(np.uint8), kernel).view(bool)


def heightmap_boundary(
    hm: HeightMap, footprint: np.ndarray, config: BoundaryConfig
) -> tuple[np.ndarray, int]:
    """The boundary score of the height map's cells near the objects' ``footprint``
    (:func:`cells_near_objects`), with the pruning threshold where it pays
    (:func:`pruning_threshold`); and the score's reach in cells."""
    cell = hm.cell_m
    reach = int(np.ceil(config.radius_m / cell))
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * reach + 1, 2 * reach + 1))
    near = cells_near_objects(footprint, kernel)
    prune = pruning_threshold(hm.height_m, hm.known, footprint, near, kernel, config, cell)
    score, _ = boundary_score_heightmap(
        hm.height_m, hm.known, cell_m=cell, radius_m=config.radius_m, wanted=near,
        threshold=prune, shared=True,
    )  # fmt: skip
    return score, reach


def image_boundary(depth: np.ndarray, intrinsics: Intrinsics, config: BoundaryConfig) -> np.ndarray:
    """The boundary score of every pixel of a depth image: exact everywhere, or exact
    on the pixels a coarse screen cannot prove below the threshold (``method``)."""
    if config.method == "exact":
        return boundary_score(depth, intrinsics, radius_m=config.radius_m)[0]
    return boundary_score_pruned(depth, intrinsics, radius_m=config.radius_m,
                                 threshold=config.threshold)[0]  # fmt: skip
