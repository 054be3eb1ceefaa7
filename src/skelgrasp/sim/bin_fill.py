"""Dense bins: where the ``bin`` scenario's objects start (``SceneConfig.bin_layout``,
``flat_boxes``, ``leaning_objects``, geometry in :class:`~.config.BinFillConfig`).

* **Pile fitted to the floor.** A pile of more than ``pile_radius_objects`` objects
  would outgrow the floor in its disc; it drops into an ellipse of the disc's area shaped
  like the floor, kept ``drop_margin_m`` from the walls (:func:`fitted_pile`), in waves
  (``protocol.build_round_scene``).
* **Packed** (VGN/GIGA's "packed" scenes): the objects stand upright with a random yaw
  in rows over the floor, their footprints ``packed_gap_m`` plus up to
  ``packed_jitter_m`` apart (:func:`packed_layout`); those that do not fit are left out.
* **Flat boxes**: thin boxes, one per cell of a grid over the floor, lying on it
  (:func:`flat_boxes`), dropped before everything else.
* **Leaning objects**: long boxes and cylinders, each in its own strip along the bin's
  long walls, one end on the floor (or on what lies there) and resting on the rim of a
  long wall, longer than the bin is wide (:func:`leaning_objects`,
  :func:`leaning_placement`).

Everything here is geometry on object models and the bin, in the world frame (z up,
metres, radians); what lies below a point comes from the caller (the scene's ray cast),
so no function here needs MuJoCo. Object frames: the built-in objects' origin lies
below them on the surface they stand on; flat boxes likewise; leaning objects' origin is
their centre, their length along local x.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .config import BinFillConfig, SceneConfig
from .objects import ObjectModel, Part, quat_axis, yaw_quat
from .scene import Bin, Placement

__all__ = [
    "FLAT_BOX",
    "LEANING_KINDS",
    "BinExtras",
    "Footprint",
    "bin_extras",
    "fitted_pile",
    "flat_box_floor",
    "flat_boxes",
    "footprint",
    "leaning_objects",
    "leaning_placement",
    "object_points",
    "packed_layout",
    "resting_z",
]

FLAT_BOX = "flat_box"
LEANING_KINDS = ("long_box", "long_cylinder")
_CIRCLE_POINTS = 32  # points on a round part's circles: 0.5 % short of its radius
_LIFT_M = 0.002  # objects start this far above where they rest


def fitted_pile(
    centre_xy: np.ndarray, radius_m: float, inner_half_m: tuple[float, float], margin_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The area a bin's large pile drops into, for a pile disc of ``radius_m`` at
    ``centre_xy`` (about the bin's centre): the ellipse of the disc's area with the floor's
    aspect ratio, its semi-axes at most the floor's half sizes less ``margin_m``, its
    centre moved so it fits. Returns that centre ``(2,)`` and the stretch ``(2,)`` that
    turns an offset in the disc into one in the ellipse."""
    half = np.asarray(inner_half_m, dtype=np.float64) - margin_m
    if np.any(half <= 0):
        raise ValueError(f"drop margin {margin_m} m leaves no floor in a bin of {inner_half_m}")
    aspect = math.sqrt(half[0] / half[1])
    semi = np.minimum(radius_m * np.array([aspect, 1.0 / aspect]), half)
    centre = np.clip(np.asarray(centre_xy, dtype=np.float64), semi - half, half - semi)
    return centre, semi / radius_m


