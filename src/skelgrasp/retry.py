"""Which grasp to try next: never one that already failed on the same scene.

A deterministic detector on an unchanged scene proposes the same grasp again, so a
robot that retries after a failure repeats it (VGN's clutter-removal protocol ends a
round after two failures in a row for that reason). Here a grasp within
:attr:`RetryRule.distance_m` (base-frame position) and :attr:`RetryRule.yaw_rad` (yaw
modulo pi: the parallel-jaw hand is symmetric) of a grasp that failed before is
skipped: the pick takes the same object's next valid candidate in the detector's
ranking (:func:`skelgrasp.grasps_of`), then the other objects' in the detector's object
order. The simulated benchmark (:mod:`skelgrasp.sim.protocol`) and the robot loop
(:mod:`skelgrasp.robot.loop`) both use it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .candidates import wrap_angle
from .config import DetectorConfig
from .detector import grasps_of
from .errors import InputError
from .result import Detection, Grasp

__all__ = ["NO_UNTRIED_GRASP", "RetryRule", "TriedGrasp", "base_pose"]

NO_UNTRIED_GRASP = "every valid grasp repeats one that failed"
"""Why a run ends with ``no grasp`` when the detector found grasps, all tried before."""

TriedGrasp = tuple[np.ndarray, float]
"""A grasp that was tried: base-frame position ``(3,)`` in metres and yaw in radians."""


@dataclass(frozen=True)
class RetryRule:
    """When a grasp repeats one that was tried.

    Attributes
    ----------
    distance_m : float
        Largest distance between the two base-frame positions.
    yaw_rad : float
        Largest angle between the two closing directions, modulo pi.
    """

    distance_m: float = 0.01
    yaw_rad: float = math.radians(15.0)

    def __post_init__(self) -> None:
        for name in ("distance_m", "yaw_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"retry {name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise InputError(f"retry {name} must be > 0, got {value!r}")

    def repeats(self, position_m: np.ndarray, yaw_rad: float, tried: TriedGrasp) -> bool:
        """Whether a grasp at ``position_m`` with ``yaw_rad`` (base frame) repeats
        ``tried``."""
        near = float(np.linalg.norm(np.asarray(position_m) - tried[0])) <= self.distance_m
        # The angle between the two closing directions, modulo pi, in [0, pi/2].
        return near and abs(float(wrap_angle(yaw_rad - tried[1]))) <= self.yaw_rad

    def choose(
        self,
        det: Detection,
        failed: Sequence[TriedGrasp],
        *,
        detector: DetectorConfig,
        cam_to_base: np.ndarray,
    ) -> Grasp | None:
        """The best grasp of ``det`` that repeats none of ``failed``; None when none is
        left.

        Objects in the order of ``det.grasps``, each object's valid candidates in its
        ranking. ``detector`` and ``cam_to_base`` must be what ``det`` was detected with.
        """

        def untried(g: Grasp) -> bool:
            return not any(self.repeats(*base_pose(g), f) for f in failed)

        for best in det.grasps:
            if untried(best):  # the usual case: no need to build the alternatives
                return best
            alternatives = grasps_of(det, best.object_id, config=detector, cam_to_base=cam_to_base)
            g = next((g for g in alternatives if untried(g)), None)
            if g is not None:
                return g
        return None


def base_pose(g: Grasp) -> TriedGrasp:
    """A grasp's base-frame position and yaw (it was detected with ``cam_to_base``)."""
    if g.position_base_m is None or g.yaw_base_rad is None:
        raise ValueError("the grasp has no base-frame pose: detect with cam_to_base")
    return g.position_base_m, float(g.yaw_base_rad)
