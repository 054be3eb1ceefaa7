"""Planning on the support: plane and frame, workspace, height map, poses, invariance.

The scenes are boxes ray-cast exactly from a camera at any pose (no noise), so the
support, the walls and the objects are known.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from skelgrasp import DetectorConfig, Intrinsics, detect
from skelgrasp.cli import main
from skelgrasp.config import BoundaryConfig, PlanConfig, SupportConfig, parse_workspace
from skelgrasp.core.camera import project_points
from skelgrasp.core.errors import InputError
from skelgrasp.core.masks import fill_holes
from skelgrasp.scene.bin_floor import (
    _BIN_CELL_M,
    _DIP_MAX_FRACTION,
    _WALL_MIN_M,
    _WALL_RING_M,
    _levels,
    _walls_around,
)
from skelgrasp.scene.heightmap import build_heightmap, hidden_heights
from skelgrasp.scene.plane import (
    _PATCH_CELL_M,
    _best_level,
    _frame_from_plane,
    _local_normals,
    _on_patch,
    _own_patch,
    _settled_refit,
    _surface_normal,
    _valid_samples,
)
from skelgrasp.scene.support import _below_the_support, _smooth_support, find_support
from skelgrasp.scene.workspace import _BIN_MAX_M
from skelgrasp.stages.boundary import (
    _disc_max_min,
    _provably_flat,
    _quiet_cells,
    boundary_score_heightmap,
    boundary_score_kdtree,
    flat_bound,
    flat_spread,
    heightmap_offsets,
    noise_bound,
    pruning_threshold,
)

INTR = Intrinsics(220.0, 220.0, 99.5, 74.5, 200, 150)


def _pixel_points(
    depth: np.ndarray, intrinsics: Intrinsics, rows: np.ndarray, cols: np.ndarray
) -> np.ndarray:
    """The reference deprojection: camera-frame points ``(N, 3)`` (float64) of the
    pixels ``(rows, cols)``."""
    z = depth[rows, cols].astype(np.float64)
    x = (cols - intrinsics.cx) / intrinsics.fx * z
    y = (rows - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=1)


TABLE = (-0.6, 0.6, -0.6, 0.6, -0.05, 0.0)  # a box: xmin, xmax, ymin, ymax, zmin, zmax


def look_down(tilt_rad: float = 0.0, distance_m: float = 0.7, target=(0.0, 0.0, 0.0)):
    """cam_to_world of a camera ``distance_m`` from ``target``, looking at it, tilted
    about the world x axis by ``tilt_rad`` from straight down."""
    down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # columns: cam x, y, z
    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    rot = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]]) @ down
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = np.asarray(target) - rot[:, 2] * distance_m
    return pose


def render(boxes, cam_to_world, intr: Intrinsics = INTR) -> np.ndarray:
    """Exact z-depth of axis-aligned boxes ``(xmin, xmax, ymin, ymax, zmin, zmax)``."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    rays_cam = np.stack(
        [(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], axis=-1
    ).reshape(-1, 3)
    rot, eye = cam_to_world[:3, :3], cam_to_world[:3, 3]
    dirs = rays_cam @ rot.T  # t along these is the z-depth
    best = np.full(len(dirs), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for box in boxes:
            lo = np.array(box[0::2]) - eye
            hi = np.array(box[1::2]) - eye
            t1, t2 = lo / dirs, hi / dirs
            near = np.nanmax(np.minimum(t1, t2), axis=1)
            far = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (near <= far) & (near > 0)
            best = np.where(hit & (near < best), near, best)
    depth = np.where(np.isfinite(best), best, 0.0)
    return depth.reshape(intr.height, intr.width).astype(np.float32)


def base_config(**plan) -> DetectorConfig:
    return DetectorConfig().with_options(**{f"plan__{k}": v for k, v in plan.items()})


BOX = (-0.05, 0.05, -0.015, 0.015, 0.0, 0.05)  # 10 x 3 x 5 cm at the centre
LOW = (-0.05, 0.05, -0.015, 0.015, 0.0, 0.02)  # 2 cm high: its shadows stay narrow


# --- support plane and frame ----------------------------------------------------------


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0, 30.0])
def test_plane_and_frame_of_a_tilted_camera(tilt_deg):
    pose = look_down(math.radians(tilt_deg))
    depth = render([TABLE, BOX], pose)
    sup = find_support(depth, INTR, SupportConfig(), PlanConfig())
    assert sup.model == "plane"
    up_cam = pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the table's normal, camera frame
    assert np.degrees(np.arccos(np.clip(sup.normal_cam @ up_cam, -1, 1))) < 0.1
    # The camera stands at its height above the table, over the frame's origin.
    cam = sup.camera_support_m
    np.testing.assert_allclose(cam, [0.0, 0.0, pose[2, 3]], atol=1e-4)
    rot = sup.cam_to_support[:3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    np.testing.assert_allclose(sup.cam_to_support @ sup.support_to_cam, np.eye(4), atol=1e-9)
    assert sup.inlier_fraction > 0.8


def test_given_support_from_cam_to_base_and_table_height():
    pose = look_down(math.radians(10))
    raised = np.array(TABLE) + [0, 0, 0, 0, 0.1, 0.1]  # the table top at z = 0.1
    depth = render([tuple(raised)], pose)
    sup = find_support(depth, INTR, SupportConfig(), PlanConfig(table_z_m=0.1), pose)
    assert sup.model == "given" and sup.inlier_fraction == pytest.approx(1.0)
    expected = np.eye(4)
    expected[2, 3] = -0.1
    np.testing.assert_allclose(sup.cam_to_support, expected @ pose)


def test_no_support_plane_is_an_error_that_suggests_cam_to_base():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 1.5, (INTR.height, INTR.width)).astype(np.float32)
    with pytest.raises(InputError, match=r"of \d+ fitted points.*--cam-to-base"):
        detect(depth, INTR)


# --- height map -------------------------------------------------------------------------


def test_heightmap_matches_a_brute_force_reprojection():
    pose = look_down(math.radians(20))
    depth = render([TABLE, BOX, (0.05, 0.09, 0.0, 0.05, 0.0, 0.08)], pose)
    cfg = DetectorConfig()
    sup = find_support(depth, INTR, cfg.support, cfg.plan)
    hm, sup = build_heightmap(depth, INTR, sup, cfg.plan, cfg.support, border_px=2)
    assert sup.model == "plane"
    top = {}
    rot, t = sup.cam_to_support[:3, :3], sup.cam_to_support[:3, 3]
    for r in range(INTR.height):
        for c in range(INTR.width):
            z = float(depth[r, c])
            p = rot @ [(c - INTR.cx) / INTR.fx * z, (r - INTR.cy) / INTR.fy * z, z] + t
            i = math.floor((hm.y1_m - p[1]) / hm.cell_m)
            j = math.floor((p[0] - hm.x0_m) / hm.cell_m)
            if 0 <= i < hm.shape[0] and 0 <= j < hm.shape[1]:
                top[i, j] = max(top.get((i, j), -np.inf), p[2])
    cells = np.array(list(top))
    direct = np.zeros(hm.shape, dtype=bool)
    direct[cells[:, 0], cells[:, 1]] = True
    # Every cell with a point is known with the highest of them; the other known cells
    # are pinholes filled from their neighbours.
    assert hm.known[direct].all()
    got = hm.height_m[cells[:, 0], cells[:, 1]]
    np.testing.assert_allclose(got, np.array(list(top.values())), atol=2e-6)
    # The camera's pixels are 3 mm apart here, the cells 2.5 mm: the gaps between them
    # are filled from the seen cells around, and hold no more than the highest of them.
    filled = hm.known & ~direct
    assert filled.any()
    for i, j in zip(*np.nonzero(filled)):
        ring = [top[c] for c in [(a, b) for a in range(i - 2, i + 3) for b in range(j - 2, j + 3)]
                if c in top]  # fmt: skip
        assert len(ring) >= 2 and hm.height_m[i, j] <= max(ring) + 2e-6


