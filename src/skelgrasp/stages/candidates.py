"""Stage 7, candidates: grasp rectangles along the skeleton, or the baselines' (paper
Sec. III-C, IV-E 2).

Each candidate is a centre ``(u, v)`` in pixels and the closing angle ``angle_rad`` of the
gripper in the image: the angle of the closing direction from the +u axis (right) towards
+v (down), wrapped to [-pi/2, pi/2).

Strategies:

* ``skeleton`` (the paper): one candidate per skeleton pixel. The local skeleton inside a
  circle of ``fit_radius_px`` gets a total-least-squares line (the principal axis of the
  pixels' covariance), and the gripper closes perpendicular to it.
* ``centroid`` (the paper's strategy 1): the centroid, with ``n_angles`` orientations.
* ``pca`` (the paper's strategy 2): points along the region's major axis, closing along
  the minor axis.

The paper's eq. (10) computes the line slope from sigma_r and sigma_c (square roots of sums
of squares) together with sigma_rc (a plain sum of products): the units disagree, so the
angle is wrong on every skeleton that is not axis-aligned, and it divides 0 by 0 on a
horizontal one. The correct total-least-squares slope uses the sums of squares themselves;
``line_fit="paper"`` keeps the literal formula only for comparison.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numba as nb
import numpy as np

from ..config import CandidateConfig, DetectorConfig

__all__ = [
    "centroid_candidates",
    "line_angle_paper",
    "line_angle_tls",
    "roundness",
    "pca_candidates",
    "skeleton_candidates",
    "wrap_angle",
]


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap an undirected angle to [-pi/2, pi/2)."""
    return (np.asarray(angle_rad, dtype=np.float64) + np.pi / 2) % np.pi - np.pi / 2


# Scalar twins of the array functions, for the kernels: the same values, bit for bit
# (the tests compare them).


@nb.njit(cache=True, inline="always")
def wrap_scalar(angle):  # pragma: no cover
    """:func:`wrap_angle` of one angle."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


@nb.njit(cache=True, inline="always")
def tls_scalar(suu, svv, suv):  # pragma: no cover
    """:func:`line_angle_tls` of one set of sums."""
    return wrap_scalar(0.5 * math.atan2(2.0 * suv, max(suu, 0.0) - max(svv, 0.0)))


@nb.njit(cache=True, inline="always", error_model="numpy")
def _paper_scalar(suu, svv, suv):  # pragma: no cover
    """:func:`line_angle_paper` of one set of sums (NaN for 0 / 0)."""
    s_r = math.sqrt(max(svv, 0.0))
    s_c = math.sqrt(max(suu, 0.0))
    gap = s_r - s_c
    b = (gap + math.sqrt(gap * gap + 4.0 * (suv * suv))) / (2.0 * suv)
    return wrap_scalar(math.atan(b))


@nb.njit(cache=True, nogil=True)
def _moments_kernel(
    rows: np.ndarray, cols: np.ndarray, height: int, radius_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The moments of :func:`_local_moments`; ``rows, cols`` in raster order.

    Each row's pixels are a sorted run of the list, so only the pixels of the rows
    within reach are visited: the cost grows with the skeleton's length, not with the
    disc's area.
    """
    n = rows.shape[0]
    reach = int(np.floor(radius_px))
    r2 = radius_px * radius_px
    row_start = np.searchsorted(rows, np.arange(height + 1))
    suu = np.zeros(n)
    svv = np.zeros(n)
    suv = np.zeros(n)
    for i in range(n):
        cnt = 0.0
        su = 0.0
        sv = 0.0
        quu = 0.0
        qvv = 0.0
        quv = 0.0
        for dv in range(-reach, reach + 1):
            r = rows[i] + dv
            if r < 0 or r >= height:
                continue
            k, hi = row_start[r], row_start[r + 1]
            while k < hi and cols[k] < cols[i] - reach:
                k += 1
            while k < hi and cols[k] <= cols[i] + reach:
                du = cols[k] - cols[i]
                k += 1
                if du * du + dv * dv > r2:
                    continue
                # Offsets from the centre keep the sums small and exact in float64.
                cnt += 1.0
                su += du
                sv += dv
                quu += du * du
                qvv += dv * dv
                quv += du * dv
        suu[i] = quu - su * su / cnt
        svv[i] = qvv - sv * sv / cnt
        suv[i] = quv - su * sv / cnt
    return suu, svv, suv


def _local_moments(skeleton: np.ndarray, radius_px: float) -> tuple[np.ndarray, ...]:
    """Central second moments of the skeleton pixels within ``radius_px`` of each one.

    Returns ``(suu, svv, suv)`` for the skeleton pixels in raster order; see
    :func:`_local_moments_reference` for the plain pairwise definition the tests
    compare with.
    """
    rows, cols = np.nonzero(skeleton)
    return _moments_kernel(
        rows.astype(np.int64), cols.astype(np.int64), skeleton.shape[0], float(radius_px)
    )


