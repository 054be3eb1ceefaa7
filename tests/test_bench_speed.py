"""``skelgrasp bench speed``: frame discovery, one timed frame, the JSON it writes."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from skelgrasp.bench import speed
from skelgrasp.errors import InputError
from skelgrasp.synthetic import SceneObject, render_scene

INTR = {"_fx": 120.0, "_fy": 120.0, "_cx": 59.5, "_cy": 44.5, "_width": 120, "_height": 90}


def small_depth() -> np.ndarray:
    from skelgrasp.camera import Intrinsics

    intr = Intrinsics(120.0, 120.0, 59.5, 44.5, 120, 90)
    scene = render_scene([SceneObject("box", 0.0, 0.0, 0.3, (0.08, 0.05, 0.05))], intrinsics=intr)
    return scene.depth[:, :, None]  # gqcnn layout (H, W, 1)


@pytest.fixture()
def dataset(tmp_path):
    (tmp_path / "cam.intr").write_text(json.dumps(INTR))
    for group in ("clutter", "single"):
        (tmp_path / group).mkdir()
        for i in (0, 1):
            np.save(tmp_path / group / f"depth_{i}.npy", small_depth())
    return tmp_path


def test_find_frames_searches_subfolders_and_parent_intr(dataset):
    frames = speed.find_frames([str(dataset)])
    assert [f.name for f in frames] == [
        "clutter/depth_0",
        "clutter/depth_1",
        "single/depth_0",
        "single/depth_1",
    ]
    assert frames[0].depth.shape == (90, 120) and frames[0].intrinsics.fx == 120.0
    one = speed.find_frames([str(dataset / "single")])
    assert len(one) == 2


def test_find_frames_errors(tmp_path):
    with pytest.raises(InputError, match="'synthetic' or a folder"):
        speed.find_frames([str(tmp_path / "missing")])
    with pytest.raises(InputError, match="no depth"):
        speed.find_frames([str(tmp_path)])
    np.save(tmp_path / "depth_0.npy", small_depth())
    with pytest.raises(InputError, match=r"\.intr"):
        speed.find_frames([str(tmp_path)])


def test_time_frame_and_table(dataset):
    frame = speed.find_frames([str(dataset / "clutter")])[0]
    row = speed.time_frame(frame, repeat=2, warmup=0, reference_repeat=1)
    assert row.width == 120 and row.height == 90
    assert row.p90_ms >= row.median_ms > 0
    assert {"boundary", "total"} <= set(row.stages_ms)
    assert row.reference_ms is not None and row.speedup is not None and row.speedup > 0
    assert 0.98 <= row.boundary_iou <= 1.0
    assert row.extra["exact_vs_reference_iou"] >= 0.98
    assert isinstance(row.same_grasp, bool)
    table = speed.format_table([row])
    assert "clutter/depth_0" in table and "120x90" in table


def test_run_writes_json(dataset, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    speed.add_arguments(parser)
    out = tmp_path / "speed.json"
    args = parser.parse_args(
        ["--frames", str(dataset / "single"), "--repeat", "1", "--warmup", "0",
         "--no-reference", "--cloud-voxel-m", "0", "--json", str(out)]
    )  # fmt: skip
    assert speed.run(args) == 0
    data = json.loads(out.read_text())
    keys = {"name", "width", "height", "median_ms", "p90_ms", "stages_ms", "reference_ms",
            "speedup", "boundary_iou", "same_grasp"}  # fmt: skip
    assert len(data["frames"]) == 2 and keys <= set(data["frames"][0])
    assert data["frames"][0]["reference_ms"] is None
    assert "single/depth_0" in capsys.readouterr().out


def test_run_rejects_bad_repeat():
    parser = argparse.ArgumentParser()
    speed.add_arguments(parser)
    with pytest.raises(InputError, match="--repeat"):
        speed.run(parser.parse_args(["--repeat", "0"]))


def test_time_cloud_on_a_coarse_voxel_grid():
    from skelgrasp.boundary import boundary_score_cloud, boundary_score_kdtree

    pts, _ = speed.voxel_cloud(0.02)
    # One point per 2 cm cube: no two points share a cube.
    keys = {tuple(k) for k in np.floor(pts / 0.02).astype(int)}
    assert len(keys) == len(pts)
    fast, _ = boundary_score_cloud(pts[:3000])
    slow, _ = boundary_score_kdtree(pts[:3000])
    np.testing.assert_allclose(fast, slow, atol=1e-4)
    result = speed.time_cloud(0.02, repeat=1, warmup=0)
    assert result["points"] == len(pts) and result["boundary_median_ms"] > 0
