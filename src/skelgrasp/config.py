"""Frozen configuration records, one per pipeline stage.

Every threshold of the detector lives here, with its unit in its name. The defaults are
the paper's (Vohra et al., Sec. IV-D) where the paper gives a value; the others are ours
and say so. Configs are immutable: derive a variant with :func:`dataclasses.replace`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

from .core.checks import positive_fields
from .core.errors import InputError

__all__ = [
    "BoundaryConfig",
    "CandidateConfig",
    "CleanupConfig",
    "DetectorConfig",
    "EdgeConfig",
    "GripperConfig",
    "LoopConfig",
    "RegionConfig",
    "SelectionConfig",
    "SkeletonConfig",
    "STRATEGIES",
    "SupportConfig",
    "PLAN_IN",
    "PlanConfig",
    "RANKING_TERMS",
    "RankingConfig",
    "parse_setting",
]

STRATEGIES = ("skeleton", "centroid", "pca")
PLAN_IN = ("support", "camera")


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


def _check_int(obj: object, *names: str, least: int = 1, most: int | None = None) -> None:
    for name in names:
        value = getattr(obj, name)
        if (
            isinstance(value, bool)
            or not isinstance(value, int)
            or value < least
            or (most is not None and value > most)
        ):
            limit = "" if most is None else f" and <= {most}"
            raise InputError(f"{name} must be an integer >= {least}{limit}, got {value!r}")


# Bounds on the settings that size work or arrays (docs/reliability.md, "Cost model"),
# each far beyond any useful value: past them a setting only makes a detection slow.
_MOST_ITERATIONS = 100_000  # RANSAC draws (default 200), all scored at once
_MOST_WINDOW_PX = 64  # half-size of the walk's link window (default 4)
_MOST_BORDER_PX = 10_000  # the border band (default 2); also OpenCV's thickest line
_MOST_FIT_RADIUS_PX = 256.0  # the skeleton's local fit (default 10)
_LEAST_PCA_STEP_PX = 0.5  # spacing along the axis (default 2): finer repeats the pixels
_MOST_ANGLES = 3600  # orientations of the centroid strategy (default 16): 0.05 deg apart
_MOST_OBJECTS = 100  # each object keeps a region and a skeleton the size of the grid
_MOST_LENGTH_M = 10.0  # any other length (a cell, a gripper and its table fit in it)


def parse_setting(text: str) -> tuple[str, Any]:
    """Parse ``GROUP.FIELD=VALUE`` (as the CLIs' ``--set`` takes it) into the keyword
    ``GROUP__FIELD`` of :meth:`DetectorConfig.with_options` and its value (see
    :func:`_setting_value`)."""
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise InputError(f"expected GROUP.FIELD=VALUE, got {text!r}")
    return key.replace(".", "__"), _setting_value(raw)


def _setting_value(raw: str) -> Any:
    """``true``/``false``, ``none``, an int, a float, numbers separated by commas (a
    tuple, as ``plan.workspace_box`` takes), else the text itself."""
    if raw.lower() in ("true", "false"):
        return raw.lower() == "true"
    if raw.lower() in ("none", "null"):
        return None
    if "," in raw:
        parts = [_setting_value(p.strip()) for p in raw.split(",")]
        if all(isinstance(p, (int, float)) and not isinstance(p, bool) for p in parts):
            return tuple(float(p) for p in parts)
        return raw
    try:
        return int(raw)
    except ValueError:
        try:
            return float(raw)
        except ValueError:
            return raw


@dataclass(frozen=True)
class GripperConfig:
    """Parallel-jaw gripper geometry (WSG-50 defaults, paper Sec. IV-D v).

    Attributes
    ----------
    max_opening_m : float
        Largest distance between the fingers (the grasp rectangle's length).
    finger_width_m : float
        Finger width across the closing direction (the rectangle's breadth).
    finger_thickness_m : float
        Finger thickness along the closing direction: the depth of each finger region
        at the rectangle's ends. Ours; the paper draws the regions without a size.
    finger_length_m : float
        Finger length along the approach, from the fingertips to the hand's body
        (the palm). Ours, as the next two: the palm test
        (``SelectionConfig.palm_check``).
    palm_length_m, palm_width_m : float
        The hand body's footprint, along the closing direction and across it, centred
        on the grasp: a WSG-50's housing is about 0.146 x 0.05 m.
    """

    max_opening_m: float = 0.10
    finger_width_m: float = 0.025
    finger_thickness_m: float = 0.012
    finger_length_m: float = 0.06
    palm_length_m: float = 0.14
    palm_width_m: float = 0.05

    def __post_init__(self) -> None:
        positive_fields(
            self, "max_opening_m", "finger_width_m", "finger_thickness_m", "finger_length_m",
            "palm_length_m", "palm_width_m", most=1.0,
        )  # fmt: skip
        if 2 * self.finger_thickness_m >= self.max_opening_m:
            raise InputError(
                f"finger_thickness_m={self.finger_thickness_m} leaves no room inside "
                f"max_opening_m={self.max_opening_m}"
            )


@dataclass(frozen=True)
class BoundaryConfig:
    """Boundary score, paper eq. (1)-(4).

    Attributes
    ----------
    radius_m : float
        Neighbourhood radius r_s (paper: 0.02 m).
    threshold : float
        Score above which a point is a boundary point (paper: 0.35).
    method : {"pruned", "exact"}
        ``pruned`` (default) screens candidates on a 3x decimated image and scores only
        those exactly (labels measured equal, IoU >= 0.998; see ``docs/speed.md``);
        ``exact`` scores every pixel.
    """

    radius_m: float = 0.02
    threshold: float = 0.35
    method: Literal["pruned", "exact"] = "pruned"

    def __post_init__(self) -> None:
        positive_fields(self, "radius_m", most=0.5)
        if not 0.0 <= self.threshold < 1.0:
            raise InputError(f"threshold must lie in [0, 1), got {self.threshold!r}")
        _check_choice("boundary method", self.method, ("pruned", "exact"))


@dataclass(frozen=True)
class CleanupConfig:
    """Removal of false boundary points (ours; the paper has no such stage).

    Depth noise makes single pixels stick out of flat surfaces, and the raw score marks
    them. Real boundaries form long bands, so 8-connected boundary components smaller
    than ``min_component_px`` pixels are dropped. Points whose neighbourhood sphere
    reaches beyond the image lack neighbours there and are not judged at all.
    """

    enabled: bool = True
    min_component_px: int = 30

    def __post_init__(self) -> None:
        _check_int(self, "min_component_px")


@dataclass(frozen=True)
class SupportConfig:
    """Support plane (table, bin floor) and object footprints (ours; see ``support.py``).

    Attributes
    ----------
    method : {"background", "plane"}
        ``background`` (default): the surface is the grey closing of the depth image
        over ``background_window_m`` (tilted or curved tables, bins); ``plane``: the
        dominant plane by RANSAC.
    background_window_m : float
        Window of the closing, at the frame's median depth: larger than any object.
    enabled : bool
        Add the outer contour of every footprint (pixels higher than ``min_height_m``
        above the support) to the loops, and keep object regions above the support.
    min_height_m : float
        Height above the plane from which a point belongs to an object.
    thin_height_m : float or None
        Ours, on the height map: a part of the cells higher than this above their
        background, less than half of it above ``min_height_m``, is a thin object (a
        pen, a card: 2-8 mm) and joins the footprint (:meth:`.HeightMap.footprint`).
        None (the default) finds none: 0.004 grew the footprints of low objects and
        found parts of the table in the simulator (isolated random objects, seed 0:
        86.4 % -> 72.3 % grasp success), and on Cornell's inpainted Kinect frames the
        pens came out in fragments (17 of 40 either way). The threshold rises with the
        support's noise (below).
    thin_noise_factor : float
        The thin threshold is at least this many times the support's noise, the robust
        spread of its heights (a noisy sensor finds no thin objects).
    inlier_m : float
        RANSAC inlier distance.
    min_inlier_fraction : float
        Below this share of inliers there is no support plane and the stage is skipped.
    iterations, sample_points, seed : int
        RANSAC trials, size of the evenly spaced sample, and the seed (deterministic).
    """

    enabled: bool = True
    method: Literal["background", "plane"] = "background"
    background_window_m: float = 0.15
    min_height_m: float = 0.008
    thin_height_m: float | None = None
    thin_noise_factor: float = 4.0
    inlier_m: float = 0.004
    min_inlier_fraction: float = 0.3
    iterations: int = 200
    sample_points: int = 4000
    seed: int = 0

    def __post_init__(self) -> None:
        _check_choice("support method", self.method, ("background", "plane"))
        positive_fields(self, "min_height_m", "background_window_m", most=_MOST_LENGTH_M)
        if self.thin_height_m is not None:
            positive_fields(self, "thin_height_m", most=_MOST_LENGTH_M)
        positive_fields(self, "thin_noise_factor", most=100.0, zero_ok=True)
        positive_fields(self, "inlier_m", "min_inlier_fraction", most=1.0)
        _check_int(self, "iterations", most=_MOST_ITERATIONS)
        _check_int(self, "sample_points")
        _check_int(self, "seed", least=0)


@dataclass(frozen=True)
class LoopConfig:
    """Closed-loop search over the boundary points (paper Sec. III-A 2).

    Attributes
    ----------
    link_radius_m : float
        Two boundary points are neighbours for the walk when they lie within this 3-D
        distance. Ours: the paper's nearest neighbour has no limit, which lets the walk
        jump between objects.
    link_window_px : int
        Half-size of the pixel window searched for links.
    min_loop_points : int
        Loops with fewer points are dropped.
    layer_window_m : float
        Window (at the frame's median depth) in which a point looks for deeper points
        to decide its side of a depth edge.
    layer_jump_m : float
        Depth difference that counts as a depth edge between layers.
    layer_split : {"jump", "linked"}
        How the boundary band is split before thinning: ``jump`` (default) into the
        near side of depth edges and the rest; ``linked`` into 3-D connected
        components (``link_radius_m``), each thinned on its own.
    max_objects : int
        Stop after this many objects.
    """

    link_radius_m: float = 0.01
    link_window_px: int = 4
    min_loop_points: int = 40
    layer_window_m: float = 0.006
    layer_jump_m: float = 0.01
    layer_split: Literal["jump", "linked"] = "jump"
    max_objects: int = 20

    def __post_init__(self) -> None:
        positive_fields(
            self, "link_radius_m", "layer_window_m", "layer_jump_m", most=_MOST_LENGTH_M
        )
        _check_int(self, "link_window_px", most=_MOST_WINDOW_PX)
        _check_int(self, "min_loop_points")
        _check_int(self, "max_objects", most=_MOST_OBJECTS)
        _check_choice("layer_split", self.layer_split, ("jump", "linked"))


@dataclass(frozen=True)
class RegionConfig:
    """Object region from a loop (paper Sec. III-A 3, IV-D ii).

    Attributes
    ----------
    method : {"enclosed", "flood"}
        ``"enclosed"`` (default, ours) fills everything the loop encloses;
        ``"flood"`` is the paper's flood fill from the loop's mean pixel, inverted when it
        covers more than half the image.
    min_region_px : int
        Regions with fewer pixels are dropped.
    max_region_fraction : float
        Regions covering more of the image than this are dropped (table, image border).
    max_overlap : float
        A region whose pixels already belong to an earlier object by more than this
        fraction is a duplicate (the table ring around an object) and is dropped.
    hole_depth_m : float
        ``enclosed`` only: enclosed pixels deeper than the loop's deepest point by more
        than this are holes (a ring's middle) and are left out.
    border_px : int
        Regions reaching within this many pixels of the image border are dropped: the
        object is cut by the field of view (often the robot itself), so neither its
        centroid nor its skeleton is its own. 0 keeps them, as the paper does.
    """

    method: Literal["enclosed", "flood"] = "enclosed"
    min_region_px: int = 150
    max_region_fraction: float = 0.5
    max_overlap: float = 0.5
    hole_depth_m: float = 0.02
    border_px: int = 2

    def __post_init__(self) -> None:
        _check_choice("region method", self.method, ("enclosed", "flood"))
        positive_fields(self, "max_region_fraction", "max_overlap", most=1.0)
        positive_fields(self, "hole_depth_m", most=_MOST_LENGTH_M)
        _check_int(self, "min_region_px")
        _check_int(self, "border_px", least=0, most=_MOST_BORDER_PX)


@dataclass(frozen=True)
class SkeletonConfig:
    """Skeleton of the object region (paper Sec. III-B 2).

    ``"thinning"`` (default, ours) is Zhang-Suen thinning, connected and one pixel wide;
    ``"morphological"`` is the paper's erode/open skeleton (OpenCV, 3x3 cross).
    ``prune_px`` (thinning only) shortens every open branch by that many pixels, which
    removes the spurs of noisy outlines and corners (0 keeps them).
    """

    method: Literal["thinning", "morphological"] = "thinning"
    prune_px: int = 10

    def __post_init__(self) -> None:
        _check_choice("skeleton method", self.method, ("thinning", "morphological"))
        if (
            isinstance(self.prune_px, bool)
            or not isinstance(self.prune_px, int)
            or self.prune_px < 0
        ):
            raise InputError(f"prune_px must be an integer >= 0, got {self.prune_px!r}")


@dataclass(frozen=True)
class CandidateConfig:
    """Grasp candidates (paper Sec. III-C).

    Attributes
    ----------
    fit_radius_px : float
        Radius of the circle of local skeleton pixels fitted by total least squares.
    line_fit : {"tls", "paper"}
        ``"tls"`` is the principal axis of the covariance. ``"paper"`` is eq. (10) as
        printed (standard deviations mixed with a covariance), kept for comparison only.
    n_angles : int
        Orientations swept by the ``centroid`` strategy.
    pca_step_px : float
        Spacing of candidates along the major axis for the ``pca`` strategy.
    with_principal_axis : bool
        ``skeleton`` strategy: add the ``pca`` candidates (the paper calls the two
        baselines special cases of its method), so that a convex object is grasped
        across its principal axis at the centroid whenever that is valid. Measured in
        the simulator on four scenario/object sets (see ``docs/sim.md``): skeleton grasp
        success 83.0 % with, 81.8 % without, summed over the sets.
    every_angle_fallback : bool
        ``skeleton`` strategy, ours: an object none of whose skeleton (and axis)
        candidates is valid also gets ``n_angles`` orientations at its skeleton pixel
        nearest the centroid. A ball against a bin's wall has a short skeleton that
        closes towards the wall; closing along the wall holds it.
    round_ratio : float or None
        ``skeleton`` strategy, ours: a region whose second moments are nearly equal
        (minor over major principal moment at least this) has no axis: the direction of
        its skeleton and of its principal axis is sensor noise. It also gets ``n_angles``
        orientations at its skeleton pixel nearest the centroid, among which the ranking
        takes a steady one (``RankingConfig.tie_score``). None: never.
    """

    fit_radius_px: float = 10.0
    line_fit: Literal["tls", "paper"] = "tls"
    n_angles: int = 16
    pca_step_px: float = 2.0
    with_principal_axis: bool = True
    every_angle_fallback: bool = True
    round_ratio: float | None = 0.8

    def __post_init__(self) -> None:
        positive_fields(self, "fit_radius_px", most=_MOST_FIT_RADIUS_PX)
        if self.round_ratio is not None:
            positive_fields(self, "round_ratio", most=1.0)
        positive_fields(self, "pca_step_px")
        if self.pca_step_px < _LEAST_PCA_STEP_PX:
            raise InputError(
                f"pca_step_px must be at least {_LEAST_PCA_STEP_PX} px, got {self.pca_step_px!r}"
            )
        _check_int(self, "n_angles", most=_MOST_ANGLES)
        _check_choice("line_fit", self.line_fit, ("tls", "paper"))


@dataclass(frozen=True)
class SelectionConfig:
    """Validity test and selection (paper Sec. III-D, IV-D v).

    Attributes
    ----------
    finger_clearance_m : float
        Every valid depth pixel in a finger region must be deeper than the reference by
        more than this (paper: 0.03 m).
    clearance_reference : {"surface", "centroid"}
        ``"surface"`` (default, ours) compares with the object's top surface between the
        fingers; ``"centroid"`` with the depth at the object centroid, as the paper does.
    finger_placement : {"adaptive", "max_opening"}
        ``"max_opening"`` checks the finger regions at the rectangle's ends, as the paper
        does. ``"adaptive"`` (default, ours) places each finger just outside the object
        along the closing line, so that a neighbour 4 cm away does not block a 2 cm grasp.
    finger_margin_m : float
        Gap between the object and an adaptive finger, and added to the needed opening.
    min_finger_clearance_m : float
        Ours: the clearance may shrink to what the floor under the fingers allows (the
        fingers' floor minus ``floor_margin_m`` below the top), but not below this. Equal
        to ``finger_clearance_m`` it is the paper's fixed clearance.
    floor_margin_m : float
        Height above the floor at which the fingertips stop.
    thin_clearance_m : float or None
        Ours, on the support (``plan_in="support"``): an object too low for the
        clearance above (its top less than ``min_finger_clearance_m`` above what is
        under the fingers, so that they collide, and the fingers' floor the support: a
        pen, a card) is grasped with the fingertips ``thin_margin_m`` above the highest
        point under them, when that leaves at least this much of the object between
        them (0.002 with ``SupportConfig.thin_height_m``, which finds such objects).
        None (the default) refuses them, as the paper does: 0.002 alone changed the
        grasps of low objects on Cornell's uneven table (15 of 40 against 17).
    thin_margin_m : float
        Height above the highest point under the fingers at which a thin object's
        fingertips stop.
    opening_weight : float
        Ranking: a candidate's cost is its distance to the centroid plus this times its
        needed opening (both px). 0 is the paper's nearest-the-centroid rule; a positive
        weight prefers narrow grasps, which pinch less and slip less.
    palm_check : bool
        Ours: a valid candidate is rejected (``palm_collision``) when anything under the
        hand body's footprint (``GripperConfig.palm_length_m`` x ``palm_width_m``,
        centred on the grasp) stands higher than the palm's bottom, which is
        ``GripperConfig.finger_length_m`` above the fingertips at the grasp depth: a
        bin's wall beside the object, or a taller neighbour. Unknown cells count at
        their hidden height. The paper tests the finger regions only.
    clearance_along : {"camera", "support"}
        ``camera`` (default) measures clearance in depth along the optical axis, which is
        the approach direction the grasps report. ``support`` measures it as height above
        the support surface (needs ``SupportConfig.enabled``): right for a gripper that
        approaches along the table normal when the camera looks at the table obliquely.
    """

    finger_clearance_m: float = 0.03
    min_finger_clearance_m: float = 0.01
    floor_margin_m: float = 0.005
    clearance_along: Literal["camera", "support"] = "camera"
    opening_weight: float = 0.0
    clearance_reference: Literal["surface", "centroid"] = "surface"
    finger_placement: Literal["adaptive", "max_opening"] = "adaptive"
    finger_margin_m: float = 0.01
    palm_check: bool = True
    thin_clearance_m: float | None = None
    thin_margin_m: float = 0.001

    def __post_init__(self) -> None:
        positive_fields(
            self, "finger_clearance_m", "finger_margin_m", "min_finger_clearance_m",
            most=_MOST_LENGTH_M,
        )  # fmt: skip
        if self.thin_clearance_m is not None:
            positive_fields(self, "thin_clearance_m", most=_MOST_LENGTH_M)
        positive_fields(self, "thin_margin_m", most=_MOST_LENGTH_M, zero_ok=True)
        if self.min_finger_clearance_m > self.finger_clearance_m:
            raise InputError(
                f"min_finger_clearance_m={self.min_finger_clearance_m} exceeds "
                f"finger_clearance_m={self.finger_clearance_m}"
            )
        _check_choice("clearance_along", self.clearance_along, ("camera", "support"))
        if not self.opening_weight >= 0:
            raise InputError(f"opening_weight must be >= 0, got {self.opening_weight!r}")
        if self.floor_margin_m < 0:
            raise InputError(f"floor_margin_m must be >= 0, got {self.floor_margin_m!r}")
        _check_choice("clearance_reference", self.clearance_reference, ("surface", "centroid"))
        _check_choice("finger_placement", self.finger_placement, ("adaptive", "max_opening"))


RANKING_TERMS = (
    "antipodality_rad",
    "width_fraction",
    "centroid_distance_m",
    "free_margin_m",
    "skeleton_angle_rad",
)
_DEFAULT_WEIGHTS = (
    ("antipodality_rad", 1.0),
    ("width_fraction", 1.0),
    ("centroid_distance_m", 1.0),
    ("free_margin_m", 0.25),
    ("skeleton_angle_rad", 0.25),
)


def parse_weights(text: str) -> tuple[tuple[str, float], ...]:
    """``"TERM=W,TERM=W"`` (or ``TERM:W``) into ``((term, weight), ...)``."""
    pairs = []
    for item in filter(None, (x.strip() for x in text.split(","))):
        term, sep, raw = item.replace(":", "=").partition("=")
        try:
            weight = float(raw)
        except ValueError:
            sep = ""
        if not sep:
            raise InputError(f"expected ranking weights as TERM=W[,TERM=W...], got {text!r}")
        pairs.append((term.strip(), weight))
    return tuple(pairs)


@dataclass(frozen=True)
class RankingConfig:
    """Which valid candidate of an object wins (ours; the paper's rule is ``"paper"``).

    Attributes
    ----------
    method : {"geometric", "paper"}
        ``"paper"``: the valid candidate nearest the centroid (plus
        ``SelectionConfig.opening_weight`` times its opening), ties to the narrower
        opening, then the lower index. ``"geometric"`` (default): the highest score
        ``1 - sum_k w_k c_k / sum_k w_k`` of the normalised costs ``c_k`` in [0, 1] of
        the terms below (:mod:`~skelgrasp.stages.ranking`).
    weights : tuple of (term, weight)
        Weight of each term of :data:`RANKING_TERMS`, all >= 0, not all 0. A term left
        out keeps its default weight; a mapping or a ``"TERM=W,TERM=W"`` string is
        accepted too. The defaults were chosen on development sets (``docs/ranking.md``).
    antipodality_scale_rad : float
        ``antipodality_rad`` (the larger angle between a contact's outline normal and
        the closing line) costs ``min(angle / scale, 1)``.
    width_scale : float
        ``width_fraction`` (object width along the closing line / maximum opening)
        costs ``min(fraction / scale, 1)``.
    centroid_scale_m : float
        ``centroid_distance_m`` (centroid to the segment between the contacts) costs
        ``min(distance / scale, 1)``.
    free_margin_scale_m : float
        ``free_margin_m`` (free space beyond the outer finger faces, along the closing
        line, searched this far) costs ``1 - min(margin / scale, 1)``.
    skeleton_scale_rad : float
        ``skeleton_angle_rad`` (closing direction against the normal of the local
        skeleton line at the nearest skeleton pixel) costs ``min(angle / scale, 1)``.
    normal_sigma_px : float
        Gaussian blur of the region mask whose gradient gives the outline normals.
    confident_score : float
        Object order (``"geometric"`` only): the objects whose best grasp scores at
        least this come first, then the others, each group nearest (highest) object
        first. 0 keeps the paper's nearest-first order; the default was chosen on
        development sets (``docs/ranking.md``).
    tie_score : float
        ``"geometric"`` only, on an object without an axis (``CandidateConfig.round_ratio``:
        a ball, a can standing), whose closing directions hold alike: candidates scoring
        within this of the best are equal, and the one nearest the centroid and closing
        nearest the grid's column axis wins, so that sensor noise in the scores does not
        turn the grasp from frame to frame. 0 takes the highest score.
    """

    method: Literal["geometric", "paper"] = "geometric"
    weights: Any = _DEFAULT_WEIGHTS
    antipodality_scale_rad: float = math.pi / 2
    width_scale: float = 1.0
    centroid_scale_m: float = 0.05
    free_margin_scale_m: float = 0.02
    skeleton_scale_rad: float = math.pi / 2
    normal_sigma_px: float = 1.5
    confident_score: float = 0.55
    tie_score: float = 0.1

    def __post_init__(self) -> None:
        _check_choice("ranking method", self.method, ("geometric", "paper"))
        for name in ("confident_score", "tie_score"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value <= 1):
                raise InputError(f"{name} must be in [0, 1], got {value!r}")
        positive_fields(
            self, "antipodality_scale_rad", "width_scale", "centroid_scale_m",
            "free_margin_scale_m", "skeleton_scale_rad", "normal_sigma_px",
        )  # fmt: skip
        given = self.weights
        if isinstance(given, str):
            given = parse_weights(given)
        elif isinstance(given, dict):
            given = tuple(given.items())
        merged = dict(_DEFAULT_WEIGHTS)
        try:
            pairs = [(term, weight) for term, weight in given]
        except (TypeError, ValueError):
            raise InputError(
                f"ranking weights must be (term, weight) pairs, got {given!r}"
            ) from None
        for term, weight in pairs:
            if term not in RANKING_TERMS:
                raise InputError(
                    f"unknown ranking term {term!r}; expected one of {', '.join(RANKING_TERMS)}"
                )
            if isinstance(weight, bool) or not (
                isinstance(weight, (int, float)) and 0 <= weight < math.inf
            ):
                raise InputError(
                    f"ranking weight of {term} must be >= 0 and finite, got {weight!r}"
                )
            merged[term] = float(weight)
        if not any(merged.values()):
            raise InputError("ranking weights are all 0; give at least one a positive weight")
        object.__setattr__(self, "weights", tuple((t, merged[t]) for t in RANKING_TERMS))

    def weight(self, term: str) -> float:
        return dict(self.weights)[term]


_MIN_CELL_M = 0.0005


@dataclass(frozen=True)
class PlanConfig:
    """Planning on the support surface (``DetectorConfig.plan_in="support"``; ours).

    The support (table or bin floor) is found in 3-D, the cloud is re-gridded into an
    orthographic height map over the workspace, and every stage after the boundary
    score runs on that grid (see :mod:`skelgrasp.scene`). Pixel-valued settings of the
    later stages (``min_region_px``, ``prune_px``, ``fit_radius_px``, ...) then count
    height-map cells of ``cell_m``.

    Attributes
    ----------
    cell_m : float
        Height-map cell size, 0.5 mm to 5 cm: the resolution follows the gripper, not
        the camera.
    margin_m : float
        The grid reaches this far beyond the workspace, so fingers beside an object at
        the workspace's edge are still tested against what is there (a bin wall).
    fit_region : float
        The support plane is fitted on the points seen in the middle of the image, this
        fraction of its width and height: the view pose looks at the workspace, so a
        bin's floor wins over the table around the bin.
    view_region : float
        The automatic workspace is the support seen in the middle of the image, this
        fraction of its width and height (plus ``margin_m``): the table's far edges, the
        floor beyond them and the robot at the image's border stay out. Chosen on the
        development frames (Primesense, PhoXi, Cornell 100-119): 0.6 / 0.7 / 0.8 / 0.9
        gave Cornell 100-119 accuracy 10 / 40 / 10 / 15 %, the real frames' centres on
        objects 19 / 20 / 20 / 20 of 20.
    min_plane_fraction : float
        Least share of those points on the RANSAC support plane; below it no support is
        found (an error that suggests ``--cam-to-base``).
    extent_band_m : float
        The grid covers the points within this height of the plane (and the margin):
        the support, also where it curves away from the plane, but not the floor beyond
        a table's edge nor the top of a bin's walls.
    max_deviation_m : float
        The plane is the support when the smooth surface under everything (the grey
        opening below) stays within this of it, as the median over the cells on that
        surface. Otherwise the support is not flat (a sagging bin, cloth, Cornell's
        table; measured medians: 0.4-2 mm on the shared Primesense and PhoXi frames and
        the synthetic scene, 9-11 mm on Cornell) and the smooth surface, under the
        plane's normal, is used (``model="smooth"``).
    smooth_window_m : float
        Window of the grey opening that gives the smooth support: wider than any object.
    wall_margin_m : float
        The automatic workspace (the support's extent) is shrunk by this much, which
        keeps the foot of a bin's walls out.
    table_z_m : float or None
        With ``cam_to_base``: the support's height in the base frame (base z is the
        support normal). The support is then taken as given, not fitted.
    workspace_box : six floats or None
        ``(xmin, xmax, ymin, ymax, zmin, zmax)`` in metres: the base frame when
        ``cam_to_base`` is given, else the support frame. None finds the workspace.
    max_height_m : float
        Nothing higher than this above the support is an object: the tallest object
        that may stand in the workspace (a bin's rim included), above which a robot's arm,
        a cable or a gripper in view is seen. It is still an obstacle to the fingers and
        the palm. A ``workspace_box``'s zmax replaces it. In the camera image
        (``plan_in="camera"``) it holds with ``SupportConfig.method="plane"`` only.
    shadows : {"bounded", "solid"}
        What the fingers meet in cells the camera did not see
        (:mod:`~skelgrasp.scene.shadows`). ``bounded``: a shadow that runs into the
        seen support is the support; any other is solid up to the line of sight. A
        grasp whose finger goes down into unseen space reports it
        (``Grasp.relies_on_unseen``). ``solid``: every unseen cell is solid up to its
        line of sight, which refuses every such grasp.
    """

    cell_m: float = 0.0025
    margin_m: float = 0.05
    fit_region: float = 0.6
    view_region: float = 0.7
    min_plane_fraction: float = 0.08
    extent_band_m: float = 0.05
    max_deviation_m: float = 0.005
    smooth_window_m: float = 0.15
    wall_margin_m: float = 0.01
    table_z_m: float | None = None
    workspace_box: tuple[float, float, float, float, float, float] | None = None
    max_height_m: float = 0.4
    shadows: Literal["bounded", "solid"] = "bounded"

    def __post_init__(self) -> None:
        _check_choice("shadows", self.shadows, ("bounded", "solid"))
        positive_fields(self, "cell_m", most=0.05)
        if self.cell_m < _MIN_CELL_M:  # finer than any depth camera resolves
            raise InputError(f"cell_m must be at least {_MIN_CELL_M} m, got {self.cell_m!r}")
        positive_fields(
            self, "margin_m", "smooth_window_m", "extent_band_m", "max_deviation_m",
            "max_height_m", most=10.0,
        )  # fmt: skip
        positive_fields(self, "min_plane_fraction", "fit_region", "view_region", most=1.0)
        if not (math.isfinite(self.wall_margin_m) and 0 <= self.wall_margin_m <= 1.0):
            raise InputError(f"wall_margin_m must lie in [0, 1], got {self.wall_margin_m!r}")
        if self.table_z_m is not None and not (
            isinstance(self.table_z_m, (int, float)) and math.isfinite(self.table_z_m)
        ):
            raise InputError(f"table_z_m must be a finite number, got {self.table_z_m!r}")
        if self.workspace_box is not None:
            object.__setattr__(self, "workspace_box", check_workspace_box(self.workspace_box))


def check_workspace_box(box: Any) -> tuple[float, float, float, float, float, float]:
    """Validate ``(xmin, xmax, ymin, ymax, zmin, zmax)``: six finite numbers, min < max."""
    try:
        values = tuple(float(v) for v in box)
    except (TypeError, ValueError):
        raise InputError(f"workspace must be 6 numbers, got {box!r}") from None
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise InputError(f"workspace must be 6 finite numbers, got {box!r}")
    for axis, lo, hi in zip("xyz", values[0::2], values[1::2]):
        if not lo < hi:
            raise InputError(f"workspace {axis}min={lo} is not below {axis}max={hi}")
    return values[0], values[1], values[2], values[3], values[4], values[5]


def parse_workspace(text: str) -> tuple[float, float, float, float, float, float]:
    """Parse ``xmin,xmax,ymin,ymax,zmin,zmax`` (metres), as ``--workspace`` takes it."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"workspace must be 6 comma-separated numbers, got {text!r}") from None
    return check_workspace_box(values)


@dataclass(frozen=True)
class EdgeConfig:
    """Crease and colour edges that separate touching objects (ours; see
    :mod:`skelgrasp.stages.edges`). The paper's boundary score finds depth steps only.

    Attributes
    ----------
    crease : bool
        Cut the objects' footprint along creases: jumps of the surface normal.
    crease_angle_rad : float
        Least jump of the normal, radians, between the surface windows either side of a
        cell (beyond the change one window further out) that makes a crease.
    crease_window_m : float
        Half-size of the window the surface normal is fitted over, metres (a height-map
        cell count on the support path, pixels at the median depth in the camera path).
    color : bool
        Cut the footprint along colour edges when a colour image is given.
    color_low, color_high : int
        Canny hysteresis thresholds on the gradient (L2, 3x3 Sobel) of each Lab channel
        of the 8-bit colour image.
    color_blur_px : int
        Half-size of the Gaussian blur before Canny, pixels (0: none).
    color_lightness : bool
        Use the lightness channel L too, not only the chroma a, b. Off by default:
        shading, shadows and highlights change mostly L (``docs/eval.md``).
    """

    crease: bool = True
    crease_angle_rad: float = 1.0
    crease_window_m: float = 0.005
    color: bool = True
    color_low: int = 80
    color_high: int = 160
    color_blur_px: int = 2
    color_lightness: bool = False

    def __post_init__(self) -> None:
        positive_fields(self, "crease_angle_rad", most=math.pi)
        positive_fields(self, "crease_window_m", most=0.1)
        _check_int(self, "color_low", "color_high", least=1)
        _check_int(self, "color_blur_px", least=0)
        if self.color_low > self.color_high:
            raise InputError(
                f"color_low ({self.color_low}) must not exceed color_high ({self.color_high})"
            )


@dataclass(frozen=True)
class DetectorConfig:
    """All settings of the detector. ``DetectorConfig.paper()`` gives the literal paper.

    ``plan_in`` chooses where the stages after the boundary score run: ``"support"``
    (default) on a metric height map over the support surface, seen from straight
    above as the paper's robot grasps; ``"camera"`` in the camera image.
    """

    strategy: str = "skeleton"
    plan_in: str = "support"
    gripper: GripperConfig = field(default_factory=GripperConfig)
    boundary: BoundaryConfig = field(default_factory=BoundaryConfig)
    cleanup: CleanupConfig = field(default_factory=CleanupConfig)
    support: SupportConfig = field(default_factory=SupportConfig)
    loops: LoopConfig = field(default_factory=LoopConfig)
    region: RegionConfig = field(default_factory=RegionConfig)
    skeleton: SkeletonConfig = field(default_factory=SkeletonConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    plan: PlanConfig = field(default_factory=PlanConfig)
    ranking: RankingConfig = field(default_factory=RankingConfig)
    edges: EdgeConfig = field(default_factory=EdgeConfig)

    def __post_init__(self) -> None:
        _check_choice("strategy", self.strategy, STRATEGIES)
        _check_choice("plan_in", self.plan_in, PLAN_IN)
        if self.selection.clearance_along == "support" and not self.support.enabled:
            raise InputError("clearance_along='support' needs the support stage (enabled)")

    @classmethod
    def paper(cls, strategy: str = "skeleton") -> DetectorConfig:
        """The method as printed: exact score everywhere, no cleanup, no support stage,
        flood fill, morphological skeleton, eq. (10) literally, fingers at the maximum
        opening, a fixed 3 cm clearance from the centroid, no palm test, planned in the
        camera image, no crease or colour edges."""
        return cls(
            strategy=strategy,
            plan_in="camera",
            boundary=BoundaryConfig(method="exact"),
            edges=EdgeConfig(crease=False, color=False),
            cleanup=CleanupConfig(enabled=False),
            support=SupportConfig(enabled=False),
            region=RegionConfig(method="flood", border_px=0),
            skeleton=SkeletonConfig(method="morphological"),
            candidates=CandidateConfig(
                line_fit="paper", with_principal_axis=False, every_angle_fallback=False,
                round_ratio=None,
            ),
            selection=SelectionConfig(
                clearance_reference="centroid",
                finger_placement="max_opening",
                min_finger_clearance_m=0.03,
                palm_check=False,
            ),
            ranking=RankingConfig(method="paper"),
        )

    def with_options(self, **changes: Any) -> DetectorConfig:
        """Return a copy with dotted-or-plain field changes, e.g. ``gripper__max_opening_m``."""
        top: dict[str, Any] = {}
        nested: dict[str, dict[str, Any]] = {}
        for key, value in changes.items():
            if "__" in key:
                group, name = key.split("__", 1)
                nested.setdefault(group, {})[name] = value
            else:
                top[key] = value
        try:
            for group, values in nested.items():
                top[group] = replace(getattr(self, group), **values)
            return replace(self, **top)
        except (TypeError, AttributeError) as exc:
            raise InputError(f"unknown detector setting: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
