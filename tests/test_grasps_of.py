"""``grasps_of``: every valid candidate of one object as a grasp, in the ranking's order."""

from __future__ import annotations

import numpy as np
import pytest

from skelgrasp import DetectorConfig, InputError, detect, grasps_of
from skelgrasp.synthetic import NoiseModel, SceneObject, render_scene

CLEAN = NoiseModel(enabled=False)


@pytest.fixture(scope="module")
def two_boxes():
    """A long box and a lower cube beside it: the long box has many valid candidates."""
    objects = [
        SceneObject("box", -0.06, 0.0, 0.3, (0.14, 0.05, 0.06)),
        SceneObject("box", 0.10, 0.03, 0.0, (0.05, 0.05, 0.04)),
    ]
    return render_scene(objects, noise=CLEAN)


@pytest.mark.parametrize("plan_in", ["support", "camera"])
def test_grasps_follow_the_ranking_and_start_with_the_detected_grasp(two_boxes, plan_in):
    config = DetectorConfig(plan_in=plan_in)
    scene = two_boxes
    det = detect(scene.depth, scene.intrinsics, config=config, cam_to_base=scene.cam_to_world)
    assert len(det.grasps) == 2
    for best in det.grasps:
        obj = det.objects[best.object_id]
        order = obj.candidates.ranking(config.selection.opening_weight)
        alternatives = list(
            grasps_of(det, best.object_id, config=config, cam_to_base=scene.cam_to_world)
        )
        assert len(alternatives) == len(order) == int(obj.candidates.valid.sum())
        assert alternatives[0].to_dict() == best.to_dict()
        assert {g.object_id for g in alternatives} == {best.object_id}
    long_box = det.grasps[0].object_id  # the higher box comes first
    alternatives = list(grasps_of(det, long_box, config=config, cam_to_base=scene.cam_to_world))
    assert len(alternatives) > 3
    # The next grasps are other candidates: their centres differ from the best one's.
    first, second = alternatives[0], alternatives[1]
    assert np.linalg.norm(first.position_base_m - second.position_base_m) > 1e-4 or (
        abs(first.yaw_base_rad - second.yaw_base_rad) > 1e-4
    )
    # Every one lies on the long box (centre within its half length of the box's centre,
    # base frame: the table's centre is the origin) and above the table.
    for g in alternatives:
        assert np.hypot(g.position_base_m[0] + 0.06, g.position_base_m[1]) < 0.075
        assert g.position_base_m[2] == pytest.approx(0.06, abs=0.01)


def test_without_cam_to_base_there_is_no_base_pose(two_boxes):
    scene = two_boxes
    det = detect(scene.depth, scene.intrinsics)
    g = next(grasps_of(det, det.grasps[0].object_id))
    assert g.position_base_m is None and g.position_support_m is not None
    assert g.to_dict() == det.grasps[0].to_dict()


def test_object_without_valid_candidate_gives_nothing_and_bad_ids_are_errors(two_boxes):
    scene = two_boxes
    det = detect(scene.depth, scene.intrinsics, config=DetectorConfig(strategy="centroid"))
    assert all(
        len(list(grasps_of(det, o.object_id, config=DetectorConfig(strategy="centroid"))))
        == int(o.candidates.valid.sum())
        for o in det.objects
    )
    with pytest.raises(InputError, match="object_id"):
        grasps_of(det, len(det.objects))
    with pytest.raises(InputError, match="cam_to_base"):
        grasps_of(det, 0, cam_to_base=np.eye(3))
