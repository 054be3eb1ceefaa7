"""Dense bins and the tilted camera (skelgrasp.sim.bin_fill, skelgrasp.sim.camera).

The layouts are pure geometry and run without MuJoCo; the scenes they make are checked
in MuJoCo after settling: packed objects upright, flat boxes flat on the floor, leaning
objects on the floor and the rim, 25 objects in the bin, and a floor point seen by the
tilted camera deprojected to where it is.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import Delaunay

from skelgrasp.core.errors import InputError
from skelgrasp.sim import bin_fill, cli
from skelgrasp.sim.camera import camera_tilt_rad, round_camera, tilted_cam_to_world
from skelgrasp.sim.config import CameraConfig, SceneConfig, SimConfig
from skelgrasp.sim.protocol import ObjectSource, round_bin, round_extras, round_objects
from skelgrasp.sim.runner import BenchSpec
from skelgrasp.sim.scene import Bin, Placement

needs_mujoco = pytest.mark.skipif(
    importlib.util.find_spec("mujoco") is None, reason="needs MuJoCo: pip install 'skelgrasp[sim]'"
)

SRC = ObjectSource("builtin")
PACKED = SceneConfig(bin_layout="packed")


def _cfg(*, tilt_deg: float = 0.0, noise: bool = True, **scene) -> SimConfig:
    camera = CameraConfig(max_tilt_rad=math.radians(tilt_deg), noise=noise)
    return SimConfig(camera=camera, scene=SceneConfig(**scene))


def _build(k: int, cfg: SimConfig, *, seed: int = 0, round_index: int = 0):
    from skelgrasp.sim._mujoco import import_mujoco

    import_mujoco()  # sets MUJOCO_GL before anything imports mujoco
    from skelgrasp.sim.protocol import build_round_scene

    return build_round_scene("bin", SRC, seed, round_index, k, cfg)


def _bin(height_m: float = 0.12) -> Bin:
    s = SceneConfig()
    return Bin(s.bin_center_m, s.bin_inner_half_m, height_m, s.bin_wall_thickness_m,
               s.bin_floor_thickness_m)  # fmt: skip


def _z_axis_tilt_deg(scene, i: int) -> float:
    rot = scene.data.xmat[scene.obj_body[i]].reshape(3, 3)
    return math.degrees(math.acos(min(1.0, float(rot[2, 2]))))


# ---- a large pile fits the floor --------------------------------------------------------
def test_a_large_pile_drops_into_an_ellipse_on_the_floor_and_a_small_one_into_its_disc():
    s = SceneConfig()
    hx, hy = (h - s.bin_fill.drop_margin_m for h in s.bin_inner_half_m)  # 0.16, 0.11
    centre, stretch = bin_fill.fitted_pile(np.array([0.05, -0.05]), 0.085, s.bin_inner_half_m, 0.03)
    semi = 0.085 * stretch
    assert semi[0] * semi[1] == pytest.approx(0.085**2)  # the disc's area ...
    assert semi[0] / semi[1] == pytest.approx(hx / hy)  # ... in the floor's shape
    assert np.all(np.abs(centre) + semi <= [hx, hy])  # moved in to fit
    _, capped = bin_fill.fitted_pile(np.zeros(2), 0.5, s.bin_inner_half_m, 0.03)
    assert 0.5 * capped == pytest.approx([hx, hy])
    for k in (10, 15, 25):
        _, poses = round_objects("bin", SRC, 0, 2, k, scene=s)
        xy = np.array([p[:2] for p in poses])
        assert np.all(np.abs(xy) <= [hx + 1e-9, hy + 1e-9]), k
    # Piles of up to 5 keep the table's drop poses, and so today's benchmark numbers.
    assert repr(round_objects("bin", SRC, 0, 2, 5)) == repr(round_objects("clutter", SRC, 0, 2, 5))


@needs_mujoco
def test_twenty_five_objects_fit_in_the_bin():
    scene = _build(25, SimConfig())
    try:
        b = scene.bin
        inside = scene.active()
        assert len(inside) >= 22  # the few that ended on or over a wall are removed
        for i in inside:
            x, y, z = scene.object_com(i)
            assert abs(x) < b.outer_half_m[0] and abs(y) < b.outer_half_m[1], (i, x, y)
            assert b.floor_z_m < z < b.wall_height_m + 0.1, (i, z)
        # Spread over the floor, not one stack: the pile is lower than the rim.
        assert np.median([scene.object_com(i)[2] for i in inside]) < b.wall_height_m
    finally:
        scene.close()


# ---- packed -----------------------------------------------------------------------------
def _part_hulls_xy(obj, x: float, y: float, yaw: float) -> list[Delaunay]:
    c, s = math.cos(yaw), math.sin(yaw)
    hulls = []
    for p in obj.parts:
        if p.visual:
            continue
        pts = bin_fill._part_points(p, obj.meshes) @ bin_fill._matrix_from_quat(p.quat).T + p.pos
        xy = np.stack([c * pts[:, 0] - s * pts[:, 1] + x, s * pts[:, 0] + c * pts[:, 1] + y], 1)
        hulls.append(Delaunay(xy))
    return hulls


def test_packed_footprints_fill_the_floor_without_touching():
    s = PACKED
    objs, poses = round_objects("bin", SRC, 0, 1, 15, scene=s)
    placed = [(o, p) for o, p in zip(objs, poses) if p is not None]
    assert 8 <= len(placed) < 15  # the floor is full before all 15 fit
    hx, hy = (h - s.bin_fill.wall_gap_m for h in s.bin_inner_half_m)
    shapes = []
    for obj, (x, y, lift, quat) in placed:
        assert lift == 0.0 and quat[1] == quat[2] == 0.0  # upright: a yaw only
        yaw = 2 * math.atan2(quat[3], quat[0])
        pts = bin_fill.object_points(obj)
        c, si = math.cos(yaw), math.sin(yaw)
        xy = np.stack([c * pts[:, 0] - si * pts[:, 1] + x, si * pts[:, 0] + c * pts[:, 1] + y], 1)
        assert np.all(np.abs(xy) <= [hx + 1e-3, hy + 1e-3]), obj.kind  # on the floor
        shapes.append((xy, _part_hulls_xy(obj, x, y, yaw)))
    # No point of one object inside a part of another: nearly touching, never overlapping.
    for a, (pts_a, _) in enumerate(shapes):
        for b, (_, hulls_b) in enumerate(shapes):
            if a != b:
                assert all((h.find_simplex(pts_a) < 0).all() for h in hulls_b), (a, b)
    # Together they cover a good part of the floor (their bounding boxes overlap no wall).
    area = sum(math.prod(np.ptp(xy, axis=0)) for xy, _ in shapes)
    assert area > 0.5 * (2 * hx) * (2 * hy)


@needs_mujoco
def test_a_packed_bin_has_every_object_upright_inside_the_bin():
    scene = _build(10, _cfg(bin_layout="packed"), round_index=1)
    try:
        b = scene.bin
        _, poses = round_objects("bin", SRC, 0, 1, 10, scene=PACKED)
        assert scene.active() == [i for i, p in enumerate(poses) if p is not None]
        assert len(scene.active()) >= 7
        for i in scene.active():
            assert _z_axis_tilt_deg(scene, i) < 3.0, scene.objects[i].kind
            x, y, z = scene.object_pos(i)
            assert abs(x) < b.inner_half_m[0] and abs(y) < b.inner_half_m[1]
            assert z == pytest.approx(b.floor_z_m, abs=0.003)  # standing on the floor
    finally:
        scene.close()


# ---- flat boxes -------------------------------------------------------------------------
def test_flat_boxes_lie_side_by_side_within_their_sizes():
    b = _bin()
    fill = SceneConfig().bin_fill
    for n in (1, 2, 4):
        boxes = bin_fill.flat_boxes(np.random.default_rng(n), n, b, fill)
        assert len(boxes) == n
        corners = [bin_fill._box_corners_xy(o, p) for o, p in boxes]
        for (obj, place), c in zip(boxes, corners):
            a, w, h = (2 * v for v in obj.parts[0].size)
            assert obj.kind == bin_fill.FLAT_BOX and max(a, w) <= 0.30
            assert 0.015 <= h <= 0.04 and place.pos[2] == pytest.approx(b.floor_z_m, abs=0.003)
            assert np.all(np.abs(c) <= b.inner_half_m)
        if n == 1:
            assert math.prod(2 * v for v in boxes[0][0].parts[0].size[:2]) >= 0.15**2
        for i in range(n):  # no corner of a box on another box
            floor = bin_fill.flat_box_floor([boxes[i]], b)
            for j in range(n):
                if i != j:
                    assert all(floor(p) == b.floor_z_m for p in corners[j])


@needs_mujoco
def test_flat_boxes_stay_flat_on_the_floor_under_the_pile_and_count_as_objects():
    scene = _build(5, _cfg(flat_boxes=2))
    try:
        flat = [i for i, o in enumerate(scene.objects) if o.kind == bin_fill.FLAT_BOX]
        assert flat == [5, 6] and set(flat) <= set(scene.active())  # to clear, like the rest
        for i in flat:
            assert _z_axis_tilt_deg(scene, i) < 2.0
            assert scene.object_pos(i)[2] == pytest.approx(scene.bin.floor_z_m, abs=0.002)
        # They cover much of the floor.
        area = 0.0
        for i in flat:
            place = Placement(
                tuple(scene.object_pos(i)), tuple(scene.data.xquat[scene.obj_body[i]])
            )
            x, y = bin_fill._box_corners_xy(scene.objects[i], place).T
            area += 0.5 * abs(x @ np.roll(y, 1) - y @ np.roll(x, 1))
        assert area > 0.5 * math.prod(2 * h for h in scene.bin.inner_half_m)
    finally:
        scene.close()


# ---- leaning objects --------------------------------------------------------------------
@needs_mujoco
def test_leaning_objects_rest_on_the_floor_and_on_the_rim():
    scene = _build(1, _cfg(leaning_objects=2), round_index=3)
    try:
        b = scene.bin
        m, d = scene.model, scene.data
        mj = scene.mj
        walls = {mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, f"bin_wall{k}") for k in range(4)}
        floor = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "bin_floor")
        leaning = [i for i, o in enumerate(scene.objects) if o.kind in bin_fill.LEANING_KINDS]
        assert len(leaning) == 2 and set(leaning) <= set(scene.active())
        for i in leaning:
            length, _ = bin_fill._length_and_half_thickness(scene.objects[i])
            assert 0.30 <= length <= 0.40 and length > 2 * b.inner_half_m[1]  # than the bin is wide
            axis = d.xmat[scene.obj_body[i]].reshape(3, 3)[:, 0]
            assert 10 < math.degrees(math.asin(abs(axis[2]))) < 50
            geoms = set(np.flatnonzero(m.geom_bodyid == scene.obj_body[i]))
            touched = set()
            for c in d.contact[: d.ncon]:
                if c.geom1 in geoms or c.geom2 in geoms:
                    touched |= {int(c.geom1), int(c.geom2)}
            assert touched & walls and floor in touched, scene.objects[i].kind
            assert b.holds_xy(scene.object_com(i))  # its centre of mass inside the bin
    finally:
        scene.close()


# ---- the tilted camera ------------------------------------------------------------------
def test_the_tilted_camera_has_the_drawn_tilt_and_looks_at_the_bin_centre():
    cam = CameraConfig(max_tilt_rad=math.radians(30.0))
    tilts = []
    for r in range(20):
        pose = round_camera(0, r, cam, (0.02, -0.01))
        T = pose.cam_to_world
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3)) and np.linalg.det(T[:3, :3]) > 0
        assert 0 <= pose.tilt_rad <= cam.max_tilt_rad
        assert camera_tilt_rad(T) == pytest.approx(pose.tilt_rad, abs=1e-9)
        # The optical axis from the camera, at the straight camera's distance, is the target.
        np.testing.assert_allclose(T[:3, 3] + cam.height_m * T[:3, 2], [0.02, -0.01, 0.0],
                                   atol=1e-12)  # fmt: skip
        # Tilted towards the target about the drawn horizontal axis.
        axis = np.array([math.cos(pose.axis_yaw_rad), math.sin(pose.axis_yaw_rad), 0.0])
        assert abs(axis @ T[:3, 2]) < 1e-12
        tilts.append(pose.tilt_rad)
    assert len(set(tilts)) == 20 and max(tilts) > math.radians(20)
    assert (
        round_camera(0, 3, cam).cam_to_world.tolist()
        == round_camera(0, 3, cam).cam_to_world.tolist()
    )
    straight = CameraConfig()
    np.testing.assert_array_equal(round_camera(0, 3, straight).cam_to_world, straight.cam_to_world)
    np.testing.assert_allclose(
        tilted_cam_to_world(straight, (0, 0, 0), 0.0, 1.0), straight.cam_to_world, atol=1e-15
    )


@needs_mujoco
def test_a_floor_point_seen_by_the_tilted_camera_deprojects_to_its_world_position():
    from skelgrasp.core.camera import points_from_depth

    cfg = _cfg(tilt_deg=30.0, noise=False)
    scene = _build(5, cfg, round_index=1)
    try:
        pose = round_camera(0, 1, cfg.camera)
        assert pose.tilt_rad > math.radians(15)
        np.testing.assert_array_equal(scene.cam_to_world, pose.cam_to_world)
        mj, m, d = scene.mj, scene.model, scene.data
        cam = mj.mj_name2id(m, mj.mjtObj.mjOBJ_CAMERA, "view")
        np.testing.assert_allclose(d.cam_xpos[cam], pose.cam_to_world[:3, 3], atol=1e-12)
        np.testing.assert_allclose(d.cam_xmat[cam].reshape(3, 3) @ np.diag([1, -1, -1]),
                                   pose.cam_to_world[:3, :3], atol=1e-12)  # fmt: skip
        depth, labels = scene.render_depth(), scene.render_labels()
        intr = cfg.camera.intrinsics
        world = points_from_depth(depth, intr) @ scene.cam_to_world[:3, :3].T
        world += scene.cam_to_world[:3, 3]
        floor_id = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "bin_floor")
        rng = np.random.default_rng(0)
        checked = 0
        geom = np.zeros(1, dtype=np.int32)
        background = np.flatnonzero(labels.ravel() == -1)  # no object: floor, walls, table
        for v, u in zip(*np.unravel_index(rng.choice(background, 3000), labels.shape)):
            ray = scene.cam_to_world[:3, :3] @ [(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1]
            ray /= np.linalg.norm(ray)
            dist = mj.mj_ray(m, d, scene.cam_to_world[:3, 3], ray, None, 1, -1, geom)
            true = scene.cam_to_world[:3, 3] + dist * ray
            if dist < 0 or geom[0] != floor_id or abs(true[2] - scene.bin.floor_z_m) > 1e-9:
                continue  # not the floor's top, inside the bin
            neighbours = labels[max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3]
            if (neighbours != -1).any():
                continue  # beside an object's edge: the pixel's centre may miss the floor
            assert np.linalg.norm(world[v, u] - true) < 1e-3, (v, u)
            assert world[v, u, 2] == pytest.approx(scene.bin.floor_z_m, abs=1e-3)
            checked += 1
        assert checked >= 100
    finally:
        scene.close()


# ---- determinism, options ---------------------------------------------------------------
@needs_mujoco
def test_dense_bins_are_seeded():
    cfg = _cfg(tilt_deg=20.0, bin_layout="packed", flat_boxes=1, leaning_objects=1)
    a, b = _build(6, cfg), _build(6, cfg)
    c = _build(6, cfg, seed=1)
    try:
        np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
        np.testing.assert_array_equal(a.cam_to_world, b.cam_to_world)
        assert [o.kind for o in a.objects] == [o.kind for o in b.objects]
        assert not np.array_equal(a.cam_to_world, c.cam_to_world)
    finally:
        for s in (a, b, c):
            s.close()
    # The extras have their own streams: the round's objects are the pile's.
    objs_packed, _ = round_objects("bin", SRC, 0, 0, 6, scene=PACKED)
    objs_pile, _ = round_objects("bin", SRC, 0, 0, 6)
    assert repr([o.parts for o in objs_packed]) == repr([o.parts for o in objs_pile])
    bin_ = round_bin(0, 0, SimConfig())
    one, two = (round_extras(0, 0, bin_, SceneConfig(flat_boxes=2)) for _ in range(2))
    assert [p.pos for _, p in one.flat] == [p.pos for _, p in two.flat]


def _args(parser_of, argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    parser_of(parser)
    return parser.parse_args(argv)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--layout", "heap"], "--layout must be one of pile, packed"),
        (["--flat-boxes", "-1"], "--flat-boxes must be at least 0"),
        (["--leaning", "two"], "--leaning must be an integer"),
        (["--camera-tilt-deg", "75"], "--camera-tilt-deg must be within 0 and 60"),
        (["--camera-tilt-deg", "nan"], "--camera-tilt-deg must be within 0 and 60"),
    ],
)
def test_bad_bin_options_are_input_errors(argv, message):
    with pytest.raises(InputError, match=message):
        cli.bin_configs(_args(cli.add_bin_arguments, argv))


def test_bin_options_need_the_bin_scenario_and_reach_the_simulator():
    scene, camera = cli.bin_configs(_args(cli.add_bin_arguments, [
        "--layout", "packed", "--flat-boxes", "2", "--leaning", "1", "--camera-tilt-deg", "30",
    ]))  # fmt: skip
    assert (scene.bin_layout, scene.flat_boxes, scene.leaning_objects) == ("packed", 2, 1)
    assert camera.max_tilt_rad == pytest.approx(math.radians(30))
    spec = BenchSpec("bin", "builtin", 1, 3, ("skeleton",), 0, scene=scene, camera=camera)
    sim = spec.sim_config
    assert sim.scene == scene and sim.camera == replace(camera, noise=True)
    assert spec.to_dict()["sim"]["scene"]["bin_layout"] == "packed"
    assert "scene" not in spec.to_dict() and "camera" not in spec.to_dict()
    for bad in (dict(scene=scene), dict(camera=camera)):
        with pytest.raises(InputError, match="need --scenario bin, got --scenario clutter"):
            BenchSpec("clutter", "builtin", 1, 3, ("skeleton",), 0, **bad)
    with pytest.raises(InputError, match="bin_layout must be one of pile, packed"):
        SceneConfig(bin_layout="heap")
    with pytest.raises(InputError, match="max_tilt_rad must be a number >= 0 and at most"):
        CameraConfig(max_tilt_rad=2.0)
    defaults = cli.bin_configs(_args(cli.add_bin_arguments, []))
    assert defaults == (SceneConfig(), CameraConfig())


@needs_mujoco
def test_bench_sim_and_segment_run_a_dense_tilted_bin(tmp_path, capsys):
    from skelgrasp.cli import main

    opts = ["--scenario", "bin", "--objects-per-round", "3", "--layout", "packed", "--quiet",
            "--flat-boxes", "1", "--leaning", "1", "--camera-tilt-deg", "25"]  # fmt: skip
    assert main(["bench", "sim", "--rounds", "1", "--strategy", "skeleton",
                 "--out", str(tmp_path / "sim"), *opts]) == 0  # fmt: skip
    (round_file,) = (tmp_path / "sim" / "rounds").glob("*.json")
    row = json.loads(round_file.read_text())
    assert 0 < row["camera_tilt_rad"] <= math.radians(25)
    assert {"flat_box", *bin_fill.LEANING_KINDS} & set(row["objects"])
    config = json.loads((tmp_path / "sim" / "config.json").read_text())
    assert config["sim"]["scene"]["flat_boxes"] == 1
    assert main(["bench", "segment", "--scenes", "1", "--out", str(tmp_path / "seg"), *opts]) == 0
    assert "base" in capsys.readouterr().out
    seg = json.loads((tmp_path / "seg" / "config.json").read_text())
    assert seg["sim"]["camera"]["max_tilt_rad"] == pytest.approx(math.radians(25))
