"""``skelgrasp bench sim``: the simulated pick-and-place benchmark from the shell.

Imports only argparse and pathlib at import time; MuJoCo and the rest load in :func:`run`.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ..options import add_set_option, settings_changes

if TYPE_CHECKING:
    from .config import CameraConfig, SceneConfig

__all__ = ["add_arguments", "add_bin_arguments", "bin_configs", "main", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``bench sim`` to ``parser`` (validated in :func:`run`)."""
    parser.add_argument(
        "--scenario",
        default="isolated",
        metavar="isolated|clutter|bin",
        help="bin = the clutter pile inside a bin with 10-15 cm walls (default isolated)",
    )
    parser.add_argument(
        "--objects",
        default="builtin",
        metavar="builtin|pybullet-random|DIR",
        help="object set; DIR holds DIR/<name>/*.urdf or DIR/*.urdf (default builtin)",
    )
    parser.add_argument("--rounds", default="10", metavar="N", help="rounds (default 10)")
    parser.add_argument(
        "--objects-per-round", default="5", metavar="K", help="objects per clutter or bin round (5)"
    )
    parser.add_argument(
        "--strategy",
        default="all",
        metavar="skeleton|centroid|pca|paper|all",
        help="all = skeleton, centroid and pca; paper = the literal paper method (default all)",
    )
    parser.add_argument("--seed", default="0", metavar="S", help="seed of the scenes (0)")
    add_bin_arguments(parser)
    parser.add_argument(
        "--plan-in",
        choices=("support", "camera"),
        help="plan on the support's height map (the default) or in the camera image",
    )
    add_set_option(parser)
    parser.add_argument(
        "--max-consecutive-failures",
        default=None,
        metavar="N",
        help="end a round after N failed attempts in a row; 0 = no limit (default 2, VGN)",
    )
    parser.add_argument("--workers", default="1", metavar="W", help="local processes (1)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="run on a Ray cluster")
    parser.add_argument("--no-noise", action="store_true", help="exact depth, no Kinect noise")
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder (required)")
    parser.add_argument("--resume", action="store_true", help="continue a run in --out")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def add_bin_arguments(parser: argparse.ArgumentParser) -> None:
    """The dense bin's and the tilted camera's options (``--scenario bin``), which
    ``bench sim`` and ``bench segment`` share (read by :func:`bin_configs`)."""
    parser.add_argument(
        "--layout",
        default="pile",
        metavar="pile|packed",
        help="bin: the objects dropped as a pile, or standing upright side by side (pile)",
    )
    parser.add_argument(
        "--flat-boxes",
        default="0",
        metavar="N",
        help="bin: N thin boxes (15-30 cm, 1.5-4 cm high) on the floor, below the rest (0)",
    )
    parser.add_argument(
        "--leaning",
        default="0",
        metavar="N",
        help="bin: N long boxes or cylinders (30-40 cm) leaning from the floor on the rim (0)",
    )
    parser.add_argument(
        "--camera-tilt-deg",
        default="0",
        metavar="A",
        help="bin: tilt each round's camera by a seeded 0..A deg towards the bin (0, most 60)",
    )


def bin_configs(args: argparse.Namespace) -> tuple[SceneConfig, CameraConfig]:
    """The simulator's ``(SceneConfig, CameraConfig)`` of :func:`add_bin_arguments`'s
    options; raises InputError on a bad value."""
    import math

    from ..core.errors import InputError
    from .config import BIN_LAYOUTS, MAX_CAMERA_TILT_RAD, CameraConfig, SceneConfig

    if args.layout not in BIN_LAYOUTS:
        raise InputError(f"--layout must be one of {', '.join(BIN_LAYOUTS)}, got {args.layout!r}")
    try:
        tilt_deg = float(args.camera_tilt_deg)
    except ValueError:
        raise InputError(
            f"--camera-tilt-deg must be a number, got {args.camera_tilt_deg!r}"
        ) from None
    most = math.degrees(MAX_CAMERA_TILT_RAD)
    if not 0 <= tilt_deg <= most:
        raise InputError(f"--camera-tilt-deg must be within 0 and {most:g}, got {tilt_deg:g}")
    scene = SceneConfig(
        bin_layout=args.layout,
        flat_boxes=_int(args, "flat_boxes", minimum=0),
        leaning_objects=_int(args, "leaning", minimum=0),
    )
    return scene, CameraConfig(max_tilt_rad=math.radians(tilt_deg))


def _int(args: argparse.Namespace, name: str, *, minimum: int) -> int:
    from ..core.errors import InputError

    raw = getattr(args, name)
    flag = "--" + name.replace("_", "-")
    try:
        value = int(raw)
    except (TypeError, ValueError):
        raise InputError(f"{flag} must be an integer, got {raw!r}") from None
    if value < minimum:
        raise InputError(f"{flag} must be at least {minimum}, got {value}")
    return value


def _out_folder(args: argparse.Namespace) -> Path:
    """``--out`` as a path: required, and a folder if it exists."""
    from ..core.errors import InputError

    if args.out is None:
        raise InputError("--out DIR is required")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {str(out)!r} is not a folder")
    return out


def _settings(args: argparse.Namespace) -> tuple[tuple[str, object], ...]:
    """The ``--set`` changes, ``--plan-in`` first when given."""
    settings = tuple(settings_changes(args).items())
    if args.plan_in is not None:
        settings = (("plan_in", args.plan_in), *settings)
    return settings


def standalone(
    prog: str,
    add: Callable[[argparse.ArgumentParser], None],
    run_args: Callable[[argparse.Namespace], int],
    argv: list[str] | None,
) -> int:
    """Parse ``argv`` with ``add``'s options and run; bad input is one ``error:`` line
    and exit code 2."""
    import sys

    from ..core.errors import InputError

    parser = argparse.ArgumentParser(prog=prog)
    add(parser)
    args = parser.parse_args(argv)
    try:
        return run_args(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _urdfs(objects: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The URDF paths of ``--objects`` and their object names."""
    from ..core.errors import InputError

    if objects == "builtin":
        return (), ()
    if objects == "pybullet-random":
        try:
            import pybullet_data
        except ImportError:
            raise InputError(
                "--objects pybullet-random needs the pybullet wheel's data: "
                "pip install 'skelgrasp[sim,pybullet-data]'"
            ) from None
        folder = Path(pybullet_data.getDataPath()) / "random_urdfs"
    else:
        folder = Path(objects)
    from .urdf import find_urdfs, urdf_names

    paths = find_urdfs(folder)
    return tuple(str(p) for p in paths), urdf_names(paths, folder)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark described by ``args``; raises InputError on bad input."""
    from ._mujoco import import_mujoco

    out = _out_folder(args)
    rounds = _int(args, "rounds", minimum=1)
    k = _int(args, "objects_per_round", minimum=1)
    seed = _int(args, "seed", minimum=0)
    workers = _int(args, "workers", minimum=1)
    from .config import SimConfig

    max_failures = (
        SimConfig.max_consecutive_failures
        if args.max_consecutive_failures is None
        else _int(args, "max_consecutive_failures", minimum=0)
    )
    strategies = ("skeleton", "centroid", "pca") if args.strategy == "all" else (args.strategy,)
    import_mujoco()
    from .protocol import detector_config
    from .runner import BenchSpec, run_benchmark

    settings = _settings(args)
    scene, camera = bin_configs(args)
    urdfs, names = _urdfs(args.objects)
    spec = BenchSpec(
        args.scenario, args.objects, rounds, k, strategies, seed, urdfs,
        noise=not args.no_noise, settings=settings, urdf_names=names,
        max_consecutive_failures=max_failures, scene=scene, camera=camera,
    )  # fmt: skip
    for s in strategies:
        detector_config(s, settings)  # an unknown field fails here, before any work
    doc = run_benchmark(
        spec, out, workers=workers, ray_address=args.ray, resume=args.resume,
        progress=not args.quiet,
    )  # fmt: skip
    for name, v in doc["strategies"].items():
        print(
            f"{name:9s} grasp success {100 * v['grasp_success_rate']:5.1f} % "
            f"({v['successes']}/{v['attempts']})  cleared {v['percent_cleared']:5.1f} % "
            f"({v['cleared']}/{v['objects']})  rounds {v['rounds']}"
        )
    r = doc["run"]
    rate = r["attempts_per_min"]
    print(f"{r['attempts']} attempts in {r['wall_s']:.1f} s: {rate:.1f} attempts per minute")
    print(f"wrote {out / 'results.json'}, {out / 'grasps.csv'}, {out / 'report.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m skelgrasp.sim.cli``) until the core CLI dispatches."""
    return standalone("skelgrasp bench sim", add_arguments, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
