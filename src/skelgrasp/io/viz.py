"""Pictures of a detection, in the manner of the paper's Fig. 3-5.

:func:`stages_image` lays four panels side by side:

1. boundary points (grey: removed by cleanup, yellow: kept), the crease and colour edges
   that cut the footprint (orange) and closed loops (magenta);
2. object regions, centroids (red dots) and skeletons (white);
3. every candidate rectangle, green when valid, orange when only the hand's body is
   blocked, red when rejected otherwise;
4. the chosen grasp of each object on the colour image (or the depth image), the first
   one thick.

With support planning the first three panels show the height map the stages ran on
(bright = high, black = unknown) with the workspace's outline (cyan); the fourth shows
the grasps and the workspace projected back into the camera image.

Drawn with OpenCV only, so the core needs no plotting library.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..core.errors import InputError
from ..result import Detection, rectangle_corners
from ..stages.selection import REASONS
from .atomic import write_atomic

__all__ = ["depth_to_bgr", "draw_grasp", "heightmap_to_bgr", "save_png", "stages_image"]

_MAGENTA = (255, 0, 255)
_GREEN = (60, 200, 60)
_RED = (50, 50, 230)
_YELLOW = (0, 220, 255)
_CYAN = (255, 220, 0)
_ORANGE = (0, 140, 255)


def heightmap_to_bgr(height_m: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Grey-scale picture of a height map, high = bright, unknown = black."""
    img = np.zeros(height_m.shape + (3,), dtype=np.uint8)
    if known.any():
        lo, hi = np.percentile(height_m[known], [1, 99.5])
        scaled = np.clip((height_m - lo) / max(hi - lo, 1e-6), 0, 1)
        grey = (40 + 200 * scaled).astype(np.uint8)
        img[known] = grey[known][:, None]
    return img


def _outline(img: np.ndarray, mask: np.ndarray, color: tuple[int, int, int]) -> None:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(img, contours, -1, color, 1)


def _workspace_in_image(det: Detection) -> list[np.ndarray]:
    """The workspace outline projected from the support (height 0) into the image."""
    from ..core.camera import project_points

    hm = det.heightmap
    contours, _ = cv2.findContours(
        hm.workspace.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    out = []
    s2c = det.support.support_to_cam
    for contour in contours:
        uv = contour[:, 0, :].astype(np.float64)
        xy = hm.cell_to_support(uv[:, 0], uv[:, 1])
        pts = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1) @ s2c[:3, :3].T + s2c[:3, 3]
        pts = pts[pts[:, 2] > 0]
        if len(pts) >= 2:
            out.append(np.round(project_points(pts, det.intrinsics)).astype(np.int32))
    return out


def depth_to_bgr(depth: np.ndarray) -> np.ndarray:
    """Grey-scale picture of a depth image, near = bright, invalid = black."""
    valid = depth > 0
    img = np.zeros(depth.shape + (3,), dtype=np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [1, 99])
        scaled = 1.0 - np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
        grey = (40 + 200 * scaled).astype(np.uint8)
        img[valid] = grey[valid][:, None]
    return img


def draw_grasp(
    img: np.ndarray,
    u_px: float,
    v_px: float,
    angle_rad: float,
    length_px: float,
    breadth_px: float,
    color: tuple[int, int, int],
    thickness: int = 1,
) -> None:
    """Draw a grasp rectangle in place; the finger ends are drawn thicker."""
    corners = rectangle_corners(u_px, v_px, angle_rad, length_px, breadth_px)
    pts = np.round(corners).astype(np.int32)
    cv2.line(img, tuple(pts[0]), tuple(pts[1]), color, thickness, cv2.LINE_AA)
    cv2.line(img, tuple(pts[2]), tuple(pts[3]), color, thickness, cv2.LINE_AA)
    cv2.line(img, tuple(pts[1]), tuple(pts[2]), color, thickness + 1, cv2.LINE_AA)
    cv2.line(img, tuple(pts[3]), tuple(pts[0]), color, thickness + 1, cv2.LINE_AA)


def _chosen_label(det: Detection) -> str:
    """Panel 4's title: why the first grasp won (its ranking score and main terms)."""
    if not det.grasps:
        return f"4 no grasp: {det.reason}"
    rank = det.grasps[0].ranking
    if rank is None:
        return "4 chosen grasps"
    off_deg = np.degrees(rank["terms"]["antipodality_rad"])
    width = 100 * rank["terms"]["width_fraction"]
    unseen = ", a finger in unseen space" if det.grasps[0].relies_on_unseen else ""
    return (
        f"4 chosen; 1: score {rank['score']:.2f}, contacts {off_deg:.0f} deg, "
        f"{width:.0f} % open{unseen}"
    )


def _label(img: np.ndarray, text: str) -> None:
    """``text`` on a black band at the top, smaller where the panel is narrow."""
    (width, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    scale = min(0.5, 0.5 * (img.shape[1] - 12) / max(width, 1))
    cv2.rectangle(img, (0, 0), (img.shape[1], 22), (0, 0, 0), -1)
    cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1)


