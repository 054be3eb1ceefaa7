"""Stage 8, selection: the validity of each candidate (paper Sec. III-D, IV-D v).

A candidate's rectangle lies along its closing direction. Sampled on a one-pixel grid it
splits into the object part and two finger regions. A candidate is valid when

1. the object lies between the two finger regions: the object run along the closing line,
   through the centre, ends before the finger regions; and
2. every valid depth pixel in both finger regions is deeper than the reference surface by
   more than the clearance (the fingers can descend there). The paper's clearance is a
   fixed ``finger_clearance_m``; by default it shrinks, down to ``min_finger_clearance_m``,
   to what the floor under the fingers allows, so that objects lower than 3 cm stay
   graspable while a neighbour between the fingers' floor and the top still blocks;
   with ``thin_clearance_m`` set, an object lower than that on the support (a pen, a
   card) is grasped with the fingertips just above whatever is under them, on the
   height map;
3. (ours, ``palm_check``) nothing under the hand body's footprint stands higher than the
   palm's bottom, ``finger_length_m`` above the fingertips at that clearance: a bin's
   wall beside the object, or a taller neighbour, would stop the hand on its way down.

Where the paper measures clearance from the centroid's depth, the default measures it
from the object's top between the fingers (the fingers descend that far below the top):
on a tilted or stepped object the centroid depth says little about the grasp at hand.
With ``finger_placement="adaptive"`` each finger region sits ``finger_margin_m`` outside
the object run instead of at the gripper's full opening, and the needed opening is
reported.

Rectangle sizes come from metres and the depth at the candidate:
``length_px = max_opening_m * f / z`` along the closing direction, with ``f`` the focal
length along that direction. The paper's 80 x 20 px hold for its camera at 0.8 m only.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from ..config import GripperConfig, SelectionConfig
from ..core.camera import Intrinsics

__all__ = [
    "CandidateSet",
    "REASONS",
    "evaluate_candidates",
    "finger_pixels",
    "focal_along",
    "inside_workspace",
]

REASONS = (
    "",  # valid
    "no_depth",
    "center_off_object",
    "object_wider_than_opening",
    "finger_collision",
    "outside_image",
    "degenerate_fit",
    "palm_collision",
    "outside_workspace",
)


class CandidateSet(NamedTuple):
    """Evaluated candidates of one object; all arrays have length N.

    Attributes
    ----------
    centres_uv : (N, 2) float64
        Grasp centres ``(u, v)``, re-centred on the object run when fingers are adaptive.
    angles_rad : (N,) float64
        Closing angle in the image, from +u towards +v, in [-pi/2, pi/2).
    length_px, breadth_px : (N,) float64
        Gripper rectangle at full opening, projected at the surface depth.
    opening_px, opening_m : (N,) float64
        Opening the grasp needs: the object run plus a margin each side, capped at the
        maximum, with adaptive fingers; the full opening with fingers at the
        rectangle's ends (``finger_placement="max_opening"``), where they were tested.
    surface_depth_m : (N,) float64
        z-depth of the grasp surface: the object's top between the fingers (its nearest
        valid pixel; flying pixels at edges lie deeper, so the minimum is robust).
    grasp_depth_m : (N,) float64
        How far below the surface the fingers can close: the clearance the candidate was
        tested with (see :class:`~skelgrasp.config.SelectionConfig`).
    reason : (N,) int8
        Index into :data:`REASONS`; 0 means valid.
    centroid_distance_px : (N,) float64
        Distance from the centre to the object centroid.
    run_lo_px, run_hi_px : (N,) float64
        The object run along the closing line: its first and last sample, in pixels
        from ``centres_uv`` along the closing direction (``run_lo_px <= 0``).
    block_level : (N,) float64
        Valid candidates: a cell of the ``level`` image at or below this blocks a finger
        (the reference plus the clearance); NaN for the others.
    """

    centres_uv: np.ndarray
    angles_rad: np.ndarray
    length_px: np.ndarray
    breadth_px: np.ndarray
    opening_px: np.ndarray
    opening_m: np.ndarray
    surface_depth_m: np.ndarray
    grasp_depth_m: np.ndarray
    reason: np.ndarray
    centroid_distance_px: np.ndarray
    run_lo_px: np.ndarray
    run_hi_px: np.ndarray
    block_level: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.reason == 0

    def ranking(self, opening_weight: float = 0.0) -> np.ndarray:
        """Indices of the valid candidates, best first.

        The cost is the distance to the centroid (the paper's rule) plus
        ``opening_weight`` times the needed opening, both in pixels. Ties go to the
        narrower opening, then to the lower index, so the order is total.
        """
        idx = np.flatnonzero(self.valid)
        cost = self.centroid_distance_px[idx] + opening_weight * self.opening_px[idx]
        keys = (idx, self.opening_px[idx], cost)
        return idx[np.lexsort(keys)]


def focal_along(intrinsics: Intrinsics, angle_rad: np.ndarray) -> np.ndarray:
    """Focal length in pixels along image direction ``angle_rad``."""
    return np.hypot(intrinsics.fx * np.cos(angle_rad), intrinsics.fy * np.sin(angle_rad))


def _run_lengths(occupied: np.ndarray, centre: int) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the contiguous True run through ``centre`` on each side (C, T) -> (C,)."""
    right = occupied[:, centre:]
    left = occupied[:, centre::-1]
    n_right = np.where((~right).any(axis=1), np.argmax(~right, axis=1), right.shape[1])
    n_left = np.where((~left).any(axis=1), np.argmax(~left, axis=1), left.shape[1])
    return n_left, n_right


def _nearest_pixels(centres_uv: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """``(row, col)`` indices of the pixels nearest ``centres_uv (N, 2)``, clipped to
    an ``(h, w)`` image."""
    rows = np.minimum(np.maximum(np.rint(centres_uv[:, 1]), 0), h - 1).astype(np.int64)
    cols = np.minimum(np.maximum(np.rint(centres_uv[:, 0]), 0), w - 1).astype(np.int64)
    return rows, cols


def evaluate_candidates(
    centres_uv: np.ndarray,
    angles_rad: np.ndarray,
    *,
    region: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    centroid_uv: tuple[float, float],
    gripper: GripperConfig = GripperConfig(),
    config: SelectionConfig = SelectionConfig(),
    level: np.ndarray | None = None,
    px_per_m: float | None = None,
    support: tuple[float, float] | None = None,
    reference: bool = False,
) -> CandidateSet:
    """Test every candidate of one object and measure what it needs.

    Parameters
    ----------
    centres_uv : (N, 2) float
        Candidate centres ``(u, v)``.
    angles_rad : (N,) float
        Closing angles; NaN marks a degenerate fit.
    region : (H, W) bool
        The object's region.
    depth : (H, W) float32
        z-depth in metres, 0 where invalid.
    intrinsics : Intrinsics
    centroid_uv : (float, float)
        Object centroid ``(u, v)``.
    gripper, config
        Gripper geometry and selection settings.
    level : (H, W) float32, optional
        What clearance is measured in: depth-like (larger = lower), 0 where invalid.
        Defaults to ``depth``. The detector passes a constant minus the height above the
        support surface, so that clearance means height, also for a camera that looks
        at the table obliquely (where the table in front of an object is nearer the
        camera than the object's top).
    px_per_m : float, optional
        Pixels per metre of an orthographic image (a height map); the rectangle sizes
        are then the same everywhere. Defaults to the perspective scale ``f / z`` of
        ``intrinsics`` at each candidate's depth.
    support : (float, float), optional
        ``(level, band_m)``: the support surface's value in ``level`` and the height
        above it within which a point is the support. With it, thin objects are grasped
        (``SelectionConfig.thin_clearance_m``); the height map's support lies at
        ``TOP_M``.
    reference : bool
        Use the plain NumPy implementation (the rectangle test vectorized, the rest
        array by array) instead of the numba kernels: slow, for tests.
    """
    centres = np.asarray(centres_uv, dtype=np.float64).reshape(-1, 2)
    angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
    h, w = depth.shape
    level = depth if level is None else level
    if config.clearance_reference == "centroid":
        cu, cv = int(round(centroid_uv[0])), int(round(centroid_uv[1]))
        zc = float(level[min(max(cv, 0), h - 1), min(max(cu, 0), w - 1)])
        level_region = level[region & (level > 0)]
        centroid_z = zc if zc > 0 else float(np.median(level_region)) if len(level_region) else 0.0
    else:
        centroid_z = np.nan  # measure from each candidate's own surface
    thin = config.thin_clearance_m
    support_level, band = (np.nan, 0.0) if support is None or thin is None else support
    clearance = np.array([
        config.min_finger_clearance_m, config.finger_clearance_m, config.floor_margin_m,
        np.nan if thin is None else thin, config.thin_margin_m, support_level, band,
    ])  # fmt: skip
    task = _Task(centres, angles, region, depth, level, intrinsics, centroid_uv, gripper,
                 config, px_per_m, centroid_z, clearance)  # fmt: skip
    return _evaluate_reference(task) if reference else _evaluate(task)


class _Task(NamedTuple):
    """What :func:`evaluate_candidates` hands its two implementations."""

    centres: np.ndarray
    angles: np.ndarray
    region: np.ndarray
    depth: np.ndarray
    level: np.ndarray
    intrinsics: Intrinsics
    centroid_uv: tuple[float, float]
    gripper: GripperConfig
    config: SelectionConfig
    px_per_m: float | None
    centroid_z: float  # NaN: measure from each candidate's own surface
    # (min, max, floor margin, thin least, thin margin, support level, support band), m
    clearance: np.ndarray


def _region_median_depth(region: np.ndarray, depth: np.ndarray) -> float:
    """The depth to assume at a centre without one: the region's median (NaN: none)."""
    region_depth = depth[region & (depth > 0)]
    return float(np.median(region_depth)) if len(region_depth) else np.nan


def _evaluate(task: _Task) -> CandidateSet:
    """:func:`evaluate_candidates` in three numba passes: sizes, rectangles, finish."""
    (centres, angles, region, depth, level, intrinsics, centroid_uv, gripper, config,
     px_per_m, centroid_z, clearance) = task  # fmt: skip
    n = len(centres)
    h, w = depth.shape
    depth32 = np.ascontiguousarray(depth, np.float32)
    z0 = _centre_depths(centres, depth32)
    if not (z0 > 0).all():  # some centres lack depth: use the region's median
        z0 = np.where(z0 > 0, z0, _region_median_depth(region, depth))
    perspective = px_per_m is None
    fx, fy = intrinsics.fx, intrinsics.fy
    scale = np.nan if px_per_m is None else float(px_per_m)
    sizes = np.array([gripper.max_opening_m, gripper.finger_width_m,
                      gripper.finger_thickness_m, config.finger_margin_m])  # fmt: skip
    # A tiny depth makes the sizes overflow. A rectangle longer than the image's
    # perimeter reaches outside it from any centre: the cap makes no invalid candidate
    # valid.
    cap = 2.0 * (h + w)
    angles, reason, along, across, length_px, breadth_px, thick_px, margin_px = _sizes(
        angles, z0, perspective, fx, fy, scale, sizes, cap
    )
    # a few candidates cost less than starting the threads
    test = _test_rectangles if n >= _PARALLEL_MIN else _test_rectangles_serial
    level32 = np.ascontiguousarray(level, np.float32)
    adaptive = config.finger_placement == "adaptive"
    region = np.ascontiguousarray(region, dtype=np.bool_)
    reason, run_lo, run_hi, surface_z, grasp_depth, block = test(
        centres, angles, reason, z0, length_px, breadth_px, thick_px, margin_px,
        region, depth32, level32, adaptive, clearance, centroid_z,
    )  # fmt: skip
    palm = np.array([gripper.palm_length_m / 2, gripper.palm_width_m / 2,
                     gripper.finger_length_m])  # fmt: skip
    centres, run_lo, run_hi, needed_px, opening_m, dist, block_level = _finish(
        centres, angles, reason, along, across, length_px, margin_px, run_lo, run_hi,
        surface_z, block, region, level32, adaptive, config.palm_check, palm,
        perspective, fx, fy, scale, float(centroid_uv[0]), float(centroid_uv[1]),
    )  # fmt: skip
    return CandidateSet(
        centres, angles, length_px, breadth_px, needed_px, opening_m, surface_z, grasp_depth,
        reason, dist, run_lo, run_hi, block_level,
    )  # fmt: skip


@nb.njit(cache=True, nogil=True, inline="always")
def _nearest_index(x, n):  # pragma: no cover
    """Index of the pixel nearest coordinate ``x``, clipped to ``[0, n)``."""
    return np.int64(min(max(np.rint(x), 0.0), n - 1.0))


@nb.njit(cache=True, nogil=True, inline="always")
def _minimum(x, y):  # pragma: no cover
    """``np.minimum``: NaN when either is NaN."""
    if np.isnan(x) or np.isnan(y):
        return np.nan
    return x if x <= y else y


@nb.njit(cache=True, nogil=True, inline="always")
def _focal_along(fx, fy, angle):  # pragma: no cover
    return np.hypot(fx * np.cos(angle), fy * np.sin(angle))


@nb.njit(cache=True, nogil=True)
def _centre_depths(centres, depth):  # pragma: no cover
    """The depth (float64) at the pixel nearest each centre."""
    h, w = depth.shape
    z0 = np.empty(centres.shape[0])
    for i in range(centres.shape[0]):
        r = _nearest_index(centres[i, 1], h)
        c = _nearest_index(centres[i, 0], w)
        z0[i] = depth[r, c]
    return z0


@nb.njit(cache=True, nogil=True)
def _sizes(angles_in, z0, perspective, fx, fy, px_per_m, sizes, cap):  # pragma: no cover
    """Degenerate fits and missing depth, and each candidate's scale (px per metre
    along and across its closing line) and rectangle in pixels: ``sizes`` holds the
    opening, finger width, finger thickness and finger margin in metres."""
    n = angles_in.shape[0]
    angles = angles_in.copy()
    reason = np.zeros(n, dtype=np.int8)
    along = np.empty(n)
    across = np.empty(n)
    length = np.empty(n)
    breadth = np.empty(n)
    thick = np.empty(n)
    margin = np.empty(n)
    for i in range(n):
        if not np.isfinite(angles[i]):
            angles[i] = 0.0
            reason[i] = _DEGENERATE
        z = z0[i]
        if perspective:
            along[i] = _focal_along(fx, fy, angles[i]) / z
            across[i] = _focal_along(fx, fy, angles[i] + np.pi / 2) / z
        else:
            along[i] = px_per_m if np.isfinite(z) else np.nan
            across[i] = along[i]
        length[i] = _minimum(sizes[0] * along[i], cap)
        breadth[i] = _minimum(sizes[1] * across[i], cap)
        thick[i] = _minimum(sizes[2] * along[i], cap)
        margin[i] = _minimum(sizes[3] * along[i], cap)
        if not np.isfinite(z):
            if reason[i] == 0:
                reason[i] = _NO_DEPTH
            length[i] = breadth[i] = thick[i] = margin[i] = 0.0
    return angles, reason, along, across, length, breadth, thick, margin


@nb.njit(cache=True, nogil=True)
def _finish(
    centres_in, angles, reason, along, across, length_px, margin_px, run_lo_in, run_hi_in,
    surface_z, block, region, level, adaptive, palm_check, palm, perspective, fx, fy,
    px_per_m, centroid_u, centroid_v,
):  # pragma: no cover  # fmt: skip
    """After the rectangle test: the adaptive fingers' centre and opening, the palm
    test, the opening in metres and the distance to the centroid. ``palm`` holds the
    palm's half length and half width and the finger length, in metres."""
    n = centres_in.shape[0]
    h, w = region.shape
    centres = centres_in.copy()
    run_lo = run_lo_in.copy()
    run_hi = run_hi_in.copy()
    needed = np.empty(n)
    for i in range(n):
        if adaptive:
            needed[i] = _minimum(run_hi[i] - run_lo[i] + 2 * margin_px[i], length_px[i])
            shift = (run_lo[i] + run_hi[i]) / 2
            run_lo[i] = run_lo[i] - shift
            run_hi[i] = run_hi[i] - shift
            centres[i, 0] = centres_in[i, 0] + shift * np.cos(angles[i])
            centres[i, 1] = centres_in[i, 1] + shift * np.sin(angles[i])
            # Re-centred across a gap (the two arms of a U): the fingers would close on
            # nothing in the middle. The centre must stay on the object.
            r = _nearest_index(centres[i, 1], h)
            c = _nearest_index(centres[i, 0], w)
            if reason[i] == 0 and not region[r, c]:
                reason[i] = _CENTER_OFF
        else:  # the fingers were tested at the rectangle's ends: the hand must open that far
            needed[i] = length_px[i]
    if palm_check:
        tested = np.flatnonzero(reason == 0)
        palm_level = block - palm[2]
        blocked = _palm_blocked(
            centres, angles, tested, palm[0] * along, palm[1] * across, palm_level, level
        )
        for i in range(n):
            if blocked[i]:
                reason[i] = _PALM
    opening = np.empty(n)
    dist = np.empty(n)
    block_level = np.empty(n)
    for i in range(n):
        if perspective:
            opening[i] = needed[i] * surface_z[i] / _focal_along(fx, fy, angles[i])
        else:
            opening[i] = needed[i] / px_per_m
        dist[i] = np.hypot(centres[i, 0] - centroid_u, centres[i, 1] - centroid_v)
        block_level[i] = block[i] if reason[i] == 0 else np.nan
    return centres, run_lo, run_hi, needed, opening, dist, block_level


def _evaluate_reference(task: _Task) -> CandidateSet:
    """:func:`evaluate_candidates` with NumPy, array by array: slow, plainly written."""
    (centres, angles, region, depth, level, intrinsics, centroid_uv, gripper, config,
     px_per_m, centroid_z, clearance) = task  # fmt: skip
    n = len(centres)
    h, w = depth.shape
    region = np.ascontiguousarray(region, dtype=np.bool_)
    depth, level = np.asarray(depth, np.float32), np.asarray(level, np.float32)
    reason = np.zeros(n, dtype=np.int8)
    degenerate = ~np.isfinite(angles)
    angles = np.where(degenerate, 0.0, angles)
    reason[degenerate] = REASONS.index("degenerate_fit")

    ci, cj = _nearest_pixels(centres, h, w)
    z0 = depth[ci, cj].astype(np.float64)
    if not (z0 > 0).all():  # some centres lack depth: use the region's median
        z0 = np.where(z0 > 0, z0, _region_median_depth(region, depth))

    if px_per_m is None:
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            along = focal_along(intrinsics, angles) / z0  # px per metre at each candidate
            across = focal_along(intrinsics, angles + np.pi / 2) / z0
    else:
        along = across = np.where(np.isfinite(z0), px_per_m, np.nan)
    with np.errstate(over="ignore", invalid="ignore"):
        length_px = gripper.max_opening_m * along
        breadth_px = gripper.finger_width_m * across
        thick_px = gripper.finger_thickness_m * along
        margin_px = config.finger_margin_m * along
    cap = 2.0 * (h + w)
    length_px, breadth_px, thick_px, margin_px = (
        np.minimum(x, cap) for x in (length_px, breadth_px, thick_px, margin_px)
    )
    no_depth = ~np.isfinite(z0)
    reason[(reason == 0) & no_depth] = REASONS.index("no_depth")
    length_px = np.where(no_depth, 0.0, length_px)
    breadth_px = np.where(no_depth, 0.0, breadth_px)
    thick_px = np.where(no_depth, 0.0, thick_px)
    margin_px = np.where(no_depth, 0.0, margin_px)

    reason, run_lo, run_hi, surface_z, grasp_depth, block = _test_rectangles_reference(
        centres, angles, reason, z0, length_px, breadth_px, thick_px, margin_px,
        region, depth, level, config.finger_placement == "adaptive", clearance, centroid_z,
    )  # fmt: skip

    if config.finger_placement == "adaptive":
        needed_px = np.minimum(run_hi - run_lo + 2 * margin_px, length_px)
        shift = (run_lo + run_hi) / 2
        run_lo, run_hi = run_lo - shift, run_hi - shift
        centres = np.column_stack(
            [centres[:, 0] + shift * np.cos(angles), centres[:, 1] + shift * np.sin(angles)]
        )
        ri, rj = _nearest_pixels(centres, h, w)
        reason[(reason == 0) & ~region[ri, rj]] = _CENTER_OFF
    else:
        needed_px = length_px.copy()
    if config.palm_check:
        palm = _palm_blocked_reference(
            centres, angles, np.flatnonzero(reason == 0), gripper.palm_length_m / 2 * along,
            gripper.palm_width_m / 2 * across, block - gripper.finger_length_m, level,
        )  # fmt: skip
        reason[palm] = REASONS.index("palm_collision")
    if px_per_m is None:
        with np.errstate(invalid="ignore"):
            opening_m = needed_px * surface_z / focal_along(intrinsics, angles)
    else:
        opening_m = needed_px / px_per_m
    dist = np.hypot(centres[:, 0] - centroid_uv[0], centres[:, 1] - centroid_uv[1])
    block_level = np.where(reason == 0, block, np.nan)
    return CandidateSet(
        centres, angles, length_px, breadth_px, needed_px, opening_m, surface_z, grasp_depth,
        reason, dist, run_lo, run_hi, block_level,
    )  # fmt: skip


def _test_rectangles_reference(
    centres, angles, reason, z0, length_px, breadth_px, thick_px, margin_px,
    region, depth, level, adaptive, clearance, centroid_z,
):  # fmt: skip
    """Vectorized numpy version of :func:`_test_rectangles`: slow, plainly written."""
    reason = reason.copy()
    n = len(centres)
    h, w = depth.shape
    # One-pixel sample grid: t along the closing direction, s across it.
    # Runs longer than L are too wide; fingers reach at most L + thickness from the centre.
    half_t = int(np.ceil(np.max(length_px + thick_px, initial=0.0))) + 1
    half_s = int(np.ceil(np.max(breadth_px, initial=0.0) / 2))
    t = np.arange(-half_t, half_t + 1, dtype=np.float64)
    s = np.arange(-half_s, half_s + 1, dtype=np.float64)
    cos_a = np.cos(angles)[:, None, None]
    sin_a = np.sin(angles)[:, None, None]
    su = centres[:, 0, None, None] + t[None, :, None] * cos_a - s[None, None, :] * sin_a
    sv = centres[:, 1, None, None] + t[None, :, None] * sin_a + s[None, None, :] * cos_a
    iu = np.rint(su).astype(np.int64)
    iv = np.rint(sv).astype(np.int64)
    in_image = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    iu_c = np.clip(iu, 0, w - 1)
    iv_c = np.clip(iv, 0, h - 1)
    across = np.abs(s)[None, None, :] <= breadth_px[:, None, None] / 2
    on_object = region[iv_c, iu_c] & in_image & across
    sample_depth = np.where(in_image, depth[iv_c, iu_c], 0.0).astype(np.float64)
    sample_level = np.where(in_image, level[iv_c, iu_c], 0.0).astype(np.float64)

    centre_idx = half_t
    occupied = on_object.any(axis=2)
    reason[(reason == 0) & ~occupied[:, centre_idx]] = REASONS.index("center_off_object")
    n_left, n_right = _run_lengths(occupied, centre_idx)
    run_lo = -(n_left - 1).astype(np.float64)  # first and last t of the run, in px
    run_hi = (n_right - 1).astype(np.float64)

    half_len = length_px / 2
    if adaptive:
        inner_lo = run_lo - margin_px
        inner_hi = run_hi + margin_px
        outer_lo = inner_lo - thick_px
        outer_hi = inner_hi + thick_px
        too_wide = (inner_hi - inner_lo) > length_px + 1e-9  # inner faces at most open
    else:
        outer_lo, outer_hi = -half_len, half_len
        inner_lo, inner_hi = -half_len + thick_px, half_len - thick_px
        too_wide = (run_lo < inner_lo) | (run_hi > inner_hi)
    reason[(reason == 0) & too_wide] = REASONS.index("object_wider_than_opening")

    tt = t[None, :]
    finger_t = ((tt >= outer_lo[:, None]) & (tt < inner_lo[:, None])) | (
        (tt > inner_hi[:, None]) & (tt <= outer_hi[:, None])
    )
    finger = finger_t[:, :, None] & across
    finger_in = finger & in_image
    left_t = tt < 0
    left_in = (finger_in & left_t[:, :, None]).any(axis=(1, 2))
    right_in = (finger_in & ~left_t[:, :, None]).any(axis=(1, 2))
    reason[(reason == 0) & ~(left_in & right_in)] = REASONS.index("outside_image")

    between = ((tt >= run_lo[:, None]) & (tt <= run_hi[:, None]))[:, :, None] & on_object
    surface = np.where(between & (sample_depth > 0), sample_depth, np.inf)
    surface_z = surface.reshape(n, -1).min(axis=1) if n else np.zeros(0)
    surface_z = np.where(np.isfinite(surface_z), surface_z, z0)
    top = np.where(between & (sample_level > 0), sample_level, np.inf)
    top_level = top.reshape(n, -1).min(axis=1) if n else np.zeros(0)
    ref_z = top_level if np.isnan(centroid_z) else np.full(n, centroid_z)
    finger_valid = finger_in & (sample_level > 0)
    floor_depth = np.where(finger_valid, sample_level, -np.inf)
    floor_left = floor_depth[:, (t < 0)].reshape(n, -1).max(axis=1) if n else ref_z
    floor_right = floor_depth[:, (t >= 0)].reshape(n, -1).max(axis=1) if n else ref_z
    floor = np.minimum(floor_left, floor_right)
    room = floor - ref_z - clearance[2]
    # No valid pixel under a finger (a shadow): the floor is unknown, descend the least.
    clear = np.clip(room, clearance[0], clearance[1])
    # A thin object on the support, too low for the least clearance: the fingertips
    # stop just above what is under them.
    under = np.where(finger_valid, sample_level, np.inf)
    highest = under.reshape(n, -1).min(axis=1) if n else ref_z
    thin_clear = highest - ref_z - clearance[4]
    with np.errstate(invalid="ignore"):
        low = (highest <= ref_z + clear) & (room < clearance[0])
        thin = low & (floor >= clearance[5] - clearance[6])
        clear = np.where(thin & (thin_clear >= clearance[3]), thin_clear, clear)
    too_shallow = sample_level <= (ref_z + clear)[:, None, None]
    collision = (finger_valid & too_shallow).any(axis=(1, 2))
    reason[(reason == 0) & collision] = REASONS.index("finger_collision")
    return reason, run_lo, run_hi, surface_z, clear, ref_z + clear


_DEGENERATE = REASONS.index("degenerate_fit")
_NO_DEPTH = REASONS.index("no_depth")
_PALM = REASONS.index("palm_collision")
_CENTER_OFF = REASONS.index("center_off_object")
_TOO_WIDE = REASONS.index("object_wider_than_opening")
_OUTSIDE = REASONS.index("outside_image")
_COLLISION = REASONS.index("finger_collision")


@nb.njit(cache=True, inline="always")
def _sample_pixel(cu, cv, ca, sa, t, si):
    """Pixel ``(u, v)`` of the rectangle sample ``t`` px along and ``si`` px across."""
    return int(np.rint(cu + t * ca - si * sa)), int(np.rint(cv + t * sa + si * ca))


@nb.njit(cache=True, inline="always")
def _occupied(region, cu, cv, ca, sa, t, half_s, half_b):
    """Whether the object region crosses the rectangle's row at ``t`` (px along)."""
    h, w = region.shape
    for si in range(-half_s, half_s + 1):
        if abs(si) > half_b:
            continue
        uu, vv = _sample_pixel(cu, cv, ca, sa, t, si)
        if 0 <= uu < w and 0 <= vv < h and region[vv, uu]:
            return True
    return False


@nb.njit(cache=True, nogil=True)
def _palm_blocked(centres, angles, candidates, half_len_px, half_wid_px, palm_level, level):
    """Candidates whose hand body collides, as a mask over all candidates.

    For each index in ``candidates``, the one-pixel grid of the rectangle ``half_len_px``
    along the closing direction and ``half_wid_px`` across it, centred on the grasp, is
    searched for a cell with ``0 < level < palm_level``: higher than the palm's bottom.
    """
    h, w = level.shape
    blocked = np.zeros(centres.shape[0], dtype=np.bool_)
    for k in range(candidates.shape[0]):
        i = candidates[k]
        ca, sa = np.cos(angles[i]), np.sin(angles[i])
        cu, cv = centres[i, 0], centres[i, 1]
        reach_t = int(np.floor(half_len_px[i]))
        reach_s = int(np.floor(half_wid_px[i]))
        for ti in range(-reach_t, reach_t + 1):
            for si in range(-reach_s, reach_s + 1):
                uu, vv = _sample_pixel(cu, cv, ca, sa, float(ti), si)
                if 0 <= uu < w and 0 <= vv < h:
                    z = level[vv, uu]
                    if z > 0 and z < palm_level[i]:
                        blocked[i] = True
                        break
            if blocked[i]:
                break
    return blocked


def _palm_blocked_reference(
    centres, angles, candidates, half_len_px, half_wid_px, palm_level, level
):  # fmt: skip
    """Plain numpy version of :func:`_palm_blocked`, for tests."""
    h, w = level.shape
    blocked = np.zeros(len(centres), dtype=bool)
    for i in candidates:
        t = np.arange(-np.floor(half_len_px[i]), np.floor(half_len_px[i]) + 1)
        s = np.arange(-np.floor(half_wid_px[i]), np.floor(half_wid_px[i]) + 1)
        tt, ss = np.meshgrid(t, s, indexing="ij")
        ca, sa = np.cos(angles[i]), np.sin(angles[i])
        u = np.rint(centres[i, 0] + tt * ca - ss * sa).astype(np.int64)
        v = np.rint(centres[i, 1] + tt * sa + ss * ca).astype(np.int64)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        z = level[v[inside], u[inside]]
        blocked[i] = bool(np.any((z > 0) & (z < palm_level[i])))
    return blocked


_PARALLEL_MIN = 256  # candidates from which the rectangle test runs on every thread


@nb.njit(cache=True, nogil=True, parallel=True)
def _test_rectangles(
    centres, angles, reason_in, z0, length_px, breadth_px, thick_px, margin_px,
    region, depth, level, adaptive, clearance, centroid_z,
):  # fmt: skip
    """Test each candidate's rectangle on a one-pixel grid (t along, s across).

    ``clearance`` is ``(min, max, floor_margin, thin_least, thin_margin, support_level,
    support_band)`` in metres: the fingers must clear the top by ``clip(floor - top -
    floor_margin, min, max)``, where ``floor`` is the shallower of the two finger
    regions' deepest pixels. Where a finger then collides, that room is under ``min``
    and the floor is the support (within the band of its level), by ``highest - top -
    thin_margin`` instead, ``highest`` the finger regions' shallowest pixel, if that is
    at least ``thin_least`` (a NaN level or least: never).

    Returns ``(reason, run_lo, run_hi, surface_z, clearance_used, block_level)``: the
    first rejection reason, the object run along the closing line (first and last t,
    px), the top's z-depth, the clearance each candidate was tested with, and the level
    at or below which a finger cell collides. A candidate rejected before its fingers
    are tested keeps its centre's depth as its top.
    """
    n = centres.shape[0]
    h, w = depth.shape
    reason = reason_in.copy()
    run_lo = np.zeros(n)
    run_hi = np.zeros(n)
    surface_z = z0.copy()
    used = np.full(n, clearance[1])
    block = np.full(n, np.nan)
    center_off = _CENTER_OFF
    too_wide = _TOO_WIDE
    outside = _OUTSIDE
    collision = _COLLISION
    for i in nb.prange(n):
        if reason[i] != 0:
            continue
        half_t = int(np.ceil(length_px[i] + thick_px[i])) + 1
        half_s = int(np.ceil(breadth_px[i] / 2))
        ca, sa = np.cos(angles[i]), np.sin(angles[i])
        cu, cv = centres[i, 0], centres[i, 1]
        half_b = breadth_px[i] / 2
        # Scan the object run outwards from the centre only as far as it goes.
        n_right = 0
        while n_right <= half_t and _occupied(region, cu, cv, ca, sa, n_right, half_s, half_b):
            n_right += 1
        n_left = 0
        while n_left <= half_t and _occupied(region, cu, cv, ca, sa, -n_left, half_s, half_b):
            n_left += 1
        if n_right == 0:
            reason[i] = center_off
        lo = -(n_left - 1.0)
        hi = n_right - 1.0
        run_lo[i] = lo
        run_hi[i] = hi
        if adaptive:
            inner_lo = lo - margin_px[i]
            inner_hi = hi + margin_px[i]
            outer_lo = inner_lo - thick_px[i]
            outer_hi = inner_hi + thick_px[i]
            wide = (inner_hi - inner_lo) > length_px[i] + 1e-9
        else:
            outer_lo = -length_px[i] / 2
            outer_hi = length_px[i] / 2
            inner_lo = outer_lo + thick_px[i]
            inner_hi = outer_hi - thick_px[i]
            wide = lo < inner_lo or hi > inner_hi
        if reason[i] == 0 and wide:
            reason[i] = too_wide
        if reason[i] != 0:
            continue  # rejected already: its top stays the centre's depth
        top = np.inf
        top_level = np.inf
        left_in = False
        right_in = False
        floor_l = -np.inf
        floor_r = -np.inf
        lowest = np.inf  # the smallest level of a finger sample: the one nearest a collision
        ref = centroid_z
        t_first = max(-half_t, int(np.floor(min(outer_lo, lo))))
        t_last = min(half_t, int(np.ceil(max(outer_hi, hi))))
        for ti in range(t_first, t_last + 1):
            t = float(ti)
            in_finger = (outer_lo <= t < inner_lo) or (inner_hi < t <= outer_hi)
            between = lo <= t <= hi
            if not (in_finger or between):
                continue
            for si in range(-half_s, half_s + 1):
                if abs(si) > breadth_px[i] / 2:
                    continue
                uu, vv = _sample_pixel(cu, cv, ca, sa, t, si)
                if not (0 <= uu < w and 0 <= vv < h):
                    continue
                zd = depth[vv, uu]
                if between and region[vv, uu] and zd > 0 and zd < top:
                    top = zd
                z = level[vv, uu]
                if between and region[vv, uu] and z > 0 and z < top_level:
                    top_level = z
                if in_finger:
                    if t < 0:
                        left_in = True
                        if z > 0:
                            floor_l = max(floor_l, z)
                    else:
                        right_in = True
                        if z > 0:
                            floor_r = max(floor_r, z)
                    if z > 0:
                        lowest = min(lowest, z)
        if np.isfinite(top):
            surface_z[i] = top
        if np.isnan(ref):
            ref = top_level
        if reason[i] != 0:
            continue
        if not (left_in and right_in):
            reason[i] = outside
            continue
        floor = min(floor_l, floor_r)
        room = floor - ref - clearance[2]
        # No valid pixel under a finger (a shadow): the floor is unknown, descend the least.
        clear = (
            clearance[0] if not np.isfinite(room) else min(max(room, clearance[0]), clearance[1])
        )
        # A thin object on the support, too low for the least clearance: the fingertips
        # stop just above what is under them.
        low = lowest <= ref + clear and room < clearance[0]
        if low and floor >= clearance[5] - clearance[6]:
            thin = lowest - ref - clearance[4]
            if thin >= clearance[3]:
                clear = thin
        used[i] = clear
        block[i] = ref + clear
        if lowest <= ref + clear:  # a finger sample is occupied at the fingers' depth
            reason[i] = collision
    return reason, run_lo, run_hi, surface_z, used, block


# The same kernel on one thread (``prange`` runs as ``range``).
_test_rectangles_serial = nb.njit(cache=True, nogil=True)(_test_rectangles.py_func)


def finger_pixels(
    cands: CandidateSet,
    i: int,
    gripper: GripperConfig,
    config: SelectionConfig,
    shape: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)`` of the samples under candidate ``i``'s two finger regions that
    lie inside an image of ``shape``: the one-pixel grid the selection tested them on
    (along the closing line from the object run's first sample, across within the
    finger's breadth)."""
    px_per_m = cands.length_px[i] / gripper.max_opening_m
    thick = gripper.finger_thickness_m * px_per_m
    lo, hi = float(cands.run_lo_px[i]), float(cands.run_hi_px[i])
    if config.finger_placement == "adaptive":
        inner_lo = lo - config.finger_margin_m * px_per_m
        inner_hi = hi + config.finger_margin_m * px_per_m
        outer_lo, outer_hi = inner_lo - thick, inner_hi + thick
    else:
        outer_lo, outer_hi = -cands.length_px[i] / 2, cands.length_px[i] / 2
        inner_lo, inner_hi = outer_lo + thick, outer_hi - thick
    # The tested grid steps from the run's first sample, which the re-centring kept.
    t = lo + np.arange(np.floor(outer_lo - lo), np.ceil(outer_hi - lo) + 1)
    t = t[((t >= outer_lo) & (t < inner_lo)) | ((t > inner_hi) & (t <= outer_hi))]
    half_b = cands.breadth_px[i] / 2
    s = np.arange(-np.floor(half_b), np.floor(half_b) + 1)
    angle = float(cands.angles_rad[i])
    ca, sa = np.cos(angle), np.sin(angle)
    cu, cv = (float(x) for x in cands.centres_uv[i])
    cols = np.rint(cu + t[:, None] * ca - s[None, :] * sa).astype(np.int64).ravel()
    rows = np.rint(cv + t[:, None] * sa + s[None, :] * ca).astype(np.int64).ravel()
    inside = (rows >= 0) & (rows < shape[0]) & (cols >= 0) & (cols < shape[1])
    return rows[inside], cols[inside]


def joined_candidates(first: CandidateSet, second: CandidateSet) -> CandidateSet:
    """The candidates of ``first`` followed by those of ``second``."""
    return CandidateSet(*(np.concatenate([a, b]) for a, b in zip(first, second)))


def inside_workspace(cands: CandidateSet, workspace: np.ndarray | None) -> CandidateSet:
    """``cands`` with every valid candidate whose centre's cell ``(row, col)`` lies outside
    ``workspace`` (or outside the grid) rejected as ``outside_workspace``: an object may
    reach beyond the workspace's edge, its grasp may not. None keeps them all."""
    if workspace is None or not len(cands.reason):
        return cands
    rows, cols = workspace.shape
    c = np.rint(cands.centres_uv[:, 0]).astype(np.int64)
    r = np.rint(cands.centres_uv[:, 1]).astype(np.int64)
    on_grid = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    inside = np.zeros(len(r), dtype=bool)
    inside[on_grid] = workspace[r[on_grid], c[on_grid]]
    reason = cands.reason.copy()
    reason[(reason == 0) & ~inside] = REASONS.index("outside_workspace")
    return cands._replace(reason=reason)
