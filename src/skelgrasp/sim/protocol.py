"""The clutter-removal protocol (VGN, Breyer et al. 2020, experiments/clutter_removal.py).

A round spawns objects (one in ``isolated``, K dropped as a pile in ``clutter``, K
dropped as the same pile into a bin with seeded 10-15 cm walls in ``bin``, or a dense
bin: packed upright, over flat boxes, with objects leaning on the rim, seen by a tilted
camera, :mod:`.bin_fill` and :mod:`.camera`) and repeats
view -> detect -> pick-and-place until the table (or bin) is empty, no grasp is left
(the detector finds none, or every valid one repeats a grasp that failed earlier in the
round, see :mod:`skelgrasp.grasps`), ``max_consecutive_failures`` attempts in a row
failed, or the attempt budget is spent. Each attempt also
records, from the simulator's geometry, what the chosen grasp's centre lies on
(``AttemptRecord.grasp_on``: an object, a bin wall, the bin's floor, the table) and how
well the detector's regions on its frame match the true objects (``AttemptRecord.seg_*``,
:mod:`skelgrasp.eval.segmentation`).
Everything is a pure function of ``(seed, round)``: the scene never depends on the
strategy, so every strategy meets the same scenes, and a round gives the same result in
any process.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .. import DetectorConfig, detect
from ..eval.segmentation import score_segmentation
from ..grasps import NO_UNTRIED_GRASP, TriedGrasp, base_pose
from . import bin_fill
from .camera import camera_tilt_rad, round_camera
from .config import SceneConfig, SimConfig
from .cycle import execute_grasp, sweep
from .noise import kinect_noise
from .objects import BUILTIN_KINDS, ObjectModel, builtin_object, yaw_quat
from .scene import Bin, Placement, SimScene, random_quat_yaw

__all__ = [
    "NO_UNTRIED_GRASP",
    "AttemptRecord",
    "ObjectSource",
    "RoundResult",
    "build_round_scene",
    "detector_config",
    "with_workspace",
    "noise_seed",
    "round_bin",
    "round_extras",
    "round_objects",
    "run_round",
]


@dataclass(frozen=True)
class ObjectSource:
    """Where objects come from: ``"builtin"`` or a sorted list of URDF paths.

    ``names`` are the URDFs' object names (:func:`~skelgrasp.sim.urdf.urdf_names`), one
    per path; empty: each URDF's robot name, else its file stem.
    """

    name: str
    urdfs: tuple[str, ...] = ()
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.names and len(self.names) != len(self.urdfs):
            raise ValueError(f"{len(self.names)} names for {len(self.urdfs)} URDFs")

    def sample(self, rng: np.random.Generator, k: int) -> list[ObjectModel]:
        if not self.urdfs:
            kinds = rng.choice(len(BUILTIN_KINDS), size=k)
            return [builtin_object(BUILTIN_KINDS[int(i)], rng) for i in kinds]
        from .urdf import load_urdf

        picks = [int(i) for i in rng.choice(len(self.urdfs), size=k, replace=len(self.urdfs) < k)]
        names = self.names or (None,) * len(self.urdfs)
        return [load_urdf(self.urdfs[i], name=names[i]) for i in picks]


@dataclass(frozen=True)
class AttemptRecord:
    """One row of ``grasps.csv``."""

    round: int
    attempt: int
    strategy: str
    object: str
    success: bool
    reason: str
    hit: str
    u_px: float
    v_px: float
    angle_rad: float
    opening_m: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    detect_ms: float
    picture: str = ""
    grasp_on: str = ""
    # The segmentation score of the attempt's frame (skelgrasp.eval.segmentation).
    seg_true_objects: int = 0
    seg_detected: int = 0
    seg_matched: int = 0
    seg_merges: int = 0
    seg_splits: int = 0
    seg_ignored: int = 0
    seg_mean_iou: float = 0.0

    def segmentation(self) -> dict:
        """The frame's :meth:`SegmentationScore.to_dict` row."""
        return {k[4:]: v for k, v in self.__dict__.items() if k.startswith("seg_")}