# ---- footprints -------------------------------------------------------------------------
def _matrix_from_quat(quat) -> np.ndarray:
    w, x, y, z = (float(v) for v in quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _quat_mul(q1, q2) -> tuple[float, float, float, float]:
    w1, x1, y1, z1 = q1
    w2, x2, y2, z2 = q2
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def _part_points(part: Part, meshes) -> np.ndarray:
    """Points ``(N, 3)`` on a part's surface in its own frame whose hull is the part
    (round parts: circles of :data:`_CIRCLE_POINTS`)."""
    a = np.linspace(0.0, 2 * math.pi, _CIRCLE_POINTS, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    if part.type == "box":
        corners = [(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
        return np.array(corners, dtype=np.float64) * part.size
    if part.type == "sphere":
        r = part.size[0]
        return r * np.concatenate([ring, ring[:, [0, 2, 1]], ring[:, [2, 0, 1]]])
    if part.type in ("cylinder", "capsule"):
        r, half = part.size[0], part.size[1]
        ends = [half, -half] if part.type == "cylinder" else [half + r, half, -half, -half - r]
        return np.concatenate([r * ring + [0.0, 0.0, z] for z in ends])
    if part.type == "mesh":
        return next(m for m in meshes if m.name == part.mesh).vertices
    raise ValueError(f"unknown part type {part.type!r}")


def object_points(obj: ObjectModel) -> np.ndarray:
    """Points ``(N, 3)`` of an object's collision parts, object frame, whose convex hull
    holds them (a capsule's ends and a sphere's poles within 0.5 % of their radius)."""
    pts = [
        _part_points(p, obj.meshes) @ _matrix_from_quat(p.quat).T + np.asarray(p.pos)
        for p in obj.parts
        if not p.visual
    ]
    return np.concatenate(pts)


@dataclass(frozen=True)
class Footprint:
    """An object's axis-aligned extent in the world's x and y after a yaw, relative to its
    frame's origin, metres."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    @property
    def size(self) -> tuple[float, float]:
        return (self.x_max - self.x_min, self.y_max - self.y_min)


def footprint(points: np.ndarray, yaw_rad: float) -> Footprint:
    """The :class:`Footprint` of object points ``(N, 3)`` turned by ``yaw_rad`` about z."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x = c * points[:, 0] - s * points[:, 1]
    y = s * points[:, 0] + c * points[:, 1]
    return Footprint(float(x.min()), float(x.max()), float(y.min()), float(y.max()))


# ---- packed -----------------------------------------------------------------------------
def _fill_parts(mask: np.ndarray, obj: ObjectModel, yaw_rad: float, origin_px, cell_m: float):
    """Rasterize the convex hull of each collision part of ``obj`` turned by ``yaw_rad``
    into ``mask`` (rows along y, columns along x), its frame's origin at ``origin_px``
    ``(col, row)``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    for p in obj.parts:
        if p.visual:
            continue
        pts = _part_points(p, obj.meshes) @ _matrix_from_quat(p.quat).T + np.asarray(p.pos)
        xy = np.stack([c * pts[:, 0] - s * pts[:, 1], s * pts[:, 0] + c * pts[:, 1]], axis=1)
        px = (xy / cell_m + origin_px).astype(np.float32)
        hull = cv2.convexHull(px)
        cv2.fillConvexPoly(mask, np.round(hull * 16).astype(np.int32), 1.0, cv2.LINE_8, 4)


def _fill_keep_out(occupied: np.ndarray, keep_out, floor_m, cell_m: float) -> None:
    for poly in keep_out:
        px = (np.asarray(poly, dtype=np.float64) + np.asarray(floor_m) / 2) / cell_m
        cv2.fillConvexPoly(occupied, np.round(px * 16).astype(np.int32), 1.0, cv2.LINE_8, 4)


def packed_layout(
    objects: list[ObjectModel],
    rng: np.random.Generator,
    scene: SceneConfig,
    keep_out: Sequence[np.ndarray] = (),
) -> list[tuple[float, float, float] | None]:
    """Upright objects side by side over the bin's floor, nearest the centre first.

    On a grid of ``packed_cell_m`` over the floor (less ``wall_gap_m`` at the walls)
    each object in turn gets a random yaw and goes where its footprint (the hull of each
    part, so an L's inner corner stays free), grown by ``packed_gap_m`` plus up to
    ``packed_jitter_m``, meets no earlier footprint and no ``keep_out`` polygon, and lies
    nearest the floor's centre (distance scaled by the floor's half sizes, so the packed
    area grows in the floor's shape). An object with no such place is left out.

    ``keep_out`` are convex polygons ``(N, 2)``, world x and y about the bin's centre.
    Returns per object its frame's ``(x, y, yaw_rad)`` about the bin's centre, or None
    when it does not fit.
    """
    fill = scene.bin_fill
    cell = fill.packed_cell_m
    floor = tuple(2 * h - 2 * fill.wall_gap_m for h in scene.bin_inner_half_m)
    cols, rows = (int(f / cell) for f in floor)
    floor = (cols * cell, rows * cell)
    occupied = np.zeros((rows, cols), dtype=np.float32)
    _fill_keep_out(occupied, keep_out, floor, cell)
    centres = np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), axis=-1) * cell
    out: list[tuple[float, float, float] | None] = []
    for obj in objects:
        yaw = float(rng.uniform(-math.pi, math.pi))
        gap = fill.packed_gap_m + float(rng.uniform(0.0, fill.packed_jitter_m))
        fp = footprint(object_points(obj), yaw)
        pad = int(math.ceil(gap / cell))  # grown by the gap, plus the raster's half cell
        w, h = (int(math.ceil(v / cell)) + 1 for v in fp.size)
        if w > cols or h > rows:
            out.append(None)
            continue
        mask = np.zeros((h + 2 * pad, w + 2 * pad), dtype=np.float32)
        _fill_parts(mask, obj, yaw, (pad - fp.x_min / cell, pad - fp.y_min / cell), cell)
        grown = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1,) * 2))
        # overlap[r, c]: the grown footprint's area on earlier ones with its top-left
        # cell at (r - pad, c - pad); the growth may reach past the floor's edge
        padded = cv2.copyMakeBorder(occupied, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        overlap = cv2.filter2D(padded, -1, grown, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        free = overlap[: rows - h + 1, : cols - w + 1] < 0.5
        if not free.any():
            out.append(None)
            continue
        mid = centres[: rows - h + 1, : cols - w + 1] + [w * cell / 2, h * cell / 2]
        dist = (((mid - np.asarray(floor) / 2) / np.asarray(floor)) ** 2).sum(axis=-1)
        r, c = np.unravel_index(np.argmin(np.where(free, dist, np.inf)), free.shape)
        occupied[r : r + h, c : c + w] = np.maximum(
            occupied[r : r + h, c : c + w], mask[pad : pad + h, pad : pad + w]
        )
        x = c * cell - fp.x_min - floor[0] / 2
        y = r * cell - fp.y_min - floor[1] / 2
        out.append((float(x), float(y), yaw))
    return out


def resting_z(obj: ObjectModel, xy_m, quat, height_below: Callable[[np.ndarray], float]) -> float:
    """Height of the frame of ``obj`` at world ``xy_m`` turned by ``quat`` so that it
    rests, just above, on the highest of what ``height_below(xy) -> z`` finds under its
    footprint (a 5 x 5 grid over it)."""
    pts = object_points(obj) @ _matrix_from_quat(quat).T
    lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
    grid = np.linspace(0.0, 1.0, 5)
    top = max(
        height_below(np.asarray(xy_m) + lo + (hi - lo) * [fx, fy]) for fx in grid for fy in grid
    )
    return top - float(pts[:, 2].min()) + _LIFT_M


# ---- flat boxes -------------------------------------------------------------------------
def _colour(rng: np.random.Generator) -> tuple[float, float, float, float]:
    hue = rng.uniform(0.0, 1.0, size=3)
    return (0.3 + 0.6 * hue[0], 0.3 + 0.6 * hue[1], 0.3 + 0.6 * hue[2], 1.0)


def _grid(n: int, size: tuple[float, float]) -> tuple[int, int]:
    """Columns and rows of a grid of at least ``n`` cells over ``size`` whose cells are
    closest to square (then with the fewest empty cells)."""
    best = min(
        ((nx, math.ceil(n / nx)) for nx in range(1, n + 1)),
        key=lambda g: (abs(math.log(size[0] / g[0] / (size[1] / g[1]))), g[0] * g[1]),
    )
    return best


def flat_boxes(
    rng: np.random.Generator, n: int, bin: Bin, fill: BinFillConfig
) -> list[tuple[ObjectModel, Placement]]:
    """``n`` thin boxes lying on the bin's floor, one in each of ``n`` cells (drawn at
    random) of a grid over it.

    Each box's sides are drawn from ``flat_box_side_range_m`` and its height from
    ``flat_box_height_range_m``; its yaw from within ``flat_box_max_yaw_rad`` of the bin's
    axes; the sides are then cut so that the turned box fits its cell less
    ``flat_box_gap_m``, and the box is placed at random in what the cell leaves free.
    """
    if n == 0:
        return []
    (cx, cy), (hx, hy) = bin.center_m, bin.inner_half_m
    floor = (2 * hx - 2 * fill.wall_gap_m, 2 * hy - 2 * fill.wall_gap_m)
    nx, ny = _grid(n, floor)
    cell = (floor[0] / nx, floor[1] / ny)
    cells = [int(c) for c in rng.permutation(nx * ny)[:n]]
    lo, hi = fill.flat_box_side_range_m
    out = []
    for k, c in enumerate(cells):
        yaw = float(rng.uniform(-fill.flat_box_max_yaw_rad, fill.flat_box_max_yaw_rad))
        a, b = (float(v) for v in rng.uniform(lo, hi, size=2))
        height = float(rng.uniform(*fill.flat_box_height_range_m))
        cw, ch = cell[0] - fill.flat_box_gap_m, cell[1] - fill.flat_box_gap_m
        co, si = math.cos(abs(yaw)), math.sin(abs(yaw))
        a, b = min(a, cw), min(b, ch)
        shrink = min(1.0, cw / (a * co + b * si), ch / (a * si + b * co))
        a, b = a * shrink, b * shrink
        ex, ey = a * co + b * si, a * si + b * co
        col, row = c % nx, c // nx
        x = cx - floor[0] / 2 + (col + 0.5) * cell[0] + rng.uniform(-1, 1) * (cw - ex) / 2
        y = cy - floor[1] / 2 + (row + 0.5) * cell[1] + rng.uniform(-1, 1) * (ch - ey) / 2
        part = Part("box", (a / 2, b / 2, height / 2), (0.0, 0.0, height / 2))
        box = ObjectModel(f"{FLAT_BOX}{k}", FLAT_BOX, (part,), rgba=_colour(rng),
                          density_kg_m3=fill.flat_box_density_kg_m3)  # fmt: skip
        out.append((box, Placement((float(x), float(y), bin.floor_z_m + _LIFT_M), yaw_quat(yaw))))
    return out


# ---- leaning objects --------------------------------------------------------------------
def leaning_objects(rng: np.random.Generator, n: int, fill: BinFillConfig) -> list[ObjectModel]:
    """``n`` long boxes (square section) or cylinders, kind drawn at random, length from
    ``leaning_length_range_m`` and side or diameter from ``leaning_thickness_range_m``;
    origin at the centre, length along local x."""
    out = []
    for k in range(n):
        kind = LEANING_KINDS[int(rng.integers(len(LEANING_KINDS)))]
        length = float(rng.uniform(*fill.leaning_length_range_m))
        r = float(rng.uniform(*fill.leaning_thickness_range_m)) / 2
        if kind == "long_box":
            part = Part("box", (length / 2, r, r))
        else:
            part = Part("cylinder", (r, length / 2), quat=quat_axis("x"))
        out.append(ObjectModel(f"{kind}{k}", kind, (part,), rgba=_colour(rng),
                               density_kg_m3=fill.leaning_density_kg_m3))  # fmt: skip
    return out


def _length_and_half_thickness(obj: ObjectModel) -> tuple[float, float]:
    part = obj.parts[0]
    if part.type == "box":
        return 2 * part.size[0], part.size[1]
    return 2 * part.size[1], part.size[0]


def leaning_placement(
    obj: ObjectModel,
    slot: int,
    slots: int,
    rng: np.random.Generator,
    bin: Bin,
    fill: BinFillConfig,
    height_below: Callable[[np.ndarray], float],
) -> Placement | None:
    """Where leaning object ``obj`` (of :func:`leaning_objects`) starts: in strip ``slot``
    of ``slots`` strips along x, leaning on the inner top edge of the +y or -y wall (drawn),
    yawed within ``leaning_max_yaw_rad`` of the wall's normal, the rim at a fraction drawn
    from ``leaning_rim_fraction_range`` of its length from its lower end, that end resting
    on what ``height_below(xy)`` says lies under its path (the floor, a flat box); None
    when it does not fit its strip.

    In the vertical plane of the object's axis (direction ``u``, angle ``a`` above the
    floor), the axis passes ``r`` above the rim's edge ``E``, and the lower end's lowest
    edge lies ``r cos a`` below its centre: so ``s sin a = E_z - floor_z`` for the rim at
    ``s`` from the lower end.
    """
    (cx, cy), (hx, hy) = bin.center_m, bin.inner_half_m
    length, r = _length_and_half_thickness(obj)
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    yaw = float(rng.uniform(-fill.leaning_max_yaw_rad, fill.leaning_max_yaw_rad))
    rim_s = float(rng.uniform(*fill.leaning_rim_fraction_range)) * length
    where = float(rng.uniform())
    strip = (2 * hx - 2 * fill.wall_gap_m) / slots
    x0 = cx - hx + fill.wall_gap_m + slot * strip
    edge_z = bin.wall_height_m
    floor_z = bin.floor_z_m
    for _ in range(4):  # the floor under the path depends on the path: settle it
        rise = edge_z - floor_z
        # The lower end's far edge stays wall_gap_m from the opposite wall.
        reach = 2 * hy / math.cos(yaw) - fill.wall_gap_m - r * (2 + abs(math.tan(yaw)))
        s = min(rim_s, math.sqrt(max(reach, 0.0) ** 2 + rise**2))
        free = strip - 2 * r - fill.wall_gap_m
        if reach <= 0 or s <= length / 2 or rise <= 0 or free <= 0:
            return None  # its centre of mass would not lie inside, or nothing to lean on
        a = math.asin(rise / s)
        span = r * math.sin(a) + s * math.cos(a)  # from the rim's edge to the lower end
        yaw = math.copysign(min(abs(yaw), math.asin(min(free / span, 1.0))), yaw)
        d = np.array([math.sin(yaw), side * math.cos(yaw)])  # towards the wall
        dx = span * d[0]  # the rim's edge lies dx further along x than the lower end
        lo = x0 + r + fill.wall_gap_m / 2 + max(dx, 0.0)
        hi = x0 + strip - r - fill.wall_gap_m / 2 + min(dx, 0.0)
        edge = np.array([lo + where * max(hi - lo, 0.0), cy + side * hy])
        lower = edge - span * d
        below = max(height_below(lower + t * (edge - lower)) for t in np.linspace(0, 0.8, 9))
        if abs(below - floor_z) < 1e-4:
            break
        floor_z = below
    else:
        return None
    u = np.array([math.cos(a) * d[0], math.cos(a) * d[1], math.sin(a)])
    lower_centre = np.array([lower[0], lower[1], floor_z + r * math.cos(a)])
    centre = lower_centre + length / 2 * u + [0.0, 0.0, _LIFT_M]
    heading = math.atan2(d[1], d[0])
    quat = _quat_mul(yaw_quat(heading), (math.cos(-a / 2), 0.0, math.sin(-a / 2), 0.0))
    return Placement(tuple(float(v) for v in centre), quat)  # type: ignore[arg-type]


# ---- a dense bin's extra objects --------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BinExtras:
    """A dense bin's objects besides the round's: flat boxes, then leaning objects, with
    where they start (None: a leaning object that did not fit, left out)."""

    flat: tuple[tuple[ObjectModel, Placement], ...] = ()
    leaning: tuple[tuple[ObjectModel, Placement | None], ...] = ()

    @property
    def models(self) -> list[ObjectModel]:
        return [o for o, _ in self.flat] + [o for o, _ in self.leaning]

    def keep_out(self, bin: Bin, cell_m: float) -> list[np.ndarray]:
        """Convex polygons ``(4, 2)`` (world x, y about the bin's centre) where a packed
        object may not stand: bands ``2 * cell_m`` wide along the flat boxes' edges (an
        object stands on a box or beside it, not across its edge) and the leaning
        objects' footprints."""
        centre = np.asarray(bin.center_m, dtype=np.float64)
        out = []
        for obj, place in self.flat:
            corners = _box_corners_xy(obj, place) - centre
            for k in range(4):
                out.append(_band(corners[k], corners[(k + 1) % 4], cell_m))
        for obj, lean in self.leaning:
            if lean is not None:
                length, r = _length_and_half_thickness(obj)
                axis = _matrix_from_quat(lean.quat)[:2, 0]
                mid = np.asarray(lean.pos[:2]) - centre
                half = axis * length / 2
                out.append(_band(mid - half, mid + half, r))
        return out


def _box_corners_xy(obj: ObjectModel, place: Placement) -> np.ndarray:
    """The corners ``(4, 2)`` (world x, y) of a flat box lying at ``place``, in order."""
    hx, hy = obj.parts[0].size[:2]
    rot = _matrix_from_quat(place.quat)[:2, :2]
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ rot.T + np.asarray(place.pos[:2])


def _band(a: np.ndarray, b: np.ndarray, half_width_m: float) -> np.ndarray:
    """The rectangle ``(4, 2)`` around segment ``a``-``b``, ``half_width_m`` on each side
    and beyond each end."""
    along = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
    across = np.array([-along[1], along[0]])
    a, b = a - along * half_width_m, b + along * half_width_m
    w = across * half_width_m
    return np.array([a - w, b - w, b + w, a + w])


def flat_box_floor(flat: Sequence[tuple[ObjectModel, Placement]], bin: Bin):
    """``height(xy) -> z``: the top of the flat box lying at world ``xy``, else the bin's
    floor (the boxes rest on the floor, none on another)."""
    boxes = [(_box_corners_xy(o, p), bin.floor_z_m + 2 * o.parts[0].size[2]) for o, p in flat]

    def height(xy) -> float:
        top = bin.floor_z_m
        for corners, z in boxes:
            edges = np.roll(corners, -1, axis=0) - corners
            rel = np.asarray(xy, dtype=np.float64) - corners
            if np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= 0):
                top = max(top, z)
        return top

    return height


def bin_extras(
    flat_rng: np.random.Generator, leaning_rng: np.random.Generator, bin: Bin, scene: SceneConfig
) -> BinExtras:
    """``scene.flat_boxes`` flat boxes on the floor and ``scene.leaning_objects`` leaning
    objects on the rim, the leaning ones resting on the boxes where they lie below them.
    Each from its own random stream."""
    fill = scene.bin_fill
    flat = tuple(flat_boxes(flat_rng, scene.flat_boxes, bin, fill))
    floor = flat_box_floor(flat, bin)
    models = leaning_objects(leaning_rng, scene.leaning_objects, fill)
    leaning = tuple(
        (obj, leaning_placement(obj, j, len(models), leaning_rng, bin, fill, floor))
        for j, obj in enumerate(models)
    )
    return BinExtras(flat, leaning)
