"""The MuJoCo scene: table, tote, top-down camera, floating WSG-50-like hand, objects,
and in the ``bin`` scenario a bin under the camera that holds the pile.

:func:`scene_xml` writes the MJCF; :class:`SimScene` compiles it and offers the few
operations the motion cycle needs (render, move the hand, step, remove objects).

Contacts: elliptic friction cones, ``impratio=10`` and ``condim=4`` (sliding plus
torsional friction) on the fingers, so a held object neither slides nor spins out. In our
straight box lifts the cone type made no measurable difference (docs/sim.md has the
table); torsional friction is what keeps an off-centre grasp from swinging.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._mujoco import import_mujoco
from .camera import mujoco_camera_attrs
from .config import SimConfig
from .objects import ObjectModel, part_volume_m3

__all__ = ["SURFACES", "Bin", "Placement", "SimScene", "scene_xml"]

_STORAGE_XYZ = (5.0, 5.0, 1.0)
# Objects get rolling friction (condim 6), as real objects on a real table have: without it
# balls, dumbbells and fallen cylinders roll out of the workspace after the pile drop.
_OBJECT_CONTACT = 'condim="6" friction="0.8 0.005 0.005"'


# What the first surface straight below a point can be (see SimScene.surface_below).
SURFACES = ("object", "wall", "floor", "table", "tote", "nothing")


@dataclass(frozen=True)
class Bin:
    """A bin standing on the table: floor box on the table top, four wall boxes around it.

    All lengths in metres, world frame. ``inner_half_m`` is half the inner size (x, y);
    ``wall_height_m`` is the rim's height above the table top.
    """

    center_m: tuple[float, float]
    inner_half_m: tuple[float, float]
    wall_height_m: float
    wall_thickness_m: float
    floor_thickness_m: float

    @property
    def floor_z_m(self) -> float:
        """Height of the bin's floor (its inner bottom) above the table top."""
        return self.floor_thickness_m

    @property
    def outer_half_m(self) -> tuple[float, float]:
        return (
            self.inner_half_m[0] + self.wall_thickness_m,
            self.inner_half_m[1] + self.wall_thickness_m,
        )

    def wall_boxes(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """The four walls as (centre xyz, half sizes xyz) boxes: +x, -x, +y, -y."""
        (cx, cy), (ix, iy), oy = self.center_m, self.inner_half_m, self.outer_half_m[1]
        t, hz = self.wall_thickness_m / 2, self.wall_height_m / 2
        return [
            ((cx + ix + t, cy, hz), (t, oy, hz)),
            ((cx - ix - t, cy, hz), (t, oy, hz)),
            ((cx, cy + iy + t, hz), (ix, t, hz)),
            ((cx, cy - iy - t, hz), (ix, t, hz)),
        ]

    def wall_distance_m(self, xyz) -> float:
        """Euclidean distance from world point ``xyz`` to the nearest wall (0 inside one)."""
        p = np.asarray(xyz, dtype=np.float64)
        return min(
            float(np.linalg.norm(np.maximum(np.abs(p - centre) - half, 0.0)))
            for centre, half in self.wall_boxes()
        )

    def holds_xy(self, xy) -> bool:
        """Whether world ``(x, y)`` lies within the bin's outer footprint."""
        (cx, cy), (ox, oy) = self.center_m, self.outer_half_m
        return bool(abs(xy[0] - cx) <= ox and abs(xy[1] - cy) <= oy)


@dataclass(frozen=True)
class Placement:
    """Where an object starts: position of its frame's origin and a unit quaternion (w, x, y, z)."""

    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


def _f(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def _mesh_assets(obj: ObjectModel, prefix: str) -> list[str]:
    out = []
    for mesh in obj.meshes:
        out.append(
            f'<mesh name="{prefix}{mesh.name}" vertex="{_f(mesh.vertices.ravel())}" '
            f'face="{" ".join(str(int(i)) for i in mesh.faces.ravel())}"/>'
        )
    return out


def _object_body(obj: ObjectModel, index: int, place: Placement) -> str:
    prefix = f"obj{index}_"
    collide = [p for p in obj.parts if not p.visual]
    has_visual = any(p.visual for p in obj.parts)
    lines = [f'<body name="obj{index}" pos="{_f(place.pos)}" quat="{_f(place.quat)}">']
    lines.append(f'<freejoint name="obj{index}_joint"/>')
    inertial = obj.inertial
    if inertial is not None and inertial.full_inertia is not None:
        lines.append(
            f'<inertial mass="{inertial.mass_kg:.6g}" pos="{_f(inertial.pos)}" '
            f'fullinertia="{_f(inertial.full_inertia)}"/>'
        )
    # Without a usable inertia, the known total mass is spread over the collision parts
    # by volume and MuJoCo derives the centre of mass and inertia from them.
    total = inertial.mass_kg if inertial is not None else obj.mass_kg
    masses: list[float | None] = [None] * len(collide)
    if total is not None and (inertial is None or inertial.full_inertia is None):
        vols = np.array([max(part_volume_m3(p, obj.meshes), 1e-9) for p in collide])
        masses = list(total * vols / vols.sum())
    rgba = _f(obj.rgba)
    for k, part in enumerate(collide):
        attrs = _geom_attrs(part, prefix)
        if masses[k] is not None:
            attrs += f' mass="{masses[k]:.6g}"'
        elif obj.inertial is None:
            attrs += f' density="{obj.density_kg_m3:.6g}"'
        group = 3 if has_visual else 0
        lines.append(
            f'<geom name="{prefix}c{k}" {attrs} rgba="{rgba}" group="{group}" {_OBJECT_CONTACT}/>'
        )
    for k, part in enumerate(p for p in obj.parts if p.visual):
        lines.append(
            f'<geom name="{prefix}v{k}" {_geom_attrs(part, prefix)} contype="0" '
            f'conaffinity="0" density="0" mass="0" rgba="{rgba}" group="0"/>'
        )
    lines.append("</body>")
    return "\n".join(line for line in lines if line)


def _geom_attrs(part, prefix: str) -> str:
    attrs = f'type="{part.type}" pos="{_f(part.pos)}" quat="{_f(part.quat)}"'
    if part.type == "mesh":
        attrs += f' mesh="{prefix}{part.mesh}"'
    else:
        attrs += f' size="{_f(part.size)}"'
    return attrs


def _hand_xml(cfg: SimConfig) -> tuple[str, str]:
    h = cfg.hand
    half_open, t, w, length = (
        h.max_opening_m / 2,
        h.finger_thickness_m,
        h.finger_width_m,
        h.finger_length_m,
    )
    palm_half = (half_open + t + 0.01, 0.025, 0.02)
    finger = (
        f'type="box" size="{_f((t / 2, w / 2, length / 2))}" condim="4" '
        f'friction="{h.friction:.6g} 0.005 0.0001" rgba="0.3 0.3 0.35 1" mass="0.05"'
    )
    kp_f = h.force_limit_n / 0.005
    body = f"""
<body name="hand" gravcomp="1">
  <joint name="hand_x" type="slide" axis="1 0 0" damping="5"/>
  <joint name="hand_y" type="slide" axis="0 1 0" damping="5"/>
  <joint name="hand_z" type="slide" axis="0 0 1" damping="5"/>
  <joint name="hand_yaw" type="hinge" axis="0 0 1" damping="0.05"/>
  <geom name="palm" type="box" size="{_f(palm_half)}" pos="0 0 {length + 0.02:.6g}"
        mass="0.5" rgba="0.55 0.55 0.6 1"/>
  <body name="finger_l" pos="{-(half_open + t / 2):.6g} 0 {length / 2:.6g}" gravcomp="1">
    <joint name="finger_l" type="slide" axis="1 0 0" range="0 {half_open - 0.0005:.6g}"
           damping="2"/>
    <geom name="finger_l" {finger}/>
  </body>
  <body name="finger_r" pos="{half_open + t / 2:.6g} 0 {length / 2:.6g}" gravcomp="1">
    <joint name="finger_r" type="slide" axis="-1 0 0" range="0 {half_open - 0.0005:.6g}"
           damping="2"/>
    <geom name="finger_r" {finger}/>
  </body>
</body>"""
    actuators = f"""
<position name="hand_x" joint="hand_x" kp="4000" kv="120" forcerange="-200 200"/>
<position name="hand_y" joint="hand_y" kp="4000" kv="120" forcerange="-200 200"/>
<position name="hand_z" joint="hand_z" kp="4000" kv="120" forcerange="-200 200"/>
<position name="hand_yaw" joint="hand_yaw" kp="40" kv="2" forcerange="-20 20"/>
<position name="finger_l" joint="finger_l" kp="{kp_f:.6g}" kv="4"
          forcerange="{-h.force_limit_n:.6g} {h.force_limit_n:.6g}"/>
<position name="finger_r" joint="finger_r" kp="{kp_f:.6g}" kv="4"
          forcerange="{-h.force_limit_n:.6g} {h.force_limit_n:.6g}"/>"""
    return body, actuators


def _bin_xml(b: Bin) -> list[str]:
    grey = 'rgba="0.45 0.5 0.45 1"'
    (cx, cy), (ox, oy) = b.center_m, b.outer_half_m
    fz = b.floor_thickness_m / 2
    out = [
        f'<geom name="bin_floor" type="box" size="{ox:.6g} {oy:.6g} {fz:.6g}" '
        f'pos="{cx:.6g} {cy:.6g} {fz:.6g}" {grey}/>'
    ]
    for k, (pos, half) in enumerate(b.wall_boxes()):
        out.append(
            f'<geom name="bin_wall{k}" type="box" size="{_f(half)}" pos="{_f(pos)}" {grey}/>'
        )
    return out


def scene_xml(
    cfg: SimConfig,
    objects: list[ObjectModel],
    placements: list[Placement],
    *,
    cone: str = "elliptic",
    bin: Bin | None = None,
    cam_to_world: np.ndarray | None = None,
) -> str:
    """The MJCF of the scene with ``objects`` at ``placements`` (and ``bin``, if given),
    its view camera at ``cam_to_world (4, 4)`` (default: the straight camera)."""
    s, cam = cfg.scene, cfg.camera
    view = mujoco_camera_attrs(cam.cam_to_world if cam_to_world is None else cam_to_world)
    tx, ty = s.tote_center_m
    half, wall_h, wall_t = s.tote_inner_half_m, s.tote_wall_height_m, 0.01
    blue = 'rgba="0.2 0.4 0.8 1"'
    outer = half + wall_t
    tote = [
        f'<geom name="tote_floor" type="box" size="{outer:.6g} {outer:.6g} 0.005" '
        f'pos="{tx:.6g} {ty:.6g} 0.005" {blue}/>'
    ]
    mid = half + wall_t / 2
    walls = [
        (mid, 0, wall_t / 2, outer),
        (-mid, 0, wall_t / 2, outer),
        (0, mid, outer, wall_t / 2),
        (0, -mid, outer, wall_t / 2),
    ]
    for k, (dx, dy, sx, sy) in enumerate(walls):
        tote.append(
            f'<geom name="tote_wall{k}" type="box" size="{sx:.6g} {sy:.6g} {wall_h / 2:.6g}" '
            f'pos="{tx + dx:.6g} {ty + dy:.6g} {wall_h / 2:.6g}" {blue}/>'
        )
    hand_body, hand_act = _hand_xml(cfg)
    assets = [a for i, o in enumerate(objects) for a in _mesh_assets(o, f"obj{i}_")]
    bodies = [_object_body(o, i, p) for i, (o, p) in enumerate(zip(objects, placements))]
    tx_half, ty_half = s.table_half_m
    return f"""<mujoco model="skelgrasp_sim">
<compiler angle="radian" autolimits="true"/>
<option timestep="{s.timestep_s:.6g}" cone="{cone}" impratio="10" integrator="implicitfast"/>
<statistic extent="2" center="0 0 0.3"/>
<visual><global offwidth="{cam.width_px}" offheight="{cam.height_px}"/>
  <map znear="0.01" zfar="5"/>
  <headlight ambient="0.25 0.25 0.25" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
</visual>
<default><geom friction="0.8 0.005 0.0001" solref="0.004 1"/></default>
<asset>
{chr(10).join(assets)}
</asset>
<worldbody>
<light pos="0.3 0.3 2" dir="-0.15 -0.15 -1" directional="true" diffuse="0.45 0.45 0.45"
       specular="0.1 0.1 0.1"/>
<geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.75" rgba="0.3 0.3 0.3 1"/>
<geom name="table" type="box" size="{tx_half:.6g} {ty_half:.6g} 0.02" pos="0 0 -0.02"
      rgba="0.85 0.8 0.7 1"/>
{chr(10).join(tote + (_bin_xml(bin) if bin is not None else []))}
<camera name="view" {view} fovy="{cam.fovy_deg:.6g}"/>
{hand_body}
{chr(10).join(bodies)}
</worldbody>
<actuator>{hand_act}
</actuator>
</mujoco>"""


class SimScene:
    """A compiled scene with the hand and the objects of one round.

    Parameters
    ----------
    cfg : SimConfig
    objects, placements : lists of the same length
    cone : "elliptic" or "pyramidal"
        Friction cone; pyramidal only for the measurement that justifies elliptic.
    bin : Bin or None
        The bin that holds the pile (``bin`` scenario), static like the table.
    cam_to_world : (4, 4) array or None
        The view camera's optical frame in the world (:mod:`skelgrasp.sim.camera`);
        None: the straight camera, ``cfg.camera.cam_to_world``. The attribute of the
        same name is the pose to give the detector as ``cam_to_base``.
    """

    def __init__(
        self,
        cfg: SimConfig,
        objects: list[ObjectModel],
        placements: list[Placement],
        *,
        cone: str = "elliptic",
        bin: Bin | None = None,
        cam_to_world: np.ndarray | None = None,
    ) -> None:
        mj = import_mujoco()
        self.mj = mj
        self.cfg = cfg
        self.bin = bin
        self.cam_to_world = cfg.camera.cam_to_world if cam_to_world is None else cam_to_world
        self.objects = list(objects)
        xml = scene_xml(cfg, objects, placements, cone=cone, bin=bin, cam_to_world=cam_to_world)
        self.model = mj.MjModel.from_xml_string(xml)
        self.data = mj.MjData(self.model)
        m = self.model
        name = lambda kind, n: mj.mj_name2id(m, kind, n)  # noqa: E731
        self._act = {
            a: name(mj.mjtObj.mjOBJ_ACTUATOR, a)
            for a in ("hand_x", "hand_y", "hand_z", "hand_yaw", "finger_l", "finger_r")
        }
        self._qadr = {
            j: int(m.jnt_qposadr[name(mj.mjtObj.mjOBJ_JOINT, j)])
            for j in ("hand_x", "hand_y", "hand_z", "hand_yaw", "finger_l", "finger_r")
        }
        self._dadr = {j: int(m.jnt_dofadr[name(mj.mjtObj.mjOBJ_JOINT, j)]) for j in self._qadr}
        self.obj_body = [name(mj.mjtObj.mjOBJ_BODY, f"obj{i}") for i in range(len(objects))]
        self._obj_qadr = [
            int(m.jnt_qposadr[name(mj.mjtObj.mjOBJ_JOINT, f"obj{i}_joint")])
            for i in range(len(objects))
        ]
        self._obj_dadr = [
            int(m.jnt_dofadr[name(mj.mjtObj.mjOBJ_JOINT, f"obj{i}_joint")])
            for i in range(len(objects))
        ]
        self.finger_geoms = {
            name(mj.mjtObj.mjOBJ_GEOM, "finger_l"),
            name(mj.mjtObj.mjOBJ_GEOM, "finger_r"),
        }
        self.hand_geoms = self.finger_geoms | {name(mj.mjtObj.mjOBJ_GEOM, "palm")}
        self.removed = [False] * len(objects)
        self._target = np.zeros(6)
        self._renderer = None
        self.park()
        mj.mj_forward(m, self.data)

    # ---- hand ---------------------------------------------------------------------------
    @property
    def park_xyz(self) -> tuple[float, float, float]:
        tx, ty = self.cfg.scene.tote_center_m
        return (tx, ty, 0.4)

    def _opening_q(self, opening_m: float) -> float:
        half = self.cfg.hand.max_opening_m / 2
        return float(np.clip(half - opening_m / 2, 0.0, half - 0.0005))

    def teleport_hand(self, xyz, yaw_rad: float, opening_m: float) -> None:
        """Put the hand at ``xyz`` (fingertip centre, world) with zero speed: the arm's
        free-space motion is not simulated."""
        q = self._opening_q(opening_m)
        goal = np.array([*xyz, yaw_rad, q, q], dtype=np.float64)
        for k, j in enumerate(self._qadr):
            self.data.qpos[self._qadr[j]] = goal[k]
            self.data.qvel[self._dadr[j]] = 0.0
        self._target = goal
        self._apply_target()
        self.mj.mj_forward(self.model, self.data)

    def park(self) -> None:
        """The view pose: hand above the tote, out of the camera's view, fingers open."""
        self.teleport_hand(self.park_xyz, 0.0, self.cfg.hand.max_opening_m)

    def _apply_target(self) -> None:
        for k, a in enumerate(self._act):
            self.data.ctrl[self._act[a]] = self._target[k]

    def hand_state(self) -> np.ndarray:
        """Current (x, y, z, yaw, q_left, q_right)."""
        return np.array([self.data.qpos[self._qadr[j]] for j in self._qadr])

    def opening_m(self) -> float:
        s = self.hand_state()
        return float(self.cfg.hand.max_opening_m - s[4] - s[5])

    def move(
        self,
        duration_s: float,
        *,
        xyz=None,
        yaw_rad: float | None = None,
        opening_m: float | None = None,
        on_step=None,
    ) -> None:
        """Move the hand's set-points smoothly (cubic ease) to the goal over ``duration_s``."""
        start = self._target.copy()
        goal = start.copy()
        if xyz is not None:
            goal[:3] = xyz
        if yaw_rad is not None:
            goal[3] = yaw_rad
        if opening_m is not None:
            goal[4] = goal[5] = self._opening_q(opening_m)
        chunk = 5
        n = max(1, int(round(duration_s / (self.cfg.scene.timestep_s * chunk))))
        for i in range(1, n + 1):
            s = i / n
            s = s * s * (3 - 2 * s)
            self._target = start + (goal - start) * s
            self._apply_target()
            self.mj.mj_step(self.model, self.data, chunk)
            if on_step is not None:
                on_step()

    def step(self, duration_s: float, *, on_step=None) -> None:
        self.move(duration_s, on_step=on_step)

    # ---- objects ------------------------------------------------------------------------
    def object_pos(self, i: int) -> np.ndarray:
        return self.data.xpos[self.obj_body[i]].copy()

    def object_com(self, i: int) -> np.ndarray:
        return self.data.xipos[self.obj_body[i]].copy()

    def active(self) -> list[int]:
        return [i for i, r in enumerate(self.removed) if not r]

    def remove(self, i: int) -> None:
        """Take an object out of the scene: park it far away, floating, colliding with nothing."""
        m, d = self.model, self.data
        body = self.obj_body[i]
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == body:
                m.geom_contype[g] = 0
                m.geom_conaffinity[g] = 0
        m.body_gravcomp[body] = 1.0
        a = self._obj_qadr[i]
        d.qpos[a : a + 3] = (_STORAGE_XYZ[0] + 0.5 * i, _STORAGE_XYZ[1], _STORAGE_XYZ[2])
        d.qpos[a + 3 : a + 7] = (1, 0, 0, 0)
        d.qvel[self._obj_dadr[i] : self._obj_dadr[i] + 6] = 0
        self.removed[i] = True
        self.mj.mj_forward(m, d)

    def restore(self, i: int, pos, quat) -> None:
        """Put a removed object back at ``pos`` with orientation ``quat`` (w, x, y, z)."""
        m, d = self.model, self.data
        body = self.obj_body[i]
        for g in range(m.ngeom):
            if (
                m.geom_bodyid[g] == body
                and m.geom_group[g] != 0
                or (m.geom_bodyid[g] == body and not self._has_visual(i))
            ):
                m.geom_contype[g] = 1
                m.geom_conaffinity[g] = 1
        m.body_gravcomp[body] = 0.0
        a = self._obj_qadr[i]
        d.qpos[a : a + 3] = pos
        d.qpos[a + 3 : a + 7] = quat
        d.qvel[self._obj_dadr[i] : self._obj_dadr[i] + 6] = 0
        self.removed[i] = False
        self.mj.mj_forward(m, d)

    def _has_visual(self, i: int) -> bool:
        return any(p.visual for p in self.objects[i].parts)

    def max_object_speed(self) -> float:
        speeds = [
            float(np.linalg.norm(self.data.qvel[self._obj_dadr[i] : self._obj_dadr[i] + 3]))
            for i in self.active()
        ]
        return max(speeds, default=0.0)

    def settle(self, max_s: float, speed_m_s: float) -> float:
        """Step until every object moves slower than ``speed_m_s``; return the time spent."""
        spent = 0.0
        while spent < max_s:
            self.step(0.05)
            spent += 0.05
            if spent >= 0.2 and self.max_object_speed() < speed_m_s:
                break
        return spent

    def body_of_geom(self, g: int) -> int:
        return int(self.model.geom_bodyid[g])

    def object_of_body(self, body: int) -> int | None:
        try:
            return self.obj_body.index(body)
        except ValueError:
            return None

    @property
    def floor_z_m(self) -> float:
        """Height of what the objects lie on: the bin's floor, else the table top (0)."""
        return self.bin.floor_z_m if self.bin is not None else 0.0

    def geom_label(self, g: int) -> str:
        """What a geom belongs to: ``object i``, ``table``, ``tote``, ``bin`` or its name."""
        obj = self.object_of_body(self.body_of_geom(g))
        if obj is not None:
            return f"object {obj}"
        name = self.mj.mj_id2name(self.model, self.mj.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"
        for prefix in ("tote", "bin"):
            if name.startswith(prefix):
                return prefix
        return name

    def grasp_on(self, xyz) -> str:
        """Ground truth for a grasp centre at world ``xyz`` (a point the detector put on
        the top surface): ``"wall"`` when it lies on a bin wall or its rim, that is, the
        first surface below it is a wall, or it is not an object and lies within
        ``SceneConfig.wall_grasp_tolerance_m`` of a wall (a centre on the rim's edge,
        a few millimetres off it through depth noise); else :meth:`surface_below`."""
        on = self.surface_below(xyz[:2])
        if (
            on != "object"
            and self.bin is not None
            and self.bin.wall_distance_m(xyz) <= self.cfg.scene.wall_grasp_tolerance_m
        ):
            return "wall"
        return on

    def surface_below(self, xy) -> str:
        """Ground truth: the first surface straight below world ``(x, y)``, seen from
        above the whole scene (the hand is ignored), one of :data:`SURFACES`. A grasp
        whose centre gives ``"wall"`` is a grasp on the bin's walls or rim."""
        hit = self._first_below(xy)
        if hit is None:
            return "nothing"
        g = hit[1]
        if self.object_of_body(self.body_of_geom(g)) is not None:
            return "object"
        mj, m = self.mj, self.model
        name = mj.mj_id2name(m, mj.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith("bin_wall"):
            return "wall"
        if name == "bin_floor":
            return "floor"
        return "tote" if name.startswith("tote") else "table" if name == "table" else "nothing"

    def _first_below(self, xy) -> tuple[float, int] | None:
        """(world z, geom) of the first surface straight below world ``(x, y)``, seen from
        above the whole scene (the hand is ignored); None when there is nothing."""
        mj, m, d = self.mj, self.model, self.data
        start = np.array([float(xy[0]), float(xy[1]), 2.0])
        down = np.array([0.0, 0.0, -1.0])
        geomid = np.zeros(1, dtype=np.int32)
        while True:
            dist = mj.mj_ray(m, d, start, down, None, 1, -1, geomid)
            if dist < 0:
                return None
            g = int(geomid[0])
            if g not in self.hand_geoms:
                return float(start[2] - dist), g
            start = start + down * (dist + 1e-6)  # look past the hand

    def height_below(self, xy) -> float:
        """World z of the first surface straight below world ``(x, y)`` (as
        :meth:`surface_below` finds it; -inf for nothing)."""
        hit = self._first_below(xy)
        return -math.inf if hit is None else hit[0]

    def top_z_m(self) -> float:
        """Highest world z of the objects in the scene (their geoms' bounding boxes), or
        the floor's height without any."""
        m, d = self.model, self.data
        top = self.floor_z_m
        bodies = {self.obj_body[i] for i in self.active()}
        for g in range(m.ngeom):
            if int(m.geom_bodyid[g]) in bodies:
                centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
                rot = d.geom_xmat[g].reshape(3, 3)
                z = d.geom_xpos[g, 2] + rot[2] @ centre + np.abs(rot[2]) @ half
                top = max(top, float(z))
        return top

    def hand_contacts(self, *, fingers_only: bool = False) -> list[tuple[int, int]]:
        """(hand geom, other geom) for every active contact of the hand."""
        mine = self.finger_geoms if fingers_only else self.hand_geoms
        out = []
        for c in self.data.contact[: self.data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in mine and g2 not in self.hand_geoms:
                out.append((g1, g2))
            elif g2 in mine and g1 not in self.hand_geoms:
                out.append((g2, g1))
        return out

    def objects_between_fingers(self) -> set[int]:
        """Objects touched by both fingers."""
        touched: dict[int, set[int]] = {}
        for hand_g, other in self.hand_contacts(fingers_only=True):
            obj = self.object_of_body(self.body_of_geom(other))
            if obj is not None:
                touched.setdefault(obj, set()).add(hand_g)
        return {o for o, fingers in touched.items() if len(fingers) == 2}

    def ray_object(self, xyz, *, height_m: float = 0.05) -> int | None:
        """The object right below ``xyz`` (ray cast down from ``height_m`` above it)."""
        mj = self.mj
        start = np.array(xyz, dtype=np.float64) + [0, 0, height_m]
        geomid = np.zeros(1, dtype=np.int32)
        hand_body = mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_BODY, "hand")
        dist = mj.mj_ray(
            self.model, self.data, start, np.array([0, 0, -1.0]), None, 1, hand_body, geomid
        )
        if dist < 0:
            return None
        return self.object_of_body(self.body_of_geom(int(geomid[0])))

    # ---- camera -------------------------------------------------------------------------
    def _get_renderer(self):
        if self._renderer is None:
            cam = self.cfg.camera
            self._renderer = self.mj.Renderer(self.model, cam.height_px, cam.width_px)
        return self._renderer

    def render_depth(self) -> np.ndarray:
        """Exact z-depth ``(H, W)`` float32 metres of the view camera (0 beyond the far plane)."""
        r = self._get_renderer()
        r.enable_depth_rendering()
        r.update_scene(self.data, "view")
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        depth[depth >= 4.9] = 0.0
        return depth

    def render_labels(self) -> np.ndarray:
        """True object labels ``(H, W)`` int16 of the view camera, pixel for pixel with
        :meth:`render_depth`: the index of the object whose geom the pixel sees, -1 for
        everything else (table, bin, tote, hand, nothing)."""
        mj, m = self.mj, self.model
        r = self._get_renderer()
        r.enable_segmentation_rendering()
        r.update_scene(self.data, "view")
        seg = r.render()
        r.disable_segmentation_rendering()
        geom_object = np.full(m.ngeom + 1, -1, dtype=np.int16)  # last entry: not a geom
        for i, body in enumerate(self.obj_body):
            geom_object[:-1][m.geom_bodyid == body] = i
        is_geom = (seg[:, :, 1] == int(mj.mjtObj.mjOBJ_GEOM)) & (seg[:, :, 0] >= 0)
        return geom_object[np.where(is_geom, seg[:, :, 0], m.ngeom)]

    def render_rgb(self) -> np.ndarray:
        """Colour image ``(H, W, 3)`` uint8 RGB of the view camera."""
        r = self._get_renderer()
        r.update_scene(self.data, "view")
        return r.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def random_quat_yaw(rng: np.random.Generator, tilt_rad: float = 0.0) -> tuple[float, ...]:
    """Random yaw, plus a random tilt up to ``tilt_rad`` about a horizontal axis."""
    yaw = rng.uniform(-math.pi, math.pi)
    qz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    if tilt_rad <= 0:
        return tuple(qz)
    a = rng.uniform(0, tilt_rad)
    d = rng.uniform(-math.pi, math.pi)
    qt = np.array(
        [math.cos(a / 2), math.sin(a / 2) * math.cos(d), math.sin(a / 2) * math.sin(d), 0]
    )
    w1, x1, y1, z1 = qt
    w2, x2, y2, z2 = qz
    q = np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])  # fmt: skip
    return tuple(q / np.linalg.norm(q))