@dataclass(frozen=True)
class RoundResult:
    """The outcome of one (round, strategy).

    ``end`` says why the round ended: ``table empty`` (``bin empty``), ``no grasp: WHY``
    (the detector's reason, or :data:`NO_UNTRIED_GRASP`), ``N failures in a row`` or
    ``attempt limit``. ``left`` is how many objects then remained on the table (or in
    the bin); the others of ``spawned`` were ``cleared`` or knocked off the table.
    """

    round: int
    strategy: str
    spawned: int
    cleared: int
    end: str
    attempts: tuple[AttemptRecord, ...]
    objects: tuple[str, ...] = field(default=())
    wall_s: float = 0.0
    pictures: dict = field(default_factory=dict, repr=False)
    bin_wall_height_m: float | None = None
    left: int = 0
    camera_tilt_rad: float | None = None

    def to_dict(self) -> dict:
        keys = ("round", "strategy", "spawned", "cleared", "left", "end")
        d = {k: getattr(self, k) for k in keys}
        d["objects"] = list(self.objects)
        d["wall_s"] = round(self.wall_s, 3)
        d["attempts"] = [a.__dict__ for a in self.attempts]
        if self.bin_wall_height_m is not None:
            d["bin_wall_height_m"] = round(self.bin_wall_height_m, 4)
        if self.camera_tilt_rad is not None:
            d["camera_tilt_rad"] = round(self.camera_tilt_rad, 4)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RoundResult:
        return cls(
            d["round"], d["strategy"], d["spawned"], d["cleared"], d["end"],
            tuple(AttemptRecord(**a) for a in d["attempts"]), tuple(d["objects"]),
            d.get("wall_s", 0.0), bin_wall_height_m=d.get("bin_wall_height_m"),
            left=d.get("left", 0), camera_tilt_rad=d.get("camera_tilt_rad"),
        )  # fmt: skip


def noise_seed(seed: int, round_index: int, attempt: int) -> int:
    """The depth noise's seed of one attempt's frame."""
    return int(np.random.SeedSequence([seed, round_index, attempt, 7]).generate_state(1)[0])


def _round_rng(seed: int, round_index: int, stream: int = 0x5C3E) -> np.random.Generator:
    """The random stream of a round's objects (the default), or of another part of its
    scene: each part has its own, so that one option does not move another's draws."""
    return np.random.default_rng(np.random.SeedSequence([seed, round_index, stream]))


_FLAT_BOX_STREAM, _LEANING_STREAM = 0xF1A7, 0x1EA2

Pose = tuple[float, float, float, tuple]  # x, y about the drop centre, z lift, quat (w, x, y, z)


def _bottom_z(obj: ObjectModel) -> float:
    """Lowest point of the object's collision parts in its own frame (rough for rotations)."""
    low = 0.0
    for p in obj.parts:
        if p.type == "mesh":
            mesh = next(m for m in obj.meshes if m.name == p.mesh)
            low = min(low, float(mesh.vertices[:, 2].min()))
        else:
            low = min(low, p.pos[2] - max(p.size))
    return low


def _radius(obj: ObjectModel) -> float:
    r = 0.0
    for p in obj.parts:
        if p.type == "mesh":
            mesh = next(m for m in obj.meshes if m.name == p.mesh)
            r = max(r, float(np.linalg.norm(mesh.vertices, axis=1).max()))
        else:
            r = max(r, float(np.linalg.norm(p.pos)) + 2 * max(p.size))
    return r


def round_bin(seed: int, round_index: int, cfg: SimConfig) -> Bin:
    """The bin of a ``bin`` round: the configured size, a seeded wall height.

    Its own random stream, so the objects and their drop poses are those of the
    ``clutter`` round with the same seed and index.
    """
    s = cfg.scene
    rng = np.random.default_rng(np.random.SeedSequence([seed, round_index, 0xB1A]))
    low, high = s.bin_wall_height_range_m
    return Bin(
        s.bin_center_m, s.bin_inner_half_m, float(rng.uniform(low, high)),
        s.bin_wall_thickness_m, s.bin_floor_thickness_m,
    )  # fmt: skip


