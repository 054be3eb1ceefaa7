"""Thin objects (2-8 mm: a pen, a card): the thin footprint and the grasp down to the
support.

Hand-made height maps for the footprint; a 5 mm box ray-cast on a table
(``test_plan.render``) for the grasp.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from skelgrasp import DetectorConfig, Intrinsics, detect
from skelgrasp.scene.heightmap import HeightMap
from test_plan import TABLE, look_down, render

VGA = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
PEN = (-0.06, 0.06, -0.01, 0.01, 0.0, 0.005)  # 12 x 2 cm, 5 mm high


def _heightmap(height: np.ndarray, workspace: np.ndarray | None = None) -> HeightMap:
    """A height map of ``height`` (every cell known, background 0, 1 cm cells)."""
    shape = height.shape
    return HeightMap(
        height_m=height.astype(np.float32), known=np.ones(shape, bool),
        background_m=np.zeros(shape, np.float32), cell_m=0.01, x0_m=0.0, y1_m=0.0,
        source_px=np.zeros(shape, np.int64), border=np.zeros(shape, bool),
        workspace=np.ones(shape, bool) if workspace is None else workspace,
        z_limits_m=(-1.0, 1.0), sight_height_m=height.astype(np.float32),
        camera_cell=(0.0, 0.0, 1.0),
    )  # fmt: skip


def test_a_thin_part_joins_the_footprint_whole_and_a_rim_does_not():
    """Three parts on a 20 x 30 map: a 6 mm blob (thin), a 2 cm box with a 6 mm rim of
    fewer cells than the box (the box keeps its 8 mm footprint), and a 6 mm blob that
    the workspace's edge cuts (left out)."""
    h = np.zeros((20, 30))
    h[2:5, 2:8] = 0.006  # thin, whole: 18 cells
    h[9:16, 9:16] = 0.006  # the rim: 49 - 25 = 24 cells
    h[10:15, 10:15] = 0.02  # the box: 25 cells
    h[17:20, 24:28] = 0.006  # thin, at the map's (the workspace's) last rows
    hm = _heightmap(h)
    base = hm.footprint(0.008)
    np.testing.assert_array_equal(base, h > 0.008)
    got = hm.footprint(0.008, 0.004)
    expect = h > 0.008
    expect[2:5, 2:8] = True
    np.testing.assert_array_equal(got, expect)
    # A rim larger than its box: then the part is thin (a pen's clip), whole.
    h[6:18, 6:18] = np.where(h[6:18, 6:18] > 0.008, 0.02, 0.006)
    h[10:15, 10:15] = 0.006
    h[12, 12] = 0.02
    whole = _heightmap(h).footprint(0.008, 0.004)
    assert whole[6:18, 6:18].all()


def test_the_thin_threshold_rises_with_the_support_noise():
    """A 5 mm blob on a support with 0.2 mm of noise is found whole; with 2.5 mm of
    noise four times the noise is above the footprint's 8 mm, so there are no thin
    objects, and the footprint is the plain one."""
    rng = np.random.default_rng(0)
    h = np.zeros((60, 60))
    h[20:26, 20:40] = 0.005
    quiet = _heightmap(h + rng.normal(0, 0.0002, h.shape))
    noisy = _heightmap(h + rng.normal(0, 0.0025, h.shape))
    assert quiet.support_noise_m(0.008) == pytest.approx(0.0002, rel=0.2)
    assert noisy.support_noise_m(0.008) == pytest.approx(0.0025, rel=0.2)
    assert quiet.footprint(0.008, 0.004, 4.0)[20:26, 20:40].all()
    assert not quiet.footprint(0.008)[20:26, 20:40].any()
    np.testing.assert_array_equal(noisy.footprint(0.008, 0.004, 4.0), noisy.footprint(0.008))


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0])
def test_a_pen_is_grasped_with_the_fingers_down_to_the_table(tilt_deg):
    """A 5 mm pen alone on the table, 0.7 m from a VGA camera: with thin objects asked
    for it is found (under the footprint's 8 mm, over the thin 4 mm), and grasped
    across its 2 cm with the fingertips just above the table: a grasp depth of at
    least 2 mm and at most the pen's 5 mm."""
    pose = look_down(math.radians(tilt_deg))
    depth = render([TABLE, PEN], pose, VGA)
    thin = DetectorConfig().with_options(
        support__thin_height_m=0.004, selection__thin_clearance_m=0.002
    )
    det = detect(depth, VGA, cam_to_base=pose, config=thin)
    g = det.best
    assert g is not None
    np.testing.assert_allclose(g.position_base_m[:2], [0.0, 0.0], atol=0.03)
    assert g.position_base_m[2] == pytest.approx(0.005, abs=0.0015)
    assert abs(math.sin(g.yaw_base_rad)) > 0.95  # across the 2 cm side
    assert 0.002 <= g.grasp_depth_m <= 0.005
    # The fingertips stay above the table: the grasp point's height less the depth.
    assert g.position_base_m[2] - g.grasp_depth_m > 0.0
    assert detect(depth, VGA, cam_to_base=pose).best is None  # not found by default
    no_grasp = thin.with_options(selection__thin_clearance_m=None)
    refused = detect(depth, VGA, cam_to_base=pose, config=no_grasp)
    assert refused.best is None and "finger_collision" in refused.reason


def test_a_taller_object_keeps_its_grasp_depth():
    """A 3 cm box: the thin rules leave it as it was (the same grasps)."""
    box = (-0.05, 0.05, -0.015, 0.015, 0.0, 0.03)
    pose = look_down()
    depth = render([TABLE, box], pose, VGA)
    off = DetectorConfig().with_options(
        support__thin_height_m=None, selection__thin_clearance_m=None
    )
    got = [g.to_dict() for g in detect(depth, VGA, cam_to_base=pose).grasps]
    assert got == [g.to_dict() for g in detect(depth, VGA, cam_to_base=pose, config=off).grasps]
    assert got[0]["grasp_depth_m"] >= 0.01
