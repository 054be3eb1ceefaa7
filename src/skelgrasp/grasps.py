"""Which grasp to try next: never one that already failed on the same scene.

A deterministic detector on an unchanged scene proposes the same grasp again, so a
robot that retries after a failure repeats it (VGN's clutter-removal protocol ends a
round after two failures in a row for that reason). Here a grasp within
:attr:`RetryRule.distance_m` (base-frame position) and :attr:`RetryRule.yaw_rad` (yaw
modulo pi: the parallel-jaw hand is symmetric) of a grasp that failed before is
skipped: the pick takes the same object's next valid candidate in the detector's
ranking (:func:`skelgrasp.grasps_of`), then the other objects' in the detector's object
order. Right after a failed pick, the object that failed (the region, seen from
above, within :attr:`RetryRule.object_m` of the failed grasp's centre: the attempt may
have moved the object a little) goes after the other objects, so a second, slightly
shifted grasp on an object that just slipped is not the next pick while others remain.
The simulated benchmark (:mod:`skelgrasp.sim.protocol`) and the robot loop
(:mod:`skelgrasp.robot.loop`) both use it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import DetectorConfig
from .core.camera import Intrinsics, project_points
from .core.errors import InputError
from .core.transforms import check_transform, gripper_pose
from .result import Detection, Grasp, ObjectRegion
from .scene.heightmap import TOP_M, HeightMap
from .stages.candidates import wrap_angle
from .stages.ranking import GraspMaker, ranked_candidates, ranked_grasp
from .stages.selection import CandidateSet, finger_pixels

__all__ = ["NO_UNTRIED_GRASP", "RetryRule", "TriedGrasp", "base_pose", "objects_near"]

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
    object_m : float
        Right after a failed pick, an object whose region (seen from above) comes
        within this distance of the failed grasp's centre is taken for the object that
        failed, and goes after the others.
    """

    distance_m: float = 0.01
    yaw_rad: float = math.radians(15.0)
    object_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("distance_m", "yaw_rad", "object_m"):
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
        just_failed: TriedGrasp | None = None,
    ) -> Grasp | None:
        """The best grasp of ``det`` that repeats none of ``failed``; None when none is
        left.

        Objects in the order of ``det.grasps``, each object's valid candidates in its
        ranking; with ``just_failed`` (the previous pick, which failed), the objects
        whose region comes within :attr:`object_m` of its centre go last. ``detector``
        and ``cam_to_base`` must be what ``det`` was detected with.
        """

        def untried(g: Grasp) -> bool:
            return not any(self.repeats(*base_pose(g), f) for f in failed)

        order = list(det.grasps)
        if just_failed is not None:
            near = objects_near(det, just_failed[0], cam_to_base, self.object_m)
            order = [g for g in order if g.object_id not in near] + [
                g for g in order if g.object_id in near
            ]
        for best in order:
            if untried(best):  # the usual case: no need to build the alternatives
                return best
            alternatives = grasps_of(det, best.object_id, config=detector, cam_to_base=cam_to_base)
            g = next((g for g in alternatives if untried(g)), None)
            if g is not None:
                return g
        return None


def objects_near(
    det: Detection, position_base_m: np.ndarray, cam_to_base: np.ndarray, reach_m: float
) -> set[int]:
    """The ids of the objects of ``det`` whose region, seen from above, comes within
    ``reach_m`` of a base-frame point: on the height map's cells (support planning), or
    in the camera image at the point's depth."""
    base_to_cam = np.linalg.inv(cam_to_base)
    point_cam = base_to_cam[:3, :3] @ np.asarray(position_base_m) + base_to_cam[:3, 3]
    if det.heightmap is not None and det.support is not None:
        to_support = det.support.cam_to_support
        point = to_support[:3, :3] @ point_cam + to_support[:3, 3]
        u, v = det.heightmap.support_to_cell(point[:2])
        reach = reach_m / det.heightmap.cell_m
    else:
        if point_cam[2] <= 0:
            return set()
        u, v = project_points(point_cam[None], det.intrinsics)[0]
        reach = reach_m * det.intrinsics.fx / point_cam[2]
    k = int(np.ceil(reach))
    r, c = int(round(float(v))), int(round(float(u)))
    rows = slice(max(r - k, 0), max(r + k + 1, 0))
    cols = slice(max(c - k, 0), max(c + k + 1, 0))
    return {obj.object_id for obj in det.objects if obj.region[rows, cols].any()}


def base_pose(g: Grasp) -> TriedGrasp:
    """A grasp's base-frame position and yaw (it was detected with ``cam_to_base``)."""
    if g.position_base_m is None or g.yaw_base_rad is None:
        raise ValueError("the grasp has no base-frame pose: detect with cam_to_base")
    return g.position_base_m, float(g.yaw_base_rad)


