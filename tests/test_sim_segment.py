"""Tests of ``bench segment`` and the simulator's true labels."""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("mujoco") is None:
    pytest.skip("MuJoCo is not installed: pip install 'skelgrasp[sim]'", allow_module_level=True)

from skelgrasp.sim._mujoco import import_mujoco  # noqa: E402

import_mujoco()  # sets MUJOCO_GL before anything imports mujoco

from skelgrasp.cli import main  # noqa: E402
from skelgrasp.core.errors import InputError  # noqa: E402
from skelgrasp.sim import segment_cli  # noqa: E402
from skelgrasp.sim.config import SimConfig  # noqa: E402
from skelgrasp.sim.objects import box_object  # noqa: E402
from skelgrasp.sim.protocol import ObjectSource, build_round_scene  # noqa: E402
from skelgrasp.sim.scene import Placement, SimScene  # noqa: E402
from skelgrasp.sim.segment import Variant, parse_variant  # noqa: E402

CFG = SimConfig()


def test_labels_are_the_pixels_above_the_table():
    box = box_object((0.04, 0.06, 0.08), mass_kg=0.1)
    scene = SimScene(CFG, [box, box], [Placement((0.0, 0.0, 0.0)), Placement((0.1, 0.05, 0.0))])
    scene.settle(0.5, 0.01)
    labels, depth = scene.render_labels(), scene.render_depth()
    table = CFG.camera.height_m
    # The boxes are all that stands on the table in view: labelled = nearer than the table.
    np.testing.assert_array_equal(labels >= 0, depth < table - 1e-3)
    assert set(np.unique(labels)) == {-1, 0, 1}
    # Box 1 at world (+0.1, +0.05): image +u is world +x, +v is world -y.
    v, u = np.nonzero(labels == 1)
    assert u.mean() > 320 + 50 and v.mean() < 240 - 20
    scene.remove(1)
    assert set(np.unique(scene.render_labels())) == {-1, 0}
    scene.close()


def test_labels_of_a_pile_are_its_objects():
    scene = build_round_scene("clutter", ObjectSource("builtin"), 0, 0, 5, CFG)
    labels = scene.render_labels()
    assert set(np.unique(labels)) - {-1} <= set(scene.active())
    assert (scene.render_depth()[labels >= 0] > 0).all()
    scene.close()


