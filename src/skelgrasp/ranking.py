"""Stage 4, the choice: which valid candidate of an object wins (ours).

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
"""

from __future__ import annotations

from typing import Any, NamedTuple

import cv2
import numpy as np

from .candidates import line_angle_tls, wrap_angle
from .config import RANKING_TERMS, CandidateConfig, GripperConfig, RankingConfig, SelectionConfig
from .selection import CandidateSet

__all__ = ["RankingTerms", "rank_order", "ranking_record", "ranking_terms"]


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
    total = sum(config.weight(t) for t in RANKING_TERMS)
    weighted = np.sum([config.weight(t) * costs[t] for t in RANKING_TERMS], axis=0)
    return np.asarray(1.0 - weighted / total, dtype=np.float64)


def _breadth_offsets(breadth_px: float) -> np.ndarray:
    """Across-samples of a finger, as the rectangle test takes them."""
    half = int(np.ceil(breadth_px / 2))
    s = np.arange(-half, half + 1, dtype=np.float64)
    return s[np.abs(s) <= breadth_px / 2]


def _bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``image`` at fractional ``(u, v)``, 0 outside."""
    h, w = image.shape
    u0 = np.floor(u).astype(np.int64)
    v0 = np.floor(v).astype(np.int64)
    fu, fv = u - u0, v - v0
    out = np.zeros(np.shape(u))
    for du, dv, wt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)),
                       (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):  # fmt: skip
        uu, vv = u0 + du, v0 + dv
        inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
        out += np.where(inside, wt * image[np.clip(vv, 0, h - 1), np.clip(uu, 0, w - 1)], 0.0)
    return out


def _outline_gradient(region: np.ndarray, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """``(d/du, d/dv)`` of the blurred region mask (points into the object)."""
    blurred = cv2.GaussianBlur(region.astype(np.float64), (0, 0), sigma_px)
    gv, gu = np.gradient(blurred)
    return np.asarray(gu), np.asarray(gv)


def _crop(
    region: np.ndarray, skeleton: np.ndarray, pad: int
) -> tuple[tuple[int, int], np.ndarray, np.ndarray]:
    """``(row0, col0)`` and the region and skeleton in the region's box plus ``pad``."""
    rows, cols = np.nonzero(region | skeleton)
    if len(rows) == 0:
        return (0, 0), region, skeleton
    h, w = region.shape
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, h)
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, w)
    return (int(r0), int(c0)), region[r0:r1, c0:c1], skeleton[r0:r1, c0:c1]