def _in_the_base(
    pose_cam: np.ndarray, cam_to_base: np.ndarray | None, *, approach: bool
) -> dict[str, Any]:
    """A grasp's ``*_base`` fields (none without ``cam_to_base``); ``approach``: also the
    approach direction (the support path's grasps approach along the support's normal)."""
    if cam_to_base is None:
        return {}
    pose_base = cam_to_base @ pose_cam
    fields: dict[str, Any] = {
        "pose_base": pose_base,
        "position_base_m": pose_base[:3, 3].copy(),
        "yaw_base_rad": math.atan2(pose_base[1, 0], pose_base[0, 0]),
    }
    if approach:
        fields["approach_base"] = pose_base[:3, 2].copy()
    return fields


def _deproject(u: float, v: float, z: float, intr: Intrinsics) -> np.ndarray:
    return np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z])


def relies_on_unseen_support(
    obj: ObjectRegion, i: int, hm: HeightMap, config: DetectorConfig
) -> bool:
    """Whether a finger of candidate ``i`` goes down into space the camera did not see:
    a finger sample on an unknown cell whose line of sight passes above the fingertips
    (:attr:`HeightMap.hidden_m`), where an object wholly in shadow could stand."""
    c: CandidateSet = obj.candidates
    rows, cols = finger_pixels(c, i, config.gripper, config.selection, hm.shape)
    unseen = ~hm.known[rows, cols]
    if not unseen.any():
        return False
    hidden = hm.hidden_m[rows[unseen], cols[unseen]]
    return bool(np.any(TOP_M - hidden <= c.block_level[i]))


def relies_on_unseen_image(
    obj: ObjectRegion, i: int, depth: np.ndarray, config: DetectorConfig
) -> bool:
    """Whether a finger of candidate ``i`` lies on a pixel without depth (a shadow or a
    dropout, which the camera-image selection lets the fingers through)."""
    rows, cols = finger_pixels(obj.candidates, i, config.gripper, config.selection, depth.shape)
    return bool(np.any(depth[rows, cols] <= 0))


def make_grasp(
    obj: ObjectRegion,
    i: int,
    intr: Intrinsics,
    cam_to_base: np.ndarray | None,
    ranking: dict[str, Any] | None = None,
    *,
    depth: np.ndarray,
    config: DetectorConfig,
) -> Grasp:
    """A grasp from camera-image candidate ``i`` of ``obj``, found in ``depth`` (the image
    the selection tested it on)."""
    c: CandidateSet = obj.candidates
    u, v = (float(x) for x in c.centres_uv[i])
    angle = float(c.angles_rad[i])
    z = float(c.surface_depth_m[i])
    position = _deproject(u, v, z, intr)
    ahead = _deproject(u + np.cos(angle), v + np.sin(angle), z, intr)
    closing = (ahead - position) / np.linalg.norm(ahead - position)
    approach = np.array([0.0, 0.0, 1.0])
    pose_cam = gripper_pose(position, closing, approach)
    extra = _in_the_base(pose_cam, cam_to_base, approach=False)
    return Grasp(
        u_px=u,
        v_px=v,
        angle_rad=angle,
        length_px=float(c.length_px[i]),
        breadth_px=float(c.breadth_px[i]),
        opening_px=float(c.opening_px[i]),
        opening_m=float(c.opening_m[i]),
        position_cam_m=position,
        grasp_depth_m=float(c.grasp_depth_m[i]),
        closing_cam=closing,
        approach_cam=approach,
        yaw_cam_rad=float(np.arctan2(closing[1], closing[0])),
        object_id=obj.object_id,
        centroid_distance_px=float(c.centroid_distance_px[i]),
        pose_cam=pose_cam,
        relies_on_unseen=relies_on_unseen_image(obj, i, depth, config),
        ranking=ranking,
        **extra,  # type: ignore[arg-type]
    )


