"""Occlusion shadows: the support under a shadow, hidden objects, and the grasps' flag.

The scenes are boxes ray-cast exactly (``test_plan.render``) from a camera 0.7 m away,
tilted 30 to 60 degrees, so what stands in each shadow is known, and every grasp can be checked
against the boxes themselves.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from skelgrasp import DetectorConfig, Intrinsics, detect, grasps_of
from skelgrasp.scene.shadows import _away_from_standing, floor_behind
from skelgrasp.stages.selection import REASONS, evaluate_candidates, finger_pixels
from test_plan import TABLE, look_down, render

TALL = (-0.05, 0.05, -0.015, 0.015, 0.0, 0.08)  # 10 x 3 x 8 cm; the camera is on its -y side
# A 640 x 480 camera: at 60 degrees a coarser one samples a top only every few cells.
VGA = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)


def _floor_behind_reference(height, known, cam_uv, floor_m, max_steps):
    """Cell by cell, in plain Python: walk away from the camera to the first seen cell."""
    rows, cols = height.shape
    backed = np.zeros((rows, cols), dtype=bool)
    beyond = np.zeros((rows, cols), dtype=np.float32)
    for i in range(rows):
        for j in range(cols):
            du, dv = j - cam_uv[0], i - cam_uv[1]
            dist = math.hypot(du, dv)
            if known[i, j] or dist < 1.0:
                continue
            for s in range(1, max_steps + 1):
                a = math.floor(i + dv / dist * s + 0.5)
                b = math.floor(j + du / dist * s + 0.5)
                if not (0 <= a < rows and 0 <= b < cols):
                    break
                if known[a, b]:
                    backed[i, j] = height[a, b] <= floor_m
                    beyond[i, j] = height[a, b] if backed[i, j] else 0.0
                    break
    return backed, beyond


def test_a_shadow_on_the_floor_is_backed_and_one_on_an_object_is_not():
    """One row, the camera over cell 0: a 10 cm block at 5-9, a shadow at 10-14, then the
    floor (2 mm) in row 0, and a 4 cm object in row 1; row 2's shadow runs off the grid."""
    height = np.zeros((3, 20), dtype=np.float32)
    known = np.ones((3, 20), dtype=bool)
    height[:, 5:10] = 0.1
    known[:, 10:15] = False
    height[0, 15:] = 0.002
    height[1, 15:] = 0.04
    known[2, 10:] = False
    for row in range(3):  # a camera straight along each row, far to its left
        backed, beyond = floor_behind(height[row : row + 1], known[row : row + 1],
                                      (-100.0, 0.0, 1.0), 0.008, 50)  # fmt: skip
        expect = [True, False, False][row]
        np.testing.assert_array_equal(backed[0, 10:15], expect)
        assert not backed[0, known[row]].any()
        np.testing.assert_allclose(beyond[0, 10:15], 0.002 if expect else 0.0)
    # Further than the walk may go: not backed.
    far, _ = floor_behind(height[:1], known[:1], (-100.0, 0.0, 1.0), 0.008, 3)
    np.testing.assert_array_equal(far[0, 10:15], [False, False, True, True, True])


@given(st.integers(0, 10_000))
def test_floor_behind_matches_its_reference(seed):
    rng = np.random.default_rng(seed)
    height = rng.choice([0.0, 0.003, 0.02, 0.06], size=(14, 17)).astype(np.float32)
    known = rng.random((14, 17)) > 0.4
    cam = (float(rng.uniform(-20, 37)), float(rng.uniform(-20, 34)), 0.7)
    fast = floor_behind(height, known, cam, 0.008, 12)
    slow = _floor_behind_reference(height, known, cam[:2], 0.008, 12)
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[1], slow[1])


