"""Streams of frames of one view: the support kept while the frames agree with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from skelgrasp import DetectorConfig, InputError, Stream, detect
from skelgrasp.synthetic import SceneObject, demo_scene, render_scene


def _grasps(det):
    return [g.to_dict() for g in det.grasps]


@pytest.fixture(scope="module")
def still_frames():
    """Four frames of one scene with fresh sensor noise each."""
    objects = [SceneObject("box", 0.03, 0.02, 0.3, (0.08, 0.03, 0.04)),
               SceneObject("cylinder", -0.08, -0.04, 0.0, (0.05, 0.05, 0.07))]  # fmt: skip
    return [render_scene(objects, seed=s) for s in range(4)]


def test_the_support_is_kept_on_a_still_view_and_its_frame_stays(still_frames):
    stream = Stream(cam_to_base=still_frames[0].cam_to_world)
    dets = [stream.detect(sc.depth, sc.intrinsics) for sc in still_frames]
    assert [d.support.kept for d in dets] == [False, True, True, True]
    assert (stream.frames, stream.refits) == (4, 1)
    first = dets[0].support.cam_to_support
    assert all(np.array_equal(d.support.cam_to_support, first) for d in dets)
    assert all(d.grasps for d in dets)


def test_a_kept_support_on_its_own_frame_gives_the_same_detection(still_frames):
    sc = still_frames[0]
    alone = detect(sc.depth, sc.intrinsics, cam_to_base=sc.cam_to_world)
    again = detect(sc.depth, sc.intrinsics, cam_to_base=sc.cam_to_world, support=alone.support)
    assert again.support.kept and not alone.support.kept
    assert _grasps(again) == _grasps(alone)
    np.testing.assert_array_equal(again.heightmap.height_m, alone.heightmap.height_m)


@pytest.mark.parametrize("move", ["camera raised 3 cm", "table tilted 2 degrees"])
def test_a_camera_or_table_that_moves_is_fitted_anew(still_frames, move):
    sc = still_frames[0]
    if move == "camera raised 3 cm":
        moved = np.where(sc.depth > 0, sc.depth + 0.03, 0).astype(np.float32)
    else:  # depth grows along u: a plane turned by 2 degrees about the v axis
        u = np.arange(sc.depth.shape[1]) - sc.intrinsics.cx
        tilt = math.tan(math.radians(2)) * u / sc.intrinsics.fx
        moved = np.where(sc.depth > 0, sc.depth * (1 + tilt[None, :]), 0).astype(np.float32)
    stream = Stream()
    stream.detect(sc.depth, sc.intrinsics)
    det = stream.detect(moved, sc.intrinsics)
    assert not det.support.kept and stream.refits == 2
    fresh = detect(moved, sc.intrinsics)
    assert _grasps(det) == _grasps(fresh)


def test_new_intrinsics_fit_the_support_anew():
    sc = demo_scene(0)
    stream = Stream()
    stream.detect(sc.depth, sc.intrinsics)
    k = sc.intrinsics
    other = type(k)(k.fx + 1, k.fy + 1, k.cx, k.cy, k.width, k.height)
    assert not stream.detect(sc.depth, other).support.kept
    assert stream.detect(sc.depth, other).support.kept
    stream.reset()
    assert not stream.detect(sc.depth, other).support.kept


def test_a_stream_goes_on_from_a_pickled_state(still_frames):
    # What the services do: the state goes to a worker process and back between frames.
    import pickle

    pose = still_frames[0].cam_to_world
    whole = Stream(cam_to_base=pose)
    pieces_state = None
    for sc in still_frames:
        det = whole.detect(sc.depth, sc.intrinsics)
        piece = Stream(cam_to_base=pose, state=pieces_state)
        again = piece.detect(sc.depth, sc.intrinsics)
        pieces_state = pickle.loads(pickle.dumps(piece.state))
        assert again.support.kept is det.support.kept
        assert _grasps(again) == _grasps(det)
    assert whole.refits == 1 and pieces_state.held is not None


def test_a_support_that_is_no_support_is_refused():
    sc = demo_scene(0)
    with pytest.raises(InputError, match="support must be a Detection's support"):
        detect(sc.depth, sc.intrinsics, support={"normal": [0, 0, 1]})


def test_the_camera_path_ignores_the_support():
    sc = demo_scene(0)
    config = DetectorConfig(plan_in="camera")
    stream = Stream(config=config)
    dets = [stream.detect(sc.depth, sc.intrinsics) for _ in range(2)]
    assert all(d.support is None for d in dets) and stream.refits == 0


def test_the_held_grasp_stays_first_while_it_is_near_the_best():
    # Two equal boxes at the same height: under fresh noise the best grasp jumps from one
    # to the other; held, it stays on the first frame's box.
    objects = [SceneObject("box", 0.06, 0.0, 0.0, (0.07, 0.03, 0.04)),
               SceneObject("box", -0.06, 0.0, 0.0, (0.07, 0.03, 0.04))]  # fmt: skip
    frames = [render_scene(objects, seed=s) for s in range(8)]
    pose = frames[0].cam_to_world
    held, free = Stream(cam_to_base=pose), Stream(cam_to_base=pose, hold_score=0.0)
    held_x, free_x = [], []
    for sc in frames:
        a, b = held.detect(sc.depth, sc.intrinsics), free.detect(sc.depth, sc.intrinsics)
        held_x.append(round(float(a.best.position_base_m[0]), 2))
        free_x.append(round(float(b.best.position_base_m[0]), 2))
        assert {g.object_id for g in a.grasps} == {g.object_id for g in b.grasps}
        # Without holding, the stream's detection is detect's on the kept support.
        alone = detect(sc.depth, sc.intrinsics, cam_to_base=pose, support=b.support)
        assert _grasps(b) == _grasps(alone)
    assert len(set(free_x)) == 2  # the free stream's grasp jumps between the boxes
    assert set(held_x) == {free_x[0]} and held.holds >= 1 and free.holds == 0


def test_hold_settings_are_checked():
    for bad in (dict(hold_score=-0.1), dict(hold_m=float("nan")), dict(hold_rad="x")):
        with pytest.raises(InputError, match="must be a number >= 0"):
            Stream(**bad)
