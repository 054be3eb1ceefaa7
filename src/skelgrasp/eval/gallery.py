"""Gallery pictures: one tile per sample, laid out in a grid (OpenCV only).

Colours (BGR): labelled positive rectangles thin green, the prediction thick red with
its finger ends thicker, object masks cyan, finger regions green when clear and red when
not.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["crop_box", "draw_polygon", "label_tile", "tile_grid"]

GREEN = (60, 200, 60)
RED = (40, 40, 240)
CYAN = (230, 200, 0)
WHITE = (255, 255, 255)


def draw_polygon(
    img: np.ndarray, corners_uv: np.ndarray, color: tuple[int, int, int], thickness: int = 1
) -> None:
    """Draw a rectangle ``(4, 2)`` ``(u, v)`` in place; edges 1-2 and 3-0 (the finger
    ends) one pixel thicker, so the closing direction reads at a glance."""
    pts = np.round(np.asarray(corners_uv)).astype(np.int32)
    for a, b, extra in ((0, 1, 0), (1, 2, 1), (2, 3, 0), (3, 0, 1)):
        cv2.line(img, tuple(pts[a]), tuple(pts[b]), color, thickness + extra, cv2.LINE_AA)


def label_tile(img: np.ndarray, lines: Sequence[str]) -> None:
    """Write short lines of text on a black band at the top of ``img``, in place."""
    band = 16 * len(lines) + 4
    cv2.rectangle(img, (0, 0), (img.shape[1], band), (0, 0, 0), -1)
    for i, text in enumerate(lines):
        cv2.putText(img, text, (4, 14 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, WHITE, 1,
                    cv2.LINE_AA)  # fmt: skip


def crop_box(
    points_uv: np.ndarray, shape: tuple[int, int], *, margin_px: int = 40, aspect: float = 4 / 3
) -> tuple[int, int, int, int]:
    """Window ``(u0, v0, u1, v1)`` around ``points_uv (N, 2)`` with a margin, widened to
    ``aspect`` (width / height) and kept inside an image of ``shape`` ``(H, W)``."""
    h, w = shape
    pts = np.asarray(points_uv, dtype=np.float64).reshape(-1, 2)
    u0, v0 = pts.min(axis=0) - margin_px
    u1, v1 = pts.max(axis=0) + margin_px
    bw, bh = u1 - u0, v1 - v0
    if bw < aspect * bh:
        bw = aspect * bh
    else:
        bh = bw / aspect
    bw, bh = min(bw, w), min(bh, h)
    cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
    u0 = int(np.clip(round(cu - bw / 2), 0, w - bw))
    v0 = int(np.clip(round(cv - bh / 2), 0, h - bh))
    return u0, v0, int(u0 + bw), int(v0 + bh)


def tile_grid(
    tiles: Sequence[tuple[np.ndarray, Sequence[str]]], *, columns: int = 4, tile_width: int = 400
) -> np.ndarray:
    """Scale BGR tiles to ``tile_width``, label each with its lines of text, and lay them
    out row by row on black."""
    if not tiles:
        tile = np.zeros((120, tile_width, 3), dtype=np.uint8)
        label_tile(tile, ["nothing to show"])
        return tile
    scaled = []
    for t, lines in tiles:
        h = max(1, round(t.shape[0] * tile_width / t.shape[1]))
        interp = cv2.INTER_AREA if t.shape[1] > tile_width else cv2.INTER_LINEAR
        small = cv2.resize(t, (tile_width, h), interpolation=interp)
        label_tile(small, lines)
        scaled.append(small)
    tile_h = max(t.shape[0] for t in scaled)
    columns = max(1, min(columns, len(scaled)))
    rows = -(-len(scaled) // columns)
    out = np.zeros((rows * tile_h, columns * tile_width, 3), dtype=np.uint8)
    for i, t in enumerate(scaled):
        r, c = divmod(i, columns)
        out[r * tile_h : r * tile_h + t.shape[0], c * tile_width : (c + 1) * tile_width] = t
    return out
