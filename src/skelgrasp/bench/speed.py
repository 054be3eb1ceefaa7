"""``skelgrasp bench speed``: time every stage of the detector and compare with the paper.

For each frame (the demo's synthetic clutter frame and every ``depth*.npy`` of the given
folders) it measures, after warm-up runs:

* the whole detection with the fast (pruned) boundary path: median and p90 wall time over
  ``--repeat`` runs, and the median of every stage the detector reports;
* the boundary stage alone, exact and pruned;
* the paper-literal boundary step (k-d tree radius search and eq. (4) as written,
  :func:`skelgrasp.boundary.boundary_score_kdtree`), ``--reference-repeat`` times;
* ``boundary_iou``: IoU of the cleaned boundary (``score > threshold``, then
  :func:`skelgrasp.cleanup.clean_boundary`) of the fast path against the exact score;
* ``same_grasp``: whether the detector chooses the same grasp with either score.

``speedup`` is the literal boundary step's time over the fast boundary stage's.
Timings are wall-clock and honest about a shared machine: compare ratios within a run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from ..errors import InputError

if TYPE_CHECKING:
    import numpy as np

    from ..camera import Intrinsics
    from ..config import DetectorConfig
    from ..result import Detection

__all__ = [
    "Frame",
    "FrameTiming",
    "add_arguments",
    "find_frames",
    "format_table",
    "run",
    "time_frame",
]


class Frame(NamedTuple):
    """One depth frame to time: ``depth (H, W)`` float32 metres and its camera."""

    name: str
    depth: np.ndarray
    intrinsics: Intrinsics


@dataclass(frozen=True)
class FrameTiming:
    """Timings of one frame; all times in milliseconds (see the module docstring)."""

    name: str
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
        metavar="synthetic|DIR",
        help="'synthetic' (the demo frame) and/or folders of depth*.npy files",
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
        "--cloud-voxel-m",
        type=float,
        default=0.005,
        metavar="V",
        help="also time the unorganized path on the demo frame voxelized at V m (0 skips)",
    )
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the results here")


def _intrinsics_near(folder: Path) -> Intrinsics:
    from ..camera import load_intrinsics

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

    from ..camera import check_depth

    frames: list[Frame] = []
    for spec in specs:
        if spec == "synthetic":
            from ..synthetic import demo_scene

            scene = demo_scene()
            frames.append(Frame("synthetic", scene.depth, scene.intrinsics))
            continue
        folder = Path(spec)
        if not folder.is_dir():
            raise InputError(f"--frames expects 'synthetic' or a folder, got {spec!r}")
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
                frames.append(Frame(name, check_depth(raw, intr), intr))
        if not found:
            raise InputError(f"no depth*.npy frames in {spec!r} or its subfolders")
    return frames


def _detect(frame: Frame, config: DetectorConfig, method: str) -> Detection:
    from ..detector import detect

    cfg = config.with_options(boundary__method=method)
    return detect(frame.depth, frame.intrinsics, config=cfg)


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


def time_frame(
    frame: Frame,
    *,
    config: DetectorConfig | None = None,
    repeat: int = 20,
    warmup: int = 2,
    reference_repeat: int = 1,
) -> FrameTiming:
    """Time one frame (see the module docstring); ``reference_repeat=0`` skips the k-d tree."""
    import numpy as np

    from ..boundary import (
        boundary_score,
        boundary_score_kdtree,
        boundary_score_pruned,
    )
    from ..camera import points_from_depth
    from ..cleanup import clean_boundary
    from ..config import DetectorConfig

    config = config or DetectorConfig()
    radius, thr = config.boundary.radius_m, config.boundary.threshold
    depth, intr = frame.depth, frame.intrinsics

    for _ in range(warmup):
        _detect(frame, config, "pruned")
    totals: list[float] = []
    stages: dict[str, list[float]] = {}
    det_fast = None
    for _ in range(repeat):
        start = time.perf_counter()
        det_fast = _detect(frame, config, "pruned")
        totals.append((time.perf_counter() - start) * 1e3)
        for name, ms in det_fast.timings_ms.items():
            stages.setdefault(name, []).append(ms)
    assert det_fast is not None

    n_stage = max(3, repeat // 4)
    exact_ms = _time_ms(lambda: boundary_score(depth, intr, radius_m=radius), n_stage)
    fast_ms = _time_ms(
        lambda: boundary_score_pruned(depth, intr, radius_m=radius, threshold=thr), repeat
    )
    exact, _ = boundary_score(depth, intr, radius_m=radius)
    fast, fast_count = boundary_score_pruned(depth, intr, radius_m=radius, threshold=thr)
    ref_mask = clean_boundary(exact > thr, config.cleanup)
    fast_mask = clean_boundary(fast > thr, config.cleanup)
    union = int((ref_mask | fast_mask).sum())
    iou = 1.0 if union == 0 else float((ref_mask & fast_mask).sum()) / union
    det_exact = _detect(frame, config, "exact")

    extra: dict[str, Any] = {}
    reference_ms = speedup = None
    if reference_repeat > 0:
        valid = depth.reshape(-1) > 0
        pts = points_from_depth(depth, intr).reshape(-1, 3)[valid]
        ref_runs = []
        for _ in range(reference_repeat):
            start = time.perf_counter()
            ref_score, _ = boundary_score_kdtree(pts, radius_m=radius)
            ref_runs.append((time.perf_counter() - start) * 1e3)
        reference_ms = float(np.median(ref_runs))
        ref_flat = np.zeros(depth.size, dtype=np.float32)
        ref_flat[valid] = ref_score
        ref_clean = clean_boundary(ref_flat.reshape(depth.shape) > thr, config.cleanup)
        u = int((ref_clean | ref_mask).sum())
        extra["exact_vs_reference_iou"] = 1.0 if u == 0 else float((ref_clean & ref_mask).sum()) / u
        speedup = reference_ms / float(np.median(fast_ms))

    return FrameTiming(
        name=frame.name,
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
        extra=extra,
    )


def format_table(rows: list[FrameTiming]) -> str:
    """The results as a fixed-width text table, one line per frame."""
    head = (
        f"{'frame':<24}{'size':>9}{'median':>9}{'p90':>8}{'bound.':>8}{'exact':>8}"
        f"{'other':>8}{'ref s':>8}{'speedup':>9}{'IoU':>8}{'cand':>6}  same"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        other = r.stages_ms.get("total", r.median_ms) - r.stages_ms.get("boundary", 0.0)
        ref = "-" if r.reference_ms is None else f"{r.reference_ms / 1e3:.1f}"
        speed = "-" if r.speedup is None else f"{r.speedup:.0f}x"
        lines.append(
            f"{r.name:<24}{f'{r.width}x{r.height}':>9}{r.median_ms:>9.1f}{r.p90_ms:>8.1f}"
            f"{r.boundary_fast_ms:>8.1f}{r.boundary_exact_ms:>8.1f}{other:>8.1f}{ref:>8}"
            f"{speed:>9}{r.boundary_iou:>8.4f}{r.candidate_fraction:>6.2f}  "
            f"{'yes' if r.same_grasp else 'NO'}"
        )
    lines.append(
        "times in ms (ref in s); bound. = pruned boundary stage alone, exact = exact "
        "organized score, other = all other stages; cand = fraction of pixels scored exactly"
    )
    return "\n".join(lines)


_STAGES = ("boundary", "cleanup", "support", "loops", "regions", "skeleton", "candidates",
           "selection", "total")  # fmt: skip


def format_stages(rows: list[FrameTiming]) -> str:
    """Median milliseconds of every detector stage, one line per frame."""
    head = f"{'frame':<24}" + "".join(f"{name[:9]:>10}" for name in _STAGES)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = "".join(f"{r.stages_ms.get(name, 0.0):>10.1f}" for name in _STAGES)
        lines.append(f"{r.name:<24}{cells}")
    lines.append("median ms per stage over the timed runs (pruned boundary path)")
    return "\n".join(lines)


def voxel_cloud(voxel_m: float) -> tuple[np.ndarray, Intrinsics]:
    """The demo frame's points, one (the first) per ``voxel_m`` cube: an unorganized cloud."""
    import numpy as np

    from ..camera import points_from_depth
    from ..synthetic import demo_scene

    scene = demo_scene(0)
    pts = points_from_depth(scene.depth, scene.intrinsics).reshape(-1, 3).astype(np.float64)
    pts = pts[pts[:, 2] > 0]
    keys = np.floor(pts / voxel_m).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return pts[np.sort(first)], scene.intrinsics


