"""``skelgrasp bench speed``: time every stage of the detector and compare with the paper.

For each frame (the synthetic clutter frames ``synthetic`` (640x480) and
``synthetic-720p`` (1280x720), and every ``depth*.npy`` of the given folders) and each
detector path of :data:`PATHS` it measures, after warm-up runs:

* the whole detection with the fast (pruned) boundary path: median and p90 wall time over
  ``--repeat`` runs, and the median of every stage the path reports;
* ``same_grasp``: whether that path chooses the same grasp with the exact score;

(the ``stream`` path, timed when ``--paths`` names it, is the support path with each run
handed the run before's support, as :class:`skelgrasp.stream.Stream` does on a still
view: its support stage checks the kept plane instead of fitting one);

and once per frame, whatever the path:

* the boundary stage alone, exact and pruned;
* the paper-literal boundary step (k-d tree radius search and eq. (4) as written,
  :func:`skelgrasp.stages.boundary.boundary_score_kdtree`), ``--reference-repeat`` times;
* ``boundary_iou``: IoU of the cleaned boundary (``score > threshold``, then
  :func:`skelgrasp.stages.cleanup.clean_boundary`) of the fast path against the exact score.

The literal step holds every neighbour list at once, which does not fit in memory on a
large frame (1280x720 at 0.4 m: ~6 k neighbours per point, billions of pairs). When the
whole frame would need more than ``--reference-max-pairs`` neighbour pairs, the literal
score is computed instead for a seeded sample of ``--reference-pixels`` pixels by
:func:`reference_score`, in chunks of at most :data:`REFERENCE_CHUNK_PAIRS` pairs, and
compared with the exact kernel on those pixels; the command says so.

``speedup`` is the literal boundary step's time over the fast boundary stage's.
Timings are wall-clock and honest about a shared machine: compare ratios within a run.
Each path's line of ``--budget-ms`` counts the frames it detects within that time (a
30 Hz camera's period by default), and ``environment.probe_ms`` times a fixed
single-thread workload (:func:`machine_probe_ms`), so that runs made on other days or
machines can be told apart from a change of the detector.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.errors import InputError
from ..core.memory import keeps_freed_memory
from ..io.frames import Frame

if TYPE_CHECKING:
    import numpy as np

    from ..config import DetectorConfig
    from ..core.camera import Intrinsics
    from ..result import Detection

__all__ = [
    "PATHS",
    "REFERENCE_CHUNK_PAIRS",
    "SYNTHETIC_FRAMES",
    "FrameTiming",
    "add_arguments",
    "find_frames",
    "format_stages",
    "format_table",
    "reference_score",
    "run",
    "synthetic_frame",
    "time_frame",
]

# The detector paths `bench speed` times: name -> the path's config from the base config.
PATHS: dict[str, Callable[[DetectorConfig], DetectorConfig]] = {
    # the default: support fit, height map over the workspace, stages on its cells
    "support": lambda base: base.with_options(plan_in="support"),
    "camera": lambda base: base.with_options(plan_in="camera"),  # the camera's pixel grid
    # the support path in a stream: each run keeps the previous run's support, as
    # skelgrasp.Stream does on a still view (not timed unless --paths names it)
    "stream": lambda base: base.with_options(plan_in="support"),
}
DEFAULT_PATHS = ("support", "camera")

# Synthetic frames: name -> (intrinsics (fx, fy, cx, cy, width, height), camera height m).
# ``synthetic`` is the demo's Kinect-like frame; ``synthetic-720p`` the same kind of
# clutter seen by a RealSense-D435-like 1280x720 depth camera (fx = fy = 910) at 0.7 m.
SYNTHETIC_FRAMES: dict[str, tuple[tuple[float, float, float, float, int, int], float]] = {
    "synthetic": ((525.0, 525.0, 319.5, 239.5, 640, 480), 0.8),
    "synthetic-720p": ((910.0, 910.0, 639.5, 359.5, 1280, 720), 0.7),
}

# At most this many neighbour indices are held at once by the sampled reference.
REFERENCE_CHUNK_PAIRS = 2_000_000


@dataclass(frozen=True)
class FrameTiming:
    """Timings of one frame; all times in milliseconds (see the module docstring)."""

    name: str
    path: str
    width: int
    height: int
    median_ms: float
    p90_ms: float
    stages_ms: dict[str, float]
    boundary_exact_ms: float
    boundary_fast_ms: float
    reference_ms: float | None
    speedup: float | None
    boundary_iou: float
    same_grasp: bool
    candidate_fraction: float
    extra: dict[str, Any] = field(default_factory=dict)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``skelgrasp bench speed``."""
    parser.add_argument(
        "--frames",
        nargs="+",
        default=["synthetic"],
        metavar="synthetic|synthetic-720p|DIR",
        help="'synthetic' (the 640x480 demo frame), 'synthetic-720p' (1280x720) and/or "
        "folders of depth*.npy files",
    )
    parser.add_argument(
        "--paths",
        default=",".join(DEFAULT_PATHS),
        metavar="NAME,...",
        help=f"detector paths to time, from {', '.join(PATHS)} (default "
        f"{','.join(DEFAULT_PATHS)}; stream: the support path keeping the last frame's "
        "support)",
    )
    parser.add_argument("--repeat", type=int, default=20, help="timed runs per frame (20)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed runs first (2)")
    parser.add_argument(
        "--reference-repeat",
        type=int,
        default=1,
        help="runs of the paper-literal k-d tree step per frame (1; it takes 10-30 s)",
    )
    parser.add_argument("--no-reference", action="store_true", help="skip the paper-literal step")
    parser.add_argument(
        "--reference-max-pairs",
        type=float,
        default=2e8,
        metavar="P",
        help="score the whole frame literally only up to P neighbour pairs (2e8, ~8 GB); "
        "larger frames are sampled",
    )
    parser.add_argument(
        "--reference-pixels",
        type=int,
        default=20000,
        metavar="N",
        help="pixels of the seeded sample scored literally on a larger frame (20000)",
    )
    parser.add_argument(
        "--cloud-voxel-m",
        type=float,
        default=0.005,
        metavar="V",
        help="also time the unorganized path on the demo frame voxelized at V m (0 skips)",
    )
    parser.add_argument(
        "--budget-ms",
        type=float,
        default=1000 / 30,
        metavar="MS",
        help="count the frames each path detects within MS (33.3: a 30 Hz camera's period)",
    )
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the results here")
    parser.add_argument(
        "--compare",
        metavar="REV",
        help="time this tree against git commit REV in one process, frame by frame "
        "(skelgrasp.bench.compare); the first of --paths only",
    )
    parser.add_argument("--rounds", type=int, default=6,
                        help="--compare: rounds per frame, the trees alternating (6)")  # fmt: skip
    parser.add_argument("--runs", type=int, default=3,
                        help="--compare: timed runs per tree and round (3)")  # fmt: skip


