"""``skelgrasp bench segment``: how well the detector's object regions match the
simulator's true objects, with no grasping.

Scene ``i`` is the settled pile of round ``i`` of ``bench sim`` (same seed, scenario,
objects and ``K``) seen through the noise of that round's first attempt. Each scene is
rendered once (depth, true labels, colour) and every detector *variant* runs on the
same frame, so variants differ by their settings only.

Layout of an output folder::

    OUT/config.json              what was asked (checked again by --resume)
    OUT/scenes/sNNNN.json        one scene's scores per variant, written atomically
    OUT/scenes/sNNNN.npz         its labels, valid pixels, colour and regions, for pictures
    OUT/results.json, scenes.csv, report.md, worst/*.png   rebuilt at the end
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .. import DetectorConfig, detect
from ..config import parse_setting
from ..core.errors import InputError
from ..eval.segmentation import SegmentationConfig, score_segmentation
from ..io.atomic import write_atomic
from .config import SCENARIOS, CameraConfig, SceneConfig, SimConfig, check_bin_options
from .protocol import ObjectSource, build_round_scene, detector_config, noise_seed, with_workspace
from .runner import STRATEGY_CHOICES, map_unordered, prepare_folder, progress_bar
from .segment_report import load_scenes, scene_name, write_report

__all__ = [
    "SegmentSpec",
    "Variant",
    "check_variant",
    "parse_variant",
    "run_scene",
    "run_segment_bench",
]

BASE_VARIANT = "base"


@dataclass(frozen=True)
class Variant:
    """One detector to score: a benchmark strategy (``paper`` = the literal method) and
    ``with_options`` settings (``(GROUP__FIELD, value)`` pairs, applied in order)."""

    name: str
    strategy: str = "skeleton"
    settings: tuple[tuple[str, Any], ...] = ()

    def detector(self) -> DetectorConfig:
        return detector_config(self.strategy, self.settings)


def parse_variant(text: str, base: Variant) -> Variant:
    """``NAME:GROUP.FIELD=VALUE,...`` (``strategy=paper`` picks the literal method; a
    VALUE may be a comma tuple) on top of ``base``; raises InputError on a bad name,
    setting or strategy."""
    name, sep, body = text.partition(":")
    if not sep or not name or not name.replace("_", "").replace("-", "").isalnum():
        raise InputError(f"--variant must be NAME:GROUP.FIELD=VALUE,..., got {text!r}")
    if name == BASE_VARIANT:
        raise InputError(f"--variant name {BASE_VARIANT!r} is taken by the base detector")
    strategy, settings = base.strategy, list(base.settings)
    # A comma starts the next setting only before its ``NAME=``: a value may be a tuple.
    for item in filter(None, re.split(r",(?=[A-Za-z_][\w.]*=)", body)):
        key, value = parse_setting(item)
        if key == "strategy":
            strategy = str(value)
        else:
            settings.append((key, value))
    return check_variant(Variant(name, strategy, tuple(settings)))


def check_variant(variant: Variant) -> Variant:
    """``variant``, if its strategy is known and its settings make a detector (an unknown
    field fails here, before any work); else InputError."""
    if variant.strategy not in STRATEGY_CHOICES:
        raise InputError(
            f"unknown strategy {variant.strategy!r}; choose from {', '.join(STRATEGY_CHOICES)}"
        )
    variant.detector()
    return variant


@dataclass(frozen=True)
class SegmentSpec:
    """What a segmentation benchmark computes: scenes ``0 .. scenes - 1`` of ``bench sim``'s
    ``(scenario, objects, objects_per_round, seed)`` and simulator ``scene`` and
    ``camera`` (``noise`` overriding ``camera.noise``), scored for every variant."""

    scenario: str
    objects: str
    scenes: int
    objects_per_round: int
    seed: int
    variants: tuple[Variant, ...] = (Variant(BASE_VARIANT),)
    urdfs: tuple[str, ...] = ()
    noise: bool = True
    scoring: SegmentationConfig = field(default_factory=SegmentationConfig)
    urdf_names: tuple[str, ...] = ()
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise InputError(
                f"--scenario must be one of {', '.join(SCENARIOS)}; got {self.scenario!r}"
            )
        if self.scenes < 1:
            raise InputError(f"--scenes must be at least 1, got {self.scenes}")
        if self.objects_per_round < 1:
            raise InputError(
                f"--objects-per-round must be at least 1, got {self.objects_per_round}"
            )
        names = [v.name for v in self.variants]
        if len(set(names)) != len(names):
            raise InputError(f"--variant names must differ, got {', '.join(names)}")
        for v in self.variants:
            check_variant(v)
        check_bin_options(self.scenario, self.scene, self.camera)

    @property
    def sim_config(self) -> SimConfig:
        return SimConfig(camera=replace(self.camera, noise=self.noise), scene=self.scene)

    def to_dict(self) -> dict:
        from .. import __version__

        return {
            "scenario": self.scenario,
            "objects": self.objects,
            "scenes": self.scenes,
            "objects_per_round": self.objects_per_round,
            "seed": self.seed,
            "urdfs": len(self.urdfs),
            "noise": self.noise,
            "scoring": asdict(self.scoring),
            "variants": {
                v.name: {
                    "strategy": v.strategy,
                    "settings": [list(kv) for kv in v.settings],
                    "detector": v.detector().to_dict(),
                }
                for v in self.variants
            },  # fmt: skip
            "sim": self.sim_config.to_dict(),
            "skelgrasp_version": __version__,
        }


def _detect(
    depth: np.ndarray, rgb: np.ndarray, config: DetectorConfig, cfg: SimConfig, cam_to_world
):
    """The detector on one rendered frame, with its colour image (for colour edges) and
    the scene's camera pose ``cam_to_world (4, 4)``."""
    intr = cfg.camera.intrinsics
    return detect(depth, intr, config=config, cam_to_base=cam_to_world, color=rgb)


