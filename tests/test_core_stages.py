"""Per-stage tests on tiny hand-made inputs with exact expectations."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from skelgrasp import Intrinsics
from skelgrasp.config import CandidateConfig, CleanupConfig, GripperConfig, SelectionConfig
from skelgrasp.core.columns import column_max, column_mean, column_min
from skelgrasp.core.masks import component_areas
from skelgrasp.result import rectangle_corners
from skelgrasp.stages.boundary import boundary_score
from skelgrasp.stages.candidates import (
    _local_moments,
    _local_moments_reference,
    _paper_scalar,
    line_angle_paper,
    line_angle_tls,
    pca_candidates,
    principal_axis,
    skeleton_candidates,
    tls_scalar,
    wrap_angle,
    wrap_scalar,
)
from skelgrasp.stages.cleanup import clean_boundary
from skelgrasp.stages.regions import loop_region, region_centroid
from skelgrasp.stages.selection import (
    REASONS,
    _palm_blocked,
    _palm_blocked_reference,
    evaluate_candidates,
)
from skelgrasp.stages.skeleton import morphological_skeleton, prune_spurs, skeletonize, thin


def test_boundary_ring_of_disc_on_plane():
    # 100x100 camera 1 m above a plane; a disc of radius 3 cm, 5 cm tall, in the middle.
    intr = Intrinsics(600.0, 600.0, 49.5, 49.5, 100, 100)
    v, u = np.mgrid[0:100, 0:100]
    x = (u - 49.5) / 600.0
    y = (v - 49.5) / 600.0
    # Top of the disc at z = 0.95; a ray hits it when its xy at z = 0.95 is inside.
    on_top = np.hypot(x * 0.95, y * 0.95) <= 0.03
    depth = np.where(on_top, 0.95, 1.0).astype(np.float32)
    score, count = boundary_score(depth, intr, radius_m=0.02)
    boundary = score > 0.35
    rho = np.hypot(x, y) * depth  # radial distance on the surface, metres
    assert count.min() > 0
    # Every boundary point lies within the radius of the disc's edge, or of the image
    # border (beyond which no neighbour exists).
    border_m = np.minimum.reduce([u, v, 99 - u, 99 - v]) / 600.0 * depth
    near_edge = np.abs(rho - 0.03) <= 0.02
    assert np.all(near_edge[boundary] | (border_m[boundary] <= 0.02))
    # The ring is closed: every 10-degree sector has boundary points near the edge.
    ring = boundary & near_edge
    sectors = np.floor((np.arctan2(y, x)[ring] + np.pi) / (np.pi / 18)).astype(int)
    assert set(sectors % 36) == set(range(36))
    # The middle of the disc and the plane away from it and the border are interior.
    assert not boundary[49, 49]
    assert not boundary[(rho > 0.055) & (border_m > 0.021)].any()


def test_cleanup_removes_small_components_only():
    mask = np.zeros((20, 20), dtype=bool)
    mask[2, 2] = True  # a noise dot
    mask[10, 3:18] = True  # a 15-pixel edge
    out = clean_boundary(mask, CleanupConfig(min_component_px=5))
    assert not out[2, 2] and out[10, 3:18].all() and out.sum() == 15
    same = clean_boundary(mask, CleanupConfig(enabled=False))
    np.testing.assert_array_equal(same, mask)


def _l_shape(thick: int = 7) -> np.ndarray:
    region = np.zeros((60, 60), dtype=bool)
    region[10:50, 10 : 10 + thick] = True  # vertical arm
    region[50 - thick : 50, 10:50] = True  # horizontal arm
    return region


def _zhang_suen_reference(img: np.ndarray) -> np.ndarray:
    """Zhang-Suen written from the 1984 paper, plainly, for comparison."""
    out = img.astype(np.uint8).copy()
    out = np.pad(out, 1)
    changed = True
    while changed:
        changed = False
        for step in (0, 1):
            marks = []
            for r in range(1, out.shape[0] - 1):
                for c in range(1, out.shape[1] - 1):
                    if not out[r, c]:
                        continue
                    p = [out[r - 1, c], out[r - 1, c + 1], out[r, c + 1],
                         out[r + 1, c + 1], out[r + 1, c], out[r + 1, c - 1],
                         out[r, c - 1], out[r - 1, c - 1]]  # fmt: skip
                    b = sum(p)
                    a = sum(p[i] == 0 and p[(i + 1) % 8] == 1 for i in range(8))
                    p2, p4, p6, p8 = p[0], p[2], p[4], p[6]
                    if step == 0:
                        ok = p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
                    else:
                        ok = p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0
                    if 2 <= b <= 6 and a == 1 and ok:
                        marks.append((r, c))
            for r, c in marks:
                out[r, c] = 0
            changed |= bool(marks)
    return out[1:-1, 1:-1].astype(bool)


def test_skeleton_of_l_shape():
    region = _l_shape(7)
    skel = thin(region)
    assert (skel <= region).all()
    n, _ = cv2.connectedComponents(skel.astype(np.uint8), connectivity=8)
    assert n == 2  # background + one connected skeleton
    # No 2x2 block: one pixel wide.
    blocks = skel[:-1, :-1] & skel[1:, :-1] & skel[:-1, 1:] & skel[1:, 1:]
    assert not blocks.any()
    # The centre lines of both arms, away from the ends and the corner.
    assert skel[18:38, 13].all()
    assert skel[46, 22:42].all()
    np.testing.assert_array_equal(skel, _zhang_suen_reference(region))
    morph = morphological_skeleton(region)
    assert (morph <= region).all() and morph[18:38, 13].all()


@pytest.mark.parametrize("seed", range(4))
def test_thinning_matches_reference_on_random_blobs(seed):
    rng = np.random.default_rng(seed)
    blob = cv2.GaussianBlur(rng.random((40, 50)), (0, 0), 3) > 0.5
    np.testing.assert_array_equal(thin(blob), _zhang_suen_reference(blob))


def _line_image(angle_rad: float, n: int = 15) -> np.ndarray:
    img = np.zeros((61, 61), dtype=bool)
    t = np.arange(-n, n + 1)
    img[np.rint(30 + t * math.sin(angle_rad)).astype(int),
        np.rint(30 + t * math.cos(angle_rad)).astype(int)] = True  # fmt: skip
    return img


@pytest.mark.parametrize("deg", [0, 10, 30, 45, 60, 80, 90, 100, 135, 170])
def test_tls_angle_of_lines(deg):
    phi = math.radians(deg)
    centres, angles = skeleton_candidates(_line_image(phi), CandidateConfig(fit_radius_px=10))
    middle = np.argmin(np.hypot(centres[:, 0] - 30, centres[:, 1] - 30))
    expected = float(wrap_angle(phi + math.pi / 2))
    diff = float(wrap_angle(angles[middle] - expected))
    assert abs(diff) < math.radians(1.0)


def test_paper_eq10_is_wrong_off_axis_and_undefined_on_horizontal():
    # A 30-degree line of 31 pixels: the literal formula drifts to ~45 degrees.
    t = np.arange(-15, 16, dtype=np.float64)
    u, v = t * math.cos(math.radians(30)), t * math.sin(math.radians(30))
    suu, svv, suv = (np.array([x]) for x in ((u - u.mean()) @ (u - u.mean()),
                                              (v - v.mean()) @ (v - v.mean()),
                                              (u - u.mean()) @ (v - v.mean())))  # fmt: skip
    assert abs(math.degrees(line_angle_tls(suu, svv, suv)[0]) - 30) < 1e-6
    assert abs(math.degrees(line_angle_paper(suu, svv, suv)[0]) - 30) > 10
    # A horizontal line: sigma_rc = 0 and sigma_r = 0, so eq. (10) is 0 / 0.
    assert np.isnan(line_angle_paper(np.array([10.0]), np.array([0.0]), np.array([0.0])))[0]


def test_local_moments_match_pairwise_reference():
    rng = np.random.default_rng(3)
    skel = rng.random((30, 40)) > 0.85
    rows, cols = np.nonzero(skel)
    fast = _local_moments(skel, 6.5)
    slow = _local_moments_reference(np.stack([cols, rows], axis=1), 6.5)
    for a, b in zip(fast, slow):
        np.testing.assert_allclose(a, b, atol=1e-9)


@pytest.mark.parametrize("angle", [-1.5, -0.3, 0.0, 0.7, 1.2])
def test_rectangle_round_trip(angle):
    corners = rectangle_corners(40.0, 25.0, angle, 30.0, 8.0)
    centre = corners.mean(axis=0)
    edge = corners[1] - corners[0]
    np.testing.assert_allclose(centre, [40.0, 25.0], atol=1e-12)
    assert math.isclose(np.linalg.norm(edge), 30.0)
    assert math.isclose(np.linalg.norm(corners[2] - corners[1]), 8.0)
    assert math.isclose(float(wrap_angle(math.atan2(edge[1], edge[0]))), angle, abs_tol=1e-12)


def test_region_fill_methods_on_square_loop():
    depth = np.ones((40, 40), dtype=np.float32)
    side = np.arange(10, 30)
    loop = np.concatenate([
        np.stack([np.full(20, 10), side], 1), np.stack([side, np.full(20, 29)], 1),
        np.stack([np.full(20, 29), side[::-1]], 1), np.stack([side[::-1], np.full(20, 10)], 1),
    ])  # fmt: skip
    from skelgrasp.config import RegionConfig

    enclosed = loop_region(loop, depth, RegionConfig(method="enclosed"))
    flood = loop_region(loop, depth, RegionConfig(method="flood"))
    expected = np.zeros_like(enclosed)
    expected[10:30, 10:30] = True
    np.testing.assert_array_equal(enclosed, expected)
    np.testing.assert_array_equal(flood, expected)
    assert region_centroid(expected) == (19.5, 19.5)


class TestSelection:
    """A bar 10 cm tall, 8 px wide and 57 px (10.3 cm) long, on a table 1 m away;
    fx = fy = 500."""

    intr = Intrinsics(500.0, 500.0, 39.5, 29.5, 80, 60)

    def scene(self, neighbour_depth: float | None = None, cols: slice = slice(50, 54)):
        depth = np.full((60, 80), 1.0, dtype=np.float32)
        region = np.zeros((60, 80), dtype=bool)
        region[2:59, 36:44] = True
        depth[region] = 0.9
        if neighbour_depth is not None:
            depth[20:40, cols] = neighbour_depth
        return region, depth

    def evaluate(self, angles, neighbour_depth=None, cols=slice(50, 54), **selection):
        region, depth = self.scene(neighbour_depth, cols)
        n = len(angles)
        return evaluate_candidates(
            np.tile([40.0, 30.0], (n, 1)), np.asarray(angles, dtype=float), region=region,
            depth=depth, intrinsics=self.intr, centroid_uv=region_centroid(region),
            gripper=GripperConfig(), config=SelectionConfig(**selection),
        )  # fmt: skip

    def test_across_the_bar_is_valid_and_needs_its_width(self):
        c = self.evaluate([0.0])
        assert REASONS[c.reason[0]] == ""
        # Run from col 36 to 43 (7 px between first and last) plus two 1 cm margins.
        margin_px = 0.01 * 500 / 0.9
        assert math.isclose(c.opening_px[0], 7 + 2 * margin_px, rel_tol=1e-6)  # float32 z
        assert math.isclose(c.opening_m[0], (7 + 2 * margin_px) * 0.9 / 500, rel_tol=1e-6)
        assert math.isclose(c.length_px[0], 0.10 * 500 / 0.9, rel_tol=1e-6)
        assert math.isclose(c.breadth_px[0], 0.025 * 500 / 0.9, rel_tol=1e-6)
        np.testing.assert_allclose(c.centres_uv[0], [39.5, 30.0])  # re-centred on the run
        assert math.isclose(c.surface_depth_m[0], 0.9, rel_tol=1e-6)

    def test_along_the_bar_is_too_wide(self):
        # 56 px between the run's ends plus two margins exceed the 55.6 px opening.
        c = self.evaluate([math.pi / 2])
        assert REASONS[c.reason[0]] == "object_wider_than_opening"

    def test_close_neighbour_blocks_a_finger(self):
        assert REASONS[self.evaluate([0.0], neighbour_depth=0.92).reason[0]] == "finger_collision"
        # 5 cm below the bar's top leaves room for the fingers.
        assert REASONS[self.evaluate([0.0], neighbour_depth=0.95).reason[0]] == ""

    def test_paper_placement_checks_the_full_opening(self):
        # Fingers at the full opening sit 21-28 px from the centre: they pass over a
        # neighbour 10-14 px away, which blocks an adaptive finger, and hit one 22-26 px away.
        near, far = slice(50, 54), slice(62, 66)
        paper = dict(finger_placement="max_opening", clearance_reference="centroid")
        assert REASONS[self.evaluate([0.0], 0.92, near, **paper).reason[0]] == ""
        assert REASONS[self.evaluate([0.0], 0.92, far, **paper).reason[0]] == "finger_collision"
        assert REASONS[self.evaluate([0.0], 0.92, far).reason[0]] == ""
        # The hand must open as far as the fingers were tested: the full opening.
        c = self.evaluate([0.0], **paper)
        assert math.isclose(c.opening_px[0], c.length_px[0])
        assert math.isclose(c.opening_m[0], 0.10, rel_tol=1e-6)

    def test_low_object_needs_the_adaptive_clearance(self):
        region, depth = self.scene()
        depth[region] = 0.985  # a 1.5 cm tall bar
        kwargs = dict(region=region, depth=depth, intrinsics=self.intr,
                      centroid_uv=region_centroid(region), gripper=GripperConfig())  # fmt: skip
        centre = np.array([[40.0, 30.0]])
        ours = evaluate_candidates(centre, np.zeros(1), config=SelectionConfig(), **kwargs)
        assert REASONS[ours.reason[0]] == ""
        assert math.isclose(ours.grasp_depth_m[0], 0.015 - 0.005, rel_tol=1e-5)
        fixed = SelectionConfig(min_finger_clearance_m=0.03)
        paper = evaluate_candidates(centre, np.zeros(1), config=fixed, **kwargs)
        assert REASONS[paper.reason[0]] == "finger_collision"

    def test_a_wall_under_the_hand_body_blocks_it(self):
        # Fingertips 3 cm below the bar's top (z 0.93), the palm 6 cm above them (0.87);
        # the palm reaches 0.07 m = 38.9 px along the closing line, past the fingers
        # (at most 55 px), to the wall at cols 62-65.
        far = slice(62, 66)
        assert REASONS[self.evaluate([0.0], 0.86, far).reason[0]] == "palm_collision"
        assert REASONS[self.evaluate([0.0], 0.88, far).reason[0]] == ""  # below the palm
        assert REASONS[self.evaluate([0.0], 0.86, far, palm_check=False).reason[0]] == ""
        # Across the closing line the palm reaches 0.025 m = 13.9 px. The bar itself rises
        # to 14 cm on rows 20-39: a grasp on row 5 is clear of that part, one on row 12
        # (rows 5-19 between its fingers) would hit it with the palm.
        region, depth = self.scene()
        depth[20:40, 36:44] = 0.86
        c = evaluate_candidates(
            np.array([[40.0, 5.0], [40.0, 12.0]]), np.zeros(2), region=region, depth=depth,
            intrinsics=self.intr, centroid_uv=region_centroid(region), gripper=GripperConfig(),
        )  # fmt: skip
        assert [REASONS[r] for r in c.reason] == ["", "palm_collision"]

    def test_degenerate_fit_and_ranking(self):
        c = self.evaluate([np.nan, 0.0, 0.0])
        assert REASONS[c.reason[0]] == "degenerate_fit"
        assert c.ranking().tolist() == [1, 2]


@pytest.mark.parametrize("placement", ["adaptive", "max_opening"])
@pytest.mark.parametrize("reference_point", ["surface", "centroid"])
def test_selection_kernel_matches_numpy_reference(demo, demo_detection_camera, placement,
                                                  reference_point):  # fmt: skip
    config = SelectionConfig(finger_placement=placement, clearance_reference=reference_point)
    n_valid = 0
    for obj in demo_detection_camera.objects[:4]:
        rng = np.random.default_rng(obj.object_id)
        rows, cols = np.nonzero(obj.region)
        pick = rng.choice(len(rows), size=min(60, len(rows)), replace=False)
        centres = np.stack([cols[pick], rows[pick]], axis=1) + rng.uniform(
            -0.5, 0.5, (len(pick), 2)
        )
        angles = rng.uniform(-np.pi / 2, np.pi / 2, len(pick))
        angles[0] = np.nan
        kwargs = dict(region=obj.region, depth=demo.depth, intrinsics=demo.intrinsics,
                      centroid_uv=obj.centroid_uv, gripper=GripperConfig(),
                      config=config)  # fmt: skip
        fast = evaluate_candidates(centres, angles, **kwargs)
        slow = evaluate_candidates(centres, angles, reference=True, **kwargs)
        np.testing.assert_array_equal(fast.reason, slow.reason)
        ok = fast.valid
        n_valid += int(ok.sum())
        for name in ("centres_uv", "opening_px", "opening_m", "surface_depth_m",
                     "grasp_depth_m", "run_lo_px", "run_hi_px", "block_level"):  # fmt: skip
            np.testing.assert_allclose(getattr(fast, name)[ok], getattr(slow, name)[ok])
    assert n_valid > 0


@pytest.mark.parametrize("placement", ["adaptive", "max_opening"])
@pytest.mark.parametrize("palm_check", [True, False])
def test_selection_on_the_height_map_equals_its_numpy_reference_bit_for_bit(
    demo_detection, placement, palm_check
):
    """The support path's numba passes (sizes, rectangles, finish) against the NumPy
    reference, bit for bit: the reasons and sizes of every candidate, every array of the
    valid ones (the reference also measures the runs of rejected candidates, the kernel
    does not), with centres that lack depth (the region's median stands in) and
    degenerate fits."""
    det = demo_detection
    hm = det.heightmap
    depth_g = np.where(hm.known, 10.0 - hm.height_m, 0).astype(np.float32)
    level = (10.0 - hm.hidden_m).astype(np.float32)
    config = SelectionConfig(finger_placement=placement, palm_check=palm_check)
    n_valid = n_fallback = 0
    for obj in det.objects[:4]:
        rng = np.random.default_rng(obj.object_id)
        rows, cols = np.nonzero(obj.skeleton | obj.region)
        pick = rng.choice(len(rows), size=min(80, len(rows)), replace=False)
        jitter = rng.uniform(-0.5, 0.5, (len(pick), 2))
        centres = np.stack([cols[pick], rows[pick]], axis=1) + jitter
        angles = rng.uniform(-np.pi / 2, np.pi / 2, len(pick))
        angles[:3] = np.nan
        depth = depth_g.copy()
        # A few centres on cells without depth.
        depth[np.rint(centres[3:8, 1]).astype(int), np.rint(centres[3:8, 0]).astype(int)] = 0
        kwargs = dict(region=obj.region, depth=depth, intrinsics=det.intrinsics,
                      centroid_uv=obj.centroid_uv, config=config, level=level,
                      px_per_m=1.0 / hm.cell_m)  # fmt: skip
        fast = evaluate_candidates(centres, angles, **kwargs)
        slow = evaluate_candidates(centres, angles, reference=True, **kwargs)
        for name in ("reason", "angles_rad", "length_px", "breadth_px"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), name)
        for name, a, b in zip(fast._fields, fast, slow):
            np.testing.assert_array_equal(a[fast.valid], b[fast.valid], err_msg=name)
        assert (fast.reason[:3] == REASONS.index("degenerate_fit")).all()
        n_valid += int(fast.valid.sum())
        n_fallback += int((fast.reason[3:8] != REASONS.index("no_depth")).sum())
    assert n_valid > 20
    assert n_fallback > 0  # the median depth let those centres be tested


@pytest.mark.parametrize("use_level", [False, True])
def test_selection_kernel_matches_reference_with_shadows_and_levels(use_level):
    """Missing depth under the fingers and a separate clearance map agree as well."""
    intr = Intrinsics(500.0, 500.0, 39.5, 29.5, 80, 60)
    rng = np.random.default_rng(7)
    depth = np.full((60, 80), 1.0, dtype=np.float32)
    region = np.zeros((60, 80), dtype=bool)
    region[15:45, 30:42] = True
    depth[region] = 0.93
    depth[rng.random(depth.shape) < 0.3] = 0.0  # shadows and dropouts, also under fingers
    depth[:, 44:52] = 0.0  # a whole shadow band right of the bar
    level = np.where(depth > 0, 10.0 - (1.0 - depth), 0.0).astype(np.float32)
    centres = np.stack([rng.uniform(30, 42, 80), rng.uniform(15, 45, 80)], axis=1)
    angles = rng.uniform(-np.pi / 2, np.pi / 2, 80)
    kwargs = dict(region=region, depth=depth, intrinsics=intr, centroid_uv=(35.5, 29.5),
                  level=level if use_level else None)  # fmt: skip
    fast = evaluate_candidates(centres, angles, **kwargs)
    slow = evaluate_candidates(centres, angles, reference=True, **kwargs)
    np.testing.assert_array_equal(fast.reason, slow.reason)
    ok = fast.valid
    assert ok.sum() > 5
    for name in ("centres_uv", "opening_m", "surface_depth_m", "grasp_depth_m"):
        np.testing.assert_allclose(getattr(fast, name)[ok], getattr(slow, name)[ok], atol=1e-6)


@given(st.integers(0, 10_000))
def test_selection_kernel_matches_reference_on_a_thin_object(seed):
    """A 5 mm bar on a noisy support (the height map's levels, TOP_M = 10 at the
    support): the kernel and the reference agree, thin grasps included."""
    rng = np.random.default_rng(seed)
    level = (10.0 - rng.normal(0.0, 0.0005, (60, 80))).astype(np.float32)
    region = np.zeros((60, 80), dtype=bool)
    region[15:45, 36:42] = True
    level[region] = 10.0 - 0.005
    level[rng.random(level.shape) < 0.05] = 0.0  # unknown cells
    neighbour = rng.integers(0, 2)  # sometimes a 2 cm neighbour beside the bar
    level[20:30, 46:52] = np.where(neighbour, 10.0 - 0.02, level[20:30, 46:52])
    intr = Intrinsics(500.0, 500.0, 39.5, 29.5, 80, 60)
    centres = np.stack([rng.uniform(36, 42, 40), rng.uniform(15, 45, 40)], axis=1)
    angles = rng.uniform(-np.pi / 2, np.pi / 2, 40)
    kwargs = dict(region=region, depth=level, intrinsics=intr, centroid_uv=(38.5, 29.5),
                  px_per_m=400.0, support=(10.0, 0.008))  # fmt: skip
    thin = SelectionConfig(thin_clearance_m=0.002)
    fast = evaluate_candidates(centres, angles, config=thin, **kwargs)
    slow = evaluate_candidates(centres, angles, config=thin, reference=True, **kwargs)
    np.testing.assert_array_equal(fast.reason, slow.reason)
    ok = fast.valid
    assert ok.any()
    for name in ("centres_uv", "opening_m", "grasp_depth_m", "block_level"):
        np.testing.assert_allclose(getattr(fast, name)[ok], getattr(slow, name)[ok], atol=1e-6)
    assert (fast.grasp_depth_m[ok] < 0.005).all()  # the fingers stop above the support


@given(st.integers(0, 10_000), st.integers(0, 12))
def test_spur_pruning_matches_its_array_reference(seed, length_px):
    from skelgrasp.stages.skeleton import _prune_spurs_reference, prune_spurs

    rng = np.random.default_rng(seed)
    mask = np.zeros((40, 50), dtype=bool)
    for _ in range(int(rng.integers(1, 4))):
        r, c = rng.integers(5, 35), rng.integers(5, 45)
        mask[r - 4 : r + 4, c - int(rng.integers(2, 5)) : c + 4] = True
    skel = thin(mask)
    fast = prune_spurs(skel, length_px)
    np.testing.assert_array_equal(fast, _prune_spurs_reference(skel, length_px))


@given(st.integers(0, 10_000), st.integers(1, 12))
def test_palm_kernel_matches_the_reference(seed, n):
    rng = np.random.default_rng(seed)
    level = rng.uniform(0.5, 1.0, (40, 50)).astype(np.float32)
    level[rng.random((40, 50)) < 0.2] = 0.0  # unknown cells never block
    centres = rng.uniform(-5, 55, (n, 2))
    angles = rng.uniform(-math.pi / 2, math.pi / 2, n)
    half_len, half_wid = rng.uniform(0, 20, n), rng.uniform(0, 8, n)
    palm_level = rng.uniform(0.45, 0.7, n)
    candidates = np.flatnonzero(rng.random(n) < 0.7)
    args = (centres, angles, candidates, half_len, half_wid, palm_level, level)
    np.testing.assert_array_equal(_palm_blocked(*args), _palm_blocked_reference(*args))


@given(st.integers(0, 10_000), st.floats(0.05, 0.95))
def test_thinning_matches_reference_on_sparse_noise(seed, density):
    # Boundary-like masks: scattered pixels and thin bands, where most of the box is empty.
    rng = np.random.default_rng(seed)
    mask = rng.random((int(rng.integers(3, 40)), int(rng.integers(3, 40)))) < density
    np.testing.assert_array_equal(thin(mask), _zhang_suen_reference(mask))


def _pca_candidates_reference(region, config=CandidateConfig()):
    """Candidates along the major axis with plain array operations."""
    rows, cols = np.nonzero(region)
    u, v = cols.astype(np.float64), rows.astype(np.float64)
    mu, mv = u.mean(), v.mean()
    major = float(line_angle_tls(((u - mu) ** 2).sum(), ((v - mv) ** 2).sum(),
                                 ((u - mu) * (v - mv)).sum()))  # fmt: skip
    h, w = region.shape
    n = int(np.ceil(np.hypot(h, w) / config.pca_step_px))
    t = config.pca_step_px * np.arange(-n, n + 1)
    cu, cv = mu + t * np.cos(major), mv + t * np.sin(major)
    ui, vi = np.rint(cu).astype(np.int64), np.rint(cv).astype(np.int64)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    keep = np.zeros_like(inside)
    keep[inside] = region[vi[inside], ui[inside]]
    return np.stack([cu[keep], cv[keep]], axis=1), wrap_angle(major + np.pi / 2)


@given(st.integers(0, 10_000))
def test_principal_axis_candidates_match_the_reference(seed):
    rng = np.random.default_rng(seed)
    img = np.zeros((int(rng.integers(5, 60)), int(rng.integers(5, 60))), np.uint8)
    centre = (int(rng.integers(0, img.shape[1])), int(rng.integers(0, img.shape[0])))
    axes = (int(rng.integers(1, 25)), int(rng.integers(1, 25)))
    cv2.ellipse(img, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    region = img.astype(bool)
    centres, angles = pca_candidates(region)
    ref_centres, ref_angle = _pca_candidates_reference(region)
    # The kernel's central sums are exact integers; the reference's float sums round.
    np.testing.assert_allclose(centres, ref_centres, rtol=0, atol=1e-9)
    np.testing.assert_allclose(angles, np.full(len(centres), ref_angle), rtol=0, atol=1e-12)
    for u, v in centres:
        assert region[int(np.rint(v)), int(np.rint(u))]


def test_principal_axis_of_hand_made_regions_is_exact():
    bar = np.zeros((9, 20), dtype=bool)
    bar[3:6, 2:17] = True
    assert principal_axis(bar) == ((9.0, 4.0), 0.0)
    assert principal_axis(bar.T) == ((4.0, 9.0), -math.pi / 2)  # wrapped to [-pi/2, pi/2)
    # A diagonal: equal spreads along u and v, so the angle is atan2(x, 0) / 2 exactly.
    diagonal = np.eye(13, dtype=bool)
    diagonal[1:, :-1] |= np.eye(12, dtype=bool)
    mean_u, mean_v = (78 + 66) / 25, (78 + 78) / 25  # columns 0-12 and 0-11, rows 0-12 and 1-12
    assert principal_axis(diagonal) == ((mean_u, mean_v), math.pi / 4)
    assert principal_axis(np.zeros((4, 4), dtype=bool))[1] == 0.0


def _skeleton_candidates_reference(skeleton, config):
    """Candidates of every skeleton pixel with array operations."""
    rows, cols = np.nonzero(skeleton)
    centres = np.column_stack([cols, rows]).astype(np.float64)
    if len(centres) == 0:
        return centres, np.zeros(0)
    suu, svv, suv = _local_moments(skeleton, config.fit_radius_px)
    fit = line_angle_paper if config.line_fit == "paper" else line_angle_tls
    return centres, wrap_angle(fit(suu, svv, suv) + np.pi / 2)


@given(st.integers(0, 10_000), st.sampled_from(["tls", "paper"]))
def test_skeleton_candidates_equal_their_array_reference_bit_for_bit(seed, line_fit):
    rng = np.random.default_rng(seed)
    skel = rng.random((int(rng.integers(1, 40)), int(rng.integers(1, 40)))) < rng.uniform(0, 0.3)
    config = CandidateConfig(line_fit=line_fit, fit_radius_px=float(rng.uniform(1, 8)))
    centres, angles = skeleton_candidates(skel, config)
    ref_centres, ref_angles = _skeleton_candidates_reference(skel, config)
    np.testing.assert_array_equal(centres, ref_centres)
    np.testing.assert_array_equal(angles, ref_angles)  # NaN where eq. (10) is 0 / 0


_SUMS = st.floats(-1e4, 1e4, allow_nan=False)


@given(_SUMS, _SUMS, _SUMS)
def test_scalar_angle_helpers_equal_the_array_functions(suu, svv, suv):
    a, b, c = (np.array([x]) for x in (suu, svv, suv))
    assert wrap_scalar(suu) == wrap_angle(suu)
    assert tls_scalar(suu, svv, suv) == line_angle_tls(a, b, c)[0]
    with np.errstate(all="ignore"):
        np.testing.assert_array_equal(_paper_scalar(suu, svv, suv), line_angle_paper(a, b, c)[0])


@given(st.integers(0, 10_000), st.integers(0, 8))
def test_skeletonize_is_thinning_then_spur_pruning(seed, prune_px):
    from skelgrasp.config import SkeletonConfig

    rng = np.random.default_rng(seed)
    mask = np.zeros((int(rng.integers(1, 45)), int(rng.integers(1, 45))), dtype=bool)
    for _ in range(int(rng.integers(0, 4))):
        r, c = rng.integers(0, mask.shape[0]), rng.integers(0, mask.shape[1])
        mask[max(r - 5, 0) : r + 5, max(c - int(rng.integers(1, 6)), 0) : c + 4] = True
    expected = thin(mask)
    if prune_px:
        expected = prune_spurs(expected, prune_px)
    np.testing.assert_array_equal(skeletonize(mask, SkeletonConfig(prune_px=prune_px)), expected)


def test_column_reductions_equal_numpy_axis_zero():
    rng = np.random.default_rng(5)
    for a in (rng.random((1, 3)), rng.random((200, 2)), rng.integers(-9, 9, (50, 3))):
        np.testing.assert_array_equal(column_min(a), a.min(axis=0))
        np.testing.assert_array_equal(column_max(a), a.max(axis=0))
        np.testing.assert_array_equal(column_mean(a), a.mean(axis=0))
    pixels = np.array([[3, 7], [1, 9], [4, 2]])  # (row, col)
    assert column_min(pixels).tolist() == [1, 2] and column_max(pixels).tolist() == [4, 9]


@pytest.mark.parametrize("connectivity", [4, 8])
def test_component_areas_count_each_label(connectivity):
    mask = np.array(
        [[1, 1, 0, 0],
         [0, 0, 1, 0],
         [0, 0, 0, 0],
         [1, 0, 1, 1]], dtype=bool,
    )  # fmt: skip
    labels, area = component_areas(mask, connectivity)
    # 4-connected: {two top-left}, {the middle one}, {bottom-left}, {two bottom-right};
    # 8-connected, the middle one joins the top-left pair.
    expected = [10, 2, 1, 1, 2] if connectivity == 4 else [10, 3, 1, 2]
    assert area.tolist() == expected
    assert area.sum() == mask.size
    _, _, stats, _ = cv2.connectedComponentsWithStats(
        mask.astype(np.uint8), connectivity=connectivity
    )
    np.testing.assert_array_equal(area, stats[:, cv2.CC_STAT_AREA])