def round_objects(
    scenario: str,
    source: ObjectSource,
    seed: int,
    round_index: int,
    k: int,
    *,
    scene: SceneConfig = SceneConfig(),
    keep_out: Sequence[np.ndarray] = (),
) -> tuple[list[ObjectModel], list[Pose | None]]:
    """The objects of a round and their drop poses ``(x, y, z_lift, quat)`` (x, y about
    the drop centre: the table's origin, or the bin's centre).

    A pile lies within ``scene.pile_radius_for(k)`` of a seeded centre; in a bin, a pile
    of more than ``scene.pile_radius_objects`` in the ellipse :func:`.bin_fill.fitted_pile`
    makes of that disc. A ``packed`` bin (``scene.bin_layout``) has the same objects
    standing upright where :func:`.bin_fill.packed_layout` puts them, clear of the
    ``keep_out`` polygons (``z_lift`` 0), and None for those that do not fit.
    """
    rng = _round_rng(seed, round_index)
    n = 1 if scenario == "isolated" else k
    objs = source.sample(rng, n)
    if scenario == "bin" and scene.bin_layout == "packed":
        return objs, [
            None if p is None else (p[0], p[1], 0.0, yaw_quat(p[2]))
            for p in bin_fill.packed_layout(objs, rng, scene, keep_out)
        ]
    poses: list[Pose | None] = []
    centre = rng.uniform(-0.05, 0.05, size=2)
    radius = scene.pile_radius_for(n)
    stretch = np.ones(2)
    if scenario == "bin" and n > scene.pile_radius_objects:
        margin = scene.bin_fill.drop_margin_m
        centre, stretch = bin_fill.fitted_pile(centre, radius, scene.bin_inner_half_m, margin)
    for _ in objs:
        if scenario == "isolated":
            xy = rng.uniform(-0.1, 0.1, size=2)
            quat = random_quat_yaw(rng)
        else:
            r, a = radius * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
            xy = centre + r * np.array([math.cos(a), math.sin(a)]) * stretch
            quat = random_quat_yaw(rng, tilt_rad=0.5)
        poses.append((float(xy[0]), float(xy[1]), float(rng.uniform(0.0, 0.02)), quat))
    return objs, poses


def round_extras(seed: int, round_index: int, bin: Bin, scene: SceneConfig) -> bin_fill.BinExtras:
    """A ``bin`` round's flat boxes and leaning objects (:func:`.bin_fill.bin_extras`),
    each from its own random stream: the round's objects do not depend on them."""
    return bin_fill.bin_extras(
        _round_rng(seed, round_index, _FLAT_BOX_STREAM),
        _round_rng(seed, round_index, _LEANING_STREAM), bin, scene,
    )  # fmt: skip


def build_round_scene(
    scenario: str, source: ObjectSource, seed: int, round_index: int, k: int, cfg: SimConfig
) -> SimScene:
    """The settled scene of a round; objects that fell off the table (or out of the bin)
    are removed.

    The scene's objects are the round's (:func:`round_objects`) and then, in a dense bin,
    its flat boxes and leaning objects (:func:`round_extras`): the boxes are laid first,
    then the leaning objects, each settled, then the round's objects, a pile in waves of
    ``BinFillConfig.wave_objects``. The view camera is the round's
    (:func:`.camera.round_camera`)."""
    s = cfg.scene
    bin = round_bin(seed, round_index, cfg) if scenario == "bin" else None
    extras = round_extras(seed, round_index, bin, s) if bin is not None else bin_fill.BinExtras()
    keep_out = extras.keep_out(bin, s.bin_fill.packed_cell_m) if bin is not None else []
    objs, poses = round_objects(scenario, source, seed, round_index, k, scene=s, keep_out=keep_out)
    models = objs + extras.models
    storage = [Placement((5.0 + 0.5 * i, 5.0, 1.0)) for i in range(len(models))]
    centre = bin.center_m if bin is not None else (0.0, 0.0)
    camera = round_camera(seed, round_index, cfg.camera, centre)
    scene = SimScene(cfg, models, storage, bin=bin, cam_to_world=camera.cam_to_world)
    for i in range(len(models)):
        scene.remove(i)
    first = len(objs)
    for group in (extras.flat, extras.leaning):
        for j, (_, place) in enumerate(group):
            if place is not None:  # else a leaning object that did not fit: left out
                scene.restore(first + j, place.pos, place.quat)
        if group:
            scene.settle(s.bin_fill.wave_settle_s, cfg.motion.settle_speed_m_s)
        first += len(group)
    if bin is not None and s.bin_layout == "packed":
        _stand_packed(scene, objs, poses)
    else:
        _drop_pile(scene, scenario, objs, poses, cfg)
    scene.settle(1.0 if scenario == "isolated" else 2.0, cfg.motion.settle_speed_m_s)
    sweep(scene, cfg)
    return scene


