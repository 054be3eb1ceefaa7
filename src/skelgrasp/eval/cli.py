"""``skelgrasp eval cornell`` and ``skelgrasp eval frames``.

The core CLI calls :func:`add_arguments` on its ``eval`` parser and :func:`run` with the
parsed arguments. Only light modules are imported here; the detector and OpenCV load
when a command runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..core.errors import InputError
from ..options import add_ranking_options, add_set_option, ranking_changes, settings_changes
from ..options import positive_float as _positive

__all__ = ["add_arguments", "run"]

_STRATEGIES = ("skeleton", "centroid", "pca")


def _ids(text: str) -> list[int]:
    """``"100-139"`` or ``"100,105,110-112"`` -> sample numbers."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            out.extend(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected sample numbers like 100-139 or 100,105, got {text!r}"
        ) from None
    return out


def _detector_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("detector")
    g.add_argument("--strategy", choices=_STRATEGIES, default="skeleton")
    g.add_argument("--paper", action="store_true", help="the paper's literal method")
    g.add_argument(
        "--plan-in",
        choices=("support", "camera"),
        help="plan on a height map of the support (default), or in the image",
    )
    add_ranking_options(g)
    add_set_option(g)


def _output_options(p: argparse.ArgumentParser, default_out: str) -> None:
    g = p.add_argument_group("output")
    g.add_argument("--out", type=Path, default=Path(default_out),
                   help=f"folder for the CSV and gallery PNG (default {default_out})")  # fmt: skip
    g.add_argument("--json", type=Path, help="write the summary JSON here")
    g.add_argument("--quiet", action="store_true", help="print the summary only")
    g.add_argument("--resume", action="store_true",
                   help="continue a killed run in --out: keep its finished samples")  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``cornell`` and ``frames`` subcommands to the ``eval`` parser."""
    sub = parser.add_subparsers(dest="eval_command", required=True, parser_class=type(parser))

    c = sub.add_parser("cornell", help="rectangle-metric accuracy on the Cornell dataset")
    c.add_argument("dir", type=Path, help="folder in Cornell's layout")
    c.add_argument("--ids", type=_ids, help="sample numbers, e.g. 100-139")
    c.add_argument("--source", choices=("auto", "tiff", "cloud"), default="auto",
                   help="depth from d.tiff or from the original pcdNNNN.txt cloud")  # fmt: skip
    c.add_argument("--intrinsics", type=Path, help="JSON or gqcnn .intr file")
    for name, default in (("fx", 525.0), ("fy", 525.0), ("cx", 319.5), ("cy", 239.5)):
        c.add_argument(f"--{name}", type=float, help=f"default {default} (Kinect colour)")
    c.add_argument("--width", type=int, help="image width (default 640)")
    c.add_argument("--height", type=int, help="image height (default 480)")
    c.add_argument("--focal-scale", type=_positive, default=1.0,
                   help="multiply fx and fy, for sensitivity runs (default 1)")  # fmt: skip
    c.add_argument("--length", choices=("opening", "max"), default="opening",
                   help="predicted rectangle length: the needed opening or the gripper's "
                   "maximum (default opening)")  # fmt: skip
    c.add_argument("--gallery-max", type=int, default=60, help="failures drawn (default 60)")
    _detector_options(c)
    _output_options(c, "cornell_eval")

    f = sub.add_parser("frames", help="proxy metrics on unlabelled real depth frames")
    f.add_argument("dir", type=Path, help="folder of depth_KEY.npy|png (+ segmask_, color_)")
    f.add_argument("--intrinsics", type=Path, required=True, help="JSON or gqcnn .intr file")
    f.add_argument("--depth-scale", type=_positive, default=0.001, help="m per PNG unit")
    f.add_argument("--stages", action="store_true", help="also write each stages picture")
    _detector_options(f)
    _output_options(f, "frames_eval")


def _config(args: argparse.Namespace) -> Any:
    from ..config import DetectorConfig

    base = DetectorConfig.paper(args.strategy) if args.paper else DetectorConfig(args.strategy)
    settings = settings_changes(args)
    if args.plan_in is not None:
        settings["plan_in"] = args.plan_in
    settings.update(ranking_changes(args))
    try:
        return base.with_options(**settings)
    except (TypeError, AttributeError) as exc:
        raise InputError(f"bad --set: {exc}") from None


def _cornell_intrinsics(args: argparse.Namespace) -> Any:
    from ..io.intrinsics import load_intrinsics
    from .cornell import CORNELL_INTRINSICS

    if args.intrinsics is not None:
        intr = load_intrinsics(args.intrinsics)
    else:
        base: dict[str, object] = dict(CORNELL_INTRINSICS.to_dict())
        for name in ("fx", "fy", "cx", "cy", "width", "height"):
            if getattr(args, name) is not None:
                base[name] = getattr(args, name)
        intr = type(CORNELL_INTRINSICS).from_dict(base)
    return intr.scaled(args.focal_scale) if args.focal_scale != 1.0 else intr


def _prepare_out(path: Path) -> None:
    if path.exists() and not path.is_dir():
        raise InputError(f"--out {str(path)!r} exists and is not a folder")
    if not path.parent.is_dir():
        raise InputError(f"the folder of --out, {str(path.parent)!r}, does not exist")


def _check_json(path: Path | None) -> None:
    if path is not None and not path.parent.is_dir():
        raise InputError(f"the folder of --json, {str(path.parent)!r}, does not exist")


def _run_cornell(args: argparse.Namespace) -> int:
    from ..io.atomic import save_json
    from ..io.files import load_color
    from ..io.viz import depth_to_bgr, save_png
    from .cornell import evaluate_sample, find_cornell_samples, load_cornell_depth, summary
    from .gallery import tile_grid
    from .report import cornell_tile, write_csv
    from .store import SampleStore

    _prepare_out(args.out)
    _check_json(args.json)
    config = _config(args)
    intr = _cornell_intrinsics(args)
    samples = find_cornell_samples(args.dir, ids=args.ids)
    extra = {
        "intrinsics": intr.to_dict(),
        "length": args.length,
        "paper": bool(args.paper),
        "settings": settings_changes(args),
    }
    wanted = {"command": "cornell", "dir": str(args.dir.resolve()), "source": args.source,
              "samples": [s.sample_id for s in samples], "config": config.to_dict(),
              **extra}  # fmt: skip
    store = SampleStore(args.out, wanted, resume=args.resume)

    results, tiles = [], []
    for sample in samples:
        done = store.get(sample.sample_id)
        if done is None:
            r = evaluate_sample(sample, intrinsics=intr, config=config, length=args.length,
                                source=args.source)  # fmt: skip
            tile = None
            if not r.correct:
                if sample.color_path is not None:
                    color = load_color(sample.color_path, intr.shape)
                else:
                    color = depth_to_bgr(load_cornell_depth(sample, intr, source=args.source))
                tile = cornell_tile(r, color)
            store.put(sample.sample_id, r.to_dict(), tile)
            if not args.quiet:
                d = r.to_dict()
                print(f"{r.sample_id}  {'ok  ' if r.correct else 'FAIL'}  {r.failure:<11} "
                      f"iou={d['best_iou_any_angle']}  d_angle={d['angle_error_deg']}  "
                      f"{r.time_ms:.0f} ms", flush=True)  # fmt: skip
            done = store.get(sample.sample_id)
            assert done is not None
        results.append(done[0])
        tiles.append(done[1])
    doc = summary(results, strategy=config.strategy, extra=extra)  # type: ignore[arg-type]
    fails = [t for r, t in zip(results, tiles, strict=True) if not r.correct and t is not None]
    gallery = tile_grid(fails[: args.gallery_max], columns=5, tile_width=320)
    write_csv(args.out / "per_sample.csv", doc["per_sample"])
    save_png(args.out / "failures.png", gallery)
    if args.json is not None:
        save_json(args.json, doc)
    n_ok = sum(r.correct for r in results)
    fk = ", ".join(f"{k} {v}" for k, v in doc["failures"].items()) or "none"
    print(f"cornell accuracy {doc['accuracy']:.3f} ({n_ok}/{doc['n']})  strategy "
          f"{config.strategy}  fx {intr.fx:g}  skipped rows {doc['skipped_rows']}  "
          f"failures: {fk}")  # fmt: skip
    print(f"wrote {args.out / 'per_sample.csv'}, {args.out / 'failures.png'}"
          + (f", {args.json}" if args.json else ""))  # fmt: skip
    return 0


def _run_frames(args: argparse.Namespace) -> int:
    from ..io.atomic import save_json
    from ..io.files import load_color
    from ..io.intrinsics import load_intrinsics
    from ..io.viz import depth_to_bgr, save_png, stages_image
    from .frames import evaluate_frame, find_frames, frames_summary, load_segmask
    from .report import frames_gallery, frames_tile, write_csv
    from .store import SampleStore

    _prepare_out(args.out)
    _check_json(args.json)
    config = _config(args)
    intr = load_intrinsics(args.intrinsics)
    frames = find_frames(args.dir)
    extra = {"intrinsics": intr.to_dict(), "paper": bool(args.paper),
             "settings": settings_changes(args)}  # fmt: skip
    wanted = {"command": "frames", "dir": str(args.dir.resolve()), "depth_scale": args.depth_scale,
              "frames": [f.name for f in frames], "stages": bool(args.stages),
              "config": config.to_dict(), **extra}  # fmt: skip
    store = SampleStore(args.out, wanted, resume=args.resume)

    results, tiles = [], []
    for frame in frames:
        done = store.get(frame.name)
        if done is None:
            res, det = evaluate_frame(frame, intr, config=config, depth_scale=args.depth_scale)
            color = None if frame.color_path is None else load_color(frame.color_path, intr.shape)
            mask = None
            if frame.segmask_path is not None:
                mask = load_segmask(frame.segmask_path, intr.shape)
            base = color if color is not None else depth_to_bgr(det.depth)
            if args.stages:  # before the record that marks the frame done
                args.out.mkdir(exist_ok=True)
                stem = frame.name.rsplit(".", 1)[0].replace("/", "_")
                save_png(args.out / f"stages_{stem}.png", stages_image(det, color))
            store.put(frame.name, res.to_dict(), frames_tile(res, base, mask))
            if not args.quiet:
                d = res.to_dict()
                print(f"{res.name:<28} {'ok  ' if res.success else 'FAIL'}  found={d['found']}  "
                      f"in_mask={d['centre_in_mask']}  out_mask={d['fingers_outside_mask']}  "
                      f"free={d['fingers_free']}  {res.time_ms:.0f} ms", flush=True)  # fmt: skip
            done = store.get(frame.name)
            assert done is not None
        results.append(done[0])
        tiles.append(done[1])
    doc = frames_summary(results, strategy=config.strategy, extra=extra)  # type: ignore[arg-type]
    save_png(args.out / "gallery.png", frames_gallery(tiles))  # type: ignore[arg-type]
    write_csv(args.out / "per_frame.csv", doc["per_frame"])
    if args.json is not None:
        save_json(args.json, doc)
    print(f"frames {doc['n']}  strategy {config.strategy}  found {doc['found_rate']}  "
          f"centre_in_mask {doc['centre_in_mask_rate']}  fingers_outside_mask "
          f"{doc['fingers_outside_mask_rate']}  fingers_free {doc['fingers_free_rate']}  "
          f"success {doc['success_rate']}")  # fmt: skip
    print(f"wrote {args.out / 'gallery.png'}" + (f", {args.json}" if args.json else ""))
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the parsed ``eval`` subcommand; returns the exit code."""
    if args.eval_command == "cornell":
        return _run_cornell(args)
    if args.eval_command == "frames":
        return _run_frames(args)
    raise InputError(f"unknown eval command {args.eval_command!r}")
