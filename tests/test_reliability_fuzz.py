"""Hostile inputs: every outcome is a result or one clean InputError line, never a crash.

The hypothesis tests draw case numbers for the generator of ``skelgrasp selftest fuzz``
(:func:`skelgrasp.selftest.make_case`) and run the cases in this process; the exact
cases below pin the defects the fuzzer found.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from skelgrasp import DetectorConfig, detect, detect_cloud
from skelgrasp.cli import main
from skelgrasp.core.camera import DEPTH_RANGE_M, Intrinsics, check_depth, pixels_for
from skelgrasp.core.errors import InputError
from skelgrasp.io.files import load_cloud, load_depth
from skelgrasp.selftest import CaseOutcome, _within_limits, fuzz, make_case, run_case

ROOT = Path(__file__).resolve().parents[1]


@settings(max_examples=150, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.integers(0, 10**6))
def test_fuzz_cases_end_in_a_result_or_a_clean_error(seed, index):
    outcome = run_case(seed, index)
    assert outcome.status in ("result", "error"), outcome


@pytest.mark.parametrize("index", [7549, 8873])
def test_a_ros1_bag_failing_the_readers_integrity_assert_is_a_clean_error(index):
    # Seed 105's damaged ROS 1 bags trip rosbags' ``assert`` on an index or chunk record.
    outcome = run_case(105, index)
    assert outcome.status == "error", outcome


def test_fuzz_generator_is_deterministic():
    a, b = make_case(7, 123), make_case(7, 123)
    assert (a.kind, a.what) == (b.kind, b.what)
    kinds = {make_case(0, i).kind for i in range(200)}
    assert {"detect", "detect_cloud", "load_depth", "cli"} <= kinds


# The seeds CI runs on every commit: none of them was used while fixing what the fuzzer
# found (those were 1-7; the closing runs of docs/reliability.md used 100-109).
CI_SEEDS = ("2021", "2022", "2023")


def test_selftest_fuzz_on_the_ci_seeds_stays_within_the_limits(capsys):
    """Cases in two workers, each within 5 s and 1.5 GiB (the cost model)."""
    argv = ["selftest", "fuzz", "--cases", "1500", "--seed", *CI_SEEDS, "--workers", "2"]
    code = main(argv)
    lines = capsys.readouterr().out.strip().splitlines()
    assert code == 0, "\n".join(lines)  # the failures first, then the summaries
    assert [line.split(":")[0] for line in lines] == [
        *(f"fuzz seed {s}" for s in CI_SEEDS), f"fuzz seed {','.join(CI_SEEDS)}"
    ]
    assert lines[-1].startswith(f"fuzz seed {','.join(CI_SEEDS)}: 4500 cases, ")
    assert " 0 crashes, 0 hangs, 0 over the limits (5 s, 1536 MiB); slowest case " in lines[-1]


def test_fuzz_counts_every_case():
    s = fuzz(12, seed=2)
    assert s.cases == 12 == s.results + s.errors + s.crashes + s.hangs + s.over
    assert s.failed == 0 and s.slowest_ms > 0 and s.peak_mb > 0


def test_a_case_over_the_time_or_memory_limit_is_a_failure():
    o = CaseOutcome(7, 5, "detect", "shape (48, 35)", "error", 30_000.0, 300.0)
    assert _within_limits(o, 5.0, 1536.0).status == "over"
    assert "30.0 s (limit 5 s)" in _within_limits(o, 5.0, 1536.0).detail
    big = replace(o, ms=12.0, peak_mb=2000.0)
    assert _within_limits(big, 5.0, 1536.0).status == "over"
    assert _within_limits(replace(o, ms=12.0), 5.0, 1536.0) == replace(o, ms=12.0)
    crash = replace(o, status="crash", ms=30_000.0)
    assert _within_limits(crash, 5.0, 1536.0) == crash  # a crash stays a crash


def test_a_worker_past_the_memory_limit_is_killed_and_replaced():
    """With a limit of 1 MiB every worker is over it from its first import: each case is
    killed, counted as over the limits, and the next case gets a fresh worker."""
    s = fuzz(3, seed=2, limit_mb=1.0)
    assert s.cases == 3 == s.over
    assert all(o.detail.startswith("killed at ") for o in s.failures)


def test_selftest_fuzz_command_line_takes_several_seeds_and_limits(tmp_path, capsys):
    out = tmp_path / "fuzz.json"
    argv = ["selftest", "fuzz", "--cases", "4", "--seed", "3", "4", "--limit-mb", "4096",
            "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    assert doc["seed"] == [3, 4] and doc["cases"] == 8 and doc["limit_mb"] == 4096
    assert {k: v["cases"] for k, v in doc["seeds"].items()} == {"3": 4, "4": 4}
    assert main(["selftest", "fuzz", "--seed", "3", "4", "--case", "1"]) == 2
    assert "--case reruns a case of one seed" in capsys.readouterr().err


# --- exact cases of the defects found -------------------------------------------------


def _scene() -> tuple[np.ndarray, Intrinsics]:
    depth = np.full((40, 40), 0.8, np.float32)
    depth[12:28, 10:30] = 0.74
    return depth, Intrinsics(60.0, 60.0, 19.5, 19.5, 40, 40)


@pytest.mark.parametrize("scale", [1e-30, 1e-40, 1e-45, 1e30])
def test_depth_in_a_wrong_unit_is_one_clean_error(scale):
    depth, intr = _scene()
    with pytest.raises(InputError, match="depth scale"):
        detect(depth * np.float32(scale), intr)


def test_depths_outside_the_sensor_range_are_invalid_pixels():
    depth = np.array([[0.5, 1e-30, 2e4], [np.nan, -1.0, DEPTH_RANGE_M[0]]])
    out = check_depth(depth)
    assert out.tolist() == [[0.5, 0.0, 0.0], [0.0, 0.0, np.float32(DEPTH_RANGE_M[0])]]


@pytest.mark.parametrize("fx", [1e308, 1e-308, 5e-324, 1e8])
def test_absurd_focal_lengths_are_rejected(fx):
    with pytest.raises(InputError, match="focal lengths"):
        Intrinsics(fx, 500.0, 10, 10, 20, 20)


def test_window_sizes_are_capped_at_the_image():
    assert pixels_for(0.02, 500.0, 1.0, most_px=640) == pytest.approx(10.0)
    assert pixels_for(0.02, 500.0, 1e-300, most_px=640) == 640
    assert pixels_for(0.02, 1e7, 5e-324, most_px=640) == 640
    assert pixels_for(0.02, 500.0, float("nan"), most_px=640) == 640


def test_near_depth_with_a_long_focal_length_gives_a_result():
    """Windows of 1e7 * 0.02 / 0.001 px: capped, no OpenCV ksize overflow. The view is
    a needle (40 px at 1e7 px per unit depth): no support plane to plan on, which the
    support path says in one line."""
    depth, _ = _scene()
    intr = Intrinsics(1e7, 1e7, 19.5, 19.5, 40, 40)
    for config in (DetectorConfig(plan_in="camera"), DetectorConfig.paper()):
        det = detect(depth * np.float32(0.002), intr, config=config)
        assert det.depth.shape == (40, 40)
    with pytest.raises(InputError, match="no support plane"):
        detect(depth * np.float32(0.002), intr)


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (3, 1), (1, 7)])
def test_tiny_images_give_no_grasp_not_a_crash(shape):
    """In the image: no grasp. On the support: no grasp, or (fewer than three points,
    or all in a line) no support plane, as one clean error."""
    intr = Intrinsics(50.0, 50.0, 0.0, 0.0, shape[1], shape[0])
    depth = np.full(shape, 0.7, np.float32)
    for strategy in ("skeleton", "centroid", "pca"):
        det = detect(depth, intr, config=DetectorConfig(strategy, plan_in="camera"))
        assert det.grasps == ()
        try:
            det = detect(depth, intr, config=DetectorConfig(strategy))
        except InputError as exc:
            assert "no support plane" in str(exc)
        else:
            assert det.grasps == ()


@pytest.mark.parametrize("dtype", [np.complex64, object, bool, "<U3"])
def test_non_real_depth_and_clouds_are_rejected(dtype):
    depth, intr = _scene()
    with pytest.raises(InputError, match="real numbers"):
        check_depth(depth.astype(dtype))
    with pytest.raises(InputError, match="real numbers"):
        detect_cloud(np.ones((5, 3)).astype(dtype), intr)


def test_cloud_points_beyond_the_sensor_range_are_dropped():
    depth, intr = _scene()
    with pytest.raises(InputError, match="no finite point within"):
        detect_cloud(np.full((10, 3), 1e300), intr)


def test_huge_transform_entries_are_a_clean_error():
    depth, intr = _scene()
    pose = np.eye(4)
    pose[0, 0] = 1e308
    with pytest.raises(InputError, match="rotation"):
        detect(depth, intr, cam_to_base=pose)


def _tiff_bytes() -> bytes:
    import tifffile

    buf = io.BytesIO()
    tifffile.imwrite(buf, np.full((8, 8), 0.5, np.float32), description="x" * 200)
    return buf.getvalue()


def test_truncated_tiff_is_one_error_line_that_names_the_damage(tmp_path, capfd):
    path = tmp_path / "d.tiff"
    path.write_bytes(_tiff_bytes()[:8])  # the header only: tifffile finds no page
    with pytest.raises(InputError) as info:
        load_depth(path)
    message = str(info.value)
    assert "\n" not in message and "got (0,)" not in message
    assert "TIFF" in message
    assert capfd.readouterr().err == ""  # tifffile's own log lines are silenced


def test_corrupt_png_prints_nothing_but_our_error(tmp_path, capfd):
    ok, png = cv2.imencode(".png", np.full((16, 16), 700, np.uint16))
    data = bytearray(png.tobytes())
    data[60] ^= 0x10  # in the compressed image data
    path = tmp_path / "d.png"
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="corrupt"):
        load_depth(path)
    assert capfd.readouterr().err == ""


def test_corrupt_pcd_message_is_one_line(tmp_path):
    path = tmp_path / "c.pcd"
    path.write_bytes(b"# .PCD v\n")
    with pytest.raises(InputError) as info:
        load_cloud(path)
    assert "\n" not in str(info.value)


def test_bit_flipped_npy_header_is_a_clean_error(tmp_path):
    buf = io.BytesIO()
    np.save(buf, np.ones((4, 4), np.float32))
    data = bytearray(buf.getvalue())
    data[data.index(b"{")] = ord("(")  # the header dict no longer parses
    path = tmp_path / "d.npy"
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="npy"):
        load_depth(path)


def test_corrupt_tiff_through_the_real_cli_is_one_line(tmp_path):
    path = tmp_path / "d.tiff"
    path.write_bytes(_tiff_bytes()[:8])
    out = tmp_path / "g.json"
    proc = subprocess.run(
        [sys.executable, "-m", "skelgrasp.cli", "detect", "--depth", str(path),
         "--fx", "50", "--fy", "50", "--cx", "4", "--cy", "4", "--json", str(out)],
        capture_output=True, text=True, check=False,
        env={"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert proc.returncode == 2
    assert len(proc.stderr.splitlines()) == 1 and proc.stderr.startswith("error: ")
    assert not out.exists()


# --- invariants -----------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    hnp.arrays(
        dtype=st.sampled_from([np.float16, np.float32, np.float64, np.int8, np.uint16]),
        shape=hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12),
    )
)
def test_check_depth_keeps_exactly_the_valid_pixels(arr):
    with np.errstate(all="ignore"):
        as32 = arr.astype(np.float32)
        valid = np.isfinite(as32) & (as32 >= DEPTH_RANGE_M[0]) & (as32 <= DEPTH_RANGE_M[1])
    if not valid.any():
        with pytest.raises(InputError):
            check_depth(arr)
        return
    out = check_depth(arr)
    assert out.dtype == np.float32 and out.shape == arr.shape
    assert np.array_equal(out, np.where(valid, as32, 0))


@settings(max_examples=25, deadline=None)
@given(
    hnp.arrays(
        dtype=np.float64,
        shape=hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=24),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=32),
    ),
    st.sampled_from(["skeleton", "centroid", "pca"]),
)
def test_detect_on_any_float_image_returns_or_raises_input_error(arr, strategy):
    intr = Intrinsics(30.0, 30.0, arr.shape[1] / 2, arr.shape[0] / 2, arr.shape[1], arr.shape[0])
    try:
        det = detect(arr, intr, config=DetectorConfig(strategy))
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    for g in det.grasps:
        assert np.isfinite(g.position_cam_m).all() and 0 <= g.u_px < arr.shape[1]