def _drop_pile(scene: SimScene, scenario: str, objs, poses, cfg: SimConfig) -> None:
    """Drop the objects one above the other from their poses; in a bin in waves of
    ``BinFillConfig.wave_objects``, each wave from above the settled scene's top."""
    ox, oy = scene.bin.center_m if scene.bin is not None else (0.0, 0.0)
    fill = cfg.scene.bin_fill
    wave = fill.wave_objects if scene.bin is not None else len(objs)
    pile_top = scene.top_z_m()
    for i, (x, y, lift, quat) in enumerate(poses):
        if i and i % wave == 0:
            scene.settle(fill.wave_settle_s, cfg.motion.settle_speed_m_s)
            pile_top = scene.top_z_m()
        z = pile_top - _bottom_z(objs[i]) + 0.005 + lift
        scene.restore(i, (ox + x, oy + y, z), quat)
        if scenario != "isolated":
            pile_top = max(pile_top, z + _radius(objs[i]) * 0.5)


def _stand_packed(scene: SimScene, objs, poses) -> None:
    """Stand the packed objects where their poses say, on what lies below them."""
    assert scene.bin is not None
    ox, oy = scene.bin.center_m
    for i, pose in enumerate(poses):
        if pose is not None:  # else it did not fit the floor: left out
            x, y, _, quat = pose
            xy = (ox + x, oy + y)
            z = bin_fill.resting_z(objs[i], xy, quat, scene.height_below)
            scene.restore(i, (*xy, z), quat)


def detector_config(strategy: str, settings: tuple[tuple[str, object], ...] = ()) -> DetectorConfig:
    """The detector of a benchmark strategy; ``paper`` is the paper's literal skeleton
    method. ``settings`` are ``with_options`` changes, as ``--set`` gives them."""
    base = DetectorConfig.paper("skeleton") if strategy == "paper" else DetectorConfig(strategy)
    return base.with_options(**dict(settings))


def with_workspace(detector: DetectorConfig, scenario: str, cfg: SimConfig) -> DetectorConfig:
    """The detector a round runs: on a table scenario, given the table's workspace
    (``SceneConfig.workspace_box``) unless ``--set plan.workspace_box=...`` chose one; in
    ``bin`` it finds the bin's by itself."""
    if scenario == "bin" or detector.plan.workspace_box is not None:
        return detector
    return detector.with_options(plan__workspace_box=cfg.scene.workspace_box())


