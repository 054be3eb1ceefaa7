"""Stage 1: boundary score of every point (paper Sec. III-A 1, eq. (1)-(4)).

For a point p with neighbours n_1..n_k within ``radius_m``, the paper averages the dot
product of each unit direction unit(n_j - p) with their normalized sum R̂. Since
R̂ · Σ unit(n_j - p) = |Σ unit(n_j - p)|, eq. (4) is exactly

    s(p) = |Σ_j unit(n_j - p)| / k,

which needs one pass and no normalization. s is about 0 inside a surface (directions
cancel) and near 1 at an edge. A point with no neighbour scores 0.

Two exact paths:

* organized (``(H, W)`` depth image): the neighbours of p are searched in the pixel
  window that bounds the 3-D sphere under perspective, so none is missed;
* unorganized (``(N, 3)`` cloud): a uniform grid of cells of size ``radius_m``.

The paper's k-d tree version lives in the tests and the speed benchmark as the reference.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .camera import Intrinsics, points_from_depth
from .errors import InputError

__all__ = ["boundary_score", "boundary_score_cloud", "boundary_score_kdtree"]


@nb.njit(cache=True, inline="always")
def _window(
    centre: float, depth: float, radius: float, focal: float, principal: float, size: int
) -> tuple[int, int]:
    """Pixel range ``[lo, hi]`` on one axis that holds every point within ``radius``.

    A neighbour has coordinate in ``[centre - r, centre + r]`` and depth in
    ``[depth - r, depth + r]``; the ratio coordinate/depth (the pixel ray) is extremal at
    the corners of that box. One pixel of padding absorbs float32 rounding.
    """
    z_near = max(depth - radius, 1e-6)
    z_far = depth + radius
    lo_coord = centre - radius
    hi_coord = centre + radius
    ray_lo = min(lo_coord / z_near, lo_coord / z_far)
    ray_hi = max(hi_coord / z_near, hi_coord / z_far)
    lo = int(math.floor(focal * ray_lo + principal)) - 1
    hi = int(math.ceil(focal * ray_hi + principal)) + 1
    return max(lo, 0), min(hi, size - 1)


@nb.njit(cache=True, parallel=True, fastmath=False)
def _score_organized(
    points: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    height, width = points.shape[0], points.shape[1]
    score = np.zeros((height, width), dtype=np.float32)
    count = np.zeros((height, width), dtype=np.int32)
    r2 = radius * radius
    for v in nb.prange(height):
        for u in range(width):
            z = np.float64(points[v, u, 2])
            if z <= 0.0:
                continue
            x = np.float64(points[v, u, 0])
            y = np.float64(points[v, u, 1])
            u0, u1 = _window(x, z, radius, fx, cx, width)
            v0, v1 = _window(y, z, radius, fy, cy, height)
            sx = 0.0
            sy = 0.0
            sz = 0.0
            k = 0
            for vv in range(v0, v1 + 1):
                for uu in range(u0, u1 + 1):
                    zz = np.float64(points[vv, uu, 2])
                    if zz <= 0.0:
                        continue
                    dx = np.float64(points[vv, uu, 0]) - x
                    dy = np.float64(points[vv, uu, 1]) - y
                    dz = zz - z
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 <= r2 and d2 > 0.0:
                        inv = 1.0 / math.sqrt(d2)
                        sx += dx * inv
                        sy += dy * inv
                        sz += dz * inv
                        k += 1
            if k > 0:
                score[v, u] = math.sqrt(sx * sx + sy * sy + sz * sz) / k
            count[v, u] = k
    return score, count


def boundary_score(
    depth: np.ndarray, intrinsics: Intrinsics, *, radius_m: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Exact boundary score of every pixel of a z-depth image.

    Parameters
    ----------
    depth : (H, W) float32
        z-depth in metres, invalid pixels 0 (see :func:`skelgrasp.camera.check_depth`).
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
    points_cam = points_from_depth(depth, intrinsics)
    return _score_organized(
        points_cam,
        float(intrinsics.fx),
        float(intrinsics.fy),
        float(intrinsics.cx),
        float(intrinsics.cy),
        float(radius_m),
    )


@nb.njit(cache=True, parallel=True, fastmath=False)
def _score_grid(
    points: np.ndarray,
    order: np.ndarray,
    cell_start: np.ndarray,
    cell_of: np.ndarray,
    dims: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    n = points.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    score = np.zeros(n, dtype=np.float32)
    count = np.zeros(n, dtype=np.int32)
    r2 = radius * radius
    for i in nb.prange(n):
        px = points[i, 0]
        py = points[i, 1]
        pz = points[i, 2]
        ci = cell_of[i, 0]
        cj = cell_of[i, 1]
        ck = cell_of[i, 2]
        sx = 0.0
        sy = 0.0
        sz = 0.0
        k = 0
        for a in range(max(ci - 1, 0), min(ci + 2, nx)):
            for b in range(max(cj - 1, 0), min(cj + 2, ny)):
                for c in range(max(ck - 1, 0), min(ck + 2, nz)):
                    cell = (a * ny + b) * nz + c
                    for idx in range(cell_start[cell], cell_start[cell + 1]):
                        j = order[idx]
                        dx = points[j, 0] - px
                        dy = points[j, 1] - py
                        dz = points[j, 2] - pz
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 <= r2 and d2 > 0.0:
                            inv = 1.0 / math.sqrt(d2)
                            sx += dx * inv
                            sy += dy * inv
                            sz += dz * inv
                            k += 1
        if k > 0:
            score[i] = math.sqrt(sx * sx + sy * sy + sz * sz) / k
        count[i] = k
    return score, count


_MAX_GRID_CELLS = 20_000_000


def check_cloud(points: object) -> np.ndarray:
    """Validate an unorganized cloud; return finite rows as C-contiguous float64 ``(N, 3)``."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"a point cloud must have shape (N, 3), got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    keep = np.isfinite(arr).all(axis=1)
    arr = arr[keep]
    if len(arr) == 0:
        raise InputError("the point cloud has no finite point")
    return arr


def boundary_score_cloud(
    points: np.ndarray, *, radius_m: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Exact boundary score of an unorganized cloud ``(N, 3)`` with a uniform grid.

    Returns ``(score (N,), count (N,))`` like :func:`boundary_score`. Falls back to a
    k-d tree when the bounding box would need more than 20 M grid cells.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    lo = pts.min(axis=0)
    cell_of = np.floor((pts - lo) / radius_m).astype(np.int64)
    dims = cell_of.max(axis=0) + 1
    if int(np.prod(dims)) > _MAX_GRID_CELLS:
        return boundary_score_kdtree(pts, radius_m=radius_m)
    flat = (cell_of[:, 0] * dims[1] + cell_of[:, 1]) * dims[2] + cell_of[:, 2]
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=int(np.prod(dims)))
    cell_start = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=cell_start[1:])
    return _score_grid(pts, order, cell_start, cell_of, dims.astype(np.int64), float(radius_m))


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
