"""The grasp ranking: known answers on hand-made regions, invariants, terms against a
slow reference, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skelgrasp.cli import main
from skelgrasp.config import (
    RANKING_TERMS,
    DetectorConfig,
    GripperConfig,
    RankingConfig,
    SelectionConfig,
    SkeletonConfig,
)
from skelgrasp.core.camera import Intrinsics
from skelgrasp.core.errors import InputError
from skelgrasp.stages.candidates import (
    pca_candidates,
    roundness,
    skeleton_candidates,
    strategy_candidates,
    wrap_angle,
)
from skelgrasp.stages.ranking import object_order, rank_order, ranking_terms
from skelgrasp.stages.regions import region_centroid
from skelgrasp.stages.selection import evaluate_candidates
from skelgrasp.stages.skeleton import skeletonize

PX_PER_M = 400.0  # a 2.5 mm height-map cell: the 10 cm opening spans 40 cells
TOP, FLOOR = 9.95, 10.0  # depth-like levels: a 5 cm tall object on the floor


def scene(boxes, size=(100, 100), extra=()):
    """Region of the union of ``(r0, r1, c0, c1)`` boxes, and its depth-like level;
    ``extra`` boxes are a neighbour of the same height, outside the region."""
    region = np.zeros(size, dtype=bool)
    for r0, r1, c0, c1 in boxes:
        region[r0:r1, c0:c1] = True
    level = np.where(region, TOP, FLOOR).astype(np.float32)
    for r0, r1, c0, c1 in extra:
        level[r0:r1, c0:c1] = TOP
    return region, level


def choose(region, level, method="geometric", selection=SelectionConfig()):
    """Skeleton and principal-axis candidates, as the detector makes them; the winner's
    index, the candidates and the terms."""
    skel = skeletonize(region, SkeletonConfig())
    c1, a1 = skeleton_candidates(skel)
    c2, a2 = pca_candidates(region)
    centres, angles = np.concatenate([c1, c2]), np.concatenate([a1, a2])
    centroid = region_centroid(region)
    h, w = region.shape
    cands = evaluate_candidates(
        centres, angles, region=region, depth=level, intrinsics=Intrinsics(1.0, 1.0, 0, 0, w, h),
        centroid_uv=centroid, config=selection, px_per_m=PX_PER_M,
    )  # fmt: skip
    terms = ranking_terms(cands, region=region, skeleton=skel, level=level, centroid_uv=centroid,
                          selection=selection)  # fmt: skip
    order = rank_order(cands, terms, opening_weight=0.0, config=RankingConfig(method=method))
    return int(order[0]), cands, terms


L_SHAPE = [(20, 80, 20, 36), (64, 80, 20, 80)]  # 4 cm arms, 15 and 15 cm long


def test_l_shape_paper_closes_along_an_arm_geometric_across_one():
    region, level = scene(L_SHAPE)
    i, cands, terms = choose(region, level, "paper")
    # Nearest the centroid: a slanted grasp through the corner, at 80 % of the opening,
    # fingers 70 degrees off the outline normal.
    assert terms.width_fraction[i] > 0.75
    assert terms.antipodality_rad[i] > 1.0
    j, cands, terms = choose(region, level, "geometric")
    # Across an arm, 4 cm wide: 40 % of the opening, square on.
    assert terms.width_fraction[j] == pytest.approx(16 / 40)
    assert terms.antipodality_rad[j] < 0.1
    assert abs(math.cos(cands.angles_rad[j])) in (pytest.approx(0.0, abs=1e-9), 1.0)
    assert terms.score[j] > terms.score[i]


def test_rectangle_both_rules_agree():
    region, level = scene([(30, 50, 20, 80)])
    i, ci, _ = choose(region, level, "paper")
    j, cj, terms = choose(region, level, "geometric")
    # Across the bar's middle: the short side, square on.
    assert ci.angles_rad[i] == cj.angles_rad[j] == -np.pi / 2
    np.testing.assert_allclose(ci.centres_uv[i], cj.centres_uv[j], atol=1.0)
    assert terms.antipodality_rad[j] == pytest.approx(0.0, abs=1e-9)
    assert terms.width_fraction[j] == pytest.approx(20 / 40)


def test_neighbour_beside_a_finger_costs_free_margin():
    # A bar (rows 30-49) with a neighbour from row 62 below its middle. Closing across
    # the bar, the lower finger's outer face lies 9.5 + 4 (margin) + 4.8 (thickness)
    # cells below the centre row 39.5: at row 57.8. Rows 59-61 are free, row 62 blocks.
    region, level = scene([(30, 50, 20, 80)], extra=[(62, 66, 45, 55)])
    _, cands, terms = choose(region, level)
    ok = cands.valid & (cands.angles_rad == -np.pi / 2)
    near = ok & (np.abs(cands.centres_uv[:, 0] - 50) < 3)
    far = ok & (cands.centres_uv[:, 0] < 35)
    assert near.any() and far.any()
    np.testing.assert_allclose(terms.free_margin_m[far], 0.02)  # searched 2 cm: all free
    # Centres re-centred on row 39.5 have 3 free rows; those on row 39 (a half-cell
    # rounding of the run) have their face at 57.3 and 4 free rows.
    row = cands.centres_uv[near, 1]
    assert set(row) <= {39.0, 39.5}
    np.testing.assert_allclose(terms.free_margin_m[near], np.where(row == 39.5, 3, 4) / PX_PER_M)


# -- invariants -----------------------------------------------------------------------------


def evaluate(region, level, centres, angles, skel):
    h, w = region.shape
    centroid = region_centroid(region)
    cands = evaluate_candidates(
        centres, angles, region=region, depth=level, intrinsics=Intrinsics(1.0, 1.0, 0, 0, w, h),
        centroid_uv=centroid, px_per_m=PX_PER_M,
    )  # fmt: skip
    terms = ranking_terms(cands, region=region, skeleton=skel, level=level, centroid_uv=centroid)
    return cands, terms


@settings(max_examples=12, deadline=None)
@given(
    arm=st.integers(8, 16),
    long=st.integers(40, 70),
    short=st.integers(24, 40),
    k=st.integers(1, 3),
)
def test_rotating_the_scene_rotates_the_choice(arm, long, short, k):
    # An L with a neighbour. Thinning is not rotation invariant, so the same candidates,
    # turned with the scene, are ranked in both (the ranking is what is tested here).
    boxes = [(10, 10 + long, 10, 10 + arm), (10 + long - arm, 10 + long, 10, 10 + short)]
    region, level = scene(boxes, extra=[(10, 30, 10 + arm + 14, 10 + arm + 20)])
    skel = skeletonize(region, SkeletonConfig())
    c1, a1 = skeleton_candidates(skel)
    c2, a2 = pca_candidates(region)
    centres, angles = np.concatenate([c1, c2]), np.concatenate([a1, a2])
    cands, terms = evaluate(region, level, centres, angles, skel)
    # np.rot90 by one quarter: pixel (u, v) goes to (v, W - 1 - u), a direction turns
    # by -pi/2.
    rot_c, rot_a = centres.copy(), angles.copy()
    for q in range(k):
        width = region.shape[1] if q % 2 == 0 else region.shape[0]
        rot_c = np.stack([rot_c[:, 1], width - 1 - rot_c[:, 0]], axis=1)
        rot_a = wrap_angle(rot_a - np.pi / 2)
    rot = [np.rot90(x, k).copy() for x in (region, level, skel)]
    rc, rt = evaluate(rot[0], rot[1], rot_c, rot_a, rot[2])
    # The validity test rounds half-pixels to even, which a quarter turn can change for
    # a candidate or two: compare where both are valid.
    both = rc.valid & cands.valid
    assert both.sum() >= 0.9 * cands.valid.sum()
    for t in (*RANKING_TERMS, "score"):
        np.testing.assert_allclose(getattr(rt, t)[both], getattr(terms, t)[both], atol=1e-9)
    keep = rc.reason.copy(), cands.reason.copy()
    rc.reason[~both] = cands.reason[~both] = 1  # rank the common valid ones
    order = rank_order(cands, terms, opening_weight=0.0, config=RankingConfig())
    rot_order = rank_order(rc, rt, opening_weight=0.0, config=RankingConfig())
    rc.reason[:], cands.reason[:] = keep
    # The same winner, or one that ties with it on every key.
    i, j = order[0], rot_order[0]
    assert rt.score[j] == pytest.approx(terms.score[i], abs=1e-9)
    assert rc.centroid_distance_px[j] == pytest.approx(cands.centroid_distance_px[i], abs=1e-9)


def test_ranking_is_deterministic():
    region, level = scene(L_SHAPE)
    a = choose(region, level)
    b = choose(region.copy(), level.copy())
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[2].score, b[2].score)


# -- terms against a slow reference -----------------------------------------------------------


def _bilinear_scalar(image, u, v):
    h, w = image.shape
    total = 0.0
    u0, v0 = math.floor(u), math.floor(v)
    for uu, vv in ((u0, v0), (u0 + 1, v0), (u0, v0 + 1), (u0 + 1, v0 + 1)):
        if 0 <= uu < w and 0 <= vv < h:
            total += (1 - abs(u - uu)) * (1 - abs(v - vv)) * image[vv, uu]
    return total


def reference_terms(cands, i, region, skeleton, level, centroid, gripper, selection, config):
    """Every term of candidate ``i``, one sample at a time."""
    import cv2

    cu, cv = cands.centres_uv[i]
    a = cands.angles_rad[i]
    d = (math.cos(a), math.sin(a))
    e = (-math.sin(a), math.cos(a))
    lo, hi = cands.run_lo_px[i], cands.run_hi_px[i]
    along = cands.length_px[i] / gripper.max_opening_m
    b = cands.breadth_px[i]
    offsets = [
        s for s in range(-int(math.ceil(b / 2)), int(math.ceil(b / 2)) + 1) if abs(s) <= b / 2
    ]
    blurred = cv2.GaussianBlur(region.astype(np.float64), (0, 0), config.normal_sigma_px)
    gv, gu = np.gradient(blurred.astype(np.float64))
    angles = []
    for t in (hi + 0.5, lo - 0.5):
        nu = nv = 0.0
        for s in offsets:
            u, v = cu + t * d[0] + s * e[0], cv + t * d[1] + s * e[1]
            nu += _bilinear_scalar(gu, u, v)
            nv += _bilinear_scalar(gv, u, v)
        norm = math.hypot(nu, nv)
        angles.append(math.acos(min(abs(nu * d[0] + nv * d[1]) / norm, 1.0)))
    out = {"antipodality_rad": max(angles)}
    out["width_fraction"] = (hi - lo + 1) / along / gripper.max_opening_m
    ends = [(cu + t * d[0], cv + t * d[1]) for t in np.linspace(lo - 0.5, hi + 0.5, 20001)]
    out["centroid_distance_m"] = min(math.dist(p, centroid) for p in ends) / along
    thick = gripper.finger_thickness_m * along
    margin = selection.finger_margin_m * along
    reach = math.ceil(config.free_margin_scale_m * along)
    free = []
    for face, sign in ((hi + margin + thick, 1), (lo - margin - thick, -1)):
        k = 1
        while k <= reach:
            t = face + sign * k
            cells = [
                (round(cv + t * d[1] + s * e[1]), round(cu + t * d[0] + s * e[0])) for s in offsets
            ]
            h, w = level.shape
            if any(0 <= r < h and 0 <= c < w and 0 < level[r, c] <= cands.block_level[i]
                   for r, c in cells):  # fmt: skip
                break
            k += 1
        free.append(k - 1)
    out["free_margin_m"] = min(free) / along
    pixels = [(c, r) for r, c in zip(*np.nonzero(skeleton))]
    nearest = min(math.dist(p, (cu, cv)) for p in pixels)
    local = np.array([p for p in pixels if math.dist(p, (cu, cv)) <= nearest + 10.0], float)
    spread = np.cov(local.T, bias=True) * len(local)  # central sums of squares
    line = 0.5 * math.atan2(2 * spread[0, 1], spread[0, 0] - spread[1, 1])
    out["skeleton_angle_rad"] = abs(float(wrap_angle(a - line - np.pi / 2)))
    return out


@pytest.mark.parametrize(
    "boxes", [L_SHAPE, [(30, 50, 20, 80)], [(20, 36, 20, 80), (20, 80, 42, 58)]]
)
def test_terms_match_the_reference(boxes):
    region, level = scene(boxes, extra=[(85, 90, 10, 90)])
    _, cands, terms = choose(region, level)
    skel = skeletonize(region, SkeletonConfig())
    centroid = region_centroid(region)
    valid = np.flatnonzero(cands.valid)
    assert len(valid) > 10
    for i in valid[:: max(1, len(valid) // 25)]:
        ref = reference_terms(cands, i, region, skel, level, centroid, GripperConfig(),
                              SelectionConfig(), RankingConfig())  # fmt: skip
        assert terms.antipodality_rad[i] == pytest.approx(ref["antipodality_rad"], abs=1e-7)
        assert terms.width_fraction[i] == pytest.approx(ref["width_fraction"])
        assert terms.centroid_distance_m[i] == pytest.approx(ref["centroid_distance_m"], abs=1e-5)
        assert terms.free_margin_m[i] == pytest.approx(ref["free_margin_m"])
        assert terms.skeleton_angle_rad[i] == pytest.approx(ref["skeleton_angle_rad"], abs=1e-7)
    assert np.isnan(terms.score[~cands.valid]).all()


def test_score_is_the_weighted_normalised_sum():
    region, level = scene(L_SHAPE)
    _, cands, terms = choose(region, level)
    cfg = RankingConfig()
    i = int(np.flatnonzero(cands.valid)[0])
    costs = {
        "antipodality_rad": min(terms.antipodality_rad[i] / (math.pi / 2), 1),
        "width_fraction": min(terms.width_fraction[i], 1),
        "centroid_distance_m": min(terms.centroid_distance_m[i] / cfg.centroid_scale_m, 1),
        "free_margin_m": 1 - min(terms.free_margin_m[i] / cfg.free_margin_scale_m, 1),
        "skeleton_angle_rad": min(terms.skeleton_angle_rad[i] / (math.pi / 2), 1),
    }
    weights = dict(cfg.weights)
    expected = 1 - sum(weights[t] * costs[t] for t in RANKING_TERMS) / sum(weights.values())
    assert terms.score[i] == pytest.approx(expected)


# -- the object order ---------------------------------------------------------------------------


def test_object_order_puts_confident_objects_first_each_group_nearest_first():
    scores = np.array([0.3, 0.8, 0.5, 0.9, 0.6])
    assert object_order(scores, confident_score=0.6).tolist() == [1, 3, 4, 0, 2]
    assert object_order(scores, confident_score=0.0).tolist() == [0, 1, 2, 3, 4]
    assert object_order(scores, confident_score=1.0).tolist() == [0, 1, 2, 3, 4]
    # Float noise below the threshold does not defer an object; NaN (the paper's rule,
    # no scores) keeps the given order.
    assert object_order(np.array([0.6 - 1e-12, 0.9]), confident_score=0.6).tolist() == [0, 1]
    assert object_order(np.full(3, np.nan), confident_score=0.6).tolist() == [0, 1, 2]
    assert object_order(np.zeros(0), confident_score=0.6).tolist() == []


@pytest.fixture(scope="module")
def square_above_cube():
    """A tall 8.6 cm square box, graspable only across a corner (low score): square on
    it needs 10.6 cm of the 10 cm opening; and a
    lower 5 cm cube beside it with a square grasp."""
    from skelgrasp.synthetic import NoiseModel, SceneObject, render_scene

    objects = [
        SceneObject("box", -0.06, 0.0, 0.4, (0.086, 0.086, 0.08)),
        SceneObject("box", 0.10, 0.03, 0.0, (0.05, 0.05, 0.04)),
    ]
    return render_scene(objects, noise=NoiseModel(enabled=False))


@pytest.mark.parametrize("plan_in", ["support", "camera"])
def test_a_doubtful_top_object_goes_after_a_confident_lower_one(square_above_cube, plan_in):
    from skelgrasp.detector import detect

    scene = square_above_cube

    def firsts(**options):
        config = DetectorConfig(plan_in=plan_in).with_options(**options)
        det = detect(scene.depth, scene.intrinsics, config=config, cam_to_base=scene.cam_to_world)
        return [(round(float(g.position_base_m[2]), 2), g.ranking["score"]) for g in det.grasps]

    nearest_first = firsts(ranking__confident_score=0.0)
    assert [z for z, _ in nearest_first] == [0.08, 0.04]
    assert nearest_first[0][1] < 0.6 <= nearest_first[1][1]
    assert firsts(ranking__confident_score=0.6) == nearest_first[::-1]
    # The paper's rule has no scores and keeps the nearest-first order.
    paper = firsts(ranking__method="paper", ranking__confident_score=0.6)
    assert [z for z, _ in paper] == [0.08, 0.04]


# -- configuration and bad input --------------------------------------------------------------


def test_weights_merge_over_the_defaults():
    cfg = RankingConfig(weights="antipodality_rad=3,free_margin_m:0")
    assert cfg.weight("antipodality_rad") == 3.0
    assert cfg.weight("free_margin_m") == 0.0
    assert cfg.weight("width_fraction") == RankingConfig().weight("width_fraction")
    assert [t for t, _ in cfg.weights] == list(RANKING_TERMS)
    assert RankingConfig(weights={"width_fraction": 2}).weight("width_fraction") == 2.0


def test_paper_config_uses_the_paper_rule():
    assert DetectorConfig.paper().ranking.method == "paper"
    assert DetectorConfig().ranking.method == "geometric"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(weights="grip=1"), "unknown ranking term 'grip'"),
        (dict(weights={"width_fraction": -1.0}), "must be >= 0"),
        (dict(weights="width_fraction=x"), "expected ranking weights"),
        (dict(weights=dict.fromkeys(RANKING_TERMS, 0)), "all 0"),
        (dict(method="best"), "ranking method must be one of"),
        (dict(centroid_scale_m=0.0), "centroid_scale_m must be a positive"),
        (dict(confident_score=1.5), r"confident_score must be in \[0, 1\], got 1.5"),
    ],
)
def test_bad_ranking_config(kwargs, message):
    with pytest.raises(InputError, match=message):
        RankingConfig(**kwargs)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ranking", "best"], "invalid choice: 'best'"),
        (["--weight", "grip=1"], "unknown ranking term 'grip'"),
        (["--weight", "width_fraction=-2"], "must be >= 0"),
    ],
)
def test_cli_bad_ranking(tmp_path, capsys, args, message):
    depth = tmp_path / "d.npy"
    np.save(depth, np.full((40, 40), 1.0, dtype=np.float32))
    rc = main(["detect", "--depth", str(depth), "--fx", "300", "--fy", "300", "--cx", "20",
               "--cy", "20", *args])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error: ") and message in err and err.count("\n") == 1


def test_detect_json_records_the_ranking(demo):
    from skelgrasp.detector import detect

    det = detect(demo.depth, demo.intrinsics)
    record = json.loads(json.dumps(det.grasps[0].to_dict()))["ranking"]
    assert record["method"] == "geometric"
    assert set(record["terms"]) == set(RANKING_TERMS)
    assert 0.0 <= record["score"] <= 1.0
    paper = detect(
        demo.depth, demo.intrinsics, config=DetectorConfig(ranking=RankingConfig("paper"))
    )
    assert paper.grasps[0].to_dict()["ranking"]["method"] == "paper"


@given(st.integers(0, 10_000), st.integers(2, 30), st.integers(2, 30))
def test_outline_gradient_is_numpys_gradient(seed, rows, cols):
    from skelgrasp.stages.ranking import _gradient_at

    image = np.random.default_rng(seed).random((rows, cols))
    along_rows, along_cols = np.gradient(image)
    for r in range(rows):
        for c in range(cols):
            assert _gradient_at(image, r, c, 0) == along_rows[r, c]
            assert _gradient_at(image, r, c, 1) == along_cols[r, c]


@pytest.mark.parametrize("placement", ["adaptive", "max_opening"])
def test_the_kernel_scores_every_candidate_as_score_terms(demo, placement):
    from skelgrasp.detector import detect
    from skelgrasp.stages.ranking import score_terms

    config = DetectorConfig(selection=SelectionConfig(finger_placement=placement))
    det = detect(demo.depth, demo.intrinsics, config=config)
    checked = 0
    for obj in det.objects:
        terms = obj.ranking._asdict()
        score = terms.pop("score")
        valid = obj.candidates.valid
        np.testing.assert_array_equal(score, score_terms(terms, config.ranking))
        assert np.isnan(score[~valid]).all() and np.isfinite(score[valid]).all()
        assert all(
            np.isnan(v[~valid]).all() and np.isfinite(v[valid]).all() for v in terms.values()
        )
        checked += int(valid.sum())
    assert checked > 0


# -- objects without an axis ------------------------------------------------------------------


def test_roundness_of_known_shapes():
    yy, xx = np.mgrid[:81, :81]
    disc = (xx - 40) ** 2 + (yy - 40) ** 2 <= 30**2
    assert roundness(disc) == pytest.approx(1.0, abs=1e-3)
    square = np.zeros((50, 50), dtype=bool)
    square[10:40, 10:40] = True
    assert roundness(square) == pytest.approx(1.0)
    bar = np.zeros((50, 50), dtype=bool)
    bar[20:30, 5:25] = True  # 20 x 10: second moments 20^2 : 10^2
    assert roundness(bar) == pytest.approx(0.25, abs=0.01)
    line = np.zeros((10, 10), dtype=bool)
    line[5, 1:9] = True
    assert roundness(line) == 0.0
    assert roundness(np.zeros((5, 5), dtype=bool)) == 0.0


def _round_choice(region, config=DetectorConfig()):
    """The closing angle the detector's skeleton strategy and ranking choose on
    ``region``, a 5 cm tall object on the floor."""
    level = np.where(region, TOP, FLOOR).astype(np.float32)
    skel = skeletonize(region, SkeletonConfig())
    centroid = region_centroid(region)
    centres, angles = strategy_candidates(config, region, skel, centroid, roundness(region))
    h, w = region.shape
    cands = evaluate_candidates(
        centres, angles, region=region, depth=level, intrinsics=Intrinsics(1.0, 1.0, 0, 0, w, h),
        centroid_uv=centroid, config=config.selection, px_per_m=PX_PER_M,
    )  # fmt: skip
    terms = ranking_terms(cands, region=region, skeleton=skel, level=level, centroid_uv=centroid,
                          selection=config.selection, config=config.ranking)  # fmt: skip
    ratio = config.candidates.round_ratio
    without_axis = ratio is not None and roundness(region) >= ratio
    order = rank_order(cands, terms, opening_weight=0.0, config=config.ranking,
                       without_axis=without_axis)  # fmt: skip
    return float(cands.angles_rad[order[0]]), terms.score[order[0]]


@pytest.mark.parametrize("seed", range(8))
def test_a_ragged_disc_is_grasped_along_the_column_axis_whatever_its_noise(seed):
    # A 6 cm disc (24 cells) whose outline loses and gains random cells, as sensor
    # noise does: its skeleton's direction is noise, every direction holds it alike.
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:100, :100]
    r = np.hypot(xx - 50, yy - 50)
    region = (r <= 12) | ((r <= 13.5) & (rng.random(r.shape) < 0.5))
    region &= ~((r > 10.5) & (rng.random(r.shape) < 0.3))
    angle, _ = _round_choice(region)
    assert abs(math.sin(angle)) < math.sin(math.radians(12))  # the 16 angles' nearest to 0
    # Without the rule the highest score wins, and its direction follows the noise.


def test_the_highest_score_wins_on_an_object_with_an_axis():
    # A 4 x 12 cm bar: not round; it is closed across its middle as before.
    region, _ = scene([(30, 46, 26, 74)])
    angle, score = _round_choice(region)
    off = DetectorConfig().with_options(ranking__tie_score=0.0, candidates__round_ratio=None)
    assert (angle, score) == _round_choice(region, off)
    assert abs(math.cos(angle)) < 1e-9  # across the bar: closing along v