def stages_image(det: Detection, color: np.ndarray | None = None) -> np.ndarray:
    """The four-panel picture ``(H, ..., 3)`` BGR uint8 of one detection."""
    hm = det.heightmap
    base = depth_to_bgr(det.depth) if hm is None else heightmap_to_bgr(hm.height_m, hm.known)
    p1 = (base // 2).copy()
    p1[det.boundary_raw & ~det.boundary] = (120, 120, 120)
    p1[det.boundary] = _YELLOW
    if det.edges is not None:  # crease and colour edges that cut the footprint
        p1[det.edges] = _ORANGE
    for obj in det.objects:
        pix = obj.loop.pixels_rc
        p1[pix[:, 0], pix[:, 1]] = _MAGENTA
    if hm is not None:
        _outline(p1, hm.workspace, _CYAN)
    unit = "px" if hm is None else "cells"
    edges = "" if det.edges is None else f", {int(det.edges.sum())} on edges"
    _label(p1, f"1 boundary ({int(det.boundary.sum())} {unit}{edges}) + {len(det.objects)} loops")

    p2 = (base // 3).copy()
    for obj in det.objects:
        tint = np.array(
            cv2.applyColorMap(
                np.array([[37 * obj.object_id % 255]], dtype=np.uint8), cv2.COLORMAP_JET
            )[0, 0],
            dtype=np.uint16,
        )
        p2[obj.region] = ((p2[obj.region].astype(np.uint16) + tint) // 2).astype(np.uint8)
        p2[obj.skeleton] = (255, 255, 255)
        cu, cv = obj.centroid_uv
        cv2.circle(p2, (int(round(cu)), int(round(cv))), 4, (0, 0, 255), -1)
    _label(p2, "2 regions, centroids, skeletons")

    p3 = (base // 2).copy()
    n_valid = n_palm = 0
    palm = REASONS.index("palm_collision")
    for obj in det.objects:
        c = obj.candidates
        for i in range(len(c.reason)):
            ok = c.reason[i] == 0
            n_valid += int(ok)
            n_palm += int(c.reason[i] == palm)
            u, v = c.centres_uv[i]
            tone = _GREEN if ok else _ORANGE if c.reason[i] == palm else _RED
            draw_grasp(p3, u, v, c.angles_rad[i], c.length_px[i], c.breadth_px[i], tone)
    blocked = f", {n_palm} palm blocked" if n_palm else ""
    _label(p3, f"3 candidates ({n_valid} valid{blocked})")

    p4 = color.copy() if color is not None else depth_to_bgr(det.depth)
    if p4.shape[:2] != det.depth.shape:
        p4 = cv2.resize(p4, (det.depth.shape[1], det.depth.shape[0]))
    if hm is not None:
        cv2.polylines(p4, _workspace_in_image(det), True, _CYAN, 1, cv2.LINE_AA)
    for rank, g in enumerate(det.grasps):
        thick = 3 if rank == 0 else 1
        draw_grasp(p4, g.u_px, g.v_px, g.angle_rad, g.opening_px, g.breadth_px, _GREEN, thick)
        # "?" marks a grasp whose finger goes down into space the camera did not see.
        name = f"{rank + 1}?" if g.relies_on_unseen else str(rank + 1)
        cv2.putText(p4, name, (int(g.u_px) + 6, int(g.v_px) - 6),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)  # fmt: skip
    _label(p4, _chosen_label(det))
    panels = [p1, p2, p3]
    if hm is not None:
        panels = [_at_height(p, p4.shape[0], p4.shape[0] * p4.shape[1]) for p in panels]
    return np.concatenate([*panels, p4], axis=1)


# A height-map panel scaled to the image's height holds at most this many times the
# image's pixels or the map's cells, whichever is more: a map of one row and 250 000
# columns beside a 48-pixel-high image would be a picture of 12 million by 48.
_MOST_PANEL_AREA = 4


def _at_height(panel: np.ndarray, height: int, image_px: int) -> np.ndarray:
    """A height-map panel at the image's ``height``, aspect kept; one that would be too
    wide (``_MOST_PANEL_AREA``) is scaled less and padded below with black."""
    rows, cols = panel.shape[:2]
    w = max(1, int(round(cols * height / rows)))
    h = height
    most_w = max(1, _MOST_PANEL_AREA * max(image_px, rows * cols) // height)
    if w > most_w:
        w, h = most_w, min(height, max(1, int(round(rows * most_w / cols))))
    out = cv2.resize(panel, (w, h), interpolation=cv2.INTER_NEAREST)
    if h < height:
        out = np.concatenate([out, np.zeros((height - h, w, 3), dtype=np.uint8)], axis=0)
    return out


def save_png(path: str | Path, image: np.ndarray) -> None:
    """Write a PNG atomically: a temporary file beside it, then rename."""
    try:
        ok, png = cv2.imencode(".png", image)
    except cv2.error:
        ok = False
    if not ok:
        raise InputError(f"cannot write image {str(path)!r}: the encoder failed")
    write_atomic(path, png.tobytes())