@given(st.integers(0, 10_000), st.integers(0, 3))
def test_away_from_standing_matches_a_dilation(seed, near):
    """The kernel against its plain reference: backed cells off a square dilation of
    the seen cells above the floor and the unseen cells not backed."""
    rng = np.random.default_rng(seed)
    known = rng.random((15, 18)) > 0.5
    height = rng.choice([0.0, 0.003, 0.02], size=known.shape).astype(np.float32)
    backed = ~known & (rng.random(known.shape) > 0.3)
    stands = (known & (height > 0.008)) | (~known & ~backed)
    kernel = np.ones((2 * near + 1, 2 * near + 1), np.uint8)
    grown = cv2.dilate(stands.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT,
                       borderValue=0).astype(bool)  # fmt: skip
    got = _away_from_standing(backed, height, known, 0.008, near)
    np.testing.assert_array_equal(got, backed & ~grown)


def test_finger_pixels_are_the_samples_the_selection_tested():
    """A bar on a table, seen orthographically at 400 px/m. Raising any one pixel that
    ``finger_pixels`` names to the bar's top turns a valid candidate into a finger
    collision; a pixel a few samples beyond the fingers' outer faces changes nothing."""
    depth = np.full((60, 80), 1.0, dtype=np.float32)
    region = np.zeros((60, 80), dtype=bool)
    region[10:50, 37:43] = True
    depth[region] = 0.93
    intr = Intrinsics(500.0, 500.0, 39.5, 29.5, 80, 60)
    centres = np.array([[40.0, 30.0], [39.0, 22.0], [41.0, 35.0]])
    angles = np.array([0.0, 0.3, -0.2])
    kwargs = dict(region=region, intrinsics=intr, centroid_uv=(39.5, 29.5), px_per_m=400.0)

    def reason(level, i):
        c = evaluate_candidates(centres[i : i + 1], angles[i : i + 1], depth=level, **kwargs)
        return REASONS[int(c.reason[0])]

    cands = evaluate_candidates(centres, angles, depth=depth, **kwargs)
    assert cands.valid.all()
    gripper = DetectorConfig().gripper
    selection = DetectorConfig().selection
    for i in range(len(centres)):
        rows, cols = finger_pixels(cands, i, gripper, selection, depth.shape)
        assert len(rows) > 50 and not region[rows, cols].any()
        for r, c in zip(rows, cols):
            raised = depth.copy()
            raised[r, c] = 0.93
            assert reason(raised, i) == "finger_collision", (i, r, c)
        # Beyond the outer faces, on both sides: untouched by the fingers.
        finger_px = (selection.finger_margin_m + gripper.finger_thickness_m) * 400.0
        outer = (cands.run_lo_px[i] - finger_px - 3, cands.run_hi_px[i] + finger_px + 3)
        for t in outer:
            u, v = cands.centres_uv[i] + t * np.array([math.cos(angles[i]), math.sin(angles[i])])
            raised = depth.copy()
            raised[int(round(v)), int(round(u))] = 0.93
            assert reason(raised, i) == "", (i, t)


def _fingers_hit(g, boxes, config):
    """The boxes that a grasp's two fingers would enter on their way down: each finger a
    box of the finger's thickness and width just outside the opening, from the grasp
    point down by the grasp depth (sampled on a 5 x 5 x 5 grid)."""
    gripper = config.gripper
    closing = np.array([math.cos(g.yaw_base_rad), math.sin(g.yaw_base_rad), 0.0])
    across = np.array([-closing[1], closing[0], 0.0])
    hits = set()
    for side in (-1, 1):
        for t in np.linspace(g.opening_m / 2, g.opening_m / 2 + gripper.finger_thickness_m, 5):
            for s in np.linspace(-gripper.finger_width_m / 2, gripper.finger_width_m / 2, 5):
                for z in np.linspace(-g.grasp_depth_m, 0.0, 5):
                    q = g.position_base_m + side * t * closing + s * across + [0, 0, z]
                    for k, b in enumerate(boxes):
                        if b[0] < q[0] < b[1] and b[2] < q[1] < b[3] and b[4] < q[2] < b[5]:
                            hits.add(k)
    return hits


