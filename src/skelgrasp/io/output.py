"""Results out: the JSON of ``skelgrasp detect --json``, its one-line summary, and the JSON
and the picture written together (through :mod:`skelgrasp.io.atomic`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .._version import __version__
from ..core.errors import InputError
from .atomic import write_files

__all__ = ["detection_json", "grasp_line", "write_outputs"]


def detection_json(det: Any) -> str:
    """The document ``skelgrasp detect --json`` writes (the services answer it too)."""
    return json.dumps(det.to_dict(version=__version__), indent=2) + "\n"


def write_outputs(det: Any, json_path: Path | None, viz_path: Path | None, color: Any) -> None:
    """Write the JSON and the picture together: both appear, or neither does."""
    import cv2

    from .viz import stages_image

    files: dict[Path, bytes] = {}
    if json_path is not None:
        files[json_path] = detection_json(det).encode()
    if viz_path is not None:
        ok, png = cv2.imencode(".png", stages_image(det, color))
        if not ok:
            raise InputError(f"cannot encode the picture for {str(viz_path)!r}")
        files[viz_path] = png.tobytes()
    write_files(files)


def grasp_line(det) -> str:
    """The one-line summary of a detection that ``skelgrasp detect`` prints."""
    g = det.best
    if g is None:
        return f"no grasp: {det.reason}"
    x, y, z = g.position_cam_m
    return (
        f"grasp on object {g.object_id} of {len(det.objects)}: (u, v) = ({g.u_px:.1f}, "
        f"{g.v_px:.1f}) px, angle {g.angle_rad:+.3f} rad, opening {g.opening_m * 100:.1f} cm, "
        f"camera xyz = ({x:+.3f}, {y:+.3f}, {z:.3f}) m, {det.timings_ms['total']:.0f} ms"
    )


