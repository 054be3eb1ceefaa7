"""Stage 6, skeleton: the skeleton of an object region (paper Sec. III-B 2, IV-D iii).

* ``morphological``: the paper's skeleton from OpenCV erosion and opening with a 3x3 cross
  (Lantuéjoul's formula). It is not always connected and it is sensitive to noise.
* ``thinning`` (default): Zhang-Suen thinning, one pixel wide and connected, which is what
  the candidate stage wants. A numba kernel, with a pure-Python reference in the tests.
"""

from __future__ import annotations

import cv2
import numba as nb
import numpy as np

from ..config import SkeletonConfig

__all__ = ["morphological_skeleton", "prune_spurs", "skeletonize", "thin"]


def morphological_skeleton(mask: np.ndarray) -> np.ndarray:
    """Lantuéjoul skeleton: union over k of erode^k(X) minus open(erode^k(X)), 3x3 cross."""
    img = np.asarray(mask, dtype=np.uint8) * 255
    kernel = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    skel = np.zeros_like(img)
    while cv2.countNonZero(img):
        eroded = np.asarray(cv2.erode(img, kernel), dtype=np.uint8)
        opened = cv2.dilate(eroded, kernel)
        skel |= np.asarray(cv2.subtract(img, opened), dtype=np.uint8)
        img = eroded
    return skel > 0


def _zhang_suen_tables() -> np.ndarray:
    """Whether Zhang & Suen remove a set pixel, by sub-iteration and neighbourhood:
    ``(2, 256)`` bool, indexed by the bits ``p2 .. p9`` (bit 0 = p2, the pixel above,
    then clockwise)."""
    tables = np.zeros((2, 256), dtype=np.bool_)
    for code in range(256):
        p2, p3, p4, p5, p6, p7, p8, p9 = ((code >> k) & 1 for k in range(8))
        ring = (p2, p3, p4, p5, p6, p7, p8, p9, p2)
        b = sum(ring[:8])
        a = sum(ring[k] == 0 and ring[k + 1] == 1 for k in range(8))
        if not 2 <= b <= 6 or a != 1:
            continue
        tables[0, code] = p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
        tables[1, code] = p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0
    return tables


_ZHANG_SUEN_TABLES = _zhang_suen_tables()


@nb.njit(cache=True, nogil=True)
def _zhang_suen(img: np.ndarray) -> np.ndarray:
    """Zhang & Suen (1984) thinning of a 0/1 uint8 image padded by one pixel of zeros.

    Each set pixel's eight neighbours form a byte that looks up whether the current
    sub-iteration removes it (:data:`_ZHANG_SUEN_TABLES`)."""
    tables = _ZHANG_SUEN_TABLES
    h, w = img.shape
    out = img.copy()
    marks = np.empty((h * w, 2), dtype=np.int64)
    changed = True
    while changed:
        changed = False
        for step in range(2):
            n_marks = 0
            for r in range(1, h - 1):
                for c in range(1, w - 1):
                    if out[r, c] == 0:
                        continue
                    code = (
                        out[r - 1, c]
                        | (out[r - 1, c + 1] << 1)
                        | (out[r, c + 1] << 2)
                        | (out[r + 1, c + 1] << 3)
                        | (out[r + 1, c] << 4)
                        | (out[r + 1, c - 1] << 5)
                        | (out[r, c - 1] << 6)
                        | (out[r - 1, c - 1] << 7)
                    )
                    if tables[step, code]:
                        marks[n_marks, 0] = r
                        marks[n_marks, 1] = c
                        n_marks += 1
            for i in range(n_marks):
                out[marks[i, 0], marks[i, 1]] = 0
            if n_marks > 0:
                changed = True
    return out


def thin(mask: np.ndarray) -> np.ndarray:
    """Zhang-Suen thinning of a boolean ``(H, W)`` mask; returns a boolean mask."""
    return _thin_and_prune(np.ascontiguousarray(mask, dtype=np.bool_), 0)


