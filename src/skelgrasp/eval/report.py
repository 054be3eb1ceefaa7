"""Writing evaluation outputs: CSV tables and gallery pictures, atomically.

Everything is computed before anything is written, and each file goes to a temporary
name beside its target and is then renamed, so an error leaves no half-written file.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..io.atomic import write_atomic
from .cornell import CornellResult
from .frames import FrameResult
from .gallery import CYAN, GREEN, RED, crop_box, draw_polygon, tile_grid

__all__ = ["cornell_gallery", "frames_gallery", "write_csv"]


def write_csv(path: str | Path, rows: Sequence[dict[str, Any]]) -> None:
    """Write dict rows as CSV atomically; columns in order of first appearance."""
    path = Path(path)
    buf = io.StringIO()
    if rows:
        names = list(dict.fromkeys(k for row in rows for k in row))
        writer = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    write_atomic(path, buf.getvalue())


def _fmt(value: float | None, spec: str = ".2f") -> str:
    return "-" if value is None or not math.isfinite(value) else format(value, spec)


def cornell_tile(result: CornellResult, color: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Crop of the colour image around the labels and the prediction, with both drawn."""
    img = color.copy()
    for rect in result.positives:
        draw_polygon(img, rect, GREEN, 1)
    pts = [result.positives.reshape(-1, 2)]
    if result.prediction is not None:
        draw_polygon(img, result.prediction, RED, 2)
        pts.append(result.prediction)
    pts_all = np.concatenate(pts) if sum(len(p) for p in pts) else np.array([[320.0, 240.0]])
    u0, v0, u1, v1 = crop_box(pts_all, img.shape[:2])
    m = result.match
    lines = [f"{result.sample_id} {result.failure or 'correct'}"]
    if m is not None:
        d_angle = _fmt(math.degrees(m.angle_error_rad), ".0f")
        lines.append(f"iou {_fmt(m.best_iou_any_angle)}  d_angle {d_angle}")
    elif result.reason:
        lines.append(result.reason[:48])
    return img[v0:v1, u0:u1], lines


def cornell_gallery(
    results: Sequence[CornellResult], colors: Sequence[np.ndarray], *, columns: int = 5
) -> np.ndarray:
    """Grid of :func:`cornell_tile` for the given results and their colour images."""
    tiles = [cornell_tile(r, c) for r, c in zip(results, colors, strict=True)]
    return tile_grid(tiles, columns=columns, tile_width=320)


def frames_tile(
    result: FrameResult, base: np.ndarray, mask: np.ndarray | None
) -> tuple[np.ndarray, list[str]]:
    """A frame with its mask outline, the grasp rectangle and the finger regions."""
    img = base.copy()
    if mask is not None:
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_NONE)  # fmt: skip
        cv2.drawContours(img, contours, -1, CYAN, 1)
    g = result.grasp
    if g is not None and result.fingers is not None:
        ok = result.fingers_free is not False and result.fingers_outside_mask is not False
        for finger in result.fingers:
            img[finger] = (0.5 * img[finger] + 0.5 * np.array(GREEN if ok else RED)).astype(
                np.uint8
            )
        draw_polygon(img, g.corners_uv(length_px=g.opening_px), RED, 1)
        cv2.circle(img, (int(round(g.u_px)), int(round(g.v_px))), 3, RED, -1)

    def flag(name: str, value: bool | None) -> str:
        return f"{name}:{'-' if value is None else 'y' if value else 'N'}"

    lines = [f"{result.name} {'ok' if result.success else 'FAIL'}"]
    if g is None:
        lines.append(f"no grasp: {result.reason or ''}"[:56])
    else:
        lines.append(" ".join([flag("in_mask", result.centre_in_mask),
                               flag("out_mask", result.fingers_outside_mask),
                               flag("free", result.fingers_free)]))  # fmt: skip
    return img, lines


def frames_gallery(
    tiles: Sequence[tuple[np.ndarray, list[str]]], *, columns: int = 5
) -> np.ndarray:
    return tile_grid(tiles, columns=columns, tile_width=320)
