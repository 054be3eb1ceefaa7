"""Evaluation on real sensor data.

* :mod:`~skelgrasp.eval.metrics`: the Cornell rectangle metric (angle < 30 deg, IoU > 0.25);
* :mod:`~skelgrasp.eval.cornell`: Cornell layout, loaders and the top-1 evaluation;
* :mod:`~skelgrasp.eval.frames`: batch detection on unlabelled frames, proxy metrics;
* :mod:`~skelgrasp.eval.cli`: ``skelgrasp eval cornell`` and ``skelgrasp eval frames``.

Importing this package loads only the metric; the rest loads on use.
"""

from .metrics import (
    MAX_ANGLE_RAD,
    MIN_IOU,
    Match,
    angle_difference_rad,
    match_rectangle,
    rectangle_angle_rad,
    rectangle_iou,
)

__all__ = [
    "MAX_ANGLE_RAD",
    "MIN_IOU",
    "Match",
    "angle_difference_rad",
    "match_rectangle",
    "rectangle_angle_rad",
    "rectangle_iou",
]
