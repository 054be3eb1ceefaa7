"""Nothing outside the workspace: no object above its heights, no grasp centre outside it."""

from __future__ import annotations

import numpy as np
import pytest

from skelgrasp import DetectorConfig, detect
from skelgrasp.config import PlanConfig
from skelgrasp.core.errors import InputError
from skelgrasp.stages.selection import REASONS, CandidateSet, inside_workspace
from skelgrasp.synthetic import NoiseModel, SceneObject, render_scene

EXACT = NoiseModel(enabled=False)


@pytest.fixture(scope="module")
def pillar_beside_a_box():
    """A 6 x 3 x 4 cm box on the table and, beside it, a 5 cm square pillar 55 cm tall
    (a robot's arm reaching into the view: its top 25 cm from the camera)."""
    objects = [
        SceneObject("box", 0.05, 0.0, 0.0, (0.06, 0.03, 0.04)),
        SceneObject("box", -0.12, 0.05, 0.0, (0.05, 0.05, 0.55)),
    ]
    return render_scene(objects, noise=EXACT)


@pytest.mark.parametrize("plan_in", ["support", "camera"])
def test_nothing_higher_than_the_limit_is_an_object(pillar_beside_a_box, plan_in):
    scene = pillar_beside_a_box
    config = DetectorConfig(plan_in=plan_in)
    if plan_in == "camera":  # the limit needs the support plane's heights
        config = config.with_options(support__method="plane")

    def heights(det):
        return sorted(round(float(g.position_base_m[2]), 2) for g in det.grasps)

    det = detect(scene.depth, scene.intrinsics, config=config, cam_to_base=scene.cam_to_world)
    assert det.grasps and heights(det)[-1] <= 0.04  # only the box
    assert all(abs(g.position_base_m[0] - 0.05) < 0.02 for g in det.grasps)
    # With the limit raised above the pillar, its top is an object (the old behaviour).
    tall = config.with_options(plan__max_height_m=1.0)
    det_tall = detect(scene.depth, scene.intrinsics, config=tall, cam_to_base=scene.cam_to_world)
    assert max(float(g.position_base_m[2]) for g in det_tall.grasps) > 0.5


def test_max_height_is_checked():
    with pytest.raises(InputError, match="max_height_m"):
        PlanConfig(max_height_m=0.0)
    with pytest.raises(InputError, match="max_height_m"):
        PlanConfig(max_height_m=float("nan"))


def _cands(centres_uv, reason):
    n = len(reason)
    zeros = np.zeros(n)
    fields = {name: zeros for name in CandidateSet._fields}
    fields["centres_uv"] = np.asarray(centres_uv, dtype=np.float64)
    fields["reason"] = np.asarray(reason, dtype=np.int8)
    return CandidateSet(**fields)


def test_inside_workspace_rejects_valid_centres_outside_only():
    workspace = np.zeros((4, 5), dtype=bool)
    workspace[1:3, 1:4] = True
    palm = REASONS.index("palm_collision")
    cands = _cands([(1.0, 1.0), (4.0, 1.0), (2.4, 2.4), (0.0, 0.0), (9.0, 9.0), (-1.0, 2.0)],
                   [0, 0, 0, palm, 0, 0])  # fmt: skip
    out = inside_workspace(cands, workspace).reason
    outside = REASONS.index("outside_workspace")
    assert out.tolist() == [0, outside, 0, palm, outside, outside]
    assert inside_workspace(cands, None) is cands


def test_no_grasp_centre_lies_outside_the_workspace_box():
    # A 12 x 3 cm bar across the workspace box's edge at x = 0.02 m (base frame): the
    # grasps that the box leaves are on its part inside.
    scene = render_scene([SceneObject("box", 0.02, 0.0, 0.0, (0.12, 0.03, 0.04))], noise=EXACT)
    box = (-0.2, 0.02, -0.2, 0.2, -0.05, 0.3)
    config = DetectorConfig().with_options(plan__workspace_box=box, plan__margin_m=0.1)
    det = detect(scene.depth, scene.intrinsics, config=config, cam_to_base=scene.cam_to_world)
    assert det.grasps
    assert all(g.position_base_m[0] <= 0.02 + 0.0025 for g in det.grasps)