def _every_grasp(det, config, pose):
    return [
        g
        for k in range(len(det.objects))
        for g in grasps_of(det, k, config=config, cam_to_base=pose)
    ]


@pytest.mark.parametrize("tilt_deg", [30.0, 45.0, 60.0])
def test_a_finger_goes_down_into_the_shadow_behind_a_box(tilt_deg):
    """An 8 cm box alone on the table: its shadow runs into the seen table, so a grasp
    across its 3 cm side, with one finger in the shadow, is found and says it relies on
    unseen space. Solid shadows refuse every grasp (the line of sight stands above the
    fingertips all over the shadow's near part)."""
    pose = look_down(math.radians(tilt_deg))
    depth = render([TABLE, TALL], pose, VGA)
    config = DetectorConfig()
    det = detect(depth, VGA, cam_to_base=pose, config=config)
    g = det.best
    assert g is not None and g.relies_on_unseen
    assert abs(math.sin(g.yaw_base_rad)) > 0.9  # closing across the 3 cm side
    assert g.to_dict()["relies_on_unseen"] is True
    for grasp in _every_grasp(det, config, pose):
        assert _fingers_hit(grasp, [TALL], config) == set()
    solid = DetectorConfig().with_options(plan__shadows="solid")
    assert detect(depth, VGA, cam_to_base=pose, config=solid).best is None
    straight = detect(render([TABLE, TALL], look_down(), VGA), VGA, cam_to_base=look_down()).best
    assert straight is not None and not straight.relies_on_unseen


@pytest.mark.parametrize(
    ("height_m", "gap_m", "tilt_deg"),
    [(0.03, 0.005, 45.0), (0.03, 0.02, 30.0), (0.03, 0.02, 45.0), (0.05, 0.005, 30.0),
     (0.05, 0.01, 45.0), (0.05, 0.005, 60.0), (0.05, 0.02, 60.0)],
)  # fmt: skip
def test_no_grasp_enters_a_box_hidden_in_the_shadow_but_seen_beyond_it(height_m, gap_m, tilt_deg):
    """A second box behind the tall one, ``gap_m`` away: its near part lies in the tall
    box's shadow, its far part is seen. No grasp of any object puts a finger into it."""
    hidden = (-0.04, 0.04, 0.015 + gap_m, 0.095 + gap_m, 0.0, height_m)
    pose = look_down(math.radians(tilt_deg))
    depth = render([TABLE, TALL, hidden], pose, VGA)
    assert (np.abs(depth - render([TABLE, TALL], pose, VGA)) > 1e-6).any()  # partly seen
    config = DetectorConfig()
    det = detect(depth, VGA, cam_to_base=pose, config=config)
    grasps = _every_grasp(det, config, pose)
    assert grasps  # the free ones are found: each of these scenes has some
    for g in grasps:
        assert _fingers_hit(g, [TALL, hidden], config) == set()


def test_a_box_wholly_in_the_shadow_is_unseen_and_its_grasps_say_so():
    """At 60 degrees a 6 cm box 5 mm behind the 8 cm one is hidden from every pixel: the
    shadow ends on the table, so the fingers may go there; every grasp that would hit
    the hidden box reports that it relies on unseen space."""
    hidden = (-0.04, 0.04, 0.02, 0.045, 0.0, 0.06)
    pose = look_down(math.radians(60.0))
    depth = render([TABLE, TALL, hidden], pose, VGA)
    np.testing.assert_array_equal(depth, render([TABLE, TALL], pose, VGA))  # wholly hidden
    config = DetectorConfig()
    grasps = _every_grasp(detect(depth, VGA, cam_to_base=pose, config=config), config, pose)
    hitting = [g for g in grasps if 1 in _fingers_hit(g, [TALL, hidden], config)]
    assert hitting and all(g.relies_on_unseen for g in hitting)