def _intrinsics_near(folder: Path) -> Intrinsics:
    from ..io.intrinsics import load_intrinsics

    for place in (folder, folder.parent):
        found = sorted(place.glob("*.intr"))
        if found:
            return load_intrinsics(found[0])
    raise InputError(
        f"no .intr intrinsics file in {str(folder)!r} or its parent; put one next to "
        "the depth frames"
    )


def _depth_files(folder: Path) -> list[Path]:
    files = sorted(folder.glob("depth*.npy"), key=_natural_key)
    return files or sorted(folder.glob("*.npy"), key=_natural_key)


def _natural_key(path: Path) -> tuple[str, int]:
    stem = path.stem
    digits = stem.rstrip("0123456789")
    tail = stem[len(digits) :]
    return (digits, int(tail) if tail else -1)


def find_frames(specs: list[str]) -> list[Frame]:
    """Frames named by ``specs``: ``"synthetic"`` or folders (searched one level deep).

    Raises
    ------
    InputError
        On a folder without depth frames or without intrinsics.
    """
    import numpy as np

    from ..core.camera import check_depth

    frames: list[Frame] = []
    for spec in specs:
        if spec in SYNTHETIC_FRAMES:
            frames.append(synthetic_frame(spec))
            continue
        folder = Path(spec)
        if not folder.is_dir():
            names = "' or '".join(SYNTHETIC_FRAMES)
            raise InputError(f"--frames expects '{names}' or a folder, got {spec!r}")
        groups = (
            [folder] if _depth_files(folder) else sorted(p for p in folder.iterdir() if p.is_dir())
        )
        found = False
        for group in groups:
            files = _depth_files(group)
            if not files:
                continue
            found = True
            intr = _intrinsics_near(group)
            for path in files:
                try:
                    raw = np.load(path)
                except (OSError, ValueError) as exc:
                    raise InputError(f"cannot read depth frame {str(path)!r}: {exc}") from None
                name = f"{group.name}/{path.stem}"
                frames.append(Frame(check_depth(raw, intr), intr, name=name))
        if not found:
            raise InputError(f"no depth*.npy frames in {spec!r} or its subfolders")
    return frames


