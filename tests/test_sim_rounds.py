"""The benchmark's rounds: object names, no retrying a failed grasp, round ends, piles.

Most tests need no MuJoCo: the retry rule runs on synthetic detections, and a round
runs on a fake scene whose every attempt fails without moving anything.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from skelgrasp import DetectorConfig, detect, grasps_of
from skelgrasp.core.errors import InputError
from skelgrasp.grasps import RetryRule
from skelgrasp.sim import protocol
from skelgrasp.sim.config import SceneConfig, SimConfig
from skelgrasp.sim.cycle import AttemptOutcome
from skelgrasp.sim.protocol import AttemptRecord, ObjectSource, RoundResult, round_objects
from skelgrasp.sim.report import aggregate
from skelgrasp.sim.urdf import load_urdf, urdf_names
from skelgrasp.synthetic import NoiseModel, SceneObject, render_scene

CFG = SimConfig()


def same_grasp(position_m, yaw_rad, tried, cfg=CFG):
    return cfg.retry.repeats(position_m, yaw_rad, tried)


def choose_grasp(det, failed, *, detector, cam_to_world, cfg=CFG):
    return cfg.retry.choose(det, failed, detector=detector, cam_to_base=cam_to_world)


# ---- object names -----------------------------------------------------------------------
def _urdf(path: Path, robot: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"""<robot name="{robot}"><link name="base">
  <collision><geometry><box size="0.04 0.04 0.04"/></geometry></collision>