def _args(out: Path, *extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    segment_cli.add_arguments(parser)
    return parser.parse_args(["--out", str(out), "--quiet", *extra])


SMALL = ("--scenes", "2", "--objects-per-round", "3", "--variant", "camera:plan_in=camera")


@pytest.fixture(scope="module")
def segment_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("seg")
    assert segment_cli.run(_args(out, *SMALL)) == 0
    return out


def test_segment_run_writes_its_files(segment_run, capsys):
    doc = json.loads((segment_run / "results.json").read_text())
    assert list(doc["variants"]) == ["base", "camera"]
    assert [r["scene"] for r in doc["scenes"]] == [0, 1]
    for name, total in doc["variants"].items():
        rows = [r["variants"][name] for r in doc["scenes"]]
        assert total["frames"] == 2
        kinds = total["per_kind"]
        assert sum(k["objects"] for k in kinds.values()) == total["true_objects"]
        assert sum(k["matched"] for k in kinds.values()) == total["matched"]
        assert sum(k["split"] for k in kinds.values()) == total["splits"]
        assert set(kinds) <= {kind for r in doc["scenes"] for kind in r["objects"]}
        assert total["matched"] == sum(r["matched"] for r in rows) <= total["detected"]
        assert 1 <= total["true_objects"] <= 6
    lines = (segment_run / "scenes.csv").read_text().splitlines()
    assert lines[0].startswith("scene,variant,objects,true_objects") and len(lines) == 1 + 4
    report = (segment_run / "report.md").read_text()
    assert report.startswith("# Segmentation: clutter") and "s per scene" in report
    assert doc["config"]["variants"]["camera"]["detector"]["plan_in"] == "camera"
    assert doc["config"]["variants"]["base"]["detector"]["plan_in"] == "support"
    assert "timings_s" not in json.dumps(doc)
    for pic in (segment_run / "worst").glob("*.png"):
        assert f"worst/{pic.name}" in report


def test_segment_resume_and_repeat_are_identical(segment_run, tmp_path):
    before = (segment_run / "results.json").read_text()
    doc = segment_cli.run(_args(segment_run, *SMALL, "--resume"))
    assert doc == 0 and (segment_run / "results.json").read_text() == before
    # An interrupted run: one scene and the summaries missing.
    import shutil

    out = tmp_path / "part"
    shutil.copytree(segment_run, out)
    for name in ("scenes/s0001.json", "scenes/s0001.npz", "results.json", "report.md"):
        (out / name).unlink()
    assert segment_cli.run(_args(out, *SMALL, "--resume")) == 0
    assert (out / "results.json").read_text() == before
    with pytest.raises(InputError, match="--resume"):
        segment_cli.run(_args(segment_run, *SMALL))
    with pytest.raises(InputError, match="other settings"):
        segment_cli.run(_args(segment_run, "--scenes", "2", "--objects-per-round", "3",
                              "--resume"))  # fmt: skip


def test_segment_workers_give_the_same_files(segment_run, tmp_path):
    out = tmp_path / "two"
    assert segment_cli.run(_args(out, *SMALL, "--workers", "2")) == 0
    for name in ("results.json", "scenes.csv"):  # report.md says how long it took
        assert (out / name).read_text() == (segment_run / name).read_text(), name
    assert sorted(p.name for p in (out / "scenes").iterdir()) == sorted(
        p.name for p in (segment_run / "scenes").iterdir()
    )


def test_variants_stack_on_the_base():
    base = Variant("base", "skeleton", (("plan_in", "camera"),))
    v = parse_variant("loose:boundary.threshold=0.5,strategy=paper", base)
    assert v.strategy == "paper"
    assert v.settings == (("plan_in", "camera"), ("boundary__threshold", 0.5))
    cfg = v.detector()
    assert cfg.boundary.threshold == 0.5 and cfg.plan_in == "camera"


def test_a_variant_value_may_be_a_comma_tuple():
    base = Variant("base", "skeleton", ())
    v = parse_variant("box:plan.workspace_box=-0.2,0.2,-0.1,0.1,0,0.3,strategy=pca", base)
    assert v.strategy == "pca"
    assert v.detector().plan.workspace_box == (-0.2, 0.2, -0.1, 0.1, 0.0, 0.3)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--scenes", "0"), "--scenes must be at least 1"),
        (("--scenario", "pile"), "--scenario must be one of"),
        (("--variant", "nocolon"), "--variant must be NAME:"),
        (("--variant", "base:plan_in=camera"), "taken by the base"),
        (("--variant", "a:boundary.no_such=1"), "no_such"),
        (("--variant", "a:strategy=magic"), "unknown strategy"),
        (("--variant", "a:plan_in=camera", "--variant", "a:plan_in=camera"), "must differ"),
        (("--set", "selection.no_such=1"), "no_such"),
        (("--min-visible-px", "0"), "--min-visible-px must be at least 1"),
        (("--workers", "0"), "--workers must be at least 1"),
    ],
)
def test_bad_options_are_one_line_errors(tmp_path, capsys, extra, message):
    out = tmp_path / "o"
    assert main(["bench", "segment", "--out", str(out), "--quiet", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not out.exists()


def test_a_detector_error_scores_no_regions(monkeypatch):
    from skelgrasp.sim import segment

    def fail(*args, **kwargs):
        raise InputError("no support plane found")

    monkeypatch.setattr(segment, "_detect", fail)
    spec = segment.SegmentSpec("isolated", "builtin", 1, 1, 0)
    row, arrays = segment.run_scene(spec, 0)
    base = row["variants"]["base"]
    assert base["detect_error"] == "no support plane found"
    assert (base["detected"], base["matched"], base["true_objects"]) == (0, 0, 1)
    assert (arrays["regions_base"] == -1).all() and (arrays["labels"] >= 0).any()