def test_hidden_height_of_a_shadow_follows_the_line_of_sight():
    """A 10 cm block beside an unknown strip, the camera 1 m up over cell (0, 0): a
    strip cell at horizontal fraction t towards the camera from the block hides up to
    (h - t H) / (1 - t)."""
    height = np.zeros((1, 40), dtype=np.float32)
    known = np.ones((1, 40), dtype=bool)
    height[0, 10:20] = 0.1
    known[0, 20:25] = False  # the shadow beyond the block, away from the camera
    hidden = hidden_heights(height, known, (0.0, 0.0, 1.0))
    for j in range(20, 25):
        t = (j - 19) / j  # the block's last cell (19) seen from cell j
        assert hidden[0, j] == pytest.approx((0.1 - t * 1.0) / (1 - t), abs=1e-6)
    np.testing.assert_array_equal(hidden[known], height[known])


@given(st.integers(0, 10_000))
def test_heightmap_score_matches_the_kdtree_reference(seed):
    rng = np.random.default_rng(seed)
    cell = 0.0023  # not commensurate with the radius: no neighbour exactly at r
    h = rng.normal(0, 0.002, (40, 50)).astype(np.float32)
    h[10:25, 12:30] += 0.04
    known = rng.random(h.shape) > 0.15
    score, count = boundary_score_heightmap(h, known, cell_m=cell)
    r, c = np.nonzero(known)
    pts = np.stack([c * cell, r * cell, h[r, c]], axis=1).astype(np.float64)
    # float32 arithmetic: a neighbour within 1e-6 relative of r may go either way.
    ref_score, low = boundary_score_kdtree(pts, radius_m=0.02 * (1 - 1e-6))
    _, high = boundary_score_kdtree(pts, radius_m=0.02 * (1 + 1e-6))
    got = count[r, c]
    assert ((got >= low) & (got <= high)).all()
    clear = low == high
    np.testing.assert_array_equal(got[clear], low[clear])
    np.testing.assert_allclose(score[r, c][clear], ref_score[clear], atol=2e-5)
    assert (score[~known] == 0).all()
    # Scattered cells (gathered neighbours) score exactly as in full rows (read as runs).
    sparse = rng.random(h.shape) > 0.7
    part, part_count = boundary_score_heightmap(h, known, cell_m=cell, wanted=sparse)
    np.testing.assert_array_equal(part[sparse], score[sparse])
    np.testing.assert_array_equal(part_count[sparse], count[sparse])
    assert (part[~sparse] == 0).all()


# --- workspace ----------------------------------------------------------------------------


def _objects_on(det):
    """Support-frame centroids (x, y) of the detected objects."""
    hm = det.heightmap
    return np.array([hm.cell_to_support(*obj.centroid_uv) for obj in det.objects])