def time_cloud(voxel_m: float, repeat: int, warmup: int) -> dict[str, Any]:
    """Median and p90 of the unorganized boundary score and of ``detect_cloud``."""
    from ..boundary import boundary_score_cloud
    from ..detector import detect_cloud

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
    }
    try:
        env["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return env


def run(args: argparse.Namespace) -> int:
    """Entry point of ``skelgrasp bench speed``; returns the exit code."""
    if args.repeat < 1 or args.warmup < 0 or args.reference_repeat < 0:
        raise InputError(
            f"--repeat must be >= 1 and --warmup, --reference-repeat >= 0; got "
            f"{args.repeat}, {args.warmup}, {args.reference_repeat}"
        )
    frames = find_frames(list(args.frames))
    ref_repeat = 0 if args.no_reference else args.reference_repeat
    rows = []
    for frame in frames:
        rows.append(
            time_frame(frame, repeat=args.repeat, warmup=args.warmup, reference_repeat=ref_repeat)
        )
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
    if cloud is not None:
        print(
            f"\nunorganized cloud ({cloud['points']} points, {cloud['voxel_m'] * 1e3:.0f} mm "
            f"voxels of the demo frame): boundary median {cloud['boundary_median_ms']:.1f} ms, "
            f"p90 {cloud['boundary_p90_ms']:.1f} ms; detect_cloud median "
            f"{cloud['detect_median_ms']:.1f} ms"
        )
    print(f"environment: {env}")
    if args.json is not None:
        out = {"frames": [asdict(r) for r in rows], "cloud": cloud, "environment": env}
        tmp = args.json.with_name(args.json.name + ".tmp")
        try:
            tmp.write_text(json.dumps(out, indent=2))
            tmp.replace(args.json)
        except OSError as exc:
            raise InputError(f"cannot write {str(args.json)!r}: {exc.strerror}") from None
    return 0
