"""Which grasp an attempt tries: never one that already failed in the round (ours).

VGN's clutter-removal protocol ends a round after two failed attempts in a row, since a
deterministic detector on an unchanged scene proposes the same grasp again. Here a grasp
within ``SimConfig.same_grasp_distance_m`` (world position) and
``SimConfig.same_grasp_yaw_rad`` (yaw modulo pi: the parallel-jaw hand is symmetric) of
a grasp that failed earlier in the round is skipped: the attempt takes the same object's
next valid candidate in the detector's ranking (:func:`skelgrasp.grasps_of`), then the
other objects' in the detector's object order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .. import Detection, DetectorConfig, Grasp, grasps_of
from .config import SimConfig

__all__ = ["TriedGrasp", "choose_grasp", "same_grasp", "world_pose"]

TriedGrasp = tuple[np.ndarray, float]
"""A grasp that was tried: world position ``(3,)`` in metres and yaw in radians."""


def _yaw_gap_rad(a: float, b: float) -> float:
    """Angle between two closing directions, modulo pi, in [0, pi/2]."""
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)


def same_grasp(position_m: np.ndarray, yaw_rad: float, tried: TriedGrasp, cfg: SimConfig) -> bool:
    """Whether a grasp at ``position_m`` with ``yaw_rad`` (world) repeats ``tried``."""
    near = float(np.linalg.norm(np.asarray(position_m) - tried[0])) <= cfg.same_grasp_distance_m
    return near and _yaw_gap_rad(yaw_rad, tried[1]) <= cfg.same_grasp_yaw_rad


def choose_grasp(
    det: Detection,
    failed: Sequence[TriedGrasp],
    *,
    detector: DetectorConfig,
    cam_to_world: np.ndarray,
    cfg: SimConfig,
) -> Grasp | None:
    """The best grasp of ``det`` that repeats none of ``failed``; None when none is left.

    Objects in the order of ``det.grasps``, each object's valid candidates in its ranking.
    ``detector`` and ``cam_to_world`` must be what ``det`` was detected with.
    """

    def untried(g: Grasp) -> bool:
        return not any(same_grasp(*world_pose(g), f, cfg) for f in failed)

    for best in det.grasps:
        if untried(best):  # the usual case: no need to build the alternatives
            return best
        alternatives = grasps_of(det, best.object_id, config=detector, cam_to_base=cam_to_world)
        g = next((g for g in alternatives if untried(g)), None)
        if g is not None:
            return g
    return None


def world_pose(g: Grasp) -> TriedGrasp:
    """A grasp's world position and yaw (it was detected with ``cam_to_base``)."""
    if g.position_base_m is None or g.yaw_base_rad is None:
        raise ValueError("the grasp has no base-frame pose: detect with cam_to_base")
    return g.position_base_m, float(g.yaw_base_rad)
