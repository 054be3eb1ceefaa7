"""``bench stability``: the mapping of moved images back to the world, and the rates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skelgrasp import DetectorConfig, detect
from skelgrasp.bench.stability import _warp, same_grasp, view_homography
from skelgrasp.core.camera import Intrinsics


def test_same_grasp_compares_position_and_closing_direction_modulo_pi():
    tol = math.radians(10)
    a = (0.0, 0.0, 0.1, 0.05)
    assert same_grasp(a, (0.009, 0.0, 0.1, 0.05 + math.pi - 0.1), 0.01, tol)
    assert not same_grasp(a, (0.011, 0.0, 0.1, 0.05), 0.01, tol)
    assert not same_grasp(a, (0.0, 0.0, 0.1, 0.05 + math.radians(11)), 0.01, tol)
    assert same_grasp(None, None, 0.01, tol) and not same_grasp(a, None, 0.01, tol)


def test_view_homography_rotates_about_the_principal_point_then_shifts():
    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    h = view_homography(intr, shift_px=(2, -1), rotate_rad=math.pi / 2)
    p = h @ np.array([330.0, 240.0, 1.0])  # 10 px right of the principal point
    assert p[:2] / p[2] == pytest.approx([320.0 + 2, 250.0 - 1])


def _world_grasp(det, cam_to_world, k=0):
    g = det.grasps[k]
    return (*g.position_base_m, g.yaw_base_rad)


def test_shifted_and_rotated_views_map_back_to_the_same_world_grasp(demo):
    """Exact depth, no noise, planned in the image: the moved views must give the
    unmoved grasp in the world."""
    intr, pose = demo.intrinsics, demo.cam_to_world
    camera = DetectorConfig(plan_in="camera")
    base = _world_grasp(detect(demo.depth, intr, config=camera, cam_to_base=pose), pose)
    moved = _warp(demo.depth, view_homography(intr, shift_px=(2, 0)))
    shifted = Intrinsics(intr.fx, intr.fy, intr.cx + 2, intr.cy, intr.width, intr.height)
    g = _world_grasp(detect(moved, shifted, config=camera, cam_to_base=pose), pose)
    assert same_grasp(base, g, 1e-6, 1e-6)  # an integer shift is exact
    a = math.radians(1)
    turned = _warp(demo.depth, view_homography(intr, rotate_rad=a))
    rz_t = np.eye(4)
    rz_t[:2, :2] = [[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]]
    paper = camera.with_options(ranking__method="paper")
    base = _world_grasp(detect(demo.depth, intr, config=paper, cam_to_base=pose), pose)
    g = _world_grasp(detect(turned, intr, config=paper, cam_to_base=pose @ rz_t), pose)
    assert same_grasp(base, g, 0.01, math.radians(10))
    # The geometric ranking on this object weighs two grasps 16 degrees apart within
    # 0.01 of score, and the turned view's skeleton offers one the unturned lacks: the
    # grasp stays within 1 cm, its yaw may not (bench stability measures the rates).
    base = _world_grasp(detect(demo.depth, intr, config=camera, cam_to_base=pose), pose)
    g = _world_grasp(detect(turned, intr, config=camera, cam_to_base=pose @ rz_t), pose)
    assert math.dist(base[:3], g[:3]) < 0.01


def _centroids_base(det, cam_to_base):
    """Base-frame centroids (x, y) of the objects of a support-planned detection."""
    hm, s2c = det.heightmap, det.support.support_to_cam
    out = []
    for obj in det.objects:
        x, y = hm.cell_to_support(*obj.centroid_uv)
        top = float(np.max(hm.height_m[obj.region]))
        out.append((cam_to_base @ s2c @ np.array([x, y, top, 1.0]))[:2])
    return np.array(out)


def test_shifted_view_keeps_the_support_plans_objects_in_the_world(demo):
    """Planned on the support, the plane is refitted on the moved view's own sample and
    the height map re-gridded, so the grasp chosen on an object may move along it and
    objects of equal height may swap their order (measured: bench stability, shift rates
    0.36-0.56). What holds: the shifted view finds the same objects, their centroids
    within a few millimetres."""
    intr, pose = demo.intrinsics, demo.cam_to_world
    base = _centroids_base(detect(demo.depth, intr, cam_to_base=pose), pose)
    moved = _warp(demo.depth, view_homography(intr, shift_px=(2, 0)))
    shifted = Intrinsics(intr.fx, intr.fy, intr.cx + 2, intr.cy, intr.width, intr.height)
    moved_c = _centroids_base(detect(moved, shifted, cam_to_base=pose), pose)
    assert len(moved_c) == len(base)
    for c in moved_c:
        assert np.min(np.linalg.norm(base - c, axis=1)) < 0.005


def test_stability_command_writes_rates(tmp_path, capsys):
    from skelgrasp.cli import main
    from skelgrasp.sim._mujoco import mujoco_available

    if not mujoco_available():  # sets MUJOCO_GL before MuJoCo loads
        pytest.skip("MuJoCo is not installed: pip install 'skelgrasp[sim]'")

    assert main(["bench", "stability", "--frames", "2", "--out", str(tmp_path)]) == 0
    import json

    doc = json.loads((tmp_path / "stability_isolated_skeleton.json").read_text())
    assert set(doc["same_rate"]) == {"noise", "shift", "rotate", "found"}
    assert all(0 <= v <= 1 for v in doc["same_rate"].values())
    assert len(doc["per_scene"][0]["per_frame"]) == 2
    assert "isolated" in capsys.readouterr().out


def test_stability_command_on_a_stream_and_with_settings(tmp_path, capsys):
    from skelgrasp.cli import main
    from skelgrasp.sim._mujoco import mujoco_available

    if not mujoco_available():
        pytest.skip("MuJoCo is not installed: pip install 'skelgrasp[sim]'")
    argv = ["bench", "stability", "--frames", "3", "--stream", "--strategy", "centroid",
            "--set", "ranking.tie_score=0", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    import json

    doc = json.loads((tmp_path / "stability_isolated_centroid-stream.json").read_text())
    assert doc["stream"] is True and doc["plan_in"] == "support"
    assert "centroid-stream" in capsys.readouterr().out
    argv = ["bench", "stability", "--frames", "2", "--plan-in", "camera", "--out", str(tmp_path)]
    assert main(argv) == 0
    doc = json.loads((tmp_path / "stability_isolated_skeleton-camera.json").read_text())
    assert doc["plan_in"] == "camera" and doc["stream"] is False