@given(st.integers(0, 10_000), st.integers(1, 60), st.integers(1, 80), st.integers(1, 500))
def test_valid_samples_take_every_kth_valid_pixel_in_raster_order(seed, rows, cols, n):
    """Against a plain scan: every ``count // n``-th valid pixel of each centred region,
    and the samples' depths are the pixels' own."""
    rng = np.random.default_rng(seed)
    depth = np.where(rng.random((rows, cols)) < rng.uniform(0.0, 1.0), 0.0, 0.8)
    depth = depth.astype(np.float32)
    intr = Intrinsics(100.0, 100.0, cols / 2, rows / 2, cols, rows)
    regions = (0.6, 1.0, 0.7)
    for region, (points, idx) in zip(regions, _valid_samples(depth, intr, n, regions)):
        r0, c0 = int(rows * (1 - region) / 2), int(cols * (1 - region) / 2)
        rr, cc = np.nonzero(depth[r0 : rows - r0, c0 : cols - c0] > 0)
        flat = (rr + r0) * cols + (cc + c0)
        np.testing.assert_array_equal(idx, flat[:: max(1, len(flat) // n)])
        np.testing.assert_array_equal(points[:, 2], depth.reshape(-1)[idx])
        rows_px, cols_px = np.divmod(idx, cols)
        np.testing.assert_array_equal(points, _pixel_points(depth, intr, rows_px, cols_px))


def test_the_boundary_skips_its_proof_where_few_cells_are_open_or_the_support_is_rough():
    """On a 10 x 10 grid with a 3 x 3 window, 64 cells have their window seen and off
    the footprint (0.64 of the cells to score: the proof pays); a footprint over four
    columns leaves 32 (0.32: it does not), and so does nothing seen. Steps of 2 mm
    between neighbours (over half the flat bound's 3.5 mm spread) skip it too; steps
    of 1 mm do not."""
    config = BoundaryConfig()
    assert flat_spread(0.0025, config.radius_m, config.threshold) == pytest.approx(0.0035)
    flat = np.zeros((10, 10), dtype=np.float32)
    known = np.ones(flat.shape, dtype=bool)
    footprint = np.zeros_like(known)
    near = np.ones_like(known)
    window = np.ones((3, 3), np.uint8)

    def threshold(height, known, footprint):
        return pruning_threshold(height, known, footprint, near, window, config, 0.0025)

    assert threshold(flat, known, footprint) == config.threshold
    wide = footprint.copy()
    wide[:, :4] = True
    assert threshold(flat, known, wide) is None
    assert threshold(flat, ~known, footprint) is None
    stripes = (np.arange(10) % 2)[None, :].repeat(10, axis=0).astype(np.float32)
    assert threshold(0.002 * stripes, known, footprint) is None
    assert threshold(0.001 * stripes, known, footprint) == config.threshold


_BIN_TOP = 0.02  # the bin's floor is this thick
_BIN_WALLS = [
    (-0.17, -0.155, -0.13, 0.13, 0.0, 0.14),
    (0.155, 0.17, -0.13, 0.13, 0.0, 0.14),
    (-0.17, 0.17, -0.13, -0.115, 0.0, 0.14),
    (-0.17, 0.17, 0.115, 0.13, 0.0, 0.14),
]


def bin_scene() -> list[tuple[float, ...]]:
    """A bin with a 2 cm thick floor and 12 cm walls on a table that shows around it,
    and two boxes on its floor."""
    floor = (-0.17, 0.17, -0.13, 0.13, 0.0, _BIN_TOP)
    lift = np.array([0, 0, 0, 0, _BIN_TOP, _BIN_TOP])
    return [TABLE, floor, *_BIN_WALLS, tuple(np.array(LOW) + lift),
            tuple(np.array((0.06, 0.12, 0.03, 0.07, 0.0, 0.04)) + lift)]  # fmt: skip


def test_bin_walls_are_outside_the_workspace_and_grasps_are_inside():
    """The support is the bin's floor, the walls and the table are not in the
    workspace."""
    top, walls = _BIN_TOP, _BIN_WALLS
    boxes = bin_scene()
    pose = look_down(math.radians(8))
    det = detect(render(boxes, pose), INTR, cam_to_base=pose)
    assert det.support.model == "plane"
    assert abs(det.support.offset_m) == pytest.approx(pose[2, 3] - top, abs=1e-3)
    hm = det.heightmap
    world_to_support = det.support.cam_to_support @ np.linalg.inv(pose)
    for wall in walls:  # wall centres: not in the workspace
        centre = np.array([(wall[0] + wall[1]) / 2, (wall[2] + wall[3]) / 2, top, 1.0])
        u, v = hm.support_to_cell((world_to_support @ centre)[:2])
        assert not hm.workspace[int(round(v)), int(round(u))]
    u, v = hm.support_to_cell((world_to_support @ [0.0, -0.07, top, 1.0])[:2])
    assert hm.workspace[int(round(v)), int(round(u))]
    assert len(det.grasps) == 2  # the two boxes, and nothing on the walls
    for g in det.grasps:
        x, y = g.position_base_m[:2]
        assert abs(x) < 0.15 and abs(y) < 0.11


def test_only_cells_near_the_objects_are_scored_and_the_grasps_are_those_of_all(
    monkeypatch,
):
    """In the bin, the walls' and the floor's cells farther than the score's radius from
    every object score 0, the objects' own boundary is there, and the grasps are those
    found when every cell is scored."""
    pose = look_down(math.radians(8))
    depth = render(bin_scene(), pose)
    det = detect(depth, INTR, cam_to_base=pose)
    hm, cell = det.heightmap, det.heightmap.cell_m
    reach = math.ceil(DetectorConfig().boundary.radius_m / cell)
    objects = hm.known & (hm.height_m > 0.01) & hm.workspace
    far = cv2.distanceTransform((~objects).astype(np.uint8), cv2.DIST_C, 3) > reach
    assert far.any() and not det.boundary_score[far].any()
    # The walls stand higher than anything in the bin; scored, their rims are boundary.
    walls = hm.known & (hm.height_m > 0.1)
    assert walls.any() and not det.boundary[walls].any()
    assert det.boundary[~far].sum() > 100  # the two boxes' outlines
    every_cell = lambda fp, kernel: np.ones(fp.shape, dtype=bool)  # noqa: E731
    monkeypatch.setattr("skelgrasp.stages.boundary.cells_near_objects", every_cell)
    every = detect(depth, INTR, cam_to_base=pose)
    assert every.boundary[walls].any()
    assert [g.to_dict() for g in every.grasps] == [g.to_dict() for g in det.grasps]


def test_a_table_with_nothing_on_it_has_no_boundary_and_no_grasp():
    pose = look_down(math.radians(5))
    det = detect(render([TABLE], pose), INTR)
    assert not det.boundary.any() and not det.grasps
    assert det.reason == "nothing stands above the support in the workspace"


def test_table_edge_with_the_floor_beyond_gives_objects_on_the_table_only():
    table = (-0.6, 0.12, -0.6, 0.6, -0.05, 0.0)  # the edge at x = 0.12
    floor = (-2.0, 2.0, -2.0, 2.0, -0.75, -0.7)
    on_floor = (0.2, 0.26, -0.03, 0.03, -0.7, -0.64)  # a box on the floor, beyond the edge
    pose = look_down(math.radians(20))
    det = detect(render([table, floor, LOW, on_floor], pose), INTR, cam_to_base=pose)
    assert det.support.model == "plane" and len(det.grasps) == 1
    np.testing.assert_allclose(det.grasps[0].position_base_m[:2], [0, 0], atol=0.01)
    hm = det.heightmap
    world_to_support = det.support.cam_to_support @ np.linalg.inv(pose)
    beyond = world_to_support @ [0.2, 0.0, -0.7, 1.0]
    u, v = hm.support_to_cell(beyond[:2])
    inside = 0 <= int(round(v)) < hm.shape[0] and 0 <= int(round(u)) < hm.shape[1]
    assert not inside or not hm.workspace[int(round(v)), int(round(u))]


def test_smooth_support_follows_a_table_that_curls_up_to_its_edge():
    """A curved table rises 25 mm over the last 10 cm to its edge; beyond a strip the
    camera did not see, a lower surface (the table's edge face) lies 40 mm below it,
    within the plane's band. The smooth support must not be pulled down by that lower
    piece: the rise is support, not an object, while a 20 mm box on the table stays one.
    """
    rows, cols, cell = 120, 200, 0.0025
    col = np.arange(cols, dtype=np.float32)
    edge = 160  # the table's last column
    rise = np.clip((col - (edge - 40)) / 40, 0, 1) ** 2 * 0.025
    height = np.repeat(rise[None, :], rows, axis=0).astype(np.float32)
    known = np.ones((rows, cols), dtype=bool)
    known[:, edge + 1 : edge + 13] = False  # not seen: the gap beyond the edge
    height[:, edge + 13 :] = -0.04  # the edge face, lower than the table
    height[50:70, 40:60] = 0.02  # a box on the flat part
    surface = _smooth_support(height, known, PlanConfig(cell_m=cell))
    table = known & (col[None, :] <= edge)
    table[50:70, 40:60] = False
    assert np.max(np.abs(height - surface)[table]) < 0.004
    assert np.min((height - surface)[50:70, 40:60]) > 0.015


def test_below_the_support_marks_lower_pieces_only():
    big = np.float32(1e3)
    coarse = np.zeros((6, 9), dtype=np.float32)  # the support, the largest piece
    coarse[:, 5] = big  # not seen
    coarse[:, 6:] = -0.04  # a lower piece beyond the gap
    coarse[1:3, 1:3] = 0.03  # an object: higher, so kept
    coarse[4, 3] = -0.002  # noise within the step: part of the support
    # The window reaches the support from two of the piece's three columns: most of it.
    kernel = np.ones((7, 7), np.uint8)
    expected = np.zeros(coarse.shape, dtype=bool)
    expected[:, 6:] = True
    np.testing.assert_array_equal(_below_the_support(coarse, big, kernel), expected)


def test_a_block_cut_by_the_image_border_is_not_an_object():
    pose = look_down()
    # The view reaches about +-0.32 m in x at 0.7 m: the "robot" stands across that edge.
    robot = (0.27, 0.5, -0.05, 0.05, 0.0, 0.3)
    det = detect(render([TABLE, LOW, robot], pose), INTR, cam_to_base=pose)
    assert len(det.grasps) == 1
    np.testing.assert_allclose(det.grasps[0].position_base_m[:2], [0, 0], atol=0.01)
    assert all(np.abs(_objects_on(det)[:, 0]) < 0.1)


def test_workspace_box_mask_and_their_errors(tmp_path, capsys):
    import cv2

    pose = look_down()
    other = (0.12, 0.17, -0.02, 0.03, 0.0, 0.04)
    depth = render([TABLE, BOX, other], pose)
    assert len(detect(depth, INTR, cam_to_base=pose).grasps) == 2
    box_cfg = base_config(workspace_box=parse_workspace("0.08,0.25,-0.1,0.1,-0.05,0.2"))
    det = detect(depth, INTR, config=box_cfg, cam_to_base=pose)
    assert len(det.grasps) == 1 and det.grasps[0].position_base_m[0] > 0.1
    # A mask over the right half of the image (base +x = image +u here).
    mask = np.zeros(depth.shape, dtype=np.uint8)
    mask[:, 130:] = 255
    det = detect(depth, INTR, cam_to_base=pose, workspace_mask=mask)
    assert len(det.grasps) == 1 and det.grasps[0].position_base_m[0] > 0.1
    # Bad boxes and masks are one-line errors through the CLI.
    np.save(tmp_path / "d.npy", depth)
    (tmp_path / "cam.json").write_text(json.dumps(INTR.to_dict()))
    args = [
        "detect",
        "--depth",
        str(tmp_path / "d.npy"),
        "--intrinsics",
        str(tmp_path / "cam.json"),
    ]
    for bad in ("1,2,3", "0,1,0,1,0,x", "0.2,0.1,0,1,0,1"):
        assert main([*args, "--workspace", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: workspace"), err
    cv2.imwrite(str(tmp_path / "m.png"), np.zeros((10, 10), np.uint8))
    assert main([*args, "--workspace-mask", str(tmp_path / "m.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mask" in err[0] and "10x10" in err[0]


def test_a_workspace_with_no_point_gives_no_grasp_with_a_reason():
    pose = look_down()
    depth = render([TABLE, BOX], pose)
    far = base_config(workspace_box=(5.0, 6.0, 5.0, 6.0, -1.0, 1.0))
    det = detect(depth, INTR, config=far, cam_to_base=pose)
    assert det.grasps == () and det.reason == "the workspace holds no valid point"


# --- grasp poses --------------------------------------------------------------------------


def test_grasp_pose_round_trip_cell_camera_base():
    pose = look_down(math.radians(15))
    det = detect(render([TABLE, BOX], pose), INTR, cam_to_base=pose)
    g = det.best
    sup, hm = det.support, det.heightmap
    obj = det.objects[g.object_id]
    k = int(obj.candidates.ranking()[0])
    cell = obj.candidates.centres_uv[k]
    # cell -> support -> camera -> base ...
    xy = hm.cell_to_support(*cell)
    np.testing.assert_allclose(g.position_support_m[:2], xy, atol=1e-9)
    pose_support = sup.cam_to_support @ g.pose_cam
    np.testing.assert_allclose(pose_support[:3, 3], g.position_support_m, atol=1e-9)
    np.testing.assert_allclose(pose_support[:3, 2], [0, 0, -1], atol=1e-9)  # down the normal
    np.testing.assert_allclose(g.pose_base, pose @ g.pose_cam, atol=1e-12)
    # ... and back: base -> camera -> support -> cell.
    back = sup.cam_to_support @ np.linalg.inv(pose) @ g.pose_base
    np.testing.assert_allclose(hm.support_to_cell(back[:2, 3]), cell, atol=1e-9)
    # The image pixel is the camera position's projection.
    uv = project_points(g.position_cam_m[None], INTR)[0]
    np.testing.assert_allclose(uv, [g.u_px, g.v_px], atol=1e-9)
    # The 10 x 3 cm box is grasped at its centre, across its 3 cm side, at its top.
    np.testing.assert_allclose(g.position_base_m, [0, 0, 0.05], atol=0.005)
    assert abs(math.sin(g.yaw_base_rad)) > 0.99
    assert g.opening_m == pytest.approx(0.03 + 2 * 0.01, abs=0.006)


@pytest.mark.parametrize("tilt_deg", [10.0, 25.0])
def test_tilting_the_camera_leaves_the_base_frame_grasp_in_place(tilt_deg):
    """A 2 cm high box: its occlusion shadow (unknown, so occupied up to the line of
    sight) stays narrower than the finger margin at these tilts."""
    level = detect(render([TABLE, LOW], look_down()), INTR, cam_to_base=look_down()).best
    pose = look_down(math.radians(tilt_deg))
    tilted = detect(render([TABLE, LOW], pose), INTR, cam_to_base=pose).best
    cell = DetectorConfig().plan.cell_m
    assert np.linalg.norm(tilted.position_base_m - level.position_base_m) <= 1.5 * cell
    dyaw = (tilted.yaw_base_rad - level.yaw_base_rad + math.pi / 2) % math.pi - math.pi / 2
    assert abs(dyaw) < math.radians(3)
    np.testing.assert_allclose(tilted.approach_base, [0, 0, -1], atol=1e-3)


def test_a_wide_box_top_is_not_taken_for_a_bin_floor():
    """A 20 x 20 cm box, 3 cm high: a second plane parallel to the table, but with the
    lower table around it, not walls. The support stays the table."""
    pose = look_down()
    det = detect(render([TABLE, (-0.1, 0.1, -0.1, 0.1, 0.0, 0.03)], pose), INTR, cam_to_base=pose)
    assert not det.support.walled
    assert abs(det.support.offset_m) == pytest.approx(0.7, abs=1e-3)
    walled = detect(render([TABLE, (-0.17, 0.17, -0.13, 0.13, 0.0, 0.02),
                            (-0.17, -0.155, -0.13, 0.13, 0.0, 0.14)] + [
        (0.155, 0.17, -0.13, 0.13, 0.0, 0.14), (-0.17, 0.17, -0.13, -0.115, 0.0, 0.14),
        (-0.17, 0.17, 0.115, 0.13, 0.0, 0.14)], pose), INTR, cam_to_base=pose)  # fmt: skip
    assert walled.support.walled and walled.support.model == "plane"


BIN_WALLS = [  # 12 cm walls of a 31 x 23 cm bin at the origin
    (-0.17, -0.155, -0.13, 0.13, 0.0, 0.12),
    (0.155, 0.17, -0.13, 0.13, 0.0, 0.12),
    (-0.17, 0.17, -0.13, -0.115, 0.0, 0.12),
    (-0.17, 0.17, 0.115, 0.13, 0.0, 0.12),
]


@pytest.mark.parametrize("seed", range(6))
def test_a_noisy_bin_floor_a_centimetre_above_the_table_is_the_support(seed):
    """A bin whose floor stands 1 cm above the table, five boxes on it, seen through
    Kinect-like noise and 2 mm depth steps. A plane bridging the two surfaces, or one
    tilted by the table's noise tails, would lose the walls; the support is the floor."""
    rng = np.random.default_rng(seed)
    boxes = [TABLE, (-0.17, 0.17, -0.13, 0.13, 0.0, 0.01), *BIN_WALLS]
    for _ in range(5):
        x, y, h = rng.uniform(-0.11, 0.11), rng.uniform(-0.08, 0.08), rng.uniform(0.02, 0.06)
        boxes.append((x - 0.04, x + 0.04, y - 0.03, y + 0.03, 0.01, 0.01 + h))
    pose = look_down(distance_m=0.8)
    depth = render(boxes, pose)
    noisy = depth + rng.normal(0.0, 0.0015, depth.shape)
    noisy = np.where(depth > 0, np.round(noisy / 0.002) * 0.002, 0.0).astype(np.float32)
    support = detect(noisy, INTR, cam_to_base=pose).support
    assert support.walled and support.model == "plane"
    assert abs(support.offset_m) == pytest.approx(0.79, abs=1.5e-3)
    assert math.degrees(math.acos(-support.normal_cam[2])) < 0.3


def test_floor_levels_come_lowest_first_and_need_their_share():
    """Heights in three tight clusters (2 mm bins at a 4 mm band): 30 at 1 cm, 200 at
    3 cm, 10 at 5 cm. With 20 needed, the levels are 1 cm and then 3 cm, each the mean
    of its cluster; the 5 cm cluster is too small."""
    heights = np.concatenate([np.full(30, 0.0101), np.full(200, 0.0302), np.full(10, 0.0499)])
    levels = _levels(heights, 0.004, 20)
    np.testing.assert_allclose(levels, [0.0101, 0.0302], atol=1e-9)
    assert _levels(heights, 0.004, 31) == pytest.approx([0.0302])


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0])
@pytest.mark.parametrize("noisy", [False, True])
def test_a_flat_box_covering_most_of_a_bin_floor_is_not_the_support(tilt_deg, noisy):
    """A 24 x 16 cm box, 3 cm high, on a bin's floor, with two blocks on it: the floor
    shows only in a 3.5 cm ring along the walls, and the box's top holds more points
    than the floor. The support is the floor, the lowest level inside the walls, not
    the most populated one (which the box's top also is, with walls around it)."""
    margin = 0.035
    floor = (-0.17, 0.17, -0.13, 0.13, 0.0, 0.01)
    box = (-0.155 + margin, 0.155 - margin, -0.115 + margin, 0.115 - margin, 0.01, 0.04)
    blocks = [(-0.10, -0.04, -0.05, 0.03, 0.04, 0.09), (0.05, 0.11, 0.0, 0.06, 0.04, 0.07)]
    pose = look_down(math.radians(tilt_deg))
    depth = render([TABLE, floor, *BIN_WALLS, box, *blocks], pose)
    if noisy:
        rng = np.random.default_rng(0)
        noise = rng.normal(0.0, 0.0015, depth.shape)
        depth = np.where(depth > 0, np.round((depth + noise) / 0.002) * 0.002, 0.0)
    support = detect(depth.astype(np.float32), INTR).support
    camera_above_floor = 0.7 * math.cos(math.radians(tilt_deg)) - 0.01
    assert support.walled
    assert abs(support.offset_m) == pytest.approx(camera_above_floor, abs=2e-3)


def test_a_block_against_a_bin_wall_is_grasped_along_the_wall():
    """A 4 x 4 cm block touching a bin's wall: its skeleton closes towards the wall,
    where a finger cannot go; the fallback's orientations close along the wall."""
    floor = (-0.17, 0.17, -0.13, 0.13, 0.0, 0.01)
    block = (-0.155, -0.115, -0.02, 0.02, 0.01, 0.06)
    pose = look_down()
    depth = render([TABLE, floor, *BIN_WALLS, block], pose)
    config = DetectorConfig().with_options(
        gripper__palm_width_m=0.03, candidates__with_principal_axis=False
    )
    det = detect(depth, INTR, cam_to_base=pose, config=config)
    assert len(det.grasps) == 1
    grasp = det.grasps[0]
    np.testing.assert_allclose(grasp.position_base_m[:2], [-0.135, 0.0], atol=0.008)
    assert abs(math.cos(grasp.yaw_base_rad)) < math.sin(math.radians(3))  # along y
    without = config.with_options(candidates__every_angle_fallback=False)
    assert detect(depth, INTR, cam_to_base=pose, config=without).grasps == ()


def test_walls_around_a_floor_but_not_around_a_surface_that_dips_inside_it():
    """Points in the camera frame of a camera 0.8 m above a floor (normal towards the
    camera): a 30 x 20 cm floor with 10 cm walls standing 2 cm outside it is walled. A
    surface that dips 2 cm below the plane in the middle of its outline (as a curved
    table that the plane crosses in a ring or a band) is not, with the same walls."""
    grid = np.mgrid[-0.15:0.15:0.005, -0.10:0.10:0.005].reshape(2, -1).T
    floor = np.column_stack([grid, np.zeros(len(grid))])
    ring = np.mgrid[-0.2:0.2:0.005, -0.15:0.15:0.005].reshape(2, -1).T
    outside = (np.abs(ring[:, 0]) > 0.17) | (np.abs(ring[:, 1]) > 0.12)
    walls = np.column_stack([ring[outside], np.full(outside.sum(), 0.10)])
    to_cam = lambda pts: np.column_stack([pts[:, 0], -pts[:, 1], 0.8 - pts[:, 2]])  # noqa: E731
    normal, offset = np.array([0.0, 0.0, -1.0]), 0.8
    assert _walls_around(to_cam(np.vstack([floor, walls])), normal, offset, 0.004)
    dipped = floor.copy()
    middle = (np.abs(dipped[:, 0]) < 0.06) & (np.abs(dipped[:, 1]) < 0.05)
    dipped[middle, 2] = -0.02  # 20 % of the outline
    assert not _walls_around(to_cam(np.vstack([dipped, walls])), normal, offset, 0.004)


def test_best_level_takes_the_most_populated_of_two_parallel_planes():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, (500, 2))
    z = np.where(np.arange(500) < 300, 0.80, 0.79)  # 300 on the table, 200 a cm above
    points = np.column_stack([xy, z])
    normal = np.array([0.0, 0.0, -1.0])
    offset, inliers = _best_level(points, normal, SupportConfig())
    assert offset == pytest.approx(0.80, abs=1e-12)
    np.testing.assert_array_equal(inliers, np.arange(500) < 300)
    offset, inliers = _best_level(points[300:], normal, SupportConfig())
    assert offset == pytest.approx(0.79, abs=1e-12) and inliers.all()


@pytest.mark.parametrize("tilt_deg", [0.0, 10.0, 25.0])
def test_surface_normal_of_an_exact_plane_is_its_normal(tilt_deg):
    pose = look_down(math.radians(tilt_deg))
    depth = render([TABLE], pose)
    pixels = np.flatnonzero(depth > 0)[::97]
    true = -pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # world z up, in the camera frame
    true = true if true[2] < 0 else -true
    start = true + [0.0, 0.03, 0.0]  # a fit's normal, a couple of degrees off
    start /= np.linalg.norm(start)
    np.testing.assert_allclose(_surface_normal(depth, INTR, pixels, start), true, atol=1e-4)


def _stereo_steps(
    depth: np.ndarray, focal_px: float = 525.0, baseline_m: float = 0.075, step_px: float = 0.125
) -> np.ndarray:
    """``depth`` as a stereo camera reports it: disparity rounded to ``step_px``."""
    with np.errstate(divide="ignore"):
        disparity = np.round(focal_px * baseline_m / depth / step_px) * step_px
        stepped = focal_px * baseline_m / disparity
    return np.where(depth > 0, stepped, 0.0).astype(np.float32)


@pytest.mark.parametrize("tilt_deg", [0.0, 10.0, 20.0, 30.0])
def test_a_tote_beside_the_bin_leaves_the_bin_floor_the_support(tilt_deg):
    """A bin with a 1 cm floor and a second, empty bin (the tote) 15 cm beside it, its
    floor at the same height, seen through a stereo camera's depth steps from 0.8 m,
    tilted towards the tote. One hull over both floors would hold the table between
    them (no walls: "dips"); the bin's own floor, in the middle of the view, has walls
    all round. The depth steps tilt the floor's local normals by a few degrees (their
    median followed the steps' treads), which looked like a plane bridging two levels:
    a walled plane is not tested for that."""
    intr = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    tote = [tuple(np.array(b) + [0.49, 0.49, 0, 0, 0, 0]) for b in
            [(-0.17, 0.17, -0.13, 0.13, 0.0, 0.01), *BIN_WALLS]]  # fmt: skip
    boxes = [TABLE, (-0.17, 0.17, -0.13, 0.13, 0.0, 0.01), *BIN_WALLS, *tote, BOX]
    pose = look_down(0.0, distance_m=0.8)
    c, s = math.cos(math.radians(tilt_deg)), math.sin(math.radians(tilt_deg))
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # about world y: towards +x
    pose[:3, :3] = turn @ pose[:3, :3]
    pose[:3, 3] = -pose[:3, 2] * 0.8
    depth = _stereo_steps(render(boxes, pose, intr))
    support = detect(depth, intr, cam_to_base=pose).support
    assert support.walled and support.model == "plane"
    floor_below_camera = pose[2, 3] - 0.01
    assert abs(support.offset_m) == pytest.approx(floor_below_camera, abs=3e-3)


def test_a_floor_refit_settles_off_the_table_it_started_on():
    """A bin's floor (30 x 30 cm, 1 cm up) and a 5 cm ring of table seen around it (the
    walls hide the rest), on a 5 mm grid 0.8 m below the camera. A plane through the
    floor's left edge, tilted 1.2 degrees, holds the floor's left part and the table's
    ring on the right; settled, the refit is the floor."""
    x, y = np.meshgrid(np.arange(-0.2, 0.2, 0.005), np.arange(-0.2, 0.2, 0.005))
    floor = (np.abs(x) < 0.15) & (np.abs(y) < 0.15)
    z = 0.8 - np.where(floor, 0.01, 0.0)  # depth: the camera looks straight down
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    tilt = math.radians(1.2)
    normal = np.array([-math.sin(tilt), 0.0, -math.cos(tilt)])
    offset = -float(normal @ [-0.15, 0.0, 0.79])
    on = np.abs(points @ normal + offset) <= 0.004
    keep = _own_patch(points, normal, offset, on)[1]
    n, d, on, own = _settled_refit(points, normal, (offset, on), SupportConfig(), keep)
    assert math.degrees(math.acos(-n[2])) < 0.01 and d == pytest.approx(0.79, abs=1e-4)
    np.testing.assert_array_equal(on, floor.ravel())
    assert floor.ravel()[own].all()


def test_on_patch_drops_inliers_where_most_points_are_not():
    # Cell (0, 0): four inliers. Cell (1, 0): one inlier of four (a noise tail).
    local = np.array(
        [[0.001, 0.001, 0], [0.01, 0.01, 0], [0.02, 0.02, 0], [0.005, 0.02, 0],
         [0.04, 0.001, 0], [0.045, 0.01, 0], [0.05, 0.02, 0], [0.055, 0.005, 0]]
    )  # fmt: skip
    on = np.array([True, True, True, True, True, False, False, False])
    np.testing.assert_array_equal(_on_patch(local, on), [True, True, True, True] + [False] * 4)
    half = np.array([True, True, True, True, True, True, False, False])  # 2 of 4: kept
    np.testing.assert_array_equal(_on_patch(local, half), half)


def _on_patch_reference(local, on, cell):
    """The patch test in NumPy: cells by floor division from the lowest x and y."""
    cx = np.floor((local[:, 0] - local[:, 0].min()) / cell).astype(np.int64)
    cy = np.floor((local[:, 1] - local[:, 1].min()) / cell).astype(np.int64)
    key = cx * (int(cy.max()) + 1) + cy
    count = np.bincount(key)
    inliers = np.bincount(key[on], minlength=len(count))
    return on & (2 * inliers[key] >= count[key])


def _walls_around_reference(sample, normal, offset, inlier_m):
    """The wall test in NumPy, step by step as :func:`_walls_around` documents it."""
    frame = _frame_from_plane(normal, offset)
    local = sample @ frame[:3, :3].T + frame[:3, 3]
    on = np.abs(local[:, 2]) <= inlier_m
    if on.sum() >= 3:
        on = _on_patch_reference(local, on, _PATCH_CELL_M)
    if on.sum() < 3:
        return False
    lo = local[on, :2].min(axis=0) - 2 * _WALL_RING_M
    if np.any(local[on, :2].max(axis=0) - lo > _BIN_MAX_M):
        return False
    near = np.all(np.abs(local[:, :2] - lo) < 2 * _BIN_MAX_M, axis=1)
    local, on = local[near], on[near]
    cx = np.floor((local[:, 0] - lo[0]) / _BIN_CELL_M).astype(np.int64)
    cy = np.floor((local[:, 1] - lo[1]) / _BIN_CELL_M).astype(np.int64)
    pad = int(4 * _WALL_RING_M / _BIN_CELL_M)
    hull = np.zeros((int(cy[on].max()) + 1 + pad, int(cx[on].max()) + 1 + pad), np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(np.column_stack([cx[on], cy[on]]).astype(np.int32)), 1)
    k = int(round(_WALL_RING_M / _BIN_CELL_M))
    grown = cv2.dilate(hull, np.ones((2 * k + 1, 2 * k + 1), np.uint8))
    inside = (cx >= 0) & (cy >= 0) & (cx < hull.shape[1]) & (cy < hull.shape[0])
    ci, cj = np.where(inside, cy, 0), np.where(inside, cx, 0)
    in_hull = inside & (hull[ci, cj] > 0)
    ring = inside & (grown[ci, cj] > 0) & ~in_hull
    if in_hull.any() and np.mean(local[in_hull, 2] < -2 * inlier_m) > _DIP_MAX_FRACTION:
        return False
    offsets = local[ring, :2] - local[on, :2].mean(axis=0)
    sector = ((np.arctan2(offsets[:, 1], offsets[:, 0]) + np.pi) / (2 * np.pi) * 8).astype(int)
    walled = np.zeros(8, dtype=bool)
    walled[np.clip(sector[local[ring, 2] > _WALL_MIN_M], 0, 7)] = True
    return int(walled.sum()) >= 6


@given(st.integers(0, 10_000), st.integers(3, 400), st.floats(0.005, 0.2))
def test_on_patch_equals_its_numpy_reference(seed, n, spread):
    rng = np.random.default_rng(seed)
    local = rng.uniform(-spread, spread, (n, 3))
    on = rng.random(n) < rng.uniform(0.2, 1.0)
    np.testing.assert_array_equal(
        _on_patch(local, on), _on_patch_reference(local, on, _PATCH_CELL_M) if on.sum() >= 3 else on
    )


@given(st.integers(0, 10_000), st.integers(0, 255), st.floats(0.0, 0.3))
def test_walls_around_equals_its_numpy_reference(seed, sides, dip_share):
    """Noisy floors (a tilted camera 0.7-0.9 m away) with walls on any subset of their
    eight sides, some with a dip inside the outline: the same answer as the reference,
    never walled with walls on two sectors or a dip over a fifth of the floor, walled with
    walls all around and no dip."""
    rng = np.random.default_rng(seed)
    half = rng.uniform(0.1, 0.3, 2)
    floor = rng.uniform(-half, half, (1500, 2))
    floor_z = rng.normal(0.0, 0.001, len(floor))
    dipped = np.abs(floor[:, 0]) < dip_share * half[0]
    floor_z[dipped] -= 0.02
    ring = rng.uniform(-half - 0.04, half + 0.04, (3000, 2))
    ring = ring[np.any(np.abs(ring) > half + 0.015, axis=1)]
    sector = ((np.arctan2(ring[:, 1], ring[:, 0]) + np.pi) / (2 * np.pi) * 8).astype(int) % 8
    standing = (sides >> sector) & 1 == 1
    ring_z = np.where(standing, 0.1, rng.normal(0.0, 0.001, len(ring)))
    support = np.vstack([np.column_stack([floor, floor_z]), np.column_stack([ring, ring_z])])
    pose = look_down(rng.uniform(0.0, 0.3), distance_m=rng.uniform(0.7, 0.9))
    sample = (support - pose[:3, 3]) @ pose[:3, :3]  # world points in the camera frame
    normal = pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the floor's, towards the camera
    offset = float(pose[2, 3])  # normal . p + offset = 0 on the floor (world z = 0)
    got = _walls_around(sample, normal, offset, 0.004)
    assert got == _walls_around_reference(sample, normal, offset, 0.004)
    if dip_share >= 0.2 or bin(sides).count("1") <= 2:
        assert not got  # a dip over a fifth of the floor; walls on a quarter of the sides
    elif dip_share == 0.0 and sides == 255:
        assert got


def _local_normals_reference(depth, pixels, s, intr, normal, min_dot):
    """The local normals of the surface-normal test in NumPy (dot products written out,
    as the kernel adds them)."""
    h, w = depth.shape
    rows, cols = np.divmod(pixels, w)
    ok = (rows >= s) & (rows < h - s) & (cols >= s) & (cols < w - s)
    rows, cols = rows[ok], cols[ok]
    du = _pixel_points(depth, intr, rows, cols + s) - _pixel_points(depth, intr, rows, cols - s)
    dv = _pixel_points(depth, intr, rows + s, cols) - _pixel_points(depth, intr, rows - s, cols)
    local = np.cross(du, dv)
    valid = (
        (depth[rows, cols + s] > 0) & (depth[rows, cols - s] > 0)
        & (depth[rows + s, cols] > 0) & (depth[rows - s, cols] > 0)
    )  # fmt: skip
    norm = np.linalg.norm(local, axis=1)
    valid &= norm > 0
    local = local[valid] / norm[valid, None]
    dot = lambda a: a[:, 0] * normal[0] + a[:, 1] * normal[1] + a[:, 2] * normal[2]  # noqa: E731
    local *= np.where(dot(local) < 0, -1.0, 1.0)[:, None]
    return local[dot(local) >= min_dot]


@given(st.integers(0, 10_000), st.floats(0.0, 0.6))
def test_local_normals_equal_their_numpy_reference(seed, invalid_share):
    """Random depth (bumps and invalid pixels) at random pixels, the border included:
    the kernel's normals are the NumPy composition's, bit for bit."""
    rng = np.random.default_rng(seed)
    depth = (0.8 + 0.02 * rng.standard_normal((40, 50))).astype(np.float32)
    depth[rng.random(depth.shape) < invalid_share] = 0
    intr = Intrinsics(60.0, 60.0, 24.5, 19.5, 50, 40)
    pixels = rng.integers(0, depth.size, 300)
    normal = np.array([0.0, 0.0, -1.0])
    got = _local_normals(depth, pixels, 3, intr.fx, intr.fy, intr.cx, intr.cy, normal, 0.5)
    want = _local_normals_reference(depth, pixels, 3, intr, normal, 0.5)
    np.testing.assert_array_equal(got, want)


@given(st.integers(0, 10_000), st.floats(0.0005, 0.0035))
def test_flat_bound_holds_and_skipping_flat_cells_keeps_every_label(seed, spread):
    """Patches whose heights stay within the spread score below the bound; with the
    threshold given, the skipped cells change no label."""
    rng = np.random.default_rng(seed)
    cell = 0.0025
    h = rng.uniform(-spread / 2, spread / 2, (34, 34)).astype(np.float32)
    known = np.ones(h.shape, dtype=bool)
    score, _ = boundary_score_heightmap(h, known, cell_m=cell)
    assert score[8:-8, 8:-8].max() <= flat_bound(cell, 0.02, spread) + 1e-5
    h[12:22, 10:30] += 0.03  # a box, and some unseen cells
    known[5, 5:9] = False
    full, _ = boundary_score_heightmap(h, known, cell_m=cell)
    fast, _ = boundary_score_heightmap(h, known, cell_m=cell, threshold=0.35)
    np.testing.assert_array_equal(fast > 0.35, full > 0.35)
    computed = fast > 0
    np.testing.assert_array_equal(fast[computed], full[computed])


@given(st.integers(0, 10_000), st.floats(0.0003, 0.003), st.integers(0, 6))
def test_noise_bound_holds_and_skipping_noisy_flat_cells_keeps_every_label(seed, sigma, spikes):
    """Gaussian height noise with a few spikes (dropout-like outliers): every fully seen
    cell scores below the noise bound of its own largest step and sum of squared steps,
    and skipping the cells the bound clears changes no label."""
    rng = np.random.default_rng(seed)
    cell = 0.0025
    h = rng.normal(0.0, sigma, (36, 36)).astype(np.float32)
    h[rng.integers(0, 36, spikes), rng.integers(0, 36, spikes)] += np.float32(0.008)
    known = np.ones(h.shape, dtype=bool)
    score, _ = boundary_score_heightmap(h, known, cell_m=cell)
    off_r, off_c = heightmap_offsets(cell, 0.02)
    for i, j in [(8, 8), (17, 20), (27, 27), (12, 25)]:
        dz = h[i + off_r, j + off_c].astype(np.float64) - h[i, j]
        bound = noise_bound(cell, 0.02, np.abs(dz).max(), np.sum(dz**2))
        assert score[i, j] <= bound + 1e-6
    h[12:22, 10:30] += 0.03  # a box, and some unseen cells
    known[5, 5:9] = False
    full, _ = boundary_score_heightmap(h, known, cell_m=cell)
    fast, _ = boundary_score_heightmap(h, known, cell_m=cell, threshold=0.35)
    np.testing.assert_array_equal(fast > 0.35, full > 0.35)
    computed = fast > 0
    np.testing.assert_array_equal(fast[computed], full[computed])


def _disc_max_min_reference(h, known, disc):
    """The disc's rounded-out highest and lowest heights in NumPy, as float32 arrays."""
    step = 1e-4
    base = float(h[known].min())
    top = min(float(h[known].max()) - base, 6.5)
    q = (np.clip(h - base, 0.0, top) / step).astype(np.float64)
    up = np.where(known, np.ceil(q), 0).astype(np.uint16)
    down = np.where(known, np.floor(q), 65535).astype(np.uint16)
    hi = cv2.dilate(up, disc).astype(np.float32) * np.float32(step) + np.float32(base)
    lo = cv2.erode(down, disc).astype(np.float32) * np.float32(step) + np.float32(base)
    return hi + np.float32(step), lo - np.float32(step)


@given(st.integers(0, 10_000), st.floats(0.001, 8.0), st.floats(0.0, 0.9))
def test_disc_max_min_equals_its_numpy_reference_and_bounds_the_disc(seed, span, unknown):
    """Random heights over up to 8 m (beyond the 6.5 m that 16 bits hold) with unknown
    cells: the kernels' result is NumPy's bit for bit, and within 6.5 m of the lowest
    it bounds the disc's known heights from outside, within three steps."""
    rng = np.random.default_rng(seed)
    h = (rng.random((23, 19)) * span - span / 2).astype(np.float32)
    known = rng.random(h.shape) >= unknown
    known[0, 0] = True
    off_r, off_c = heightmap_offsets(0.0025, 0.01)
    disc = np.zeros((9, 9), dtype=np.uint8)
    disc[off_r + 4, off_c + 4] = 1
    disc[4, 4] = 1
    hi, lo = _disc_max_min(h, known, disc)
    want_hi, want_lo = _disc_max_min_reference(h, known, disc)
    np.testing.assert_array_equal(hi, want_hi)
    np.testing.assert_array_equal(lo, want_lo)
    base = h[known].min()
    for i, j in [(11, 9), (4, 4), (18, 14)]:
        r, c = i + off_r, j + off_c
        inside = (r >= 0) & (r < h.shape[0]) & (c >= 0) & (c < h.shape[1])
        r, c = np.append(r[inside], i), np.append(c[inside], j)
        seen = h[r, c][known[r, c]]
        if len(seen) and seen.max() - base <= 6.4:
            assert seen.max() <= hi[i, j] <= seen.max() + 3e-4
            assert seen.min() - 3e-4 <= lo[i, j] <= seen.min()


def test_noise_bound_clears_a_noisy_table_that_the_flat_bound_cannot():
    """2 mm noise: steps beyond the flat bound's spread everywhere, yet the noise bound
    proves most cells below the threshold."""
    rng = np.random.default_rng(0)
    h = rng.normal(0.0, 0.001, (60, 60)).astype(np.float32)
    known = np.ones(h.shape, dtype=bool)
    off_r, off_c = heightmap_offsets(0.0025, 0.02)
    clear = _provably_flat(h, known, off_r, off_c, 8, 0.0025, 0.02, 0.35)
    inner = clear[8:-8, 8:-8]
    assert inner.mean() > 0.9
    spread = np.ptp(h[0:17, 0:17])
    assert flat_bound(0.0025, 0.02, float(spread)) > 0.35  # the flat bound fails here


@given(st.integers(0, 10_000), st.integers(1, 30), st.integers(1, 30), st.floats(0.2, 0.5))
def test_quiet_cells_kernel_matches_the_noise_bound_of_direct_sums(seed, rows, cols, limit):
    """The kernel's prefix-sum disc statistics and bound against :func:`noise_bound` of
    the plainly summed squared steps, on every candidate cell."""
    rng = np.random.default_rng(seed)
    cell, radius = 0.0025, 0.02
    h = rng.normal(0.0, rng.uniform(0.0002, 0.004), (rows, cols))
    off_r, off_c = heightmap_offsets(cell, radius)
    disc = np.zeros((17, 17), dtype=np.int64)
    disc[off_r + 8, off_c + 8] = 1
    disc[8, 8] = 1
    step = rng.uniform(0.0, 0.01, (rows, cols))
    candidate = rng.random((rows, cols)) < 0.7
    flat2 = np.sort((off_r * cell) ** 2 + (off_c * cell) ** 2)
    got = _quiet_cells(h, candidate, step, disc.sum(axis=1) // 2, flat2, radius,
                       float(np.sum(1.0 / flat2)), limit)  # fmt: skip
    padded = np.pad(h, 8)  # beyond the grid: 0
    sum_sq = np.array([[np.sum((padded[i + 8 + off_r, j + 8 + off_c] - h[i, j]) ** 2)
                        for j in range(cols)] for i in range(rows)])  # fmt: skip
    bound = noise_bound(cell, radius, step, sum_sq)
    clear = np.abs(bound - limit) > 1e-9  # not on the edge of rounding
    np.testing.assert_array_equal(got[clear], (candidate & (bound < limit))[clear])


@given(st.integers(0, 10_000), st.floats(0.05, 0.95))
def test_fill_holes_matches_scipy(seed, density):
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    mask = rng.random((int(rng.integers(1, 40)), int(rng.integers(1, 40)))) < density
    np.testing.assert_array_equal(fill_holes(mask), ndimage.binary_fill_holes(mask))


@given(st.integers(0, 10_000), st.integers(0, 12))
def test_label_boxes_match_scipy_find_objects(seed, n):
    from scipy import ndimage

    from skelgrasp.stages.loops import label_boxes

    rng = np.random.default_rng(seed)
    labels = rng.integers(0, n + 1, (int(rng.integers(1, 30)), int(rng.integers(1, 30))))
    labels[rng.random(labels.shape) < 0.6] = 0  # some labels go missing
    assert label_boxes(labels.astype(np.int32)) == ndimage.find_objects(labels)


def test_the_depth_image_path_does_not_import_scipy():
    import subprocess
    import sys

    code = (
        "import sys, numpy as np, skelgrasp\n"
        "from skelgrasp.synthetic import demo_scene\n"
        "s = demo_scene(0)\n"
        "skelgrasp.detect(s.depth, s.intrinsics)\n"
        "print(sorted(m for m in sys.modules if m.startswith(('scipy.ndimage', 'scipy.spatial'))))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@given(st.integers(0, 10_000))
def test_growing_cores_takes_the_nearest_core_within_reach(seed):
    """Every footprint cell within 3 cells of a core takes a core at the least distance
    (the Euclidean distance transform's), the others stay 0, cores keep their labels."""
    from scipy import ndimage

    from skelgrasp.stages.loops import _grow_to_nearest

    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(5, 30)), int(rng.integers(5, 30)))
    labels = np.zeros(shape, dtype=np.int32)
    for k in range(1, int(rng.integers(1, 5)) + 1):
        r, c = rng.integers(0, shape[0]), rng.integers(0, shape[1])
        labels[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2] = k
    footprint = (rng.random(shape) < 0.8) | (labels > 0)
    grown = _grow_to_nearest(labels, footprint, 3)
    dist = ndimage.distance_transform_edt(labels == 0)
    np.testing.assert_array_equal(grown[labels > 0], labels[labels > 0])
    assert not grown[~footprint].any()
    assert not grown[footprint & (dist > 3)].any()
    for i, j in zip(*np.nonzero(footprint & (labels == 0) & (dist <= 3))):
        rr, cc = np.nonzero(labels == grown[i, j])
        assert np.min(np.hypot(rr - i, cc - j)) == pytest.approx(dist[i, j])


def test_a_cell_finer_than_half_a_millimetre_is_a_clean_error():
    with pytest.raises(InputError, match="cell_m must be at least"):
        PlanConfig(cell_m=5e-324)
    assert PlanConfig(cell_m=0.0005).cell_m == 0.0005
