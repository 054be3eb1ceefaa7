"""Object models for the simulator and the built-in procedural object set.

An :class:`ObjectModel` is one rigid body made of convex collision :class:`Part` s
(MuJoCo primitives or convex meshes) and optional visual-only parts. The built-in set
(:func:`builtin_object`) covers the paper's test objects in spirit (Sec. IV, Fig. 6):
ball, cylinder container, hand weight (dumbbell), a blower-like non-convex gun, boxes,
L, T and U shapes and a mug; sizes are drawn from a seeded generator, and every kind has
a part thinner than the 10 cm opening of the hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "BUILTIN_KINDS",
    "Inertial",
    "MeshData",
    "ObjectModel",
    "Part",
    "builtin_object",
    "box_object",
    "part_volume_m3",
    "quat_axis",
]

BUILTIN_KINDS = ("ball", "cylinder", "dumbbell", "gun", "box", "L", "T", "U", "mug")

_IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class MeshData:
    """A triangle mesh: ``vertices (N, 3)`` metres in the object frame, ``faces (M, 3)``."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class Part:
    """One geom of an object, in MuJoCo's conventions.

    ``size`` follows MuJoCo: box half-sizes, sphere (radius,), cylinder and capsule
    (radius, half-length along the local z). ``mesh`` names a :class:`MeshData` of the
    object when ``type == "mesh"``. ``visual`` parts are drawn but do not collide.
    """

    type: str
    size: tuple[float, ...] = ()
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = _IDENTITY_QUAT
    mesh: str | None = None
    visual: bool = False


@dataclass(frozen=True)
class Inertial:
    """Explicit mass properties: ``full_inertia`` is (ixx, iyy, izz, ixy, ixz, iyz) at ``pos``."""

    mass_kg: float
    pos: tuple[float, float, float]
    full_inertia: tuple[float, float, float, float, float, float] | None = None


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """One rigid object.

    Mass: ``inertial`` when given (from a URDF), else ``mass_kg`` spread over the
    collision parts by volume, else ``density_kg_m3`` times the parts' volumes.
    """

    name: str
    kind: str
    parts: tuple[Part, ...]
    meshes: tuple[MeshData, ...] = ()
    mass_kg: float | None = None
    density_kg_m3: float = 400.0
    inertial: Inertial | None = None
    rgba: tuple[float, float, float, float] = (0.8, 0.4, 0.2, 1.0)
    source: str = "builtin"
    extra: dict = field(default_factory=dict)

    def renamed(self, name: str) -> ObjectModel:
        return replace(self, name=name)


def quat_axis(axis: str) -> tuple[float, float, float, float]:
    """Quaternion turning the local z axis onto world ``axis`` ('x', 'y' or 'z')."""
    h = math.sqrt(0.5)
    return {"x": (h, 0.0, h, 0.0), "y": (h, -h, 0.0, 0.0), "z": _IDENTITY_QUAT}[axis]


