"""One pick-and-place attempt: the paper's motion control (Sec. IV-B) in simulation.

View pose -> vision -> pre-grasp point above the grasp -> descend -> close -> lift ->
move over the tote -> open -> view pose. Only the hand is simulated; it jumps from the
view pose to the pre-grasp point (free-space arm motion is not measured) and moves
physically from there on.

Grasp depth (ours; the detector gives a point on the object's top surface): the
fingertips go ``min(grasp_depth_m, grasp_depth_fraction * h, Grasp.grasp_depth_m)``
below the surface, where ``h`` is the surface's height above the table and
``Grasp.grasp_depth_m`` the depth the detector found free under both fingers, and never
closer than ``table_clearance_m`` to the table. So a flat object is held at half its
height, a tall one 3 cm below its top, and an object on a pile no deeper than the floor
the detector saw beside it. In a bin, heights count from the bin's floor, and after the
lift the hand rises straight up until the fingertips are ``bin_exit_clearance_m`` above
the rim before it moves over the tote. The walls are solid: a finger that lands on a
wall is blocked on descent, as on a robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import SimConfig
from .scene import Bin, SimScene

__all__ = ["FAILURES", "AttemptOutcome", "execute_grasp", "grasp_tip_z"]

FAILURES = (
    "pre-grasp pose in collision",
    "blocked on descent",
    "empty grasp",
    "closed on another object",
    "slipped during lift",
    "dropped in transport",
    "missed the tote",
)


@dataclass(frozen=True)
class AttemptOutcome:
    """What happened in one attempt.

    ``reason`` is "" on success, else one of :data:`FAILURES`. ``hit`` lists what the
    hand touched before closing (``object i``, ``table``, ``tote``). ``placed`` and
    ``fell`` are the objects that ended in the tote or off the table in this attempt.
    """

    success: bool
    reason: str
    target: int | None
    hit: tuple[str, ...]
    placed: tuple[int, ...]
    fell: tuple[int, ...]
    tip_z_m: float
    opening_m: float
    snapshot: np.ndarray | None = field(default=None, repr=False, compare=False)


def grasp_tip_z(
    surface_z_m: float,
    cfg: SimConfig,
    *,
    allowed_below_m: float | None = None,
    floor_z_m: float = 0.0,
) -> float:
    """Fingertip height for a grasp whose top-surface point is at ``surface_z_m`` (world);
    ``allowed_below_m`` is the detector's ``Grasp.grasp_depth_m`` when it has one, and
    ``floor_z_m`` the height of what the objects lie on (the table, or a bin's floor)."""
    m = cfg.motion
    height = max(surface_z_m - floor_z_m, 0.0)
    below = min(m.grasp_depth_m, m.grasp_depth_fraction * height)
    if allowed_below_m is not None:
        below = min(below, allowed_below_m)
    return max(surface_z_m - below, floor_z_m + m.table_clearance_m)


def _in_tote(pos: np.ndarray, cfg: SimConfig) -> bool:
    s = cfg.scene
    tx, ty = s.tote_center_m
    half = s.tote_inner_half_m
    return bool(
        abs(pos[0] - tx) < half and abs(pos[1] - ty) < half and pos[2] < s.tote_wall_height_m
    )


def _fell(pos: np.ndarray, cfg: SimConfig, bin: Bin | None) -> bool:
    """Below the table top, or out of the workspace: the bin's inside, else the table
    workspace (``cfg.scene.workspace_half_m``) within the camera's view of the table."""
    if pos[2] < -0.03:
        return True
    if bin is not None:
        return not bin.holds_xy(pos)
    cam = cfg.camera
    view_x = cam.height_m * (cam.width_px / 2) / cam.focal_px - 0.03
    view_y = cam.height_m * (cam.height_px / 2) / cam.focal_px - 0.03
    work_x, work_y = cfg.scene.workspace_half_m
    return bool(abs(pos[0]) > min(view_x, work_x) or abs(pos[1]) > min(view_y, work_y))


def _nearest_object(scene: SimScene, xy: np.ndarray) -> int | None:
    best, best_d = None, np.inf
    for i in scene.active():
        d = float(np.linalg.norm(scene.object_pos(i)[:2] - xy))
        if d < best_d:
            best, best_d = i, d
    return best


def sweep(scene: SimScene, cfg: SimConfig) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Remove objects in the tote (placed) and off the table or out of the bin (fell);
    return both."""
    placed, fell = [], []
    for i in scene.active():
        pos = scene.object_com(i)
        if _in_tote(pos, cfg):
            placed.append(i)
            scene.remove(i)
        elif _fell(pos, cfg, scene.bin):
            fell.append(i)
            scene.remove(i)
    return tuple(placed), tuple(fell)


def execute_grasp(
    scene: SimScene,
    position_world_m: np.ndarray,
    yaw_rad: float,
    opening_m: float,
    cfg: SimConfig,
    *,
    allowed_below_m: float | None = None,
    snapshot: bool = False,
) -> AttemptOutcome:
    """Run the motion cycle for a grasp at ``position_world_m`` (on the top surface).

    The hand ends at the view pose and the scene is settled, with placed and fallen
    objects removed. With ``snapshot``, a failed attempt carries the view camera's RGB
    picture of the hand at the grasp, just after closing (or where it got stuck).
    """
    m, h = cfg.motion, cfg.hand
    pos = np.asarray(position_world_m, dtype=np.float64)
    tip_z = grasp_tip_z(
        float(pos[2]), cfg, allowed_below_m=allowed_below_m, floor_z_m=scene.floor_z_m
    )
    open_m = float(min(h.max_opening_m, opening_m + m.opening_margin_m))
    target = scene.ray_object(pos)
    if target is None:
        target = _nearest_object(scene, pos[:2])
    hit: set[str] = set()

    def record_hits() -> None:
        for _, other in scene.hand_contacts():
            hit.add(scene.geom_label(other))

    shot: list[np.ndarray] = []

    def take_snapshot() -> None:
        # Rendering does not touch the physics state, so results do not depend on it.
        if snapshot:
            shot[:] = [scene.render_rgb()]

    def finish(success: bool, reason: str) -> AttemptOutcome:
        if not shot:
            take_snapshot()
        picture = shot[0] if shot and not success else None
        scene.move(0.2, opening_m=h.max_opening_m)
        scene.park()
        scene.settle(m.settle_max_s, m.settle_speed_m_s)
        placed, fell = sweep(scene, cfg)
        if success and target not in placed:
            success, reason = False, "missed the tote"
        return AttemptOutcome(
            success, reason, target, tuple(sorted(hit)), placed, fell, tip_z, open_m, picture
        )

    pre = np.array([pos[0], pos[1], pos[2] + m.pregrasp_height_m])
    scene.teleport_hand(pre, yaw_rad, open_m)
    record_hits()
    if hit:
        return finish(False, "pre-grasp pose in collision")

    grasp = np.array([pos[0], pos[1], tip_z])
    scene.move(m.descend_s, xyz=grasp, on_step=record_hits)
    scene.step(0.1, on_step=record_hits)
    if scene.hand_state()[2] - tip_z > m.blocked_tolerance_m:
        return finish(False, "blocked on descent")

    z0 = scene.object_com(target)[2] if target is not None else 0.0
    scene.move(m.close_s, opening_m=0.0)
    scene.step(0.1)
    take_snapshot()
    between = scene.objects_between_fingers()
    if not between:
        return finish(False, "empty grasp")
    if target not in between:
        return finish(False, "closed on another object")

    lift = grasp + [0, 0, m.lift_height_m]
    scene.move(m.lift_s, xyz=lift)
    scene.step(0.2)
    rise = scene.object_com(target)[2] - z0
    if rise < m.held_rise_m or target not in scene.objects_between_fingers():
        return finish(False, "slipped during lift")

    tx, ty = cfg.scene.tote_center_m
    carry_z = max(lift[2], cfg.scene.tote_wall_height_m + 0.1)
    if scene.bin is not None:
        exit_z = scene.bin.wall_height_m + m.bin_exit_clearance_m
        if exit_z > lift[2]:
            scene.move(m.lift_s, xyz=(lift[0], lift[1], exit_z))
        carry_z = max(carry_z, exit_z)
    scene.move(m.transport_s, xyz=(tx, ty, carry_z))
    scene.step(0.1)
    if target not in scene.objects_between_fingers():
        return finish(False, "dropped in transport")
    scene.move(0.2, opening_m=h.max_opening_m)
    scene.step(m.release_s)
    return finish(True, "")
