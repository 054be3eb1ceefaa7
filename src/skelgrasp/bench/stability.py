"""``skelgrasp bench stability``: does the chosen grasp stay put while the view changes?

The paper claims its grasps are stable from frame to frame. This measures it on static
simulated scenes (the renderer of :mod:`skelgrasp.sim`: rounds ``0 .. --scenes - 1`` of
the benchmark's scene generator with ``--seed``), each rendered once and seen
``--frames`` times, each frame with fresh Kinect noise. Three rates, pooled over the
scenes, each the share of frames whose chosen grasp is "the same" (centres within
``--position-tol-m`` and closing directions within ``--angle-tol-deg``, compared in the
world frame; no grasp in both counts as the same):

* ``noise``: frame ``i`` against frame ``i - 1`` (fresh noise only);
* ``shift``: frame ``i`` shifted by ``--shift-px`` pixels (right, left, down, up in turn)
  against frame ``i`` itself;
* ``rotate``: frame ``i`` rotated by ``+/- --rotate-deg`` about the principal point
  against frame ``i`` itself.

How a moved image maps back: a shift of the image content by ``(du, dv)`` is what the
same camera sees with its principal point moved by ``(du, dv)``, so the shifted frame is
detected with those intrinsics; a rotation of the image by ``a`` about the principal
point is what the camera sees after turning by ``a`` about its optical axis (pixel
homography ``K Rz(a) K^-1``), so it is detected with the original intrinsics and the
camera pose ``cam_to_world @ Rz(a)^T``. Both give world-frame poses directly comparable
with the unmoved frame's. Images are resampled nearest-neighbour (depth must not be
blended across edges); uncovered pixels are invalid (0).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import InputError

__all__ = ["add_arguments", "run", "same_grasp", "stability", "view_homography"]

_SHIFTS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``skelgrasp bench stability``."""
    from ..options import add_set_option, positive_float

    parser.add_argument("--scenario", default="isolated", help="isolated or clutter (isolated)")
    parser.add_argument("--frames", type=int, default=50, help="frames of the scene (50)")
    parser.add_argument("--strategy", choices=("skeleton", "centroid", "pca"), default="skeleton")
    parser.add_argument("--paper", action="store_true", help="the paper's literal method")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scenes (0)")
    parser.add_argument("--scenes", type=int, default=1, help="scenes, each --frames (1)")
    parser.add_argument("--objects", type=int, default=5, help="objects in clutter (5)")
    parser.add_argument("--shift-px", type=int, default=2, help="image shift (2)")
    parser.add_argument("--rotate-deg", type=positive_float, default=1.0, help="rotation (1)")
    parser.add_argument("--position-tol-m", type=positive_float, default=0.01, help="(0.01)")
    parser.add_argument("--angle-tol-deg", type=positive_float, default=10.0, help="(10)")
    parser.add_argument("--plan-in", choices=("support", "camera"), default="support",
                        help="plan on the support's height map (default) or in the image")
    parser.add_argument("--stream", action="store_true",
                        help="each sequence of frames (plain, shifted, rotated) through one "
                        "skelgrasp.Stream, which keeps the support between frames")
    add_set_option(parser)
    parser.add_argument("--out", type=Path, required=True, help="output folder")


def same_grasp(
    a: tuple[float, ...] | None, b: tuple[float, ...] | None, position_tol_m: float,
    angle_tol_rad: float,
) -> bool:  # fmt: skip
    """Whether two world-frame grasps ``(x, y, z, yaw)`` are the same; None is no grasp.

    Yaw is the closing direction of a parallel-jaw gripper, so it is compared modulo pi.
    """
    if a is None or b is None:
        return a is None and b is None
    if math.dist(a[:3], b[:3]) > position_tol_m:
        return False
    d = (a[3] - b[3]) % math.pi
    return min(d, math.pi - d) <= angle_tol_rad


def view_homography(intrinsics: Any, *, shift_px: tuple[float, float] = (0.0, 0.0),
                    rotate_rad: float = 0.0) -> np.ndarray:  # fmt: skip
    """Pixel homography ``(3, 3)`` on ``(u, v, 1)``: a rotation by ``rotate_rad`` about the
    principal point (positive from +u towards +v), then a shift by ``shift_px``."""
    k = np.array([[intrinsics.fx, 0, intrinsics.cx], [0, intrinsics.fy, intrinsics.cy],
                  [0, 0, 1.0]])  # fmt: skip
    c, s = math.cos(rotate_rad), math.sin(rotate_rad)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    move = np.array([[1, 0, shift_px[0]], [0, 1, shift_px[1]], [0, 0, 1.0]])
    return move @ k @ rz @ np.linalg.inv(k)