def region_labels(masks: np.ndarray) -> np.ndarray:
    """``(H, W)`` int16: the index of the first region holding each pixel, -1 for none."""
    out = np.full(masks.shape[1:], -1, dtype=np.int16)
    for k in range(len(masks) - 1, -1, -1):
        out[masks[k]] = k
    return out


def run_scene(spec: SegmentSpec, index: int) -> tuple[dict, dict[str, np.ndarray]]:
    """Render scene ``index`` once and score every variant on it.

    Returns the scene's JSON row (``scene``, ``objects``: the kinds in the scene,
    ``variants``: name -> score dict with ``per_object``, ``timings_s``) and its arrays
    for pictures (``labels``, ``valid``, ``bgr`` and ``regions_<variant>``, each
    :func:`region_labels`).
    """
    cfg = spec.sim_config
    start = time.perf_counter()
    scene = build_round_scene(
        spec.scenario, ObjectSource(spec.objects, spec.urdfs, spec.urdf_names), spec.seed, index,
        spec.objects_per_round, cfg,
    )  # fmt: skip
    built = time.perf_counter()
    try:
        exact = scene.render_depth()
        labels = scene.render_labels()
        rgb = scene.render_rgb()
        bgr = np.ascontiguousarray(rgb[:, :, ::-1])  # for the pictures
        names = [o.kind for o in scene.objects]  # true label i is object i
        kinds = [names[i] for i in scene.active()]
        cam_to_world = scene.cam_to_world
    finally:
        scene.close()
    depth = kinect_noise_of(exact, cfg, spec.seed, index)
    valid = depth > 0
    rendered = time.perf_counter()
    row: dict[str, Any] = {"scene": index, "objects": kinds, "variants": {}}
    arrays = {"labels": labels, "valid": valid, "bgr": bgr}
    detect_s: dict[str, float] = {}
    for v in spec.variants:
        t0 = time.perf_counter()
        try:
            detector = with_workspace(v.detector(), spec.scenario, cfg)
            masks = _detect(depth, rgb, detector, cfg, cam_to_world).region_masks()
            failed = None
        except InputError as exc:  # e.g. no support found: no regions, said in the row
            masks, failed = np.zeros((0, *depth.shape), dtype=bool), str(exc)
        detect_s[v.name] = round(time.perf_counter() - t0, 3)
        score = score_segmentation(labels, masks, valid=valid, config=spec.scoring)
        row["variants"][v.name] = {**score.to_dict(), "per_object": [
            {"label": o.label, "kind": names[o.label], "visible_px": o.visible_px,
             "iou": round(o.iou, 4), "split": o.split, "merged": o.merged}
            for o in score.objects
        ]}  # fmt: skip
        if failed is not None:
            row["variants"][v.name]["detect_error"] = failed
        arrays[f"regions_{v.name}"] = region_labels(masks)
    row["timings_s"] = {
        "build": round(built - start, 3), "render": round(rendered - built, 3),
        "detect": detect_s, "total": round(time.perf_counter() - start, 3),
    }  # fmt: skip
    return row, arrays


def kinect_noise_of(exact: np.ndarray, cfg: SimConfig, seed: int, index: int) -> np.ndarray:
    """The noisy frame of round ``index``'s first attempt in ``bench sim``."""
    from .noise import kinect_noise

    return kinect_noise(exact, cfg.camera, noise_seed(seed, index, 0))


def _scene_task(task: tuple[SegmentSpec, int]) -> tuple[int, dict, dict[str, np.ndarray]]:
    spec, index = task
    return (index, *run_scene(spec, index))


def run_segment_bench(
    spec: SegmentSpec,
    out: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> dict:
    """Score every scene not yet in ``out`` and write the outputs; return results.json's
    document plus ``"run"`` (scenes computed now, wall seconds, seconds per scene).

    ``workers`` processes score scenes at once; each scene's files are written as it
    finishes, and the outputs are the same for any number of workers."""

    out = Path(out)
    prepare_folder(out, spec.to_dict(), resume, ("scenes", "worst"))
    done = {p.stem for p in (out / "scenes").glob("s*.json")}
    todo = [i for i in range(spec.scenes) if scene_name(i) not in done]
    bar = progress_bar(spec.scenes, spec.scenes - len(todo), "scene") if progress else None
    start = time.perf_counter()
    for i, row, arrays in map_unordered(_scene_task, [(spec, i) for i in todo], workers):
        write_npz(out / "scenes" / f"{scene_name(i)}.npz", arrays)
        write_atomic(out / "scenes" / f"{scene_name(i)}.json", json.dumps(row, sort_keys=True))
        if bar is not None:
            bar.update(1)  # type: ignore[attr-defined]
    if bar is not None:
        bar.close()  # type: ignore[attr-defined]
    wall = time.perf_counter() - start
    doc = write_report(spec, out, load_scenes(out, spec))
    doc["run"] = {
        "scenes": len(todo),
        "wall_s": round(wall, 2),
        "s_per_scene": round(wall / len(todo), 3) if todo else 0.0,
    }
    return doc


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write compressed arrays atomically (the .json beside it is written after it)."""
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub: bool
    write_atomic(path, buf.getvalue())