def run_round(
    scenario: str,
    source: ObjectSource,
    strategy: str,
    round_index: int,
    *,
    seed: int,
    k: int,
    cfg: SimConfig,
    detector: DetectorConfig | None = None,
    max_pictures: int = 2,
) -> RoundResult:
    """Run one round for one strategy; deterministic in ``(seed, round_index)``."""
    import time

    start = time.perf_counter()
    detector = with_workspace(detector or detector_config(strategy), scenario, cfg)
    scene = build_round_scene(scenario, source, seed, round_index, k, cfg)
    spawned = len(scene.active())
    names = tuple(o.kind for o in scene.objects)
    attempts: list[AttemptRecord] = []
    failed: list[TriedGrasp] = []
    consecutive, cleared, end = 0, 0, "bin empty" if scenario == "bin" else "table empty"
    cam = cfg.camera
    intr = cam.intrinsics
    max_attempts = cfg.attempts_per_object * max(spawned, 1) + cfg.extra_attempts
    pictures: dict[str, bytes] = {}
    while scene.active():
        if len(attempts) >= max_attempts:
            end = "attempt limit"
            break
        exact = scene.render_depth()
        labels = scene.render_labels()
        depth = kinect_noise(exact, cam, noise_seed(seed, round_index, len(attempts)))
        rgb = scene.render_rgb() if detector.edges.color else None  # for colour edges
        det = detect(depth, intr, config=detector, cam_to_base=scene.cam_to_world, color=rgb)
        seg = score_segmentation(labels, det.region_masks(), valid=det.depth > 0)
        if not det.grasps:
            end = f"no grasp: {det.reason}"
            break
        g = cfg.retry.choose(
            det, failed, detector=detector, cam_to_base=scene.cam_to_world,
            just_failed=failed[-1] if consecutive else None,
        )  # fmt: skip
        if g is None:
            end = f"no grasp: {NO_UNTRIED_GRASP}"
            break
        position, yaw = base_pose(g)
        grasp_on = scene.grasp_on(position)  # before the hand moves anything
        outcome = execute_grasp(
            scene,
            position,
            yaw,
            g.opening_m,
            cfg,
            allowed_below_m=getattr(g, "grasp_depth_m", None),
            snapshot=len(pictures) < max_pictures,
        )
        cleared += len(outcome.placed)
        picture = ""
        if not outcome.success and len(pictures) < max_pictures:
            picture = f"r{round_index:04d}_{strategy}_a{len(attempts)}.png"
            pictures[picture] = failure_picture(det, scene, g, outcome)
        attempts.append(
            AttemptRecord(
                round=round_index,
                attempt=len(attempts),
                strategy=strategy,
                object=names[outcome.target] if outcome.target is not None else "-",
                success=outcome.success,
                reason=outcome.reason,
                hit=";".join(outcome.hit),
                u_px=round(g.u_px, 2),
                v_px=round(g.v_px, 2),
                angle_rad=round(g.angle_rad, 4),
                opening_m=round(g.opening_m, 4),
                x_m=round(float(position[0]), 4),
                y_m=round(float(position[1]), 4),
                z_m=round(float(position[2]), 4),
                yaw_rad=round(yaw, 4),
                detect_ms=round(det.timings_ms.get("total", 0.0), 1),
                picture=picture,
                grasp_on=grasp_on,
                seg_true_objects=seg.true_objects,
                seg_detected=seg.detected,
                seg_matched=seg.matched,
                seg_merges=seg.merges,
                seg_splits=seg.splits,
                seg_ignored=seg.ignored,
                seg_mean_iou=round(seg.mean_iou, 4),
            )
        )
        if not outcome.success:
            failed.append((position, yaw))
        consecutive = 0 if outcome.success else consecutive + 1
        if 0 < cfg.max_consecutive_failures <= consecutive:
            end = f"{consecutive} failures in a row"
            break
    left = len(scene.active())
    scene.close()
    wall_height = scene.bin.wall_height_m if scene.bin is not None else None
    tilt = camera_tilt_rad(scene.cam_to_world) if cfg.camera.max_tilt_rad > 0 else None
    return RoundResult(
        round_index, strategy, spawned, cleared, end, tuple(attempts), names,
        time.perf_counter() - start, pictures, wall_height, left, tilt,
    )  # fmt: skip


def failure_picture(det, scene, grasp, outcome) -> bytes:
    """PNG: the detector's four stages beside the view camera's picture of the hand at the
    grasp (just after closing, or where it got stuck), with the grasp drawn and what the
    hand touched written on it."""
    import cv2

    from ..io.viz import draw_grasp, stages_image

    rgb = outcome.snapshot if outcome.snapshot is not None else scene.render_rgb()
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    panels = stages_image(det)
    after = bgr.copy()
    draw_grasp(after, grasp.u_px, grasp.v_px, grasp.angle_rad, grasp.opening_px,
               grasp.breadth_px, (0, 0, 255), 2)  # fmt: skip
    cv2.rectangle(after, (0, 0), (after.shape[1], 44), (0, 0, 0), -1)
    cv2.putText(after, f"5 hand at grasp: {outcome.reason}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (255, 255, 255), 1)  # fmt: skip
    hit = ", ".join(outcome.hit) or "nothing"
    cv2.putText(after, f"hand touched: {hit}", (6, 36), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (255, 255, 255), 1)  # fmt: skip
    ok, png = cv2.imencode(".png", np.concatenate([panels, after], axis=1))
    return png.tobytes() if ok else b""
