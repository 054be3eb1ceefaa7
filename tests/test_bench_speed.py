"""``skelgrasp bench speed``: frame discovery, one timed frame, the JSON it writes."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

from skelgrasp.bench import speed
from skelgrasp.core.errors import InputError
from skelgrasp.synthetic import SceneObject, render_scene

INTR = {"_fx": 120.0, "_fy": 120.0, "_cx": 59.5, "_cy": 44.5, "_width": 120, "_height": 90}


def small_depth() -> np.ndarray:
    from skelgrasp.core.camera import Intrinsics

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
    assert frames[0].depth_m.shape == (90, 120) and frames[0].intrinsics.fx == 120.0
    one = speed.find_frames([str(dataset / "single")])
    assert len(one) == 2


def test_find_frames_errors(tmp_path):
    with pytest.raises(InputError, match="'synthetic' or 'synthetic-720p' or a folder"):
        speed.find_frames([str(tmp_path / "missing")])
    with pytest.raises(InputError, match="no depth"):
        speed.find_frames([str(tmp_path)])
    np.save(tmp_path / "depth_0.npy", small_depth())
    with pytest.raises(InputError, match=r"\.intr"):
        speed.find_frames([str(tmp_path)])


def test_time_frame_and_table(dataset):
    frame = speed.find_frames([str(dataset / "clutter")])[0]
    [row] = speed.time_frame(frame, paths=["camera"], repeat=2, warmup=0, reference_repeat=1)
    assert row.path == "camera" and not row.extra.get("reference_sampled")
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
    keys = {"name", "path", "width", "height", "median_ms", "p90_ms", "stages_ms",
            "reference_ms", "speedup", "boundary_iou", "same_grasp"}  # fmt: skip
    assert len(data["frames"]) == 4 and keys <= set(data["frames"][0])
    assert data["paths"] == ["support", "camera"]
    assert [f["path"] for f in data["frames"][:2]] == ["support", "camera"]
    assert data["frames"][0]["reference_ms"] is None
    assert data["budget_ms"] == pytest.approx(1000 / 30)
    for p in ("support", "camera"):
        within = [f["median_ms"] <= 1000 / 30 for f in data["frames"] if f["path"] == p]
        assert data["within_budget"][p] == sum(within)
    assert data["environment"]["probe_ms"] > 0
    printed = capsys.readouterr().out
    assert "single/depth_0" in printed
    assert f"support: {data['within_budget']['support']} of 2 frames within 33.3 ms" in printed


def test_run_rejects_bad_repeat():
    parser = argparse.ArgumentParser()
    speed.add_arguments(parser)
    with pytest.raises(InputError, match="--repeat"):
        speed.run(parser.parse_args(["--repeat", "0"]))
    for bad in ("0", "-5", "nan"):
        with pytest.raises(InputError, match="--budget-ms must be > 0"):
            speed.run(parser.parse_args(["--budget-ms", bad]))


def test_time_cloud_on_a_coarse_voxel_grid():
    from skelgrasp.stages.boundary import boundary_score_cloud, boundary_score_kdtree

    pts, _ = speed.voxel_cloud(0.02)
    # One point per 2 cm cube: no two points share a cube.
    keys = {tuple(k) for k in np.floor(pts / 0.02).astype(int)}
    assert len(keys) == len(pts)
    fast, _ = boundary_score_cloud(pts[:3000])
    slow, _ = boundary_score_kdtree(pts[:3000])
    np.testing.assert_allclose(fast, slow, atol=1e-4)
    result = speed.time_cloud(0.02, repeat=1, warmup=0)
    assert result["points"] == len(pts) and result["boundary_median_ms"] > 0


def test_synthetic_frames():
    from skelgrasp.synthetic import demo_scene

    demo = speed.synthetic_frame("synthetic")
    np.testing.assert_array_equal(demo.depth_m, demo_scene().depth)
    big = speed.find_frames(["synthetic-720p"])[0]
    assert big.name == "synthetic-720p" and big.depth_m.shape == (720, 1280)
    assert (big.intrinsics.fx, big.intrinsics.cx, big.intrinsics.cy) == (910.0, 639.5, 359.5)
    table = np.median(big.depth_m[big.depth_m > 0])
    assert table == pytest.approx(0.7, abs=0.01)  # the table, 0.7 m below the camera


def _cloud():
    from skelgrasp.core.camera import Intrinsics, points_from_depth

    depth = small_depth()[:, :, 0]
    pts = points_from_depth(depth, Intrinsics(120.0, 120.0, 59.5, 44.5, 120, 90))
    return pts.reshape(-1, 3)[depth.reshape(-1) > 0].astype(np.float64)


def test_reference_score_is_the_literal_score_in_any_chunks():
    from skelgrasp.stages.boundary import boundary_score_kdtree

    pts = _cloud()
    full, full_count = boundary_score_kdtree(pts, radius_m=0.02)
    everyone = np.arange(len(pts))
    score, count = speed.reference_score(pts, everyone, radius_m=0.02)
    np.testing.assert_array_equal(count, full_count)
    np.testing.assert_allclose(score, full, atol=2e-6)
    # Tiny chunks (down to one centre at a time) give the same numbers.
    some = np.random.default_rng(1).choice(len(pts), 300, replace=False)
    for chunk in (1, 50, 10**9):
        s, c = speed.reference_score(pts, some, radius_m=0.02, chunk_pairs=chunk)
        np.testing.assert_array_equal(c, full_count[some])
        np.testing.assert_allclose(s, full[some], atol=2e-6)


def test_reference_score_by_hand():
    # A point with one neighbour scores 1; the centre of a symmetric pair scores 0.
    pts = np.array([[0.0, 0.0, 1.0], [0.01, 0.0, 1.0], [-0.01, 0.0, 1.0]])
    score, count = speed.reference_score(pts, np.array([0, 1]), radius_m=0.015)
    np.testing.assert_array_equal(count, [2, 1])
    np.testing.assert_allclose(score, [0.0, 1.0], atol=1e-7)


def test_large_frame_reference_is_sampled_and_says_so(dataset, capsys):
    frame = speed.find_frames([str(dataset / "clutter")])[0]
    [row] = speed.time_frame(frame, paths=["camera"], repeat=1, warmup=0, reference_repeat=1,
                             reference_max_pairs=1000, reference_pixels=400)  # fmt: skip
    e = row.extra
    assert e["reference_sampled"] and e["reference_pixels"] == 400
    assert e["reference_pairs_estimate"] > 1000
    # With ~26 neighbours a point, one neighbour counted differently at distance r in
    # float32 moves a score by a few hundredths; labels still agree.
    assert e["exact_vs_reference_agreement"] >= 0.99 and e["exact_vs_reference_max_abs"] < 0.1
    assert e["reference_whole_frame_est_ms"] > row.reference_ms > 0
    assert "exact_vs_reference_iou" not in e  # a sample has no cleaned boundary to compare
    out = capsys.readouterr().out
    assert "seeded sample of 400 of" in out and "--reference-max-pairs" in out
    table = speed.format_table([row])
    assert "~" in table and "on 400 sampled pixels" in table


def _row(path: str, stages: dict) -> speed.FrameTiming:
    return speed.FrameTiming("f", path, 4, 3, 1.0, 1.0, stages, 0.0, 0.0, None, None,
                             1.0, True, 0.0)  # fmt: skip


def test_budget_line_counts_the_frames_within_it_per_path():
    rows = [
        dataclasses.replace(_row("support", {}), median_ms=30.0),
        dataclasses.replace(_row("camera", {}), median_ms=90.0),
        dataclasses.replace(_row("support", {}), median_ms=33.4),
        dataclasses.replace(_row("support", {}), median_ms=1000 / 30),
    ]
    assert speed.format_budget(rows, 1000 / 30).splitlines() == [
        "support: 2 of 3 frames within 33.3 ms (medians 30.0-33.4 ms)",
        "camera: 0 of 1 frames within 33.3 ms (medians 90.0-90.0 ms)",
    ]


def test_stage_table_shows_the_stages_each_path_reports():
    rows = [_row("camera", {"boundary": 1.0, "loops": 2.0, "total": 3.0}),
            _row("support", {"boundary": 1.5, "height_map": 0.5, "total": 2.0})]  # fmt: skip
    lines = speed.format_stages(rows).splitlines()
    assert lines[0].split() == ["frame", "path", "boundary", "loops", "height_map", "total"]
    assert lines[2].split() == ["f", "camera", "1.0", "2.0", "-", "3.0"]
    assert lines[3].split() == ["f", "support", "1.5", "-", "0.5", "2.0"]


def test_paths_option_times_each_path(dataset, tmp_path, monkeypatch):
    from skelgrasp.config import DetectorConfig

    monkeypatch.setitem(speed.PATHS, "paper", lambda base: DetectorConfig.paper("skeleton"))
    parser = argparse.ArgumentParser()
    speed.add_arguments(parser)
    out = tmp_path / "speed.json"
    argv = ["--frames", str(dataset / "single"), "--repeat", "1", "--warmup", "0",
            "--no-reference", "--cloud-voxel-m", "0", "--json", str(out)]  # fmt: skip
    assert speed.run(parser.parse_args([*argv, "--paths", "paper,camera"])) == 0
    data = json.loads(out.read_text())
    assert data["paths"] == ["paper", "camera"]
    assert [(f["name"], f["path"]) for f in data["frames"]] == [
        ("single/depth_0", "paper"), ("single/depth_0", "camera"),
        ("single/depth_1", "paper"), ("single/depth_1", "camera"),
    ]  # fmt: skip
    assert speed.run(parser.parse_args(argv)) == 0  # default: support and camera
    assert json.loads(out.read_text())["paths"] == ["support", "camera"]
    for bad in ("magic", "camera,magic", ","):
        with pytest.raises(InputError,
                           match="--paths takes names from support, camera, stream, paper"):
            speed.run(parser.parse_args([*argv, "--paths", bad]))


# -- --compare REV ---------------------------------------------------------------------


def test_load_revision_imports_that_commits_package_under_its_own_name(tmp_path, monkeypatch):
    import shutil
    import subprocess
    from pathlib import Path

    from skelgrasp.bench.compare import load_revision

    root = Path(speed.__file__).resolve().parents[3]
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("needs a git checkout")
    monkeypatch.setenv("SKELGRASP_CACHE", str(tmp_path))
    first = subprocess.run(["git", "-C", str(root), "rev-list", "--max-parents=0", "HEAD"],
                           capture_output=True, text=True, check=True).stdout.split()[0]
    package = load_revision(first)
    assert package.__name__ == f"skelgrasp_rev_{first[:12]}"
    assert Path(package.__file__).is_relative_to(tmp_path)
    import skelgrasp

    assert callable(package.detect) and package.DetectorConfig is not skelgrasp.DetectorConfig
    assert load_revision(first) is package  # imported once, from its cache folder
    with pytest.raises(InputError, match="git rev-parse"):
        load_revision("no-such-revision")


def test_compare_frames_alternates_and_says_whether_detections_agree(dataset):
    import skelgrasp
    from skelgrasp.bench.compare import compare_frames, format_comparison

    frames = speed.find_frames([str(dataset)])[:2]
    lines = []
    rows = compare_frames(frames, skelgrasp, rounds=2, runs=1, warmup=1,
                          echo=lambda line, **_: lines.append(line))  # fmt: skip
    assert len(lines) == 2
    assert [r.name for r in rows] == [f.name for f in frames]
    assert all(r.same and r.this_ms > 0 and r.other_ms > 0 for r in rows)
    table = format_comparison(rows, "abcdef1234567890")
    assert "abcdef123456 ms" in table.splitlines()[0]
    assert table.splitlines()[-1].startswith("median ratio ")
    assert "the same detections on 2 of 2" in table


def _parse(argv):
    parser = argparse.ArgumentParser()
    speed.add_arguments(parser)
    return parser.parse_args(argv)


def test_the_stream_path_keeps_the_support_between_runs(tmp_path):
    out = tmp_path / "speed.json"
    args = _parse(["--frames", "synthetic", "--paths", "support,stream", "--repeat", "2",
                   "--warmup", "0", "--no-reference", "--cloud-voxel-m", "0",
                   "--json", str(out)])  # fmt: skip
    assert speed.run(args) == 0
    data = json.loads(out.read_text())
    assert [f["path"] for f in data["frames"]] == ["support", "stream"]
    assert all(f["same_grasp"] for f in data["frames"])
    with pytest.raises(InputError, match="not stream"):
        speed.run(_parse(["--frames", "synthetic", "--paths", "stream", "--compare", "HEAD"]))