def yaw_quat(yaw_rad: float) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z) of a turn by ``yaw_rad`` about world z."""
    return (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))


def part_volume_m3(part: Part, meshes: tuple[MeshData, ...] = ()) -> float:
    """Volume of a collision part (a mesh counts with its convex hull)."""
    s = part.size
    if part.type == "box":
        return 8 * s[0] * s[1] * s[2]
    if part.type == "sphere":
        return 4 / 3 * math.pi * s[0] ** 3
    if part.type == "cylinder":
        return math.pi * s[0] ** 2 * 2 * s[1]
    if part.type == "capsule":
        return math.pi * s[0] ** 2 * 2 * s[1] + 4 / 3 * math.pi * s[0] ** 3
    if part.type == "mesh":
        from scipy.spatial import ConvexHull, QhullError

        mesh = next(m for m in meshes if m.name == part.mesh)
        try:
            return float(ConvexHull(mesh.vertices).volume)
        except (QhullError, ValueError):
            return 0.0
    raise ValueError(f"unknown part type {part.type!r}")


def box_object(
    size_m: tuple[float, float, float], *, mass_kg: float = 0.1, name: str = "box"
) -> ObjectModel:
    """A box of full size ``(x, y, z)`` metres standing on its bottom face."""
    half = tuple(float(v) / 2 for v in size_m)
    return ObjectModel(name, "box", (Part("box", half, (0.0, 0.0, half[2])),), mass_kg=mass_kg)


def _ball(rng: np.random.Generator) -> tuple[tuple[Part, ...], float]:
    r = rng.uniform(0.025, 0.04)
    return (Part("sphere", (r,), (0, 0, r)),), 250.0


def _cylinder(rng: np.random.Generator) -> tuple[tuple[Part, ...], float]:
    r, h = rng.uniform(0.025, 0.04), rng.uniform(0.06, 0.12)
    return (Part("cylinder", (r, h / 2), (0, 0, h / 2)),), 300.0


def _dumbbell(rng: np.random.Generator) -> tuple[tuple[Part, ...], float]:
    bar_r, bar_l = rng.uniform(0.012, 0.018), rng.uniform(0.08, 0.12)
    end_r, end_l = rng.uniform(0.03, 0.04), rng.uniform(0.02, 0.035)
    qx = quat_axis("x")
    x_end = bar_l / 2 + end_l / 2
    return (
        Part("cylinder", (bar_r, bar_l / 2 + 0.002), (0, 0, end_r), qx),
        Part("cylinder", (end_r, end_l / 2), (-x_end, 0, end_r), qx),
        Part("cylinder", (end_r, end_l / 2), (x_end, 0, end_r), qx),
    ), 1200.0


def _gun(rng: np.random.Generator) -> tuple[tuple[Part, ...], float]:
    # A leaf-blower lying on its side: body, nozzle along +x, handle out along +y.
    bl, bw, bh = rng.uniform(0.10, 0.14), rng.uniform(0.05, 0.07), rng.uniform(0.04, 0.06)
    nr, nl = rng.uniform(0.012, 0.02), rng.uniform(0.07, 0.10)
    hl, hw = rng.uniform(0.06, 0.09), rng.uniform(0.025, 0.035)
    hh = bh * 0.8
    return (
        Part("box", (bl / 2, bw / 2, bh / 2), (0, 0, bh / 2)),
        Part("cylinder", (nr, nl / 2), (bl / 2 + nl / 2 - 0.005, 0, nr), quat_axis("x")),
        Part("box", (hw / 2, hl / 2, hh / 2), (-bl / 4, bw / 2 + hl / 2 - 0.005, hh / 2)),
    ), 350.0


def _box(rng: np.random.Generator) -> tuple[tuple[Part, ...], float]:
    a, b = rng.uniform(0.03, 0.08), rng.uniform(0.04, 0.14)
    h = rng.uniform(0.03, 0.10)
    return (Part("box", (a / 2, b / 2, h / 2), (0, 0, h / 2)),), 300.0


def _bars(rng: np.random.Generator, layout: str) -> tuple[tuple[Part, ...], float]:
    t, h = rng.uniform(0.025, 0.04), rng.uniform(0.03, 0.06)
    la, lb = rng.uniform(0.08, 0.14), rng.uniform(0.07, 0.12)
    z = h / 2
    bar_x = Part("box", (la / 2, t / 2, z), (0, 0, z))
    if layout == "L":
        leg = Part("box", (t / 2, lb / 2, z), (-la / 2 + t / 2, lb / 2 - t / 2, z))
        return (bar_x, leg), 400.0
    if layout == "T":
        leg = Part("box", (t / 2, lb / 2, z), (0, -lb / 2 - t / 2 + 0.001, z))
        return (bar_x, leg), 400.0
    legs = tuple(
        Part("box", (t / 2, lb / 2, z), (sx * (la / 2 - t / 2), lb / 2 - t / 2, z))
        for sx in (-1, 1)
    )
    return (bar_x, *legs), 400.0


def _mug(rng: np.random.Generator) -> tuple[tuple[Part, ...], float]:
    r, h, wall = rng.uniform(0.03, 0.04), rng.uniform(0.07, 0.10), 0.006
    n = 16
    seg = 2 * (r - wall / 2) * math.tan(math.pi / n) + 0.001
    parts = [Part("cylinder", (r, 0.004), (0, 0, 0.004))]
    for k in range(n):
        a = 2 * math.pi * k / n
        pos = ((r - wall / 2) * math.cos(a), (r - wall / 2) * math.sin(a), h / 2)
        parts.append(Part("box", (wall / 2, seg / 2, h / 2), pos, yaw_quat(a)))
    parts.append(Part("box", (0.012, 0.005, h * 0.3), (r + 0.010, 0, h / 2)))
    return tuple(parts), 700.0


_MAKERS = {
    "ball": _ball,
    "cylinder": _cylinder,
    "dumbbell": _dumbbell,
    "gun": _gun,
    "box": _box,
    "L": lambda rng: _bars(rng, "L"),
    "T": lambda rng: _bars(rng, "T"),
    "U": lambda rng: _bars(rng, "U"),
    "mug": _mug,
}


def builtin_object(kind: str, rng: np.random.Generator, *, name: str | None = None) -> ObjectModel:
    """A built-in object of ``kind`` (one of :data:`BUILTIN_KINDS`), sizes drawn from ``rng``.

    The object frame has its origin on the table below the object, z up.
    """
    if kind not in _MAKERS:
        raise ValueError(f"kind must be one of {', '.join(BUILTIN_KINDS)}; got {kind!r}")
    parts, density = _MAKERS[kind](rng)
    hue = rng.uniform(0, 1, size=3)
    rgba = (0.3 + 0.6 * hue[0], 0.3 + 0.6 * hue[1], 0.3 + 0.6 * hue[2], 1.0)
    return ObjectModel(name or kind, kind, parts, density_kg_m3=density, rgba=rgba)