def _skeleton_normals(
    skeleton: np.ndarray, centres_uv: np.ndarray, fit_radius_px: float
) -> np.ndarray:
    """Per centre: the direction (rad) normal to the total-least-squares line of the
    skeleton pixels within ``fit_radius_px`` of the skeleton pixel nearest it (all those
    within the nearest distance plus the radius of the centre)."""
    rows, cols = np.nonzero(skeleton)
    du = cols[None, :] - centres_uv[:, 0, None]  # (M, P)
    dv = rows[None, :] - centres_uv[:, 1, None]
    dist = np.hypot(du, dv)
    near = dist <= dist.min(axis=1, keepdims=True) + fit_radius_px
    cnt = near.sum(axis=1)
    mu = np.where(near, du, 0).sum(axis=1) / cnt
    mv = np.where(near, dv, 0).sum(axis=1) / cnt
    eu = np.where(near, du - mu[:, None], 0)
    ev = np.where(near, dv - mv[:, None], 0)
    suu, svv, suv = (eu * eu).sum(axis=1), (ev * ev).sum(axis=1), (eu * ev).sum(axis=1)
    return line_angle_tls(suu, svv, suv) + np.pi / 2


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
    n = len(cands.reason)
    idx = np.flatnonzero(cands.valid)
    nan = np.full(n, np.nan)
    out = {t: nan.copy() for t in RANKING_TERMS}
    if len(idx) == 0:
        return RankingTerms(**out, score=nan.copy())
    c = cands.centres_uv[idx]
    a = cands.angles_rad[idx]
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    e = np.stack([-np.sin(a), np.cos(a)], axis=1)
    lo, hi = cands.run_lo_px[idx], cands.run_hi_px[idx]
    along = cands.length_px[idx] / gripper.max_opening_m  # px per metre
    s = _breadth_offsets(float(np.max(cands.breadth_px[idx])))
    in_breadth = np.abs(s)[None, :] <= cands.breadth_px[idx, None] / 2  # (M, S)

    def samples(t: np.ndarray, s_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) of ``t`` px along and ``s_`` px across each candidate; ``t`` is
        (M, ...) and broadcasts with ``s_``."""
        shape = (-1,) + (1,) * (t.ndim - 1)
        u = c[:, 0].reshape(shape) + t * d[:, 0].reshape(shape) + s_ * e[:, 0].reshape(shape)
        v = c[:, 1].reshape(shape) + t * d[:, 1].reshape(shape) + s_ * e[:, 1].reshape(shape)
        return u, v

    # The blur and the nearest-skeleton search need only the object's box.
    (r0, c0), part, skel = _crop(region, skeleton, int(np.ceil(4 * config.normal_sigma_px)) + 2)
    gu, gv = _outline_gradient(part, config.normal_sigma_px)
    worst = np.zeros(len(idx))
    for t_contact in (hi + 0.5, lo - 0.5):
        u, v = samples(t_contact[:, None], s[None, :])
        nu = np.where(in_breadth, _bilinear(gu, u - c0, v - r0), 0.0).sum(axis=1)
        nv = np.where(in_breadth, _bilinear(gv, u - c0, v - r0), 0.0).sum(axis=1)
        norm = np.hypot(nu, nv)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.abs(nu * d[:, 0] + nv * d[:, 1]) / norm
        angle = np.where(norm > 1e-9, np.arccos(np.clip(cos, 0.0, 1.0)), np.pi / 2)
        worst = np.maximum(worst, angle)
    out["antipodality_rad"][idx] = worst

    out["width_fraction"][idx] = (hi - lo + 1.0) / along / gripper.max_opening_m

    # Centroid to the segment between the contacts.
    rel = np.asarray(centroid_uv, dtype=np.float64)[None, :] - c
    t_proj = np.clip(rel[:, 0] * d[:, 0] + rel[:, 1] * d[:, 1], lo - 0.5, hi + 0.5)
    gap = rel - t_proj[:, None] * d
    out["centroid_distance_m"][idx] = np.hypot(gap[:, 0], gap[:, 1]) / along

    out["free_margin_m"][idx] = _free_margin(cands, idx, along, samples, s, in_breadth, level,
                                             gripper, selection, config)  # fmt: skip

    if skel.any():
        normal = _skeleton_normals(skel, c - [c0, r0], candidates.fit_radius_px)
        out["skeleton_angle_rad"][idx] = np.abs(wrap_angle(a - normal))
    else:
        out["skeleton_angle_rad"][idx] = 0.0
    return RankingTerms(**out, score=score_terms(out, config))


def _free_margin(cands, idx, along, samples, s, in_breadth, level, gripper, selection, config):
    """Free distance (m) beyond the outer finger faces, the smaller side, capped."""
    lo, hi = cands.run_lo_px[idx], cands.run_hi_px[idx]
    thick = gripper.finger_thickness_m * along
    if selection.finger_placement == "adaptive":
        margin = selection.finger_margin_m * along
        outer_lo, outer_hi = lo - margin - thick, hi + margin + thick
    else:
        outer_lo, outer_hi = -cands.length_px[idx] / 2, cands.length_px[idx] / 2
    reach = np.ceil(config.free_margin_scale_m * along)
    k = np.arange(1, int(np.max(reach)) + 1, dtype=np.float64)
    h, w = level.shape
    block = cands.block_level[idx]
    free = []
    for start, sign in ((outer_hi, 1.0), (outer_lo, -1.0)):
        t = start[:, None] + sign * k[None, :]  # (M, K)
        u, v = samples(t[:, :, None], s[None, None, :])
        iu, iv = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
        inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        z = np.where(inside, level[np.clip(iv, 0, h - 1), np.clip(iu, 0, w - 1)], 0.0)
        blocked = ((z > 0) & (z <= block[:, None, None]) & in_breadth[:, None, :]).any(axis=2)
        blocked |= k[None, :] > reach[:, None]  # searched this far only
        first = np.where(blocked.any(axis=1), np.argmax(blocked, axis=1), len(k))
        free.append(np.minimum(first, reach))  # k = 1 is the first cell beyond the face
    return np.minimum(free[0], free[1]) / along


def rank_order(cands: CandidateSet, terms: RankingTerms | None, *, opening_weight: float,
               config: RankingConfig) -> np.ndarray:  # fmt: skip
    """Indices of the valid candidates, best first, by ``config.method``."""
    if config.method == "paper" or terms is None:
        return cands.ranking(opening_weight)
    idx = np.flatnonzero(cands.valid)
    # Rounded, so that float noise in the score cannot reorder equal candidates.
    score = np.round(terms.score[idx], 9)
    keys = (idx, cands.opening_px[idx], np.round(cands.centroid_distance_px[idx], 9), -score)
    return idx[np.lexsort(keys)]


def ranking_record(terms: RankingTerms, i: int, method: str) -> dict[str, Any]:
    """The JSON record of candidate ``i``: method, score and every term."""
    return {
        "method": method,
        "score": round(float(terms.score[i]), 6),
        "terms": {t: round(float(getattr(terms, t)[i]), 6) for t in RANKING_TERMS},
    }
