"""Stage 2, cleanup: false boundary points removed (ours; not in the paper).

The raw score (eq. 4) is high wherever a point's neighbourhood is one-sided. Depth noise
lifts single pixels out of flat surfaces; their near neighbours then all lie on one side,
and the point scores as a boundary. Such dots are small and isolated, while real
boundaries are long bands along depth edges, so boundary components (8-connected) with
fewer than ``min_component_px`` pixels are removed.
"""

from __future__ import annotations

import numpy as np

from ..config import CleanupConfig
from ..core.masks import component_areas

__all__ = ["clean_boundary", "inside_view"]


def inside_view(depth: np.ndarray, fx: float, fy: float, radius_m: float) -> np.ndarray:
    """Pixels whose neighbourhood sphere of ``radius_m`` projects wholly into the image.

    A point nearer the border than that lacks the neighbours beyond it, and the score
    would call it a boundary point; such points are left unjudged. ``(H, W)`` bool.
    """
    h, w = depth.shape
    with np.errstate(divide="ignore", over="ignore"):  # inf reach: not inside
        reach_u = np.where(
            depth > 0, np.ceil(fx * radius_m / np.maximum(depth - radius_m, 1e-6)), w
        )
        reach_v = np.where(
            depth > 0, np.ceil(fy * radius_m / np.maximum(depth - radius_m, 1e-6)), h
        )
    rows = np.arange(h)[:, None]
    cols = np.arange(w)[None, :]
    return (cols >= reach_u) & (cols < w - reach_u) & (rows >= reach_v) & (rows < h - reach_v)


def clean_boundary(mask: np.ndarray, config: CleanupConfig = CleanupConfig()) -> np.ndarray:
    """Drop small 8-connected components of a boundary mask.

    Parameters
    ----------
    mask : (H, W) bool
        Raw boundary mask, indexed ``[row, col]``.
    config : CleanupConfig

    Returns
    -------
    (H, W) bool
        The mask without components of fewer than ``config.min_component_px`` pixels.
    """
    mask = np.asarray(mask, dtype=bool)
    if not config.enabled or not mask.any():
        return mask.copy()
    labels, area = component_areas(mask, connectivity=8)
    keep = area >= config.min_component_px
    keep[0] = False
    return keep[labels]
