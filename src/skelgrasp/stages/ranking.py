"""Stage 9, ranking: which valid candidate of an object wins (ours; the paper takes the
one nearest the centroid).

The paper takes the valid candidate nearest the region's centroid (Sec. III-D). That
is no measure of holding: on an L, T or U shape the valid candidate nearest the
centroid often closes along an arm at almost the full opening, and the fingers meet
the outline at an angle. ``RankingConfig.method="geometric"`` (default) scores every
valid candidate from measured geometry instead; ``"paper"`` keeps the paper's rule.

Terms, per valid candidate (all in :class:`RankingTerms`; NaN for invalid ones):

``antipodality_rad``
    The larger of the two angles between a contact's outline normal and the closing
    line. A contact is where the closing line leaves the object run on either side;
    its normal is the gradient of the Gaussian-blurred region mask, summed over the
    finger's breadth there (bilinear samples). 0 = both fingers press square on.
``width_fraction``
    The object's width along the closing line (the run, one sample wide per pixel)
    over the gripper's maximum opening.
``centroid_distance_m``
    Distance from the region's centroid (a centre-of-mass proxy) to the segment
    between the two contacts: 0 when the fingers close across the centroid.
``free_margin_m``
    Free space beyond each finger's outer face, along the closing line, over the
    finger's breadth, until a cell would block the finger (the candidate's own
    clearance test); the smaller side, searched up to ``free_margin_scale_m``.
``skeleton_angle_rad``
    Angle between the closing direction and the normal of the local skeleton line
    (total least squares over the skeleton pixels within ``CandidateConfig.fit_radius_px``
    beyond the nearest one, around the grasp centre). Near 0 for skeleton candidates by
    construction; it tells the principal-axis candidates across a bend from those
    along an arm.

Each term becomes a cost in [0, 1] (see :class:`~skelgrasp.config.RankingConfig`), and
``score = 1 - sum_k w_k c_k / sum_k w_k``: 1 is a perfect grasp. Ties go to the
nearer centroid, then to the narrower opening, then to the lower index.

Pixels are converted to metres with the candidate's own scale, ``length_px /
max_opening_m`` (the height map's cells, or ``f / z`` in the camera image).

Which object goes first (:func:`object_order`): the paper starts with the object nearest
the camera. In clutter that object is often one whose best grasp is poor (a T lying
across a mug, a box graspable only across a corner), and such grasps slip. Objects whose
best grasp scores at least ``RankingConfig.confident_score`` are offered first, the
others after them, each group nearest first; the paper's rule keeps the nearest-first
order.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import cv2
import numba as nb
import numpy as np

from ..config import (
    RANKING_TERMS,
    CandidateConfig,
    DetectorConfig,
    GripperConfig,
    RankingConfig,
    SelectionConfig,
)
from ..result import Grasp, ObjectRegion
from .candidates import tls_scalar, wrap_angle, wrap_scalar
from .selection import CandidateSet

__all__ = ["RankingTerms", "object_order", "rank_order", "ranking_record", "ranking_terms"]


class RankingTerms(NamedTuple):
    """The ranking terms and score of every candidate of one object, (N,) float64 each;
    NaN where the candidate is invalid. Units are in the names (see the module)."""

    antipodality_rad: np.ndarray
    width_fraction: np.ndarray
    centroid_distance_m: np.ndarray
    free_margin_m: np.ndarray
    skeleton_angle_rad: np.ndarray
    score: np.ndarray


def _costs(terms: dict[str, np.ndarray], config: RankingConfig) -> dict[str, np.ndarray]:
    """Each term as a cost in [0, 1]."""
    margin = np.minimum(terms["free_margin_m"] / config.free_margin_scale_m, 1.0)
    return {
        "antipodality_rad": np.minimum(
            terms["antipodality_rad"] / config.antipodality_scale_rad, 1
        ),
        "width_fraction": np.minimum(terms["width_fraction"] / config.width_scale, 1.0),
        "centroid_distance_m": np.minimum(
            terms["centroid_distance_m"] / config.centroid_scale_m, 1
        ),
        "free_margin_m": 1.0 - margin,
        "skeleton_angle_rad": np.minimum(
            terms["skeleton_angle_rad"] / config.skeleton_scale_rad, 1
        ),
    }


def score_terms(terms: dict[str, np.ndarray], config: RankingConfig) -> np.ndarray:
    """``1 - sum_k w_k c_k / sum_k w_k`` of the normalised costs ``c_k``."""
    costs = _costs(terms, config)
    weights = dict(config.weights)
    total = sum(weights[t] for t in RANKING_TERMS)
    first, *rest = RANKING_TERMS
    weighted = weights[first] * costs[first]
    for t in rest:  # in order, as np.sum over the stacked terms adds them
        weighted = weighted + weights[t] * costs[t]
    return np.asarray(1.0 - weighted / total, dtype=np.float64)


def _breadth_offsets(breadth_px: float) -> np.ndarray:
    """Across-samples of a finger, as the rectangle test takes them."""
    half = int(np.ceil(breadth_px / 2))
    s = np.arange(-half, half + 1, dtype=np.float64)
    return s[np.abs(s) <= breadth_px / 2]


@nb.njit(cache=True, inline="always")
def _gradient_at(image, row, col, axis):  # pragma: no cover
    """``np.gradient(image, axis=axis)[row, col]``: central differences, one-sided at
    the ends; ``image`` has at least 2 samples along ``axis``."""
    n = image.shape[axis]
    k = row if axis == 0 else col
    lo = k - 1 if k > 0 else k
    hi = k + 1 if k < n - 1 else k
    if axis == 0:
        a, b = image[lo, col], image[hi, col]
    else:
        a, b = image[row, lo], image[row, hi]
    return (b - a) / 2.0 if 0 < k < n - 1 else b - a


def _crop_box(region: np.ndarray, skeleton: np.ndarray, pad: int) -> tuple[int, int, int, int]:
    """``(row0, row1, col0, col1)``: the region's and skeleton's box plus ``pad``."""
    c, r, w, h = cv2.boundingRect((region | skeleton).view(np.uint8))
    rows, cols = region.shape
    if w == 0:
        return 0, rows, 0, cols
    return max(r - pad, 0), min(r + h + pad, rows), max(c - pad, 0), min(c + w + pad, cols)


def ranking_terms(
    cands: CandidateSet,
    *,
    region: np.ndarray,
    skeleton: np.ndarray,
    level: np.ndarray,
    centroid_uv: tuple[float, float],
    gripper: GripperConfig = GripperConfig(),
    selection: SelectionConfig = SelectionConfig(),
    candidates: CandidateConfig = CandidateConfig(),
    config: RankingConfig = RankingConfig(),
) -> RankingTerms:
    """Measure the ranking terms of every valid candidate of one object.

    Parameters
    ----------
    cands : CandidateSet
        The object's evaluated candidates.
    region, skeleton : (H, W) bool
        The object's region and skeleton, on the candidates' grid.
    level : (H, W) float
        What the finger test compared with ``cands.block_level`` (depth-like, 0 where
        unknown).
    centroid_uv : (float, float)
    gripper, selection, candidates, config
        The settings the candidates were made and tested with, and the ranking's.
    """
    idx = np.flatnonzero(cands.valid)
    if len(idx) == 0:
        nan = np.full(len(cands.reason), np.nan)
        return RankingTerms(*(nan.copy() for _ in range(len(RANKING_TERMS) + 1)))
    # The blur and the nearest-skeleton search need only the object's box.
    r0, r1, c0, c1 = _crop_box(region, skeleton, int(np.ceil(4 * config.normal_sigma_px)) + 2)
    # The blurred mask's gradient is the outline's normal (pointing into the object).
    crop = region[r0:r1, c0:c1].astype(np.float64)
    blurred = cv2.GaussianBlur(crop, (0, 0), config.normal_sigma_px)
    weights = dict(config.weights)
    scales = np.array([config.antipodality_scale_rad, config.width_scale,
                       config.centroid_scale_m, config.free_margin_scale_m,
                       config.skeleton_scale_rad])  # fmt: skip
    adaptive = selection.finger_placement == "adaptive"
    sizes = np.array([gripper.max_opening_m, gripper.finger_thickness_m,
                      selection.finger_margin_m if adaptive else np.nan])  # fmt: skip
    terms = _ranking_kernel(
        idx, cands.centres_uv, cands.angles_rad, cands.length_px, cands.breadth_px,
        cands.run_lo_px, cands.run_hi_px, cands.block_level, sizes,
        np.asarray(centroid_uv, dtype=np.float64), blurred, np.ascontiguousarray(level),
        c0, r0, np.ascontiguousarray(skeleton[r0:r1, c0:c1]), float(candidates.fit_radius_px),
        scales, np.array([weights[t] for t in RANKING_TERMS]),
        float(sum(weights[t] for t in RANKING_TERMS)),
    )  # fmt: skip
    return RankingTerms(*terms)


_FREE_MARGIN = RANKING_TERMS.index("free_margin_m")  # its cost is 1 - its normalised value


@nb.njit(cache=True, nogil=True)
def _ranking_kernel(
    idx, centres, angles, length, breadth, run_lo, run_hi, block_level, sizes, centroid,
    blurred, level, c0, r0, skeleton, fit_radius, scales, weights, total,
):  # pragma: no cover  # fmt: skip
    """:func:`ranking_terms` of the valid candidates ``idx``: each one's finger geometry,
    its terms (:func:`_terms_kernel`) and its score (:func:`score_terms`, in the same
    order of operations). ``sizes`` holds the maximum opening, the finger thickness and
    (NaN: fingers at the rectangle's ends) the adaptive fingers' margin, in metres.
    Returns the terms in ``RANKING_TERMS`` order and the score, NaN for the others."""
    m = idx.shape[0]
    along = np.empty(m)
    outer_lo = np.empty(m)
    outer_hi = np.empty(m)
    reach = np.empty(m)
    for k in range(m):
        i = idx[k]
        along[k] = length[i] / sizes[0]  # px per metre
        thick = sizes[1] * along[k]
        if np.isnan(sizes[2]):
            outer_lo[k], outer_hi[k] = -length[i] / 2, length[i] / 2
        else:
            margin = sizes[2] * along[k]
            outer_lo[k] = run_lo[i] - margin - thick
            outer_hi[k] = run_hi[i] + margin + thick
        reach[k] = np.ceil(scales[3] * along[k])
    rows, cols = np.nonzero(skeleton)
    terms = _terms_kernel(
        centres[idx], angles[idx], run_lo[idx], run_hi[idx], along, breadth[idx], outer_lo,
        outer_hi, reach, block_level[idx], centroid, blurred, level, float(c0), float(r0),
        rows.astype(np.float64), cols.astype(np.float64), fit_radius, sizes[0],
    )  # fmt: skip
    n = centres.shape[0]
    out = np.full((len(terms) + 1, n), np.nan)
    for k in range(m):
        i = idx[k]
        weighted = 0.0
        for t in range(len(terms)):
            out[t, i] = terms[t][k]
            cost = terms[t][k] / scales[t]
            if cost > 1.0:  # np.minimum(cost, 1): NaN stays NaN
                cost = 1.0
            if t == _FREE_MARGIN:  # more is better
                cost = 1.0 - cost
            weighted = weights[0] * cost if t == 0 else weighted + weights[t] * cost
        out[5, i] = 1.0 - weighted / total
    return out[0], out[1], out[2], out[3], out[4], out[5]


@nb.njit(cache=True, inline="always")
def _bilinear_gradient(image, u, v):  # pragma: no cover
    """``(d/du, d/dv)`` of ``image`` (:func:`_gradient_at`) at fractional ``(u, v)``,
    bilinear; 0 outside."""
    h, w = image.shape
    u0 = math.floor(u)
    v0 = math.floor(v)
    fu = u - u0
    fv = v - v0
    total_u = 0.0
    total_v = 0.0
    for du in range(2):
        for dv in range(2):
            uu = int(u0) + du
            vv = int(v0) + dv
            if 0 <= uu < w and 0 <= vv < h:
                wt = (fu if du else 1.0 - fu) * (fv if dv else 1.0 - fv)
                total_u += wt * _gradient_at(image, vv, uu, 1)
                total_v += wt * _gradient_at(image, vv, uu, 0)
    return total_u, total_v


@nb.njit(cache=True, nogil=True)
def _terms_kernel(
    centres, angles, run_lo, run_hi, along, breadth, outer_lo, outer_hi, reach, block,
    centroid, blurred, level, c0, r0, skel_rows, skel_cols, fit_radius, opening,
):  # pragma: no cover  # fmt: skip
    """The five terms of each candidate (see the module), one candidate at a time.
    The blurred region mask and the skeleton's pixels are in the object's crop, at
    ``(c0, r0)``."""
    m = centres.shape[0]
    anti = np.empty(m)
    width = np.empty(m)
    cdist = np.empty(m)
    free = np.empty(m)
    skel_angle = np.zeros(m)
    h, w = level.shape
    for i in range(m):
        cu, cv = centres[i, 0], centres[i, 1]
        du, dv = math.cos(angles[i]), math.sin(angles[i])
        eu, ev = -dv, du
        half = int(math.ceil(breadth[i] / 2))
        # Antipodality: the outline normal summed over the finger's breadth at each contact.
        worst = 0.0
        for side in range(2):
            t = run_hi[i] + 0.5 if side == 0 else run_lo[i] - 0.5
            nu = 0.0
            nv = 0.0
            for si in range(-half, half + 1):
                s = float(si)
                if abs(s) > breadth[i] / 2:
                    continue
                u = cu + t * du + s * eu - c0
                v = cv + t * dv + s * ev - r0
                gu, gv = _bilinear_gradient(blurred, u, v)
                nu += gu
                nv += gv
            # The angle between the normal's line and the closing line; atan2 stays
            # exact near 0, where acos of the cosine would not.
            if math.hypot(nu, nv) > 1e-9:
                angle = math.atan2(abs(nu * dv - nv * du), abs(nu * du + nv * dv))
            else:
                angle = math.pi / 2
            worst = max(worst, angle)
        anti[i] = worst
        width[i] = (run_hi[i] - run_lo[i] + 1.0) / along[i] / opening
        # Centroid to the segment between the contacts.
        ru, rv = centroid[0] - cu, centroid[1] - cv
        tp = min(max(ru * du + rv * dv, run_lo[i] - 0.5), run_hi[i] + 0.5)
        cdist[i] = math.hypot(ru - tp * du, rv - tp * dv) / along[i]
        # Free space beyond each finger's outer face, the smaller side.
        smaller = reach[i]
        for side in range(2):
            face = outer_hi[i] if side == 0 else outer_lo[i]
            sign = 1.0 if side == 0 else -1.0
            k = 1
            while k <= reach[i]:
                t = face + sign * k
                hit = False
                for si in range(-half, half + 1):
                    s = float(si)
                    if abs(s) > breadth[i] / 2:
                        continue
                    iu = int(np.rint(cu + t * du + s * eu))
                    iv = int(np.rint(cv + t * dv + s * ev))
                    if 0 <= iu < w and 0 <= iv < h:
                        z = level[iv, iu]
                        if z > 0 and z <= block[i]:
                            hit = True
                            break
                if hit:
                    break
                k += 1
            smaller = min(smaller, k - 1.0)
        free[i] = smaller / along[i]
        # The local skeleton line around the skeleton pixel nearest the centre.
        p = skel_rows.shape[0]
        if p == 0:
            continue
        ku, kv = cu - c0, cv - r0
        # The skeleton's pixels are in raster order: search outwards from the centre's
        # row, each way until the row alone is farther than the nearest pixel so far.
        nearest = np.inf
        start = np.searchsorted(skel_rows, kv)
        for step in (1, -1):
            j = start if step == 1 else start - 1
            while 0 <= j < p and abs(skel_rows[j] - kv) <= nearest:
                nearest = min(nearest, math.hypot(skel_cols[j] - ku, skel_rows[j] - kv))
                j += step
        # Central sums of squares in one pass, as candidates._moments_kernel forms them
        # (offsets from the centre keep the sums small), over the rows within reach.
        reach_fit = nearest + fit_radius
        first = np.searchsorted(skel_rows, kv - reach_fit)
        last = np.searchsorted(skel_rows, kv + reach_fit, side="right")
        cnt = su = sv = quu = qvv = quv = 0.0
        for j in range(first, last):
            a = skel_cols[j] - ku
            b = skel_rows[j] - kv
            if math.hypot(a, b) <= reach_fit:
                cnt += 1.0
                su += a
                sv += b
                quu += a * a
                qvv += b * b
                quv += a * b
        suu = quu - su * su / cnt
        svv = qvv - sv * sv / cnt
        suv = quv - su * sv / cnt
        line = tls_scalar(suu, svv, suv)
        skel_angle[i] = abs(wrap_scalar(angles[i] - (line + math.pi / 2)))
    return anti, width, cdist, free, skel_angle


def rank_order(cands: CandidateSet, terms: RankingTerms | None, *, opening_weight: float,
               config: RankingConfig, without_axis: bool = False) -> np.ndarray:  # fmt: skip
    """Indices of the valid candidates, best first, by ``config.method``. On an object
    ``without_axis`` (round: :func:`~.candidates.roundness`) the first is the one steady
    under noise (:func:`steady_choice`) when ``config.tie_score`` is positive."""
    if config.method == "paper" or terms is None:
        return cands.ranking(opening_weight)
    idx = np.flatnonzero(cands.valid)
    # Rounded, so that float noise in the score cannot reorder equal candidates.
    score = np.round(terms.score[idx], 9)
    keys = (idx, cands.opening_px[idx], np.round(cands.centroid_distance_px[idx], 9), -score)
    order = idx[np.lexsort(keys)]
    if without_axis and config.tie_score > 0 and len(order) > 1:
        first = steady_choice(order, terms, cands.angles_rad, config)
        order = np.concatenate([[first], order[order != first]])
    return order


def steady_choice(order: np.ndarray, terms: RankingTerms, angles_rad: np.ndarray,
                  config: RankingConfig) -> int:  # fmt: skip
    """The candidate that wins on an object without an axis (a ball, a can standing),
    among those scoring within ``config.tie_score`` of the best (``order`` holds the
    valid candidates, best first).

    Every closing direction holds such an object alike, and sensor noise reorders their
    scores frame by frame; the choice among them is made by geometry that noise hardly
    moves instead: the least ``centroid_distance_m / centroid_scale_m`` plus the closing
    angle from the grid's column axis over pi / 2. Ties go to the better-ranked one."""
    best = terms.score[order[0]]
    tied = order[np.round(terms.score[order], 9) >= np.round(best - config.tie_score, 9)]
    turn = np.abs(wrap_angle(angles_rad[tied]))
    cost = terms.centroid_distance_m[tied] / config.centroid_scale_m + turn / (np.pi / 2)
    return int(tied[np.argmin(np.round(cost, 9))])


def object_order(best_scores: np.ndarray, *, confident_score: float) -> np.ndarray:
    """The order in which objects are offered, given their best grasps' scores.

    Parameters
    ----------
    best_scores : (N,) float
        Each object's best score, in the detector's object order (nearest the camera
        first); NaN where it has none (the paper's rule).
    confident_score : float
        Objects scoring at least this come first, the others after them; each group
        keeps the given order. 0 (or NaN scores) keeps the given order.

    Returns
    -------
    (N,) int64
        Indices into ``best_scores``.
    """
    scores = np.asarray(best_scores, dtype=np.float64)
    # Rounded as rank_order rounds, so float noise cannot move an object across.
    doubtful = np.round(scores, 9) < confident_score  # NaN compares False: stays first
    return np.argsort(doubtful, kind="stable").astype(np.int64)


def ranking_record(terms: RankingTerms, i: int, method: str) -> dict[str, Any]:
    """The JSON record of candidate ``i``: method, score and every term."""
    return {
        "method": method,
        "score": round(float(terms.score[i]), 6),
        "terms": {t: round(float(getattr(terms, t)[i]), 6) for t in RANKING_TERMS},
    }


# Builds candidate i of an object as a grasp, with its ranking record.
GraspMaker = Callable[[ObjectRegion, int, "dict[str, Any] | None"], Grasp]


def best_grasps(
    objects: list[ObjectRegion], config: DetectorConfig, make: GraspMaker
) -> list[Grasp]:
    """The first-ranked valid candidate of every object that has one, as a grasp; the
    objects in :func:`~skelgrasp.stages.ranking.object_order`."""
    grasps, best = [], []
    for obj in objects:
        order = ranked_candidates(obj, config)
        if len(order):
            grasps.append(ranked_grasp(obj, int(order[0]), config, make))
            geometric = obj.ranking is not None and config.ranking.method == "geometric"
            best.append(float(obj.ranking.score[order[0]]) if geometric else np.nan)
    if not grasps:
        return grasps
    keep = object_order(np.array(best), confident_score=config.ranking.confident_score)
    return [grasps[i] for i in keep]


def ranked_candidates(obj: ObjectRegion, config: DetectorConfig) -> np.ndarray:
    """Indices of an object's valid candidates, best first, by ``config.ranking``."""
    weight = config.selection.opening_weight
    ratio = config.candidates.round_ratio
    without_axis = ratio is not None and obj.roundness >= ratio
    return rank_order(obj.candidates, obj.ranking, opening_weight=weight,
                      config=config.ranking, without_axis=without_axis)  # fmt: skip


def ranked_grasp(
    obj: ObjectRegion,
    index: int,
    config: DetectorConfig,
    make: GraspMaker,
) -> Grasp:
    """Candidate ``index`` of ``obj`` as a grasp, with its ranking record."""
    record = None if obj.ranking is None else ranking_record(
        obj.ranking, index, config.ranking.method
    )  # fmt: skip
    return make(obj, index, record)