def synthetic_frame(name: str, seed: int = 0) -> Frame:
    """The synthetic frame ``name`` of :data:`SYNTHETIC_FRAMES`: the demo's six seeded
    objects on a table, rendered with depth noise by :mod:`skelgrasp.synthetic`."""
    from ..core.camera import Intrinsics
    from ..synthetic import NoiseModel, random_objects, render_scene

    (fx, fy, cx, cy, width, height), camera_height_m = SYNTHETIC_FRAMES[name]
    scene = render_scene(
        random_objects(6, seed=seed),
        intrinsics=Intrinsics(fx, fy, cx, cy, width, height),
        camera_height_m=camera_height_m,
        noise=NoiseModel(enabled=True),
        seed=seed,
    )
    return Frame(scene.depth, scene.intrinsics, name=name)


def _detect(
    frame: Frame, config: DetectorConfig, method: str, support: Any = None
) -> Detection:
    from ..detector import detect

    cfg = config.with_options(boundary__method=method)
    return detect(frame.depth_m, frame.intrinsics, config=cfg, support=support)


def _quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    pos = q * (len(ordered) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def _best_key(det: Detection) -> tuple[float, float, float] | None:
    if not det.grasps:
        return None
    g = det.grasps[0]
    return (round(g.u_px, 6), round(g.v_px, 6), round(g.angle_rad, 6))


def _time_ms(fn: Callable[[], object], n: int) -> list[float]:
    out = []
    for _ in range(n):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1e3)
    return out


