"""The paper's pick-and-place cycle on a cell (Vohra et al., Sec. IV-B).

View pose -> detect -> pre-grasp -> descend -> close -> lift -> tote -> open -> view
pose, until the workspace is empty, no grasp is found, ``max_failures_in_row`` picks in a
row failed, the camera has no more frames, or ``max_picks`` were made. A pick never
repeats a grasp that failed before in the run (``CellConfig.retry``,
:mod:`skelgrasp.retry`): it takes the next untried one (after a failure, on another
object first), and the loop ends on "no grasp"
when none is left.

Safety rules of this loop:

* every TCP pose is checked against the workspace box and the z floor before the pick
  starts; a grasp whose poses leave it is a failed pick, and the arm does not move;
* straight-line moves between allowed poses stay allowed (the box is convex and the
  floor a plane), so checking the end points is enough;
* any :class:`~skelgrasp.robot.errors.RobotError` (an error reply, a silent device, a
  dropped connection) ends the loop at once: no further command goes to the arm or the
  gripper, whose state is then unknown.

Grasp depth (as in the simulated benchmark): the fingertips go ``min(grasp_depth_m,
grasp_depth_fraction * h, Grasp.grasp_depth_m)`` past the grasp point on the top
surface, ``h`` being the surface's height above the z floor, and never below the floor.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from ..detector import detect
from ..errors import InputError
from ..result import Grasp
from ..retry import NO_UNTRIED_GRASP, TriedGrasp, base_pose
from .base import Arm, Gripper, GripperState
from .config import CellConfig
from .errors import RobotError

__all__ = ["DryRunArm", "DryRunGripper", "LoopResult", "PickPlan", "PickRecord", "plan_pick",
           "run_loop"]  # fmt: skip

Log = Callable[[str], None]


@dataclass(frozen=True)
class PickPlan:
    """The TCP poses (4, 4, base frame) and finger widths of one pick."""

    pregrasp: np.ndarray
    grasp: np.ndarray
    lift: np.ndarray
    open_m: float
    grip_width_m: float


@dataclass(frozen=True)
class PickRecord:
    """One row of the pick CSV."""

    pick: int
    success: bool
    reason: str
    u_px: float
    v_px: float
    angle_rad: float
    opening_m: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    tip_z_m: float
    detect_ms: float


@dataclass(frozen=True)
class LoopResult:
    picks: tuple[PickRecord, ...]
    end: str
    error: str | None = None

    @property
    def successes(self) -> int:
        return sum(p.success for p in self.picks)


def plan_pick(grasp: Grasp, cfg: CellConfig) -> PickPlan:
    """Poses and widths of a pick at ``grasp`` (which needs ``pose_base``)."""
    if grasp.pose_base is None:
        raise ValueError("plan_pick needs a grasp with pose_base (detect with cam_to_base)")
    base = grasp.pose_base
    m, floor = cfg.motion, cfg.workspace.z_floor_m
    surface = base[:3, 3]
    approach = base[:3, 2]
    height = max(float(surface[2]) - floor, 0.0)
    below = min(m.grasp_depth_m, m.grasp_depth_fraction * height, float(grasp.grasp_depth_m))
    down = -float(approach[2])  # metres of height lost per metre along the approach
    if down > 1e-6:
        below = min(below, height / down)
    below = max(below, 0.0)

    def at(point: np.ndarray) -> np.ndarray:
        pose = base.copy()
        pose[:3, 3] = point
        return pose

    tip = surface + approach * below
    lift = tip + np.array([0.0, 0.0, m.lift_height_m])
    open_m = min(cfg.gripper.max_opening_m, grasp.opening_m + m.opening_margin_m)
    return PickPlan(
        pregrasp=at(surface - approach * m.pregrasp_height_m),
        grasp=at(tip),
        lift=at(lift),
        open_m=float(open_m),
        grip_width_m=float(max(grasp.opening_m - m.grip_clearance_m, 0.0)),
    )


def _xyz(pose: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.4f}" for v in pose[:3, 3]) + "] m"


def _yaw(pose: np.ndarray) -> float:
    return float(np.arctan2(pose[1, 0], pose[0, 0]))


class DryRunArm(Arm):
    """Moves nowhere: logs each motion and reports the last commanded pose."""

    def __init__(self, start_pose: np.ndarray, log: Log) -> None:
        self._pose = np.asarray(start_pose, dtype=np.float64).copy()
        self.log = log

    def move_linear(self, tcp_to_base: np.ndarray, *, speed_m_s: float, accel_m_s2: float) -> None:
        self._pose = np.asarray(tcp_to_base, dtype=np.float64).copy()

    def move_joints(self, joints_rad, *, speed_rad_s: float, accel_rad_s2: float) -> None:
        raise RobotError("a dry run has no joint state")

    def tcp_pose(self) -> np.ndarray:
        return self._pose.copy()


class DryRunGripper(Gripper):
    """Grips nothing; reports the last commanded width and "unknown" holding."""

    def __init__(self, width_m: float) -> None:
        self._width = width_m

    def home(self) -> None:
        pass

    def move(self, width_m: float) -> None:
        self._width = width_m

    def grip(self, width_m: float, force_n: float) -> bool:
        self._width = width_m
        return False

    def release(self) -> None:
        pass

    def state(self) -> GripperState:
        return GripperState(self._width, 0.0, None)


class _Motions:
    """Sends checked motions to the arm and gripper and logs each one first."""

    def __init__(self, arm: Arm, gripper: Gripper, cfg: CellConfig, log: Log) -> None:
        self.arm, self.gripper, self.cfg, self.log = arm, gripper, cfg, log

    def linear(self, name: str, pose: np.ndarray, *, slow: bool = False) -> None:
        m = self.cfg.motion
        speed = m.approach_speed_m_s if slow else m.speed_m_s
        why = self.cfg.workspace.violation(pose)
        if why:  # plans are checked before a pick starts; this is the last guard
            raise RobotError(f"refusing to move to {name}: {why}")
        self.log(f"  arm   move_linear {name:<9} {_xyz(pose)} yaw {_yaw(pose):+.3f} rad "
                 f"at {speed} m/s")  # fmt: skip
        self.arm.move_linear(pose, speed_m_s=speed, accel_m_s2=m.accel_m_s2)

    def open(self, width_m: float) -> None:
        self.log(f"  hand  move  {width_m:.4f} m")
        self.gripper.move(width_m)

    def grip(self, width_m: float) -> bool:
        force = self.cfg.gripper.force_n
        self.log(f"  hand  grip  {width_m:.4f} m, {force} N")
        return self.gripper.grip(width_m, force)

    def release(self) -> None:
        self.log("  hand  release")
        self.gripper.release()


class _CsvLog:
    """Appends one row per pick and flushes it, so a crash loses at most the current pick."""

    def __init__(self, path: Path) -> None:
        if not path.parent.is_dir():
            raise InputError(f"log.csv folder {str(path.parent)!r} does not exist")
        new = not path.exists() or path.stat().st_size == 0
        try:
            self._file: io.TextIOWrapper = open(path, "a", newline="")  # noqa: SIM115
        except OSError as exc:
            raise InputError(f"cannot write {str(path)!r}: {exc.strerror}") from None
        self._writer = csv.DictWriter(self._file, [f.name for f in fields(PickRecord)])
        if new:
            self._writer.writeheader()
            self._file.flush()

    def write(self, record: PickRecord) -> None:
        self._writer.writerow(asdict(record))
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def run_loop(
    cfg: CellConfig,
    arm: Arm,
    gripper: Gripper,
    camera,
    *,
    log: Log = print,
    max_picks: int | None = None,
    dry_run: bool = False,
    cam_to_base: np.ndarray | None = None,
) -> LoopResult:
    """Run the cycle; return the picks and why the loop ended.

    ``camera`` has ``intrinsics`` and ``capture()``. ``cam_to_base`` overrides the
    config's camera pose (the simulated cell gives its own). With ``dry_run``, ``arm``
    and ``gripper`` are only logged to (pass :class:`DryRunArm` / :class:`DryRunGripper`)
    and a pick's outcome is unknown, so failures do not end the loop.
    """
    fixed = cam_to_base if cam_to_base is not None else cfg.cam_to_base
    if fixed is None and cfg.cam_to_ee is None:
        raise InputError("the cell has no camera pose: set hand_eye.cam_to_ee or cam_to_base")
    csv_log = _CsvLog(cfg.csv)
    go = _Motions(arm, gripper, cfg, log)
    picks: list[PickRecord] = []
    failed: list[TriedGrasp] = []
    failures, end, error = 0, "", None
    try:
        go.linear("view", cfg.view_pose)
        go.open(cfg.gripper.max_opening_m)
        while True:
            if max_picks is not None and len(picks) >= max_picks:
                end = f"pick limit reached ({max_picks})"
                break
            depth = camera.capture()
            if depth is None:
                end = "no more frames"
                break
            frame_to_base = fixed if fixed is not None else arm.tcp_pose() @ cfg.cam_to_ee
            det = detect(depth, camera.intrinsics, config=cfg.detector, cam_to_base=frame_to_base)
            if not det.objects:
                end = "workspace empty: the detector finds no object"
                break
            if not det.grasps:
                end = f"no grasp: {det.reason}"
                break
            g = cfg.retry.choose(
                det, failed, detector=cfg.detector, cam_to_base=frame_to_base,
                just_failed=failed[-1] if failures else None,
            )  # fmt: skip
            if g is None:
                end = f"no grasp: {NO_UNTRIED_GRASP}"
                break
            plan = plan_pick(g, cfg)
            n = len(picks) + 1
            log(f"pick {n}: grasp at u={g.u_px:.1f} v={g.v_px:.1f} px, opening {g.opening_m:.4f} m")
            if g is not det.grasps[0]:
                first = base_pose(det.grasps[0])
                repeated = any(cfg.retry.repeats(*first, f) for f in failed)
                log(
                    "  (the detector's first grasp repeats one that failed: the next untried one)"
                    if repeated
                    else "  (the detector's first grasp is on the object that just failed: "
                    "another object first)"
                )
            reason = next(
                (f"{name} pose: {why}" for name, pose in
                 (("pre-grasp", plan.pregrasp), ("grasp", plan.grasp), ("lift", plan.lift))
                 if (why := cfg.workspace.violation(pose))),
                "",
            )  # fmt: skip
            success = False
            if reason:
                log(f"  skipped: {reason}")
            else:
                success, reason = _pick(go, plan, cfg, dry_run)
            pos = g.pose_base[:3, 3] if g.pose_base is not None else np.zeros(3)
            x, y, z = (round(float(v), 4) for v in pos)
            record = PickRecord(
                pick=n, success=success, reason=reason, u_px=round(g.u_px, 2),
                v_px=round(g.v_px, 2), angle_rad=round(g.angle_rad, 4),
                opening_m=round(g.opening_m, 4), x_m=x, y_m=y, z_m=z,
                yaw_rad=round(_yaw(plan.grasp), 4), tip_z_m=round(float(plan.grasp[2, 3]), 4),
                detect_ms=round(det.timings_ms.get("total", 0.0), 1),
            )  # fmt: skip
            picks.append(record)
            csv_log.write(record)
            log(f"  -> {'success' if success else reason if dry_run else 'failed: ' + reason}")
            if dry_run:
                continue
            failures = 0 if success else failures + 1
            if not success:
                failed.append(base_pose(g))
            if failures >= cfg.max_failures_in_row:
                end = f"{failures} failed picks in a row"
                break
    except RobotError as exc:
        end, error = f"stopped: {exc}", str(exc)
    finally:
        csv_log.close()
    return LoopResult(tuple(picks), end, error)


def _pick(go: _Motions, plan: PickPlan, cfg: CellConfig, dry_run: bool) -> tuple[bool, str]:
    """One pick from the view pose back to it; (success, reason)."""
    go.open(plan.open_m)
    go.linear("pre-grasp", plan.pregrasp)
    go.linear("grasp", plan.grasp, slow=True)
    gripped = go.grip(plan.grip_width_m)
    go.linear("lift", plan.lift, slow=True)
    held = go.gripper.state().holding
    held = gripped if held is None else held
    if dry_run:
        go.linear("tote", cfg.tote_pose)
        go.release()
        go.open(cfg.gripper.max_opening_m)
        go.linear("view", cfg.view_pose)
        return False, "dry run"
    if not held:
        go.open(cfg.gripper.max_opening_m)
        go.linear("view", cfg.view_pose)
        return False, "empty grasp" if not gripped else "slipped during lift"
    go.linear("tote", cfg.tote_pose)
    go.release()
    go.open(cfg.gripper.max_opening_m)
    go.linear("view", cfg.view_pose)
    return True, ""