</link></robot>""")
    return path


def test_generic_robot_names_give_way_to_the_folder_or_the_stem(tmp_path):
    paths = [
        _urdf(tmp_path / "banana" / "model.urdf", "model"),  # folder per object
        _urdf(tmp_path / "bowl" / "bowl.urdf", ""),  # empty robot name
        _urdf(tmp_path / "cup.urdf", "object"),  # flat folder: the stem
        _urdf(tmp_path / "drill" / "model.urdf", "power_drill"),  # a real name is kept
        _urdf(tmp_path / "mug" / "model.urdf", " Robot "),
    ]
    assert urdf_names(paths, tmp_path) == ("banana", "bowl", "cup", "power_drill", "mug")


def test_shared_names_become_the_paths_and_stay_unique(tmp_path):
    paths = [
        _urdf(tmp_path / "a" / "one.urdf", "model"),
        _urdf(tmp_path / "a" / "two.urdf", "model"),  # two URDFs in folder a
        _urdf(tmp_path / "b" / "model.urdf", "box"),
        _urdf(tmp_path / "c" / "model.urdf", "box"),  # the same robot name twice
        _urdf(tmp_path / "d.urdf", "d2"),
    ]
    names = urdf_names(paths, tmp_path)
    assert names == ("a/one", "a/two", "b/model", "c/model", "d2")
    assert urdf_names(paths, tmp_path) == names  # deterministic


def test_the_name_reaches_the_object_and_the_source_checks_it(tmp_path):
    path = _urdf(tmp_path / "banana" / "model.urdf", "model")
    obj = load_urdf(path, name="banana")
    assert (obj.name, obj.kind) == ("banana", "banana")
    assert load_urdf(path).kind == "model"  # without names: the stem, as before
    source = ObjectSource(str(tmp_path), (str(path),), ("banana",))
    assert [o.kind for o in source.sample(np.random.default_rng(0), 3)] == ["banana"] * 3
    with pytest.raises(ValueError, match="2 names for 1 URDFs"):
        ObjectSource(str(tmp_path), (str(path),), ("a", "b"))


def test_bad_urdf_is_an_input_error_when_naming(tmp_path):
    bad = tmp_path / "x" / "model.urdf"
    bad.parent.mkdir()
    bad.write_text("<robot")
    with pytest.raises(InputError, match="cannot read URDF"):
        urdf_names([bad], tmp_path)


def test_pybullet_random_urdfs_keep_their_unique_robot_names():
    pybullet_data = pytest.importorskip("pybullet_data")
    from skelgrasp.sim.urdf import find_urdfs

    folder = Path(pybullet_data.getDataPath()) / "random_urdfs"
    if not folder.is_dir():
        pytest.skip("pybullet's random_urdfs are missing")
    paths = find_urdfs(folder)
    names = urdf_names(paths, folder)
    assert names[:2] == ("blob000", "blob001") and len(set(names)) == len(paths)


# ---- the same grasp ---------------------------------------------------------------------
def test_same_grasp_thresholds_and_yaw_modulo_pi():
    tried = (np.array([0.1, 0.0, 0.05]), 0.2)
    deg = math.radians
    assert same_grasp(np.array([0.1, 0.009, 0.05]), 0.2, tried, CFG)
    assert not same_grasp(np.array([0.1, 0.011, 0.05]), 0.2, tried, CFG)
    assert same_grasp(tried[0], 0.2 + deg(14), tried, CFG)
    assert not same_grasp(tried[0], 0.2 + deg(16), tried, CFG)
    assert same_grasp(tried[0], 0.2 + math.pi - deg(10), tried, CFG)  # the jaws' symmetry
    assert same_grasp(tried[0], 0.2 - math.pi, tried, CFG)
    assert not same_grasp(tried[0], 0.2 + math.pi / 2, tried, CFG)
    wide = replace(CFG, same_grasp_distance_m=0.05)
    assert same_grasp(np.array([0.1, 0.04, 0.05]), 0.2, tried, wide)
    with pytest.raises(InputError, match="same_grasp_yaw_rad"):
        SimConfig(same_grasp_yaw_rad=0.0)
    for bad in (0.0, -0.01, math.nan, math.inf, True, "1"):
        with pytest.raises(InputError, match="distance_m"):
            RetryRule(distance_m=bad)
    with pytest.raises(InputError, match="max_consecutive_failures"):
        SimConfig(max_consecutive_failures=-1)


@pytest.fixture(scope="module")
def two_boxes():
    """A long box and a lower cube: the long box comes first and has many candidates."""
    objects = [
        SceneObject("box", -0.06, 0.0, 0.3, (0.14, 0.05, 0.06)),
        SceneObject("box", 0.10, 0.03, 0.0, (0.05, 0.05, 0.04)),
    ]
    return render_scene(objects, noise=NoiseModel(enabled=False))


def _tried(g):
    return (g.position_base_m, float(g.yaw_base_rad))


@pytest.mark.parametrize("plan_in", ["support", "camera"])
def test_a_failed_grasp_is_replaced_by_the_next_untried_one(two_boxes, plan_in):
    config = DetectorConfig(plan_in=plan_in)
    pose = two_boxes.cam_to_world
    det = detect(two_boxes.depth, two_boxes.intrinsics, config=config, cam_to_base=pose)
    first, other = det.grasps
    kw = dict(detector=config, cam_to_world=pose, cfg=CFG)
    assert choose_grasp(det, [], **kw) is first
    # The best grasp failed: the same object's first candidate that repeats it not.
    ranked = list(grasps_of(det, first.object_id, config=config, cam_to_base=pose))
    expected = next(g for g in ranked if not same_grasp(*_tried(g), _tried(first), CFG))
    got = choose_grasp(det, [_tried(first)], **kw)
    assert got.object_id == first.object_id and got.to_dict() == expected.to_dict()
    assert not same_grasp(*_tried(got), _tried(first), CFG)
    assert ranked.index(expected) > 1  # its neighbours in the ranking repeat it
    # Every grasp of the first object failed: the other object's best grasp.
    failed = [_tried(g) for g in ranked]
    assert choose_grasp(det, failed, **kw).to_dict() == other.to_dict()
    # Nothing untried left.
    failed += [_tried(g) for g in grasps_of(det, other.object_id, config=config, cam_to_base=pose)]
    assert choose_grasp(det, failed, **kw) is None


# ---- a round on a fake scene: every attempt fails and moves nothing ---------------------
class _StillScene:
    def __init__(self, depth):
        self.depth = depth
        self.objects = [replace(protocol.builtin_object("box", np.random.default_rng(0)), kind=k)
                        for k in ("box", "cube")]  # fmt: skip
        self.bin = None
        self.cam_to_world = CFG.camera.cam_to_world

    def active(self):
        return [0, 1]

    def render_depth(self):
        return self.depth

    def render_labels(self):
        return np.full(self.depth.shape, -1, dtype=np.int16)

    def render_rgb(self):
        return np.zeros((*self.depth.shape, 3), dtype=np.uint8)

    def grasp_on(self, xyz):
        return "object"

    def close(self):
        pass


def _always_fails(scene, position, yaw, opening, cfg, **kw):
    return AttemptOutcome(False, "slipped during lift", 0, (), (), (), 0.0, opening)


def test_a_round_never_retries_a_failed_grasp_and_ends_when_none_is_left(two_boxes, monkeypatch):
    monkeypatch.setattr(protocol, "build_round_scene", lambda *a: _StillScene(two_boxes.depth))
    monkeypatch.setattr(protocol, "execute_grasp", _always_fails)
    cfg = replace(
        CFG, camera=replace(CFG.camera, noise=False), max_consecutive_failures=0,
        attempts_per_object=100,
    )  # fmt: skip

    def run(cfg):
        return protocol.run_round(
            "clutter", ObjectSource("builtin"), "skeleton", 0, seed=0, k=2, cfg=cfg,
            max_pictures=0,
        )  # fmt: skip

    res = run(cfg)
    tried = [(np.array([a.x_m, a.y_m, a.z_m]), a.yaw_rad) for a in res.attempts]
    assert len(tried) > 4
    # The long box (6 cm) first; after each failure the other box, while it has an
    # untried grasp, then the rest of the box that has some left.
    heights = [round(a.z_m, 2) for a in res.attempts]
    assert set(heights) == {0.06, 0.04}
    switch = next(i for i in range(1, len(heights)) if heights[i] == heights[i - 1])
    assert heights[:switch] == [0.06, 0.04] * (switch // 2) + [0.06] * (switch % 2)
    assert len(set(heights[switch - 1 :])) == 1
    for i, later in enumerate(tried):
        for earlier in tried[:i]:  # 0.1 mm less: the records are rounded to 0.1 mm
            assert not same_grasp(
                later[0], later[1], earlier, replace(cfg, same_grasp_distance_m=0.0099)
            )
    assert res.end == f"no grasp: {protocol.NO_UNTRIED_GRASP}"
    assert (res.spawned, res.cleared, res.left) == (2, 0, 2)
    assert RoundResult.from_dict(res.to_dict()).left == 2
    # VGN's limit ends the same round after two failures; the budget after 2 K + 2.
    two = run(replace(cfg, max_consecutive_failures=2))
    assert (len(two.attempts), two.end, two.left) == (2, "2 failures in a row", 2)
    budget = run(replace(cfg, attempts_per_object=2))
    assert (len(budget.attempts), budget.end) == (6, "attempt limit")


# ---- round ends in results.json ---------------------------------------------------------
def _attempt(success: bool) -> AttemptRecord:
    return AttemptRecord(0, 0, "skeleton", "box", success, "" if success else "empty grasp",
                         "", 0, 0, 0, 0.05, 0, 0, 0, 0, 0)  # fmt: skip


def test_round_ends_count_rounds_and_objects_left_per_reason():
    def rnd(i, end, left, cleared):
        return RoundResult(i, "skeleton", 5, cleared, end, (_attempt(True),), left=left)

    rounds = [
        rnd(0, "table empty", 0, 5),
        rnd(1, "2 failures in a row", 2, 3),
        rnd(2, "no grasp: no closed boundary loop", 1, 3),
        rnd(3, "2 failures in a row", 3, 1),
    ]
    agg = aggregate(rounds, ["skeleton"])["skeleton"]
    assert agg["round_ends"] == {
        "2 failures in a row": {"rounds": 2, "objects_left": 5},
        "no grasp: no closed boundary loop": {"rounds": 1, "objects_left": 1},
        "table empty": {"rounds": 1, "objects_left": 0},
    }
    assert agg["objects_left"] == 6
    assert list(agg["round_ends"]) == ["2 failures in a row", "no grasp: no closed boundary loop",
                                       "table empty"]  # fmt: skip


# ---- piles ------------------------------------------------------------------------------
def test_pile_radius_grows_with_the_square_root_of_k():
    s = SceneConfig()
    assert s.pile_radius_for(1) == s.pile_radius_for(5) == pytest.approx(0.06)
    assert s.pile_radius_for(10) == pytest.approx(0.06 * math.sqrt(2))
    assert s.pile_radius_for(20) == pytest.approx(0.12)
    for k in (5, 10):
        objs, poses = round_objects("clutter", ObjectSource("builtin"), 0, 3, k)
        assert len(objs) == len(poses) == k
        centre = np.mean([p[:2] for p in poses], axis=0)
        spread = max(np.hypot(p[0] - centre[0], p[1] - centre[1]) for p in poses)
        assert spread <= 2 * s.pile_radius_for(k)


def test_five_object_piles_are_unchanged():
    """K <= 5 keeps the drop poses the earlier benchmark numbers were measured on."""
    _, poses = round_objects("clutter", ObjectSource("builtin"), 0, 0, 5)
    rng = protocol._round_rng(0, 0)
    ObjectSource("builtin").sample(rng, 5)
    centre = rng.uniform(-0.05, 0.05, size=2)
    r, a = 0.06 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
    assert poses[0][:2] == pytest.approx(tuple(centre + r * np.array([math.cos(a), math.sin(a)])))


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs MuJoCo")
def test_a_pile_of_ten_settles_on_the_table():
    from skelgrasp.sim.protocol import build_round_scene

    scene = build_round_scene("clutter", ObjectSource("builtin"), 0, 0, 10, CFG)
    try:
        on_table = scene.active()
        assert len(on_table) >= 8  # those that rolled off are removed
        for i in on_table:
            assert scene.object_com(i)[2] > -0.01
    finally:
        scene.close()


def test_table_scenarios_give_the_detector_the_workspace_and_the_bin_finds_its_own():
    from skelgrasp import DetectorConfig
    from skelgrasp.sim.config import SimConfig

    cfg = SimConfig()
    hx, hy = cfg.scene.workspace_half_m
    margin = cfg.scene.workspace_margin_m
    for scenario in ("isolated", "clutter"):
        box = protocol.with_workspace(DetectorConfig(), scenario, cfg).plan.workspace_box
        assert box[:4] == pytest.approx((-hx - margin, hx + margin, -hy - margin, hy + margin))
    assert protocol.with_workspace(DetectorConfig(), "bin", cfg).plan.workspace_box is None
    mine = DetectorConfig().with_options(plan__workspace_box=(-0.1, 0.1, -0.1, 0.1, 0.0, 0.2))
    kept = protocol.with_workspace(mine, "clutter", cfg).plan.workspace_box
    assert kept == (-0.1, 0.1, -0.1, 0.1, 0.0, 0.2)


def test_an_object_outside_the_table_workspace_is_off_the_table():
    from skelgrasp.sim.config import SimConfig
    from skelgrasp.sim.cycle import _fell

    cfg = SimConfig()
    hx, hy = cfg.scene.workspace_half_m
    assert not _fell(np.array([hx - 0.01, hy - 0.01, 0.02]), cfg, None)
    assert _fell(np.array([hx + 0.01, 0.0, 0.02]), cfg, None)
    assert _fell(np.array([0.0, -hy - 0.01, 0.02]), cfg, None)
    assert _fell(np.array([0.0, 0.0, -0.05]), cfg, None)