def _warp(depth: np.ndarray, homography: np.ndarray) -> np.ndarray:
    import cv2

    h, w = depth.shape
    return cv2.warpPerspective(depth, homography, (w, h), flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)  # fmt: skip


def _grasp(det: Any) -> tuple[float, ...] | None:
    if not det.grasps:
        return None
    g = det.grasps[0]
    x, y, z = (float(v) for v in g.position_base_m)
    return (x, y, z, float(g.yaw_base_rad))


def stability(
    scenario: str,
    config: Any,
    *,
    frames: int = 50,
    seed: int = 0,
    scenes: int = 1,
    objects: int = 5,
    shift_px: int = 2,
    rotate_deg: float = 1.0,
    position_tol_m: float = 0.01,
    angle_tol_deg: float = 10.0,
    stream: bool = False,
) -> dict[str, Any]:
    """Run the measurement; returns the JSON document (rates and every frame's grasps).

    ``stream``: the scene's plain frames go through one :class:`~skelgrasp.stream.Stream`,
    its shifted frames through another and its rotated ones through a third, as a
    camera that keeps looking would; otherwise every frame is detected alone."""

    from ..core.camera import Intrinsics
    from ..sim.config import SCENARIOS, SimConfig
    from ..sim.noise import kinect_noise
    from ..sim.protocol import ObjectSource, build_round_scene

    if scenario not in SCENARIOS:
        raise InputError(f"--scenario must be one of {', '.join(SCENARIOS)}; got {scenario!r}")
    if frames < 2 or scenes < 1:
        raise InputError(
            f"--frames must be at least 2 and --scenes at least 1, got {frames}, {scenes}"
        )
    if objects < 1 or shift_px < 0:
        raise InputError("--objects must be at least 1 and --shift-px at least 0")
    cfg = SimConfig()
    cam = cfg.camera
    intr, cam_to_world = cam.intrinsics, cam.cam_to_world
    tol = math.radians(angle_tol_deg)
    per_scene: list[dict[str, Any]] = []
    for index in range(scenes):
        scene = build_round_scene(scenario, ObjectSource("builtin"), seed, index, objects, cfg)
        try:
            exact = scene.render_depth()
            spawned = [scene.objects[i].kind for i in scene.active()]
        finally:
            scene.close()
        rows: list[dict[str, Any]] = []
        plain_d, shifted_d, rotated_d = (_detector(config, stream) for _ in range(3))
        for f in range(frames):
            noise_seed = int(np.random.SeedSequence([seed, index, f, 0x57AB]).generate_state(1)[0])
            depth = kinect_noise(exact, cam, noise_seed)
            plain = _grasp(plain_d(depth, intr, cam_to_world))
            du, dv = (shift_px * k for k in _SHIFTS[f % len(_SHIFTS)])
            moved = _warp(depth, view_homography(intr, shift_px=(du, dv)))
            shifted_intr = Intrinsics(intr.fx, intr.fy, intr.cx + du, intr.cy + dv,
                                      intr.width, intr.height)  # fmt: skip
            shifted = _grasp(_detect_or_none(shifted_d, moved, shifted_intr, cam_to_world))
            a = math.radians(rotate_deg) * (1 if f % 2 == 0 else -1)
            turned = _warp(depth, view_homography(intr, rotate_rad=a))
            c, s = math.cos(a), math.sin(a)
            rz_t = np.eye(4)
            rz_t[:2, :2] = [[c, s], [-s, c]]  # Rz(a) transposed
            rotated = _grasp(_detect_or_none(rotated_d, turned, intr, cam_to_world @ rz_t))
            rows.append({
                "frame": f, "grasp": plain, "shift_px": [du, dv], "shifted": shifted,
                "rotate_deg": math.degrees(a), "rotated": rotated,
            })  # fmt: skip
        per_scene.append({"scene": index, "objects": spawned, "per_frame": rows})

    def rate(pairs: list[tuple[Any, Any]]) -> float:
        return round(sum(same_grasp(p, q, position_tol_m, tol) for p, q in pairs) / len(pairs), 4)

    def rates(scene_rows: list[list[dict[str, Any]]]) -> dict[str, float]:
        noise = [(r[i]["grasp"], r[i - 1]["grasp"]) for r in scene_rows for i in range(1, len(r))]
        every = [x for r in scene_rows for x in r]
        return {
            "noise": rate(noise),
            "shift": rate([(x["shifted"], x["grasp"]) for x in every]),
            "rotate": rate([(x["rotated"], x["grasp"]) for x in every]),
            "found": round(sum(x["grasp"] is not None for x in every) / len(every), 4),
        }

    pooled = rates([sc["per_frame"] for sc in per_scene])
    for sc in per_scene:
        sc["same_rate"] = rates([sc["per_frame"]])
        for r in sc["per_frame"]:  # rounded for the file; the rates used full precision
            for key in ("grasp", "shifted", "rotated"):
                if r[key] is not None:
                    r[key] = [round(v, 5) for v in r[key]]
    return {
        "scenario": scenario, "seed": seed, "scenes": scenes, "frames": frames,
        "strategy": config.strategy, "shift_px": shift_px, "rotate_deg": rotate_deg,
        "position_tol_m": position_tol_m, "angle_tol_deg": angle_tol_deg,
        "plan_in": config.plan_in, "stream": stream,
        "same_rate": pooled, "per_scene": per_scene,
    }  # fmt: skip


