"""The command line: results, and one ``error:`` line with exit code 2 on bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from skelgrasp.cli import main

INTR = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}


@pytest.fixture(scope="module")
def files(demo_files):
    return demo_files


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_detect_writes_json_and_picture(files, tmp_path, capsys):
    out, viz = tmp_path / "g.json", tmp_path / "s.png"
    rc = main(["detect", "--depth", str(files / "depth.png"), "--intrinsics",
               str(files / "cam.json"), "--color", str(files / "color.png"),
               "--cam-to-base", str(files / "tf.json"), "--json", str(out),
               "--viz", str(viz)])  # fmt: skip
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["objects"] >= 4 and doc["grasps"]
    g = doc["grasps"][0]
    for key in ("u_px", "v_px", "angle_rad", "length_px", "breadth_px", "position_cam_m",
                "opening_m", "object_id", "position_base_m"):  # fmt: skip
        assert key in g
    assert -np.pi / 2 <= g["angle_rad"] < np.pi / 2
    assert set(doc["timing_ms"]) >= {"boundary", "loops", "total"}
    picture = cv2.imread(str(viz))  # three height-map panels and the 640 x 480 image
    assert picture.shape[0] == 480 and picture.shape[1] > 640 + 3 * 300
    assert "grasp on object" in capsys.readouterr().out


def test_detect_with_fx_options_equals_intrinsics_file(files, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    main(["detect", "--depth", str(files / "depth.npy"), "--intrinsics", str(files / "cam.json"),
          "--json", str(a)])  # fmt: skip
    main(["detect", "--depth", str(files / "depth.npy"), "--fx", "525", "--fy", "525",
          "--cx", "319.5", "--cy", "239.5", "--json", str(b)])  # fmt: skip
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["grasps"] == db["grasps"]


def test_demo(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "grasp.json").read_text())["grasps"]
    assert (tmp_path / "stages.png").is_file()


def _bad_inputs(files, tmp_path):
    corrupt = tmp_path / "corrupt.npy"
    corrupt.write_bytes(b"\x93NUMPY garbage")
    wrong = tmp_path / "wrong.npy"
    np.save(wrong, np.ones((4, 4, 3), dtype=np.float32))
    invalid = tmp_path / "nan.npy"
    np.save(invalid, np.full((480, 640), np.nan, dtype=np.float32))
    neg = tmp_path / "neg.json"
    neg.write_text(json.dumps({**INTR, "fx": -1}))
    small = tmp_path / "small.npy"
    np.save(small, np.ones((4, 5), dtype=np.float32))
    badply = tmp_path / "bad.ply"
    badply.write_bytes(b"ply\nformat ascii 1.0\nelement vertex x\nend_header")
    shortpcd = tmp_path / "short.pcd"
    shortpcd.write_text(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\n"
        "HEIGHT 3\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n0 0 1\n0 0 1\n"
    )
    badtf = tmp_path / "badtf.json"
    badtf.write_text(json.dumps(np.ones((4, 4)).tolist()))
    depth = str(files / "depth.npy")
    intr = ["--intrinsics", str(files / "cam.json")]
    return {
        "missing file": (["--depth", str(tmp_path / "nope.npy"), *intr], "does not exist"),
        "corrupt file": (["--depth", str(corrupt), *intr], "cannot read"),
        "wrong shape": (["--depth", str(wrong), *intr], "shape"),
        "no valid pixel": (["--depth", str(invalid), *intr], "no valid pixel"),
        "no intrinsics": (["--depth", depth], "--intrinsics"),
        "negative fx": (["--depth", depth, "--intrinsics", str(neg)], "fx"),
        "size mismatch": (["--depth", str(small), *intr], "intrinsics say"),
        "negative scale": (["--depth", depth, *intr, "--depth-scale", "-1"], "depth-scale"),
        "infinite opening": (["--depth", depth, *intr, "--gripper-opening-m", "inf"], "opening"),
        "binary intrinsics": (["--depth", depth, "--intrinsics", str(corrupt)], "intrinsics"),
        "bad PLY": (["--cloud", str(badply), *intr], "PLY"),
        "short PCD": (["--depth", str(shortpcd), *intr], "points"),
        "unknown strategy": (["--depth", depth, *intr, "--strategy", "magic"], "strategy"),
        "bad transform": (["--depth", depth, *intr, "--cam-to-base", str(badtf)], "transform"),
        "bad colour": (["--depth", depth, *intr, "--color", str(corrupt)], "colour"),
        "bad opening": (["--depth", depth, *intr, "--gripper-opening-m", "0"], "opening"),
        "bad threshold": (["--depth", depth, *intr, "--threshold", "2"], "threshold"),
        "one palm size": (["--depth", depth, *intr, "--palm-m", "0.1"], "LENGTH,WIDTH"),
        "negative palm": (["--depth", depth, *intr, "--palm-m", "0.1,-1"], "palm-m"),
    }


@pytest.mark.parametrize("case", [
    "missing file", "corrupt file", "wrong shape", "no valid pixel", "no intrinsics",
    "negative fx", "size mismatch", "unknown strategy", "bad transform", "bad colour",
    "bad opening", "bad threshold", "negative scale", "infinite opening", "binary intrinsics",
    "bad PLY", "short PCD", "one palm size", "negative palm",
])  # fmt: skip
def test_bad_input_is_one_error_line_and_no_output(case, files, tmp_path, capsys):
    argv, needle = _bad_inputs(files, tmp_path)[case]
    out = tmp_path / "out.json"
    viz = tmp_path / "out.png"
    rc = main(["detect", *argv, "--json", str(out), "--viz", str(viz)])
    assert rc == 2
    assert needle in _error_line(capsys)
    assert not out.exists() and not viz.exists()
    assert not list(tmp_path.glob(".*tmp*"))


def test_outputs_are_all_or_nothing(files, tmp_path, capsys):
    # The picture's target is a folder: the JSON must not be written either.
    (tmp_path / "pic.png").mkdir()
    rc = main(["detect", "--depth", str(files / "depth.npy"), "--intrinsics",
               str(files / "cam.json"), "--json", str(tmp_path / "g.json"),
               "--viz", str(tmp_path / "pic.png")])  # fmt: skip
    assert rc == 2 and "folder" in _error_line(capsys)
    assert not (tmp_path / "g.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pic.png"]


def test_demo_into_a_file_is_an_error(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert main(["demo", "--out", str(target)]) == 2
    assert "output folder" in _error_line(capsys)


def test_missing_output_folder_is_an_error(files, tmp_path, capsys):
    rc = main(["detect", "--depth", str(files / "depth.npy"), "--intrinsics",
               str(files / "cam.json"), "--json", str(tmp_path / "no" / "g.json")])  # fmt: skip
    assert rc == 2 and "does not exist" in _error_line(capsys)


def test_unknown_command_is_an_error(capsys):
    assert main(["frobnicate"]) == 2
    _error_line(capsys)


def test_python_dash_m_runs_the_console_script():
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "skelgrasp", "frobnicate"], capture_output=True, text=True
    )
    assert done.returncode == 2
    assert done.stderr.startswith("error:") and "invalid choice" in done.stderr


def test_hand_body_options_reach_the_detector():
    from skelgrasp.cli.app import _build_parser
    from skelgrasp.options import config_from_args

    args = _build_parser().parse_args(
        ["detect", "--depth", "d.npy", "--palm-m", "0.2,0.08", "--finger-length-m", "0.05"]
    )
    config = config_from_args(args)
    assert (config.gripper.palm_length_m, config.gripper.palm_width_m) == (0.2, 0.08)
    assert config.gripper.finger_length_m == 0.05 and config.selection.palm_check
    off = config_from_args(
        _build_parser().parse_args(["detect", "--depth", "d.npy", "--no-palm-check"])
    )
    assert not off.selection.palm_check


@pytest.mark.parametrize("command", [["detect", "--depth", "d.npy"], ["demo"]])
def test_set_changes_any_field_on_the_detector_commands(command):
    from skelgrasp.cli.app import _build_parser
    from skelgrasp.options import config_from_args

    argv = [*command, "--radius-m", "0.03", "--set", "boundary.radius_m=0.015",
            "--set", "edges.color=false", "--set", "plan.workspace_box=-0.2,0.2,-0.1,0.1,0,0.3",
            "--set", "plan.table_z_m=none"]  # fmt: skip
    config = config_from_args(_build_parser().parse_args(argv))
    assert config.boundary.radius_m == 0.015  # --set has the last word
    assert config.edges.color is False and config.plan.table_z_m is None
    assert config.plan.workspace_box == (-0.2, 0.2, -0.1, 0.1, 0.0, 0.3)


def test_set_on_detect_changes_the_detection(files, tmp_path, capsys):
    base = ["detect", "--depth", str(files / "depth.npy"), "--intrinsics", str(files / "cam.json")]
    assert main([*base, "--json", str(tmp_path / "a.json")]) == 0
    assert main([*base, "--set", "gripper.max_opening_m=0.05",
                 "--json", str(tmp_path / "b.json")]) == 0  # fmt: skip
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    assert a["grasps"] and b["grasps"] != a["grasps"]
    assert all(g["opening_m"] <= 0.05 for g in b["grasps"])
    assert main([*base, "--set", "boundary.bogus=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: unknown detector setting") and "bogus" in err[-1]
