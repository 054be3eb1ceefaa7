"""``skelgrasp bench segment``: score the detector's object regions on simulated piles.

Imports only argparse and pathlib at import time; MuJoCo and the rest load in :func:`run`.
"""

from __future__ import annotations

import argparse

from ..options import add_set_option
from .cli import add_bin_arguments

__all__ = ["add_arguments", "main", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``bench segment`` to ``parser`` (validated in :func:`run`)."""
    parser.add_argument(
        "--scenario",
        default="clutter",
        metavar="isolated|clutter|bin",
        help="the scenes of bench sim's scenario (default clutter)",
    )
    parser.add_argument(
        "--objects",
        default="builtin",
        metavar="builtin|pybullet-random|DIR",
        help="object set (default builtin)",
    )
    parser.add_argument(
        "--scenes",
        default="10",
        metavar="N",
        help="scenes: the piles of bench sim's rounds 0 .. N-1 (default 10)",
    )
    parser.add_argument(
        "--objects-per-round", default="5", metavar="K", help="objects per clutter or bin scene (5)"
    )
    parser.add_argument("--seed", default="0", metavar="S", help="seed of the scenes (0)")
    add_bin_arguments(parser)
    parser.add_argument(
        "--strategy",
        default="skeleton",
        metavar="skeleton|centroid|pca|paper",
        help="the base detector; paper = the literal paper method (regions do "
        "not depend on the other three)",
    )
    parser.add_argument(
        "--plan-in",
        choices=("support", "camera"),
        help="the base detector plans on the support (default) or the image",
    )
    add_set_option(parser)
    parser.add_argument(
        "--variant",
        dest="variants",
        action="append",
        default=[],
        metavar="NAME:GROUP.FIELD=VALUE,...",
        help="also score the base detector with these changes on the same "
        "frames (repeatable; strategy=paper picks the literal method)",
    )
    parser.add_argument(
        "--min-visible-px",
        default="200",
        metavar="PX",
        help="visible pixels a true object needs to count (200)",
    )
    parser.add_argument("--no-noise", action="store_true", help="exact depth, no Kinect noise")
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder (required)")
    parser.add_argument("--resume", action="store_true", help="continue a run in --out")
    parser.add_argument("--workers", default="1", metavar="W", help="local processes (1)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the segmentation benchmark described by ``args``; raises InputError on bad input."""
    from ._mujoco import import_mujoco
    from .cli import _int, _out_folder, _settings, _urdfs, bin_configs

    out = _out_folder(args)
    scenes = _int(args, "scenes", minimum=1)
    k = _int(args, "objects_per_round", minimum=1)
    seed = _int(args, "seed", minimum=0)
    min_px = _int(args, "min_visible_px", minimum=1)
    workers = _int(args, "workers", minimum=1)
    import_mujoco()
    from ..eval.segmentation import SegmentationConfig
    from .segment import (
        BASE_VARIANT,
        SegmentSpec,
        Variant,
        check_variant,
        parse_variant,
        run_segment_bench,
    )

    base = check_variant(Variant(BASE_VARIANT, args.strategy, _settings(args)))
    variants = (base, *(parse_variant(text, base) for text in args.variants))
    scene, camera = bin_configs(args)
    urdfs, names = _urdfs(args.objects)
    spec = SegmentSpec(
        args.scenario,
        args.objects,
        scenes,
        k,
        seed,
        variants,
        urdfs,
        noise=not args.no_noise,
        scoring=SegmentationConfig(min_visible_px=min_px),
        urdf_names=names,
        scene=scene,
        camera=camera,
    )
    doc = run_segment_bench(spec, out, resume=args.resume, progress=not args.quiet, workers=workers)
    for name, g in doc["variants"].items():
        print(
            f"{name:12s} precision {100 * g['precision']:5.1f} %  recall "
            f"{100 * g['recall']:5.1f} %  ({g['matched']} matched of {g['detected']} regions, "
            f"{g['true_objects']} true objects)  merges {g['merges']}  splits {g['splits']}  "
            f"mean IoU {g['mean_iou']:.3f}"
        )
    r = doc["run"]
    print(f"{r['scenes']} scenes in {r['wall_s']:.1f} s: {r['s_per_scene']:.2f} s per scene")
    print(f"wrote {out / 'results.json'}, {out / 'scenes.csv'}, {out / 'report.md'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m skelgrasp.sim.segment_cli``)."""
    from .cli import standalone

    return standalone("skelgrasp bench segment", add_arguments, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