def make_grasp_on_support(
    obj: ObjectRegion,
    i: int,
    hm: HeightMap,
    support_to_cam: np.ndarray,
    intr: Intrinsics,
    cam_to_base: np.ndarray | None,
    config: DetectorConfig,
    ranking: dict[str, Any] | None = None,
) -> Grasp:
    """A grasp from height-map cell coordinates: the pose in the support frame (approach
    down the normal), then the camera and base frames, and its rectangle projected back
    into the camera image."""
    c: CandidateSet = obj.candidates
    gu, gv = (float(x) for x in c.centres_uv[i])
    angle_g = float(c.angles_rad[i])
    # The grasp centre and the object's centroid, in the support frame.
    (x, y), (cu, cv) = hm.cell_to_support(
        np.array([gu, obj.centroid_uv[0]]), np.array([gv, obj.centroid_uv[1]])
    ).tolist()
    top = TOP_M - float(c.surface_depth_m[i])
    position_s = np.array([x, y, top])
    cos_g, sin_g = math.cos(angle_g), math.sin(angle_g)
    closing_s = np.array([cos_g, -sin_g, 0.0])  # rows run along -y
    approach_s = np.array([0.0, 0.0, -1.0])
    pose_s = gripper_pose(position_s, closing_s, approach_s)
    pose_cam = support_to_cam @ pose_s
    position = pose_cam[:3, 3].copy()
    closing = pose_cam[:3, 0].copy()
    approach = pose_cam[:3, 2].copy()
    # The rectangle in the image: its centre and the ends of its axes, projected (in
    # plain floats: a handful of points, where array calls would cost more).
    half_len = config.gripper.max_opening_m / 2
    half_open = float(c.opening_m[i]) / 2
    half_b = config.gripper.finger_width_m / 2
    to_cam = support_to_cam.tolist()

    def pixel(along: float, across: float) -> tuple[float, float]:
        """``(u, v)`` of the point ``along`` the closing line and ``across`` it."""
        p = (x + along * cos_g + across * sin_g, y - along * sin_g + across * cos_g, top)
        xc, yc, zc = (row[0] * p[0] + row[1] * p[1] + row[2] * p[2] + row[3] for row in to_cam[:3])
        return intr.fx * xc / zc + intr.cx, intr.fy * yc / zc + intr.cy

    centre_uv = pixel(0.0, 0.0)
    (u1, v1), (u2, v2) = pixel(half_len, 0.0), pixel(-half_len, 0.0)
    (u3, v3), (u4, v4) = pixel(half_open, 0.0), pixel(-half_open, 0.0)
    (u5, v5), (u6, v6) = pixel(0.0, half_b), pixel(0.0, -half_b)
    angle = math.atan2(v1 - v2, u1 - u2)
    angle = (angle + math.pi / 2) % math.pi - math.pi / 2  # [-pi/2, pi/2)
    extra = _in_the_base(pose_cam, cam_to_base, approach=True)
    return Grasp(
        u_px=centre_uv[0],
        v_px=centre_uv[1],
        angle_rad=angle,
        length_px=math.hypot(u1 - u2, v1 - v2),
        breadth_px=math.hypot(u5 - u6, v5 - v6),
        opening_px=math.hypot(u3 - u4, v3 - v4),
        opening_m=float(c.opening_m[i]),
        position_cam_m=position,
        grasp_depth_m=float(c.grasp_depth_m[i]),
        closing_cam=closing,
        approach_cam=approach,
        yaw_cam_rad=math.atan2(closing[1], closing[0]),
        object_id=obj.object_id,
        centroid_distance_px=float(c.centroid_distance_px[i]),
        pose_cam=pose_cam,
        position_support_m=position_s,
        yaw_support_rad=math.atan2(closing_s[1], closing_s[0]),
        centroid_distance_m=math.hypot(x - cu, y - cv),
        relies_on_unseen=relies_on_unseen_support(obj, i, hm, config),
        ranking=ranking,
        **extra,  # type: ignore[arg-type]
    )


def grasps_of(
    det: Detection,
    object_id: int,
    *,
    config: DetectorConfig = DetectorConfig(),
    cam_to_base: np.ndarray | None = None,
) -> Iterator[Grasp]:
    """Every valid candidate of one object as a grasp, best first.

    The order is the object's ranking (``config.ranking``: the geometric score, or the
    paper's nearest-the-centroid rule, as :func:`detect` ranks), so the first grasp is
    the object's grasp in ``det.grasps``; the next ones are alternatives, e.g. for a
    robot whose first attempt failed. Grasps are built lazily, on either planning path.

    Parameters
    ----------
    det : Detection
        What :func:`detect` or :func:`detect_cloud` returned.
    object_id : int
        Index into ``det.objects`` (``Grasp.object_id``).
    config, cam_to_base
        The detector config and camera pose ``det`` was detected with; ``cam_to_base``
        ``(4, 4)`` adds the ``*_base`` fields.

    Returns
    -------
    iterator of Grasp
        Empty when the object has no valid candidate.

    Raises
    ------
    InputError
        On an ``object_id`` outside ``det.objects`` or a bad ``cam_to_base``.
    """
    if not 0 <= object_id < len(det.objects):
        raise InputError(
            f"object_id must be in [0, {len(det.objects)}) (the detection's objects), "
            f"got {object_id}"
        )
    cam_to_base = None if cam_to_base is None else check_transform(cam_to_base, "cam_to_base")
    obj = det.objects[object_id]
    make = grasp_maker(det, config, cam_to_base)
    return (ranked_grasp(obj, int(i), config, make) for i in ranked_candidates(obj, config))


def grasp_maker(
    det: Detection, config: DetectorConfig, cam_to_base: np.ndarray | None
) -> GraspMaker:
    """``make(obj, i, ranking) -> Grasp``: candidate ``i`` of one of ``det``'s objects as a
    grasp, on the path ``det`` was planned on."""
    if det.plan_in == "support":
        hm, support_to_cam = det.heightmap, det.support.support_to_cam

        def make(o: ObjectRegion, i: int, rank: dict[str, Any] | None) -> Grasp:
            return make_grasp_on_support(
                o, i, hm, support_to_cam, det.intrinsics, cam_to_base, config, rank
            )
    else:

        def make(o: ObjectRegion, i: int, rank: dict[str, Any] | None) -> Grasp:
            return make_grasp(
                o, i, det.intrinsics, cam_to_base, rank, depth=det.depth, config=config
            )

    return make