def reference_score(
    points: np.ndarray,
    centres: np.ndarray,
    *,
    radius_m: float = 0.02,
    chunk_pairs: int = REFERENCE_CHUNK_PAIRS,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's literal score (k-d tree radius search, eq. (2)-(4)) of some points only.

    Parameters
    ----------
    points : (N, 3) float
        The whole cloud: every point is a possible neighbour.
    centres : (M,) int
        Indices of the points to score.
    radius_m : float
        Neighbourhood radius.
    chunk_pairs : int
        At most this many neighbour indices (a chunk of centres) are held at once; one
        centre with more neighbours is scored alone.

    Returns
    -------
    score : (M,) float32
        ``|sum_j unit(p_j - p)| / k`` over the ``k`` neighbours other than ``p`` itself,
        what :func:`skelgrasp.stages.boundary.boundary_score_kdtree` gives for these points.
    count : (M,) int32
        ``k``.
    """
    import numpy as np
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    centres = np.asarray(centres, dtype=np.int64)
    tree = cKDTree(pts)
    lengths = np.asarray(tree.query_ball_point(pts[centres], r=radius_m, return_length=True))
    score = np.zeros(len(centres), dtype=np.float32)
    count = np.zeros(len(centres), dtype=np.int32)
    begin = 0
    while begin < len(centres):
        # The longest run of centres from ``begin`` whose lists fit in chunk_pairs (>= 1).
        fits = np.searchsorted(np.cumsum(lengths[begin:]), chunk_pairs, side="right")
        stop = begin + max(1, int(fits))
        lists = tree.query_ball_point(pts[centres[begin:stop]], r=radius_m)
        owner = np.repeat(np.arange(stop - begin), [len(idx) for idx in lists])
        flat = np.concatenate([np.asarray(idx, dtype=np.int64) for idx in lists])
        d = pts[flat] - pts[centres[begin + owner]]
        norms = np.linalg.norm(d, axis=1)
        keep = norms > 0  # eq. (1)-(2), the point itself left out
        unit, own = d[keep] / norms[keep, None], owner[keep]
        k = np.bincount(own, minlength=stop - begin)
        resultant = np.stack(
            [np.bincount(own, weights=unit[:, j], minlength=stop - begin) for j in range(3)], 1
        )  # eq. (3)
        length = np.linalg.norm(resultant, axis=1)
        r_hat = np.divide(resultant, length[:, None], out=np.zeros_like(resultant),
                          where=length[:, None] > 0)  # fmt: skip
        along = np.bincount(own, weights=(unit * r_hat[own]).sum(1), minlength=stop - begin)
        score[begin:stop] = np.divide(along, k, out=np.zeros_like(along), where=k > 0)  # eq. (4)
        count[begin:stop] = k
        begin = stop
    return score, count


def _reference(
    depth: np.ndarray,
    intr: Intrinsics,
    exact: np.ndarray,
    ref_mask: np.ndarray,
    config: DetectorConfig,
    *,
    repeat: int,
    max_pairs: float,
    sample_pixels: int,
    name: str,
) -> tuple[float, float, dict[str, Any]]:
    """The literal step on the whole frame, or on a seeded sample of its pixels when the
    whole frame needs more than ``max_pairs`` neighbour pairs; returns its median time
    (ms), the time the whole frame would take (ms; measured, or scaled from the sample)
    and the agreement with the exact kernel."""
    import numpy as np
    from scipy.spatial import cKDTree

    from ..core.camera import points_from_depth
    from ..stages.boundary import boundary_score_kdtree
    from ..stages.cleanup import clean_boundary

    radius, thr = config.boundary.radius_m, config.boundary.threshold
    valid = np.flatnonzero(depth.reshape(-1) > 0)
    pts = points_from_depth(depth, intr).reshape(-1, 3)[valid].astype(np.float64)
    rng = np.random.default_rng(0)
    probe = np.sort(rng.choice(len(pts), size=min(len(pts), 500), replace=False))
    probe_len = cKDTree(pts).query_ball_point(pts[probe], r=radius, return_length=True)
    pairs = float(np.mean(probe_len)) * len(pts) if len(pts) else 0.0
    extra: dict[str, Any] = {"reference_pairs_estimate": round(pairs)}
    runs = []
    if pairs <= max_pairs:
        for _ in range(repeat):
            start = time.perf_counter()
            ref_score, _ = boundary_score_kdtree(pts, radius_m=radius)
            runs.append((time.perf_counter() - start) * 1e3)
        ref_flat = np.zeros(depth.size, dtype=np.float32)
        ref_flat[valid] = ref_score
        ref_clean = clean_boundary(ref_flat.reshape(depth.shape) > thr, config.cleanup)
        u = int((ref_clean | ref_mask).sum())
        extra["exact_vs_reference_iou"] = 1.0 if u == 0 else float((ref_clean & ref_mask).sum()) / u
        ms = float(np.median(runs))
        return ms, ms, extra
    n = min(sample_pixels, len(pts))
    sample = np.sort(rng.choice(len(pts), size=n, replace=False))
    print(
        f"{name}: the whole frame needs ~{pairs:.2g} neighbour pairs (> --reference-max-pairs "
        f"{max_pairs:.2g}); literal reference on a seeded sample of {n} of {len(pts)} pixels, "
        f"at most {REFERENCE_CHUNK_PAIRS} pairs at once, compared on those pixels",
        flush=True,
    )
    for _ in range(repeat):
        start = time.perf_counter()
        ref_score, _ = reference_score(pts, sample, radius_m=radius)
        runs.append((time.perf_counter() - start) * 1e3)
    mine = exact.reshape(-1)[valid[sample]]
    a, b = ref_score > thr, mine > thr
    union = int((a | b).sum())
    extra.update(
        reference_pixels=n,
        reference_sampled=True,
        exact_vs_reference_agreement=float((a == b).mean()),
        exact_vs_reference_iou_sampled=1.0 if union == 0 else float((a & b).sum()) / union,
        exact_vs_reference_max_abs=float(np.abs(ref_score - mine).max()) if n else 0.0,
    )
    ms = float(np.median(runs))
    return ms, ms * len(pts) / max(n, 1), extra


def time_frame(
    frame: Frame,
    *,
    paths: list[str] | tuple[str, ...] | None = None,
    config: DetectorConfig | None = None,
    repeat: int = 20,
    warmup: int = 2,
    reference_repeat: int = 1,
    reference_max_pairs: float = 2e8,
    reference_pixels: int = 20000,
) -> list[FrameTiming]:
    """Time one frame (see the module docstring): one row per path of ``paths`` (default
    path of :data:`DEFAULT_PATHS`); ``reference_repeat=0`` skips the k-d tree."""
    import numpy as np

    from ..config import DetectorConfig
    from ..stages.boundary import boundary_score, boundary_score_pruned
    from ..stages.cleanup import clean_boundary

    base = config or DetectorConfig()
    radius, thr = base.boundary.radius_m, base.boundary.threshold
    depth, intr = frame.depth_m, frame.intrinsics

    for _ in range(min(warmup, 1)):  # load (or compile) the kernels before timing them
        boundary_score(depth, intr, radius_m=radius)
        boundary_score_pruned(depth, intr, radius_m=radius, threshold=thr)
    n_stage = max(3, repeat // 4)
    exact_ms = _time_ms(lambda: boundary_score(depth, intr, radius_m=radius), n_stage)
    fast_ms = _time_ms(
        lambda: boundary_score_pruned(depth, intr, radius_m=radius, threshold=thr), repeat
    )
    exact, _ = boundary_score(depth, intr, radius_m=radius)
    fast, fast_count = boundary_score_pruned(depth, intr, radius_m=radius, threshold=thr)
    ref_mask = clean_boundary(exact > thr, base.cleanup)
    fast_mask = clean_boundary(fast > thr, base.cleanup)
    union = int((ref_mask | fast_mask).sum())
    iou = 1.0 if union == 0 else float((ref_mask & fast_mask).sum()) / union

    extra: dict[str, Any] = {}
    reference_ms = speedup = None
    if reference_repeat > 0:
        reference_ms, whole_ms, extra = _reference(
            depth, intr, exact, ref_mask, base, repeat=reference_repeat,
            max_pairs=reference_max_pairs, sample_pixels=reference_pixels, name=frame.name,
        )  # fmt: skip
        if extra.get("reference_sampled"):
            extra["reference_whole_frame_est_ms"] = whole_ms
        speedup = whole_ms / float(np.median(fast_ms))

    rows = []
    for path in paths or list(DEFAULT_PATHS):
        config = PATHS[path](base)
        streams = path == "stream"  # each run handed the run before's support
        kept = None
        for _ in range(max(warmup, 1 if streams else 0)):
            det = _detect(frame, config, "pruned", kept)
            kept = det.support if streams else None
        totals: list[float] = []
        stages: dict[str, list[float]] = {}
        det_fast = None
        for _ in range(repeat):
            start = time.perf_counter()
            det_fast = _detect(frame, config, "pruned", kept)
            totals.append((time.perf_counter() - start) * 1e3)
            for name, ms in det_fast.timings_ms.items():
                stages.setdefault(name, []).append(ms)
            kept = det_fast.support if streams else None
        assert det_fast is not None
        det_exact = _detect(frame, config, "exact", kept)
        rows.append(
            FrameTiming(
                name=frame.name,
                path=path,
                width=int(depth.shape[1]),
                height=int(depth.shape[0]),
                median_ms=float(np.median(totals)),
                p90_ms=_quantile(totals, 0.9),
                stages_ms={k: float(np.median(v)) for k, v in stages.items()},
                boundary_exact_ms=float(np.median(exact_ms)),
                boundary_fast_ms=float(np.median(fast_ms)),
                reference_ms=reference_ms,
                speedup=speedup,
                boundary_iou=iou,
                same_grasp=_best_key(det_fast) == _best_key(det_exact),
                candidate_fraction=float((fast_count >= 0).mean()),
                extra=dict(extra),
            )
        )
    return rows


def format_table(rows: list[FrameTiming]) -> str:
    """The results as a fixed-width text table, one line per frame and path."""
    head = (
        f"{'frame':<24}{'path':<9}{'size':>9}{'median':>9}{'p90':>8}{'bound.':>8}{'exact':>8}"
        f"{'other':>8}{'ref s':>9}{'speedup':>9}{'IoU':>8}{'cand':>6}  same"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        other = r.stages_ms.get("total", r.median_ms) - r.stages_ms.get("boundary", 0.0)
        est = "~" if r.extra.get("reference_sampled") else ""
        whole = r.extra.get("reference_whole_frame_est_ms", r.reference_ms)
        ref = "-" if whole is None else f"{est}{whole / 1e3:.1f}"
        speed = "-" if r.speedup is None else f"{est}{r.speedup:.0f}x"
        lines.append(
            f"{r.name:<24}{r.path:<9}{f'{r.width}x{r.height}':>9}{r.median_ms:>9.1f}"
            f"{r.p90_ms:>8.1f}{r.boundary_fast_ms:>8.1f}{r.boundary_exact_ms:>8.1f}{other:>8.1f}"
            f"{ref:>9}{speed:>9}{r.boundary_iou:>8.4f}{r.candidate_fraction:>6.2f}  "
            f"{'yes' if r.same_grasp else 'NO'}"
        )
    lines.append(
        "times in ms (ref in s); bound. = pruned boundary stage alone, exact = exact "
        "organized score, other = all other stages; cand = fraction of pixels scored "
        "exactly; ~ = the literal step scaled from its seeded pixel sample"
    )
    sampled = [r for r in rows if r.extra.get("reference_sampled")]
    for r in {r.name: r for r in sampled}.values():
        e = r.extra
        lines.append(
            f"{r.name}: literal vs exact kernel on {e['reference_pixels']} sampled pixels: "
            f"labels agree {100 * e['exact_vs_reference_agreement']:.2f} %, IoU "
            f"{e['exact_vs_reference_iou_sampled']:.4f}, max |score difference| "
            f"{e['exact_vs_reference_max_abs']:.1e}"
        )
    return "\n".join(lines)


def _stage_names(rows: list[FrameTiming]) -> list[str]:
    """Every stage any row reports, in the order first seen, ``total`` last."""
    names: dict[str, None] = {}
    for r in rows:
        names.update(dict.fromkeys(r.stages_ms))
    ordered = [n for n in names if n != "total"]
    return ordered + ["total"] if "total" in names else ordered


def format_stages(rows: list[FrameTiming]) -> str:
    """Median milliseconds of every stage the paths report, one line per frame and path;
    ``-`` where a path does not have the stage."""
    names = _stage_names(rows)
    width = max([10] + [len(n) + 1 for n in names])
    head = f"{'frame':<24}{'path':<9}" + "".join(f"{n:>{width}}" for n in names)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = "".join(
            f"{r.stages_ms[n]:>{width}.1f}" if n in r.stages_ms else f"{'-':>{width}}"
            for n in names
        )
        lines.append(f"{r.name:<24}{r.path:<9}{cells}")
    lines.append(
        "median ms per stage over the timed runs (pruned boundary path); on the support "
        "path the helper thread's stages overlap the others, so they may sum to more "
        "than total"
    )
    return "\n".join(lines)


def within_budget(rows: list[FrameTiming], budget_ms: float) -> dict[str, int]:
    """Per path, in the rows' order: how many frames' medians are within ``budget_ms``."""
    paths = dict.fromkeys(r.path for r in rows)
    return {p: sum(r.median_ms <= budget_ms for r in rows if r.path == p) for p in paths}


def format_budget(rows: list[FrameTiming], budget_ms: float) -> str:
    """One line per path: how many frames' medians are within ``budget_ms``, and the
    range of the medians."""
    lines = []
    for path, within in within_budget(rows, budget_ms).items():
        medians = [r.median_ms for r in rows if r.path == path]
        lines.append(
            f"{path}: {within} of {len(medians)} frames within {budget_ms:.1f} ms "
            f"(medians {min(medians):.1f}-{max(medians):.1f} ms)"
        )
    return "\n".join(lines)


def machine_probe_ms(repeat: int = 5) -> float:
    """Median ms of a fixed single-thread workload (sorting a seeded array of 2^18
    floats): a yardstick of how fast this machine runs today, to tell a slower day from
    a slower detector when runs made apart are compared."""
    import numpy as np

    data = np.random.default_rng(0).random(1 << 18)
    return round(_quantile(_time_ms(lambda: np.sort(data), repeat), 0.5), 2)


def voxel_cloud(voxel_m: float) -> tuple[np.ndarray, Intrinsics]:
    """The demo frame's points, one (the first) per ``voxel_m`` cube: an unorganized cloud."""
    import numpy as np

    from ..core.camera import points_from_depth
    from ..synthetic import demo_scene

    scene = demo_scene(0)
    pts = points_from_depth(scene.depth, scene.intrinsics).reshape(-1, 3).astype(np.float64)
    pts = pts[pts[:, 2] > 0]
    keys = np.floor(pts / voxel_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return pts[np.sort(first)], scene.intrinsics


def time_cloud(voxel_m: float, repeat: int, warmup: int) -> dict[str, Any]:
    """Median and p90 of the unorganized boundary score and of ``detect_cloud``."""
    from ..detector import detect_cloud
    from ..stages.boundary import boundary_score_cloud

    pts, intr = voxel_cloud(voxel_m)
    for _ in range(warmup):
        boundary_score_cloud(pts)
    score_ms = _time_ms(lambda: boundary_score_cloud(pts), repeat)
    detect_ms = _time_ms(lambda: detect_cloud(pts, intr), max(1, repeat // 4))
    return {
        "voxel_m": voxel_m,
        "points": int(len(pts)),
        "boundary_median_ms": round(_quantile(score_ms, 0.5), 2),
        "boundary_p90_ms": round(_quantile(score_ms, 0.9), 2),
        "detect_median_ms": round(_quantile(detect_ms, 0.5), 2),
    }


def _environment() -> dict[str, Any]:
    import numba

    env: dict[str, Any] = {
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "probe_ms": machine_probe_ms(),
        # The command-line tools keep freed memory (skelgrasp.core.memory); a program that
        # calls detect() itself pays the page faults unless it does the same.
        "keeps_freed_memory": keeps_freed_memory(),
    }
    try:
        env["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return env


def _paths(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in PATHS]
    if not names or unknown:
        raise InputError(
            f"--paths takes names from {', '.join(PATHS)} separated by commas; got {text!r}"
        )
    return list(dict.fromkeys(names))


def _run_compare(args: argparse.Namespace, frames: list[Frame], path: str) -> int:
    from .compare import compare_frames, format_comparison, load_revision

    if args.rounds < 1 or args.runs < 1:
        raise InputError(f"--rounds and --runs must be >= 1, got {args.rounds}, {args.runs}")
    other = load_revision(args.compare)
    rows = compare_frames(frames, other, path=path, rounds=args.rounds, runs=args.runs,
                          warmup=args.warmup)  # fmt: skip
    print(format_comparison(rows, args.compare))
    env = _environment()
    print(f"environment: {env}")
    if args.json is not None:
        from ..io.atomic import save_json

        save_json(args.json, {"compare": args.compare, "path": path, "environment": env,
                              "frames": [{**asdict(r), "ratio": r.ratio} for r in rows]})
    return 0


def run(args: argparse.Namespace) -> int:
    """Entry point of ``skelgrasp bench speed``; returns the exit code."""
    if args.repeat < 1 or args.warmup < 0 or args.reference_repeat < 0:
        raise InputError(
            f"--repeat must be >= 1 and --warmup, --reference-repeat >= 0; got "
            f"{args.repeat}, {args.warmup}, {args.reference_repeat}"
        )
    if not args.budget_ms > 0:
        raise InputError(f"--budget-ms must be > 0, got {args.budget_ms}")
    if not args.reference_max_pairs >= 0 or args.reference_pixels < 1:
        raise InputError(
            f"--reference-max-pairs must be >= 0 and --reference-pixels >= 1; got "
            f"{args.reference_max_pairs}, {args.reference_pixels}"
        )
    paths = _paths(args.paths)
    frames = find_frames(list(args.frames))
    if args.compare is not None:
        if paths[0] == "stream":
            raise InputError("--compare times the support or the camera path, not stream")
        return _run_compare(args, frames, paths[0])
    ref_repeat = 0 if args.no_reference else args.reference_repeat
    rows = []
    for frame in frames:
        rows += time_frame(
            frame, paths=paths, repeat=args.repeat, warmup=args.warmup,
            reference_repeat=ref_repeat, reference_max_pairs=args.reference_max_pairs,
            reference_pixels=args.reference_pixels,
        )  # fmt: skip
        print(f"timed {frame.name}", flush=True)
    cloud = None
    if args.cloud_voxel_m < 0:
        raise InputError(f"--cloud-voxel-m must be >= 0, got {args.cloud_voxel_m}")
    if args.cloud_voxel_m > 0:
        cloud = time_cloud(args.cloud_voxel_m, args.repeat, args.warmup)
    env = _environment()
    print(format_table(rows))
    print()
    print(format_stages(rows))
    print()
    print(format_budget(rows, args.budget_ms))
    if cloud is not None:
        print(
            f"\nunorganized cloud ({cloud['points']} points, {cloud['voxel_m'] * 1e3:.0f} mm "
            f"voxels of the demo frame): boundary median {cloud['boundary_median_ms']:.1f} ms, "
            f"p90 {cloud['boundary_p90_ms']:.1f} ms; detect_cloud median "
            f"{cloud['detect_median_ms']:.1f} ms"
        )
    print(f"environment: {env}")
    if args.json is not None:
        out = {
            "paths": paths,
            "budget_ms": args.budget_ms,
            "within_budget": within_budget(rows, args.budget_ms),
            "frames": [asdict(r) for r in rows],
            "cloud": cloud,
            "environment": env,
        }
        from ..io.atomic import save_json

        save_json(args.json, out)
    return 0