def prune_spurs(skeleton: np.ndarray, length_px: int) -> np.ndarray:
    """Shorten every open branch of a skeleton by ``length_px`` pixels.

    Thinning leaves short spurs where the outline is noisy and at every convex corner;
    their local direction says nothing about the object, and they end at its rim, where
    a grasp pinches an edge. Endpoints (pixels with one 8-neighbour) are removed
    ``length_px`` times; closed loops are kept whole. A skeleton that would vanish keeps
    its last pixels. :func:`_prune_spurs_reference` is the plain array version.
    """
    skel = np.ascontiguousarray(skeleton, dtype=np.uint8)
    return _prune_spurs(skel, int(length_px)).astype(bool)


@nb.njit(cache=True, nogil=True)
def _prune_spurs(skeleton, length_px):  # pragma: no cover
    h, w = skeleton.shape
    skel = skeleton.copy()
    on = np.empty((h * w, 2), dtype=np.int64)  # the set pixels, in raster order
    n_on = 0
    for r in range(h):
        for c in range(w):
            if skel[r, c]:
                on[n_on, 0] = r
                on[n_on, 1] = c
                n_on += 1
    is_end = np.zeros(n_on, dtype=np.bool_)
    for _ in range(length_px):
        n_ends = 0
        for k in range(n_on):
            r, c = on[k, 0], on[k, 1]
            count = 0
            for rr in range(max(r - 1, 0), min(r + 2, h)):
                for cc in range(max(c - 1, 0), min(c + 2, w)):
                    count += skel[rr, cc]
            is_end[k] = count <= 2  # itself plus at most one neighbour
            n_ends += is_end[k]
        if n_ends == 0 or n_ends == n_on:
            break
        kept = 0
        for k in range(n_on):
            if is_end[k]:
                skel[on[k, 0], on[k, 1]] = 0
            else:
                on[kept, 0] = on[k, 0]
                on[kept, 1] = on[k, 1]
                kept += 1
        n_on = kept
    return skel


def _prune_spurs_reference(skeleton: np.ndarray, length_px: int) -> np.ndarray:
    """:func:`prune_spurs` with whole-array operations, for tests."""
    skel = np.asarray(skeleton, dtype=np.uint8).copy()
    kernel = np.ones((3, 3), dtype=np.float32)
    for _ in range(length_px):
        neighbours = cv2.filter2D(skel, cv2.CV_16S, kernel, borderType=cv2.BORDER_CONSTANT)
        ends = (skel == 1) & (neighbours <= 2)
        if not ends.any() or ends.sum() == skel.sum():
            break
        skel[ends] = 0
    return skel.astype(bool)


def skeletonize(mask: np.ndarray, config: SkeletonConfig = SkeletonConfig()) -> np.ndarray:
    """Skeleton of a region ``(H, W)`` bool with the method that ``config`` names."""
    if config.method == "morphological":
        return morphological_skeleton(mask)
    return _thin_and_prune(np.ascontiguousarray(mask, dtype=np.bool_), int(config.prune_px))


@nb.njit(cache=True, nogil=True)
def _thin_and_prune(mask, prune_px):  # pragma: no cover
    """:func:`thin`, then :func:`prune_spurs` (``prune_px`` > 0), in one call: both run
    on the mask's bounding box, padded by one pixel."""
    h, w = mask.shape
    r0, r1, c0, c1 = h, -1, w, -1
    for r in range(h):
        for c in range(w):
            if mask[r, c]:
                r0, r1 = min(r0, r), max(r1, r)
                c0, c1 = min(c0, c), max(c1, c)
    out = np.zeros((h, w), dtype=np.bool_)
    if r1 < 0:
        return out
    crop = np.zeros((r1 - r0 + 3, c1 - c0 + 3), dtype=np.uint8)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            crop[r - r0 + 1, c - c0 + 1] = mask[r, c]
    skel = _zhang_suen(crop)
    if prune_px > 0:
        skel = _prune_spurs(skel, prune_px)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            out[r, c] = skel[r - r0 + 1, c - c0 + 1] != 0
    return out
