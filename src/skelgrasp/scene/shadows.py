"""Occlusion shadows: what the camera's lines of sight allow under the cells it did not see.

Behind an object seen obliquely lies a shadow of unknown cells. The most it can hide is
bounded by the line of sight (:func:`.heightmap.hidden_heights`): nearly the object's own
height next to it, falling to the support where the shadow ends. Counting the whole
shadow as solid up to there (``PlanConfig.shadows="solid"``) refuses every finger that
goes down beside the far side of an object seen at 45 degrees.

The bounded model (``"bounded"``, the default) reads the view on the far side of the
shadow too. Walking from an unknown cell away from the camera, along its line of sight's
foot, the first cell the camera saw tells what the shadow runs into:

- the support (no higher than the footprint's ``min_height_m``): the support continues
  under the shadow, so the cell is tested at that cell's height. What the shadow could
  still hold is an object wholly inside it, unseen from every side; a grasp whose finger
  goes there says so (``Grasp.relies_on_unseen``);
- an object, the view's edge or nothing within reach: the object may reach back into the
  shadow, so the cell stays solid up to its line of sight.

Shadow cells within 5 mm (a square) of a solid one or of a seen object stay solid too: the walks
fan out from the camera and may pass a hidden object's corner, and a top seen at a
grazing angle has its samples cells apart. Beyond that, the object casting the shadow
is assumed to end at its visible edge, within the finger margin
(``SelectionConfig.finger_margin_m``) that the fingers keep from it anyway: true of a
box or a standing cylinder, about 1 cm short of the hidden back of a lying 7 cm cylinder
seen at 45 degrees.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .heightmap import _HIDDEN_REACH_M, HeightMap, ray_cell

__all__ = ["floor_behind", "tested_heights"]


@nb.njit(cache=True, nogil=True)
def _floor_behind(height, known, cam_u, cam_v, floor_m, max_steps):  # pragma: no cover
    rows, cols = height.shape
    backed = np.zeros((rows, cols), dtype=np.bool_)
    beyond = np.zeros((rows, cols), dtype=np.float32)
    for i in range(rows):
        for j in range(cols):
            if known[i, j]:
                continue
            du = j - cam_u
            dv = i - cam_v
            dist = np.sqrt(du * du + dv * dv)
            if dist < 1.0:
                continue  # under the camera: no way away from it
            du /= dist
            dv /= dist
            for s in range(1, max_steps + 1):
                a, b = ray_cell(i, j, dv, du, s)
                if a < 0 or b < 0 or a >= rows or b >= cols:
                    break
                if known[a, b]:
                    if height[a, b] <= floor_m:
                        backed[i, j] = True
                        beyond[i, j] = height[a, b]
                    break
    return backed, beyond


def floor_behind(
    height_m: np.ndarray,
    known: np.ndarray,
    camera_cell: tuple[float, float, float],
    floor_m: float,
    max_steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Which unknown cells' shadows end on the support, and its height there.

    Parameters
    ----------
    height_m : (R, C) float32
        Height above the support; read where ``known``.
    known : (R, C) bool
    camera_cell : (float, float, float)
        Grid ``(u, v)`` of the camera centre (and its height, unused here).
    floor_m : float
        A seen cell no higher than this is the support.
    max_steps : int
        Cells walked away from the camera before giving up (the cell stays solid).

    Returns
    -------
    backed : (R, C) bool
        Unknown cells whose first seen cell away from the camera, along the line from
        the camera's foot, is the support. False on every known cell.
    beyond_m : (R, C) float32
        That seen cell's height where ``backed``; 0 elsewhere.
    """
    u, v, _ = camera_cell
    height = np.ascontiguousarray(height_m, dtype=np.float32)
    seen = np.ascontiguousarray(known, dtype=np.bool_)
    return _floor_behind(height, seen, float(u), float(v), float(floor_m), int(max_steps))


def tested_heights(hm: HeightMap, floor_m: float) -> np.ndarray:
    """``(R, C)`` float32: the height the selection tests each cell at under the bounded
    model: the support's height seen beyond a shadow that ends on it, the line-of-sight
    bound (:attr:`HeightMap.hidden_m`) in every other unknown cell, the seen height in
    known ones."""
    hidden = hm.hidden_m
    if hm.known.all():
        return hidden
    reach = int(np.ceil(_HIDDEN_REACH_M / hm.cell_m))
    height = np.ascontiguousarray(hm.height_m, dtype=np.float32)
    known = np.ascontiguousarray(hm.known, dtype=np.bool_)
    backed, beyond = floor_behind(height, known, hm.camera_cell, floor_m, reach)
    # Near what stands, a shadow is not taken for the support: a walk beside a hidden
    # object's seen part may pass its corner by a cell or two (the lines fan out from
    # the camera), and the object casting the shadow may end a few cells beyond its last
    # seen one (seen at a grazing angle, its top's samples lie cells apart).
    near = int(np.ceil(_NEAR_M / hm.cell_m))
    backed = _away_from_standing(backed, height, known, floor_m, near)
    return np.where(backed, np.minimum(beyond, hidden), hidden).astype(np.float32)


@nb.njit(cache=True, nogil=True)
def _away_from_standing(backed, height, known, floor_m, near):  # pragma: no cover
    """``backed`` without the cells within ``near`` cells (a square) of a seen cell
    higher than ``floor_m`` or of an unknown cell that is not backed."""
    rows, cols = backed.shape
    out = backed.copy()
    for i in range(rows):
        for j in range(cols):
            if not backed[i, j]:
                continue
            a = max(i - near, 0)
            while out[i, j] and a < min(i + near + 1, rows):
                for b in range(max(j - near, 0), min(j + near + 1, cols)):
                    if (known[a, b] and height[a, b] > floor_m) or (
                        not known[a, b] and not backed[a, b]
                    ):
                        out[i, j] = False
                        break
                a += 1
    return out


_NEAR_M = 0.005