def _local_moments_reference(
    pixels_uv: np.ndarray, radius_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairwise definition of :func:`_local_moments`, for tests."""
    u = pixels_uv[:, 0].astype(np.float64)
    v = pixels_uv[:, 1].astype(np.float64)
    out = []
    for i in range(len(u)):
        near = (u - u[i]) ** 2 + (v - v[i]) ** 2 <= radius_px**2
        du, dv = u[near] - u[near].mean(), v[near] - v[near].mean()
        out.append((du @ du, dv @ dv, du @ dv))
    return tuple(np.array(col) for col in zip(*out))  # type: ignore[return-value]


def line_angle_tls(
    suu: np.ndarray | float, svv: np.ndarray | float, suv: np.ndarray | float
) -> np.ndarray:
    """Angle of the total-least-squares line from central sums of squares, in (u, v).

    The principal axis of ``[[suu, suv], [suv, svv]]``; 0 for an isotropic spread.
    """
    suu = np.maximum(suu, 0.0)
    svv = np.maximum(svv, 0.0)
    return wrap_angle(0.5 * np.arctan2(2.0 * suv, suu - svv))


def line_angle_paper(suu: np.ndarray, svv: np.ndarray, suv: np.ndarray) -> np.ndarray:
    """Eq. (10)-(11) as printed: ``b = (s_r - s_c + sqrt((s_r - s_c)^2 + 4 s_rc^2)) / (2 s_rc)``
    with ``s_r = sqrt(svv)``, ``s_c = sqrt(suu)``, ``s_rc = suv``; angle = arctan(b).

    Rows are v and columns u, so b is dv/du. NaN where the formula divides 0 by 0.
    """
    s_r = np.sqrt(np.maximum(svv, 0.0))
    s_c = np.sqrt(np.maximum(suu, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (s_r - s_c + np.sqrt((s_r - s_c) ** 2 + 4.0 * suv**2)) / (2.0 * suv)
        return wrap_angle(np.arctan(b))


def skeleton_candidates(
    skeleton: np.ndarray, config: CandidateConfig = CandidateConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """One candidate per skeleton pixel.

    Parameters
    ----------
    skeleton : (H, W) bool
    config : CandidateConfig

    Returns
    -------
    centres_uv : (N, 2) float64
        Candidate centres ``(u, v)`` in raster order of the skeleton.
    angles_rad : (N,) float64
        Closing angles, perpendicular to the local skeleton line; NaN where the paper's
        literal fit is undefined.
    """
    return _skeleton_kernel(
        np.ascontiguousarray(skeleton, dtype=np.bool_), float(config.fit_radius_px),
        config.line_fit == "paper",
    )  # fmt: skip


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _skeleton_kernel(skeleton, radius_px, paper):  # pragma: no cover
    """:func:`skeleton_candidates` in one pass: the pixels, their local moments
    (:func:`_moments_kernel`) and the angles across the fitted lines."""
    h, w = skeleton.shape
    n = 0
    for r in range(h):
        for c in range(w):
            n += skeleton[r, c]
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    k = 0
    for r in range(h):
        for c in range(w):
            if skeleton[r, c]:
                rows[k] = r
                cols[k] = c
                k += 1
    suu, svv, suv = _moments_kernel(rows, cols, h, radius_px)
    centres = np.empty((n, 2))
    angles = np.empty(n)
    for i in range(n):
        centres[i, 0] = cols[i]
        centres[i, 1] = rows[i]
        if paper:
            fit = _paper_scalar(suu[i], svv[i], suv[i])
        else:
            fit = tls_scalar(suu[i], svv[i], suv[i])
        angles[i] = wrap_scalar(fit + math.pi / 2)
    return centres, angles


def centroid_candidates(
    centroid_uv: tuple[float, float], config: CandidateConfig = CandidateConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """``n_angles`` candidates at the centroid, angles evenly spaced from -pi/2."""
    n = config.n_angles
    angles = -np.pi / 2 + np.pi * np.arange(n) / n
    centres = np.repeat(np.asarray(centroid_uv, dtype=np.float64)[None, :], n, axis=0)
    return centres, angles


def principal_axis(region: np.ndarray) -> tuple[tuple[float, float], float]:
    """Centroid ``(u, v)`` and major-axis angle (rad, in (u, v)) of a region's pixels;
    ``((nan, nan), 0)`` for an empty region."""
    mu, mv, major = _principal_axis(np.ascontiguousarray(region, dtype=np.bool_))
    return (mu, mv), major


@nb.njit(cache=True, nogil=True)
def _principal_axis(region):  # pragma: no cover
    """``(mu, mv, angle)`` of :func:`principal_axis`.

    The pixels' sums are integers, so the central sums ``n S_uu - S_u^2`` (and the
    others) are exact; dividing by ``n`` leaves only the final rounding."""
    h, w = region.shape
    n = su = sv = quu = qvv = quv = 0
    for r in range(h):
        for c in range(w):
            if region[r, c]:
                n += 1
                su += c
                sv += r
                quu += c * c
                qvv += r * r
                quv += c * r
    if n == 0:
        return np.nan, np.nan, 0.0
    suu = (n * quu - su * su) / n
    svv = (n * qvv - sv * sv) / n
    suv = (n * quv - su * sv) / n
    return su / n, sv / n, tls_scalar(suu, svv, suv)


def pca_candidates(
    region: np.ndarray, config: CandidateConfig = CandidateConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Candidates every ``pca_step_px`` along the major axis, inside the region, closing
    along the minor axis."""
    return _pca_kernel(np.ascontiguousarray(region, dtype=np.bool_), float(config.pca_step_px))


