"""Result records: :class:`Grasp`, :class:`ObjectRegion`, :class:`Detection`.

Frames: ``*_cam`` is the camera's optical frame (x right, y down, z forward), ``*_base``
the robot base frame given by a 4x4 ``cam_to_base`` transform. The gripper frame has
x = closing direction, z = approach direction (towards the object), y = z cross x.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .core.camera import Intrinsics
from .stages.loops import Loop
from .stages.selection import REASONS, CandidateSet

__all__ = ["Detection", "Grasp", "ObjectRegion"]


def _list(a: np.ndarray | None) -> Any:
    return None if a is None else np.asarray(a, dtype=np.float64).round(6).tolist()


@dataclass(frozen=True, eq=False)
class Grasp:
    """One top-down parallel-jaw grasp.

    Attributes
    ----------
    u_px, v_px : float
        Grasp centre in the image (column, row).
    angle_rad : float
        Closing direction in the image, from +u (right) towards +v (down), in [-pi/2, pi/2).
    length_px, breadth_px : float
        Gripper rectangle at full opening and finger width, projected at the grasp depth.
    opening_px, opening_m : float
        Opening the grasp needs: object width along the closing line plus margins.
    position_cam_m : (3,) float64
        Grasp point on the object's top surface, camera frame.
    grasp_depth_m : float
        How far below ``position_cam_m``, along the approach, the fingertips may go: the
        clearance the finger regions passed with.
    closing_cam, approach_cam : (3,) float64
        Unit closing and approach directions, camera frame.
    yaw_cam_rad : float
        Angle of the closing direction about the camera's z axis, from +x towards +y.
    object_id : int
        Index of the object in :attr:`Detection.objects`.
    centroid_distance_px : float
        Distance from the centre to the object's centroid.
    pose_cam : (4, 4) float64
        Gripper pose in the camera frame.
    pose_base, position_base_m, yaw_base_rad, approach_base
        The same in the robot base frame, when ``cam_to_base`` was given; else None.
    position_support_m, yaw_support_rad : optional
        Support planning: the grasp point and the closing direction's angle about the
        support normal, in the support frame (z along the normal, see
        :class:`~skelgrasp.scene.support.Support`).
    centroid_distance_m : float, optional
        Support planning: distance from the centre to the object's centroid.
    relies_on_unseen : bool
        A finger goes down into space the camera did not see: on the support, an unseen
        cell whose line of sight passes above the fingertips, tested as the support
        continuing under a shadow (``PlanConfig.shadows="bounded"``); in the camera
        image, a pixel without depth. An object wholly hidden there would stop the
        finger; ``PlanConfig.shadows="solid"`` refuses such grasps.
    ranking : dict, optional
        Why this candidate won: ``{"method", "score", "terms": {term: value}}``, the
        terms with their units in their names (:mod:`~skelgrasp.stages.ranking`).
    """

    u_px: float
    v_px: float
    angle_rad: float
    length_px: float
    breadth_px: float
    opening_px: float
    opening_m: float
    position_cam_m: np.ndarray
    grasp_depth_m: float
    closing_cam: np.ndarray
    approach_cam: np.ndarray
    yaw_cam_rad: float
    object_id: int
    centroid_distance_px: float
    pose_cam: np.ndarray
    pose_base: np.ndarray | None = None
    position_base_m: np.ndarray | None = None
    yaw_base_rad: float | None = None
    approach_base: np.ndarray | None = None
    position_support_m: np.ndarray | None = None
    yaw_support_rad: float | None = None
    centroid_distance_m: float | None = None
    relies_on_unseen: bool = False
    ranking: dict[str, Any] | None = None

    def corners_uv(self, length_px: float | None = None) -> np.ndarray:
        """Rectangle corners ``(4, 2)`` as ``(u, v)``; length defaults to ``length_px``."""
        length = self.length_px if length_px is None else length_px
        return rectangle_corners(self.u_px, self.v_px, self.angle_rad, length, self.breadth_px)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "u_px": round(self.u_px, 3),
            "v_px": round(self.v_px, 3),
            "angle_rad": round(self.angle_rad, 6),
            "length_px": round(self.length_px, 3),
            "breadth_px": round(self.breadth_px, 3),
            "opening_px": round(self.opening_px, 3),
            "opening_m": round(self.opening_m, 6),
            "position_cam_m": _list(self.position_cam_m),
            "grasp_depth_m": round(self.grasp_depth_m, 6),
            "closing_cam": _list(self.closing_cam),
            "approach_cam": _list(self.approach_cam),
            "yaw_cam_rad": round(self.yaw_cam_rad, 6),
            "object_id": self.object_id,
            "centroid_distance_px": round(self.centroid_distance_px, 3),
            "pose_cam": _list(self.pose_cam),
            "relies_on_unseen": self.relies_on_unseen,
        }
        if self.pose_base is not None:
            out["position_base_m"] = _list(self.position_base_m)
            out["pose_base"] = _list(self.pose_base)
            out["yaw_base_rad"] = round(float(self.yaw_base_rad), 6)  # type: ignore[arg-type]
            if self.approach_base is not None:
                out["approach_base"] = _list(self.approach_base)
        if self.position_support_m is not None:
            out["position_support_m"] = _list(self.position_support_m)
            out["yaw_support_rad"] = round(float(self.yaw_support_rad), 6)  # type: ignore[arg-type]
            out["centroid_distance_m"] = round(float(self.centroid_distance_m), 6)  # type: ignore[arg-type]
        if self.ranking is not None:
            out["ranking"] = self.ranking
        return out


def rectangle_corners(
    u_px: float, v_px: float, angle_rad: float, length_px: float, breadth_px: float
) -> np.ndarray:
    """Corners ``(4, 2)`` ``(u, v)`` of a rectangle with its length along ``angle_rad``."""
    d = np.array([np.cos(angle_rad), np.sin(angle_rad)]) * length_px / 2
    e = np.array([-np.sin(angle_rad), np.cos(angle_rad)]) * breadth_px / 2
    c = np.array([u_px, v_px])
    return np.stack([c - d - e, c + d - e, c + d + e, c - d + e])


@dataclass(frozen=True, eq=False)
class ObjectRegion:
    """One object found in the frame, with its intermediates.

    Attributes
    ----------
    object_id : int
    loop : Loop
        The closed boundary loop.
    region : (H, W) bool
    centroid_uv : (float, float)
    skeleton : (H, W) bool
    candidates : CandidateSet
        Every candidate of the active strategy, with its rejection reason.
    ranking : RankingTerms, optional
        The ranking terms and score of every valid candidate.
    roundness : float
        The region's minor over major second moment
        (:func:`~skelgrasp.stages.candidates.roundness`): 1 for a disc, 0 for a line.
    """

    object_id: int
    loop: Loop
    region: np.ndarray
    centroid_uv: tuple[float, float]
    skeleton: np.ndarray
    candidates: CandidateSet
    ranking: Any = None
    roundness: float = 0.0

    def rejection_counts(self) -> dict[str, int]:
        """How many candidates failed for each reason (``"valid"`` for those that passed)."""
        counts = np.bincount(self.candidates.reason.astype(np.int64), minlength=len(REASONS))
        return {(name or "valid"): int(c) for name, c in zip(REASONS, counts) if c}


@dataclass(frozen=True, eq=False)
class Detection:
    """Everything one detection computed.

    Attributes
    ----------
    grasps : tuple of Grasp
        The best grasp of every object that has one: nearest object first among
        those scoring at least ``RankingConfig.confident_score``, then the others
        (:func:`~skelgrasp.stages.ranking.object_order`; the paper's rule: nearest first).
    objects : tuple of ObjectRegion
        Every object, in the loop order (nearest the camera first). With
        ``plan_in="support"`` their regions, skeletons and candidates are in height-map
        cells (``u`` = column, ``v`` = row of :attr:`heightmap`).
    depth : (H, W) float32
        The z-depth the detector saw, 0 where invalid.
    intrinsics : Intrinsics
    boundary_score : (H, W) float32
        Eq. (4)'s score. With ``plan_in="support"`` a cell that a bound proves below
        the threshold (``boundary.flat_bound``, ``boundary.noise_bound``) may hold 0
        instead; its label is the same.
    boundary_raw, boundary : (H, W) bool
        Boundary mask before and after cleanup.
    curves : (H, W) bool
        Thinned boundary curves that the loop walk follows. These four are height-map
        sized with ``plan_in="support"``.
    timings_ms : dict
        Milliseconds per stage and ``"total"`` (wall clock). On the height map the
        stages that run on the helper thread add its time to the calling thread's, so
        the stages may sum to more than ``"total"``.
    strategy : str
    reason : str or None
        Why no grasp was found, when none was.
    plan_in : {"camera", "support"}
        Where the stages ran.
    support : Support or None
        The support surface and frame (support planning).
    heightmap : HeightMap or None
        The height map the stages ran on (support planning), with its workspace.
    edges : (H, W) bool or None
        The crease and colour edges that cut the objects' footprint
        (:mod:`skelgrasp.stages.edges`; height-map sized with ``plan_in="support"``), None when
        none were computed.
    """

    grasps: tuple[Grasp, ...]
    objects: tuple[ObjectRegion, ...]
    depth: np.ndarray
    intrinsics: Intrinsics
    boundary_score: np.ndarray
    boundary_raw: np.ndarray
    boundary: np.ndarray
    curves: np.ndarray
    strategy: str
    timings_ms: dict[str, float] = field(default_factory=dict)
    reason: str | None = None
    plan_in: str = "camera"
    support: Any = None
    heightmap: Any = None
    edges: np.ndarray | None = None

    @property
    def best(self) -> Grasp | None:
        """The first-ranked grasp, or None."""
        return self.grasps[0] if self.grasps else None

    def region_masks(self) -> np.ndarray:
        """Every object's region as a camera-image mask.

        Returns
        -------
        (N, H, W) bool
            One mask per entry of :attr:`objects`, on the grid of :attr:`depth`. In the
            camera image (``plan_in="camera"``) that is the region itself. With support
            planning, a pixel belongs to an object when its 3-D point (valid depth only)
            falls in one of the region's height-map cells
            (:meth:`~skelgrasp.scene.heightmap.HeightMap.cells_of_pixels`); masks may then overlap
            where the regions' cells do.
        """
        out = np.zeros((len(self.objects), *self.depth.shape[:2]), dtype=bool)
        if self.heightmap is None:
            for k, obj in enumerate(self.objects):
                out[k] = obj.region
            return out
        cells = self.heightmap.cells_of_pixels(
            self.depth, self.intrinsics, self.support.cam_to_support
        )
        inside, flat = cells >= 0, np.maximum(cells, 0)
        for k, obj in enumerate(self.objects):
            out[k] = inside & obj.region.reshape(-1)[flat]
        return out

    def to_dict(self, *, version: str) -> dict[str, Any]:
        """The JSON document of ``skelgrasp detect --json`` (see the README)."""
        out: dict[str, Any] = {
            "grasps": [g.to_dict() for g in self.grasps],
            "objects": len(self.objects),
            "strategy": self.strategy,
            "timing_ms": {k: round(v, 3) for k, v in self.timings_ms.items()},
            "rejections": [o.rejection_counts() for o in self.objects],
            "plan_in": self.plan_in,
            "skelgrasp_version": version,
        }
        if self.support is not None:
            out["support"] = self.support.to_dict()
        if self.heightmap is not None:
            out["heightmap"] = self.heightmap.to_dict()
        if not self.grasps:
            out["reason"] = self.reason
        return out


def no_grasp_reason(boundary: np.ndarray, loops: list, objects: list[ObjectRegion]) -> str:
    if not boundary.any():
        return "no boundary points"
    if not loops:
        return "no closed boundary loop"
    if not objects:
        return "no loop encloses an object region of plausible size"
    counts = np.zeros(len(REASONS), dtype=np.int64)
    for obj in objects:
        counts += np.bincount(obj.candidates.reason.astype(np.int64), minlength=len(REASONS))
    if counts.sum() == 0:
        return "no grasp candidate"
    worst = REASONS[int(np.argmax(counts[1:])) + 1]
    return f"no valid candidate (most were rejected as {worst})"