def _detector(config: Any, stream: bool) -> Any:
    """``(depth, intrinsics, cam_to_base) -> Detection``: one frame alone, or the next
    frame of a :class:`~skelgrasp.stream.Stream` (which keeps its support)."""
    from ..detector import detect
    from ..stream import Stream

    if not stream:
        return lambda depth, intr, pose: detect(depth, intr, config=config, cam_to_base=pose)
    frames = Stream(config=config)

    def next_frame(depth: np.ndarray, intr: Any, pose: np.ndarray) -> Any:
        frames.cam_to_base = pose
        return frames.detect(depth, intr)

    return next_frame


def _detect_or_none(detect: Any, depth: np.ndarray, intr: Any, pose: np.ndarray) -> Any:
    """Detect on a moved frame; a frame the move left without valid depth has no grasp."""
    try:
        return detect(depth, intr, pose)
    except InputError:
        return _NoGrasp()


class _NoGrasp:
    grasps: tuple = ()


def run(args: argparse.Namespace) -> int:
    """``skelgrasp bench stability``: measure, write ``stability_<scenario>_<method>.json``,
    print a table."""
    from ..config import DetectorConfig
    from ..io.atomic import save_json
    from ..options import settings_changes

    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out {str(args.out)!r} exists and is not a folder")
    if not args.out.parent.is_dir():
        raise InputError(f"the folder of --out, {str(args.out.parent)!r}, does not exist")
    config = DetectorConfig.paper(args.strategy) if args.paper else DetectorConfig(args.strategy)
    config = config.with_options(plan_in=args.plan_in, **settings_changes(args))
    doc = stability(
        args.scenario, config, frames=args.frames, seed=args.seed, scenes=args.scenes,
        objects=args.objects,
        shift_px=args.shift_px, rotate_deg=args.rotate_deg,
        position_tol_m=args.position_tol_m, angle_tol_deg=args.angle_tol_deg,
        stream=args.stream,
    )  # fmt: skip
    method = ("paper-" if args.paper else "") + args.strategy
    method += ("-camera" if args.plan_in == "camera" else "") + ("-stream" if args.stream else "")
    doc["method"] = method
    args.out.mkdir(exist_ok=True)
    path = args.out / f"stability_{args.scenario}_{method}.json"
    save_json(path, doc)
    print(f"{'scenario':<9} {'method':<15} {'scene':<22} {'frames':>6} {'found':>6} "
          f"{'noise':>6} {'shift':>6} {'rotate':>6}")  # fmt: skip
    lines = [(str(sc["scene"]) + " " + ",".join(sc["objects"]), args.frames, sc["same_rate"])
             for sc in doc["per_scene"]]  # fmt: skip
    if args.scenes > 1:
        lines.append(("all", args.frames * args.scenes, doc["same_rate"]))
    for label, n, r in lines:
        print(f"{args.scenario:<9} {method:<15} {label[:22]:<22} {n:>6} {r['found']:>6.2f} "
              f"{r['noise']:>6.2f} {r['shift']:>6.2f} {r['rotate']:>6.2f}")  # fmt: skip
    print(f"wrote {path}")
    return 0
