"""Frozen settings of the simulated benchmark: camera, gripper, motion, protocol.

World frame: origin on the table top below the camera, z up. The tote (where grasped
objects are placed) stands on the table beside the camera's view; in the ``bin``
scenario a second, deeper bin holding the pile stands on the table below the camera.
Every length is in metres, every time in seconds of simulated time, every force in
newtons.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..core.camera import Intrinsics
from ..core.checks import positive_fields
from ..core.errors import InputError
from ..grasps import RetryRule

__all__ = [
    "BIN_LAYOUTS",
    "SCENARIOS",
    "BinFillConfig",
    "CameraConfig",
    "HandConfig",
    "MotionConfig",
    "SceneConfig",
    "SimConfig",
    "check_bin_options",
]

SCENARIOS = ("isolated", "clutter", "bin")
BIN_LAYOUTS = ("pile", "packed")

# A tilt of the camera beyond this hides much of the bin's floor behind its walls.
MAX_CAMERA_TILT_RAD = math.radians(60.0)


@dataclass(frozen=True)
class CameraConfig:
    """The top-down camera at the view pose (Kinect-like, paper Sec. IV).

    ``noise`` switches the Kinect noise model on (see :mod:`skelgrasp.sim.noise`).
    ``max_tilt_rad`` (``bin`` scenario only): each round's camera is tilted by a seeded
    angle drawn uniformly from ``[0, max_tilt_rad]`` about a seeded horizontal axis,
    aimed at the point on the table below the bin's centre from ``height_m`` away
    (:mod:`skelgrasp.sim.camera`); 0 keeps the straight camera of :attr:`cam_to_world`.
    """

    height_m: float = 0.8
    width_px: int = 640
    height_px: int = 480
    focal_px: float = 525.0
    noise: bool = True
    baseline_m: float = 0.075
    disparity_step_px: float = 0.125
    edge_dropout: float = 0.5
    max_tilt_rad: float = 0.0

    def __post_init__(self) -> None:
        positive_fields(self, "height_m", "width_px", "height_px", "focal_px", "baseline_m")
        positive_fields(self, "max_tilt_rad", most=MAX_CAMERA_TILT_RAD, zero_ok=True)

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(
            self.focal_px,
            self.focal_px,
            (self.width_px - 1) / 2,
            (self.height_px - 1) / 2,
            self.width_px,
            self.height_px,
        )

    @property
    def fovy_deg(self) -> float:
        return math.degrees(2 * math.atan(self.height_px / 2 / self.focal_px))

    @property
    def cam_to_world(self) -> np.ndarray:
        """The straight camera's optical frame (x right, y down, z forward) in the world:
        looking straight down, image +u along world +x, image +v along world -y. A round
        with a tilted camera has its own pose (``SimScene.cam_to_world``)."""
        pose = np.diag([1.0, -1.0, -1.0, 1.0])
        pose[2, 3] = self.height_m
        return pose


@dataclass(frozen=True)
class HandConfig:
    """A WSG-50-like parallel-jaw hand moved as a floating body (the arm is not modelled).

    Attributes
    ----------
    max_opening_m : float
        Distance between the inner finger faces when fully open.
    finger_width_m, finger_thickness_m, finger_length_m : float
        Finger size across the closing direction, along it, and along the approach.
    force_limit_n : float
        Largest squeezing force of each finger (the WSG-50 reaches 80 N).
    friction : float
        Sliding friction of the finger pads.
    """

    max_opening_m: float = 0.10
    finger_width_m: float = 0.025
    finger_thickness_m: float = 0.01
    finger_length_m: float = 0.06
    force_limit_n: float = 40.0
    friction: float = 1.0

    def __post_init__(self) -> None:
        positive_fields(
            self,
            "max_opening_m",
            "finger_width_m",
            "finger_thickness_m",
            "finger_length_m",
            "force_limit_n",
            "friction",
        )


@dataclass(frozen=True)
class MotionConfig:
    """The paper's motion cycle: view pose, pre-grasp, descend, close, lift, tote, open.

    Attributes
    ----------
    pregrasp_height_m : float
        Pre-grasp point this far above the grasp point on the surface.
    grasp_depth_m : float
        Fingertips go at most this far below the grasp point on the top surface...
    grasp_depth_fraction : float
        ...and at most this fraction of the object's height there (surface above table).
    table_clearance_m : float
        Fingertips stay at least this high above the table.
    opening_margin_m : float
        Fingers open to the detector's opening plus this, capped at the hand's maximum.
        The opening already leaves ``SelectionConfig.finger_margin_m`` between each
        finger and the object, and the detector tests the fingers there: a positive
        margin opens them wider than tested (0 by default; at 0.01 a finger landed on a
        neighbour's top beside the tested region).
    lift_height_m : float
        Lift above the grasp height (the issue asks >= 0.15 m).
    held_rise_m : float
        The target counts as held when it rose at least this much during the lift.
    blocked_tolerance_m : float
        A descent that ends higher than this above its goal was blocked.
    bin_exit_clearance_m : float
        ``bin`` scenario: after the lift the fingertips rise to this much above the bin's
        rim before moving sideways, so a held object clears the wall.
    """

    pregrasp_height_m: float = 0.10
    grasp_depth_m: float = 0.03
    grasp_depth_fraction: float = 0.5
    table_clearance_m: float = 0.004
    opening_margin_m: float = 0.0
    lift_height_m: float = 0.20
    held_rise_m: float = 0.15
    blocked_tolerance_m: float = 0.01
    bin_exit_clearance_m: float = 0.15
    descend_s: float = 0.5
    close_s: float = 0.4
    lift_s: float = 0.6
    transport_s: float = 0.8
    release_s: float = 0.5
    settle_max_s: float = 1.5
    settle_speed_m_s: float = 0.01

    def __post_init__(self) -> None:
        positive_fields(self, "pregrasp_height_m", "grasp_depth_m", "grasp_depth_fraction",
                  "lift_height_m", "held_rise_m", "descend_s", "close_s", "lift_s",
                  "transport_s", "release_s", "settle_max_s", "settle_speed_m_s")  # fmt: skip
        positive_fields(self, "table_clearance_m", "opening_margin_m", "blocked_tolerance_m",
                  "bin_exit_clearance_m", zero_ok=True)  # fmt: skip
        if self.held_rise_m > self.lift_height_m:
            raise InputError("held_rise_m must not exceed lift_height_m")


def _check_range(obj: object, name: str) -> None:
    lo, hi = getattr(obj, name)
    if not (isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and 0 < lo <= hi):
        raise InputError(f"{name} must be (low, high) with 0 < low <= high, got {(lo, hi)!r}")


@dataclass(frozen=True)
class BinFillConfig:
    """How the ``bin`` scenario fills its bin (:mod:`skelgrasp.sim.bin_fill`).

    Attributes
    ----------
    drop_margin_m : float
        A pile of more than ``SceneConfig.pile_radius_objects`` objects drops into an
        ellipse of the pile's disc's area, shaped like the bin's floor and kept this far
        from the walls (piles of up to that many drop into their disc, which fits).
    wave_objects : int
        A pile drops in waves of this many objects; before each wave after the first the
        scene settles for ``wave_settle_s`` and the wave drops from above its top, so a
        large pile is not dropped as one tower.
    wall_gap_m : float
        The gap packed objects, flat boxes and leaning objects keep to the walls (and
        leaning objects to each other).
    packed_gap_m, packed_jitter_m, packed_cell_m : float
        ``packed`` layout: the gap between neighbouring objects' footprints, a random
        extra gap up to ``packed_jitter_m``, and the cell of the floor's grid on which
        the footprints are laid out.
    flat_box_side_range_m, flat_box_height_range_m : (low, high)
        Flat boxes: each side and the height are drawn from these, the sides then cut to
        the box's cell of the floor.
    flat_box_max_yaw_rad, flat_box_gap_m, flat_box_density_kg_m3 : float
        Flat boxes: the largest yaw off the bin's axes, the gap between boxes (and to the
        walls), and the density (a cardboard box).
    leaning_length_range_m, leaning_thickness_range_m : (low, high)
        Leaning objects: the length, and the side of a long box or diameter of a long
        cylinder.
    leaning_rim_fraction_range : (low, high)
        Where the rim holds a leaning object, as a fraction of its length from its floor
        end (above one half: the centre of mass lies inside the bin).
    leaning_max_yaw_rad, leaning_density_kg_m3 : float
        Leaning objects: the largest yaw off the wall's normal, and the density.
    """

    drop_margin_m: float = 0.03
    wave_objects: int = 5
    wave_settle_s: float = 0.5
    wall_gap_m: float = 0.005
    packed_gap_m: float = 0.004
    packed_jitter_m: float = 0.006
    packed_cell_m: float = 0.002
    flat_box_side_range_m: tuple[float, float] = (0.15, 0.30)
    flat_box_height_range_m: tuple[float, float] = (0.015, 0.04)
    flat_box_max_yaw_rad: float = math.radians(10.0)
    flat_box_gap_m: float = 0.01
    flat_box_density_kg_m3: float = 150.0
    leaning_length_range_m: tuple[float, float] = (0.30, 0.40)
    leaning_thickness_range_m: tuple[float, float] = (0.03, 0.05)
    leaning_rim_fraction_range: tuple[float, float] = (0.6, 0.85)
    leaning_max_yaw_rad: float = math.radians(15.0)
    leaning_density_kg_m3: float = 300.0

    def __post_init__(self) -> None:
        positive_fields(self, "wave_objects", "wave_settle_s", "packed_cell_m",
                        "flat_box_density_kg_m3", "leaning_density_kg_m3")  # fmt: skip
        positive_fields(self, "drop_margin_m", "wall_gap_m", "packed_gap_m",
                        "packed_jitter_m", "flat_box_max_yaw_rad", "flat_box_gap_m",
                        "leaning_max_yaw_rad", zero_ok=True)  # fmt: skip
        for name in ("flat_box_side_range_m", "flat_box_height_range_m",
                     "leaning_length_range_m", "leaning_thickness_range_m",
                     "leaning_rim_fraction_range"):  # fmt: skip
            _check_range(self, name)
        if not 0.5 < self.leaning_rim_fraction_range[0] <= self.leaning_rim_fraction_range[1] < 1:
            raise InputError(
                "leaning_rim_fraction_range must lie within (0.5, 1), got "
                f"{self.leaning_rim_fraction_range!r}"
            )


@dataclass(frozen=True)
class SceneConfig:
    """Table, tote, the ``bin`` scenario's bin, and where objects are dropped.

    The bin (``bin`` scenario only) stands on the table centred below the camera: inner
    size ``2 * bin_inner_half_m``, walls ``bin_wall_thickness_m`` thick and, per round, a
    seeded height drawn uniformly from ``bin_wall_height_range_m`` (above the table), and
    a floor ``bin_floor_thickness_m`` thick on the table top. The defaults are a
    38 x 28 cm tote, about a Euro container. A grasp centre that is not on an object and
    lies within ``wall_grasp_tolerance_m`` (one wall thickness) of a wall counts as a
    wall grasp: depth noise puts a centre on the rim's edge a few millimetres off it.

    The workspace (``isolated`` and ``clutter``): the robot clears the table within
    ``workspace_half_m`` (x, y) of the point below the camera, as in VGN's protocol. An
    object whose centre of mass leaves it is removed like one that falls off the table,
    and the detector is given the workspace, ``workspace_margin_m`` larger on every
    side (an object's extent), as ``PlanConfig.workspace_box`` in the base frame. In
    ``bin`` the bin is the workspace, which the detector finds by itself.

    A ``clutter`` or ``bin`` pile of K objects is dropped within ``pile_radius_m`` of a
    seeded centre when K <= ``pile_radius_objects``, and within
    ``pile_radius_m * sqrt(K / pile_radius_objects)`` beyond: the same ground per object
    (in a bin, an area of that size fitted to its floor: :class:`BinFillConfig`).

    What fills the bin (``bin`` scenario only; :mod:`skelgrasp.sim.bin_fill`):
    ``bin_layout`` is ``"pile"`` (the K objects dropped as a pile) or ``"packed"`` (the K
    objects standing upright side by side in rows over the floor, random yaw, nearly
    touching; those that do not fit are left out), ``flat_boxes`` thin boxes lie on the
    floor below them, and ``leaning_objects`` long boxes or cylinders lean from the floor
    on the rim. All of them are objects to clear; ``bin_fill`` holds their geometry.
    """

    table_half_m: tuple[float, float] = (1.0, 0.6)
    tote_center_m: tuple[float, float] = (0.70, 0.0)
    tote_inner_half_m: float = 0.18
    tote_wall_height_m: float = 0.08
    workspace_half_m: tuple[float, float] = (0.30, 0.22)
    workspace_margin_m: float = 0.06
    pile_radius_m: float = 0.06
    pile_radius_objects: int = 5
    drop_height_m: float = 0.12
    timestep_s: float = 0.002
    bin_center_m: tuple[float, float] = (0.0, 0.0)
    bin_inner_half_m: tuple[float, float] = (0.19, 0.14)
    bin_wall_height_range_m: tuple[float, float] = (0.10, 0.15)
    bin_wall_thickness_m: float = 0.015
    bin_floor_thickness_m: float = 0.01
    wall_grasp_tolerance_m: float = 0.015
    bin_layout: str = "pile"
    flat_boxes: int = 0
    leaning_objects: int = 0
    bin_fill: BinFillConfig = field(default_factory=BinFillConfig)

    def __post_init__(self) -> None:
        positive_fields(
            self, "bin_wall_thickness_m", "bin_floor_thickness_m", "wall_grasp_tolerance_m",
            "pile_radius_m", "pile_radius_objects", "workspace_margin_m",
        )  # fmt: skip
        if self.bin_layout not in BIN_LAYOUTS:
            raise InputError(
                f"bin_layout must be one of {', '.join(BIN_LAYOUTS)}, got {self.bin_layout!r}"
            )
        for name in ("flat_boxes", "leaning_objects"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"{name} must be a whole number >= 0, got {value!r}")
        if not all(v > 0 for v in self.workspace_half_m):
            raise InputError(f"workspace_half_m must be positive, got {self.workspace_half_m!r}")
        lo, hi = self.bin_wall_height_range_m
        if not 0 < lo <= hi or not all(v > 0 for v in self.bin_inner_half_m):
            raise InputError(
                "bin_wall_height_range_m must be 0 < low <= high and bin_inner_half_m "
                f"positive, got {self.bin_wall_height_range_m!r}, {self.bin_inner_half_m!r}"
            )

    def workspace_box(self) -> tuple[float, float, float, float, float, float]:
        """The detector's workspace for the table scenarios, base frame, metres:
        ``(xmin, xmax, ymin, ymax, zmin, zmax)``."""
        hx, hy = (h + self.workspace_margin_m for h in self.workspace_half_m)
        return (-hx, hx, -hy, hy, -0.02, 0.4)

    def pile_radius_for(self, k: int) -> float:
        """Radius in metres of the disc a pile of ``k`` objects is dropped into."""
        return self.pile_radius_m * math.sqrt(max(k / self.pile_radius_objects, 1.0))

    @property
    def fills_bin_densely(self) -> bool:
        """Whether any option of a dense bin is set (those need the ``bin`` scenario)."""
        return self.bin_layout != "pile" or self.flat_boxes > 0 or self.leaning_objects > 0


def check_bin_options(scenario: str, scene: SceneConfig, camera: CameraConfig) -> None:
    """InputError when a dense bin's option or a tilted camera is asked for a scenario
    other than ``bin`` (the table scenarios' workspace assumes the straight camera)."""
    if scenario != "bin" and (scene.fills_bin_densely or camera.max_tilt_rad > 0):
        raise InputError(
            "--layout, --flat-boxes, --leaning and --camera-tilt-deg need --scenario bin, "
            f"got --scenario {scenario}"
        )


@dataclass(frozen=True)
class SimConfig:
    """Everything one benchmark run needs besides the detector config.

    Attributes
    ----------
    max_consecutive_failures : int
        A round ends after this many failed attempts in a row (VGN's protocol: 2);
        0 switches the limit off, leaving the attempt budget
        ``attempts_per_object * K + extra_attempts``.
    attempts_per_object, extra_attempts : int
        The attempt budget of a round of K spawned objects (VGN: ``2 K + 2``).
    same_grasp_distance_m, same_grasp_yaw_rad : float
        A grasp within this distance (world position) and this yaw (modulo pi) of a grasp
        that failed earlier in the round is not tried again (:attr:`retry`,
        :mod:`skelgrasp.grasps`).
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    hand: HandConfig = field(default_factory=HandConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    max_consecutive_failures: int = 2
    attempts_per_object: int = 2
    extra_attempts: int = 2
    same_grasp_distance_m: float = 0.01
    same_grasp_yaw_rad: float = math.radians(15.0)

    def __post_init__(self) -> None:
        positive_fields(self, "attempts_per_object", "same_grasp_distance_m", "same_grasp_yaw_rad")
        for name in ("max_consecutive_failures", "extra_attempts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"{name} must be a whole number >= 0, got {value!r}")

    @property
    def retry(self) -> RetryRule:
        """The rule that keeps a round from trying a failed grasp again."""
        return RetryRule(self.same_grasp_distance_m, self.same_grasp_yaw_rad)

    def to_dict(self) -> dict:
        return asdict(self)