@nb.njit(cache=True, nogil=True)
def _pca_kernel(region, step):  # pragma: no cover
    """:func:`pca_candidates`: the principal axis, then :func:`_axis_points`."""
    mu, mv, major = _principal_axis(region)
    h, w = region.shape
    n = int(math.ceil(math.hypot(h, w) / step))
    centres = _axis_points(region, mu, mv, math.cos(major), math.sin(major), step, n)
    angles = np.full(centres.shape[0], wrap_scalar(major + math.pi / 2))
    return centres, angles


@nb.njit(cache=True, nogil=True)
def _axis_points(region, mu, mv, cos_a, sin_a, step, n):  # pragma: no cover
    """The points ``(mu, mv) + step k (cos_a, sin_a)``, k = -n..n (symmetric: one at the
    centroid), whose nearest pixel is in ``region``: ``(M, 2)`` as ``(u, v)``."""
    h, w = region.shape
    out = np.empty((2 * n + 1, 2))
    m = 0
    for k in range(-n, n + 1):
        t = step * k
        u = mu + t * cos_a
        v = mv + t * sin_a
        ui = int(np.rint(u))
        vi = int(np.rint(v))
        if 0 <= ui < w and 0 <= vi < h and region[vi, ui]:
            out[m, 0] = u
            out[m, 1] = v
            m += 1
    return out[:m]


def strategy_candidates(
    config: DetectorConfig,
    region: np.ndarray,
    skeleton: np.ndarray,
    centroid: tuple[float, float],
    round_: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The candidates of ``config.strategy`` on ``region``, whose :func:`roundness` is
    ``round_``."""

    def skeleton_and_axis() -> tuple[np.ndarray, np.ndarray]:
        parts = [skeleton_candidates(skeleton, config.candidates)]
        if config.candidates.with_principal_axis:
            parts.append(pca_candidates(region, config.candidates))
        ratio = config.candidates.round_ratio
        if ratio is not None and round_ >= ratio:
            parts.append(every_angle_candidates(skeleton, centroid, config))
        if len(parts) == 1:
            return parts[0]
        return np.concatenate([c for c, _ in parts]), np.concatenate([a for _, a in parts])

    makers: dict[str, Callable[[], tuple[np.ndarray, np.ndarray]]] = {
        "skeleton": skeleton_and_axis,
        "centroid": lambda: centroid_candidates(centroid, config.candidates),
        "pca": lambda: pca_candidates(region, config.candidates),
    }
    return makers[config.strategy]()


def roundness(region: np.ndarray) -> float:
    """Minor over major principal second moment of ``region`` (1 for a disc or a square,
    0 for a line or an empty region)."""
    m = cv2.moments(region.view(np.uint8), binaryImage=True)
    half_sum = (m["mu20"] + m["mu02"]) / 2
    half_diff = math.hypot((m["mu20"] - m["mu02"]) / 2, m["mu11"])
    major = half_sum + half_diff
    return float((half_sum - half_diff) / major) if major > 0 else 0.0


def every_angle_candidates(
    skeleton: np.ndarray, centroid_uv: tuple[float, float], config: DetectorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``n_angles`` candidates at the skeleton pixel nearest the centroid (the centroid
    itself when the skeleton is empty), in the skeleton's own coordinates."""
    rows, cols = np.nonzero(skeleton)
    centre = centroid_uv
    if len(rows):
        nearest = int(np.argmin((cols - centroid_uv[0]) ** 2 + (rows - centroid_uv[1]) ** 2))
        centre = (float(cols[nearest]), float(rows[nearest]))
    return centroid_candidates(centre, config.candidates)
