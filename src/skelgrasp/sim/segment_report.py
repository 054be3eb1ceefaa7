"""results.json, scenes.csv, report.md and pictures of ``bench segment`` from its scenes/.

``results.json`` and ``scenes.csv`` hold no timings, so they are identical however often
a run was interrupted and resumed; seconds per scene go to report.md.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from ..eval.segmentation import summarize
from ..io.atomic import write_atomic
from .report import dense_bin_line, segmentation_table

__all__ = ["SCENE_FIELDS", "load_scenes", "per_kind", "scene_name", "worst_scenes", "write_report"]

SCENE_FIELDS = (
    "scene", "variant", "objects", "true_objects", "detected", "matched", "merges", "splits",
    "ignored", "mean_iou",
)  # fmt: skip
_WORST = 4


def load_scenes(out: Path, spec) -> list[dict]:
    """The finished scenes' rows, in scene order."""
    rows = []
    for i in range(spec.scenes):
        path = out / "scenes" / f"{scene_name(i)}.json"
        if path.exists():
            rows.append(json.loads(path.read_text()))
    return rows


def _errors(score: dict) -> int:
    """Missed objects plus false regions plus merges and splits."""
    misses = score["true_objects"] - score["matched"]
    return misses + score["detected"] - score["matched"] + score["merges"] + score["splits"]


def worst_scenes(rows: list[dict], variant: str, n: int = _WORST) -> list[dict]:
    """The ``n`` scenes with the most errors of ``variant`` (ties: lower index), none clean."""
    bad = [r for r in rows if _errors(r["variants"][variant])]
    return sorted(bad, key=lambda r: (-_errors(r["variants"][variant]), r["scene"]))[:n]


def per_kind(rows: list[dict], variant: str) -> dict[str, dict[str, int]]:
    """Counted true objects of each kind and how many of them ``variant`` matched, split
    and merged, over all scenes, kinds sorted."""
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        for o in r["variants"][variant]["per_object"]:
            k = out.setdefault(o["kind"], {"objects": 0, "matched": 0, "split": 0, "merged": 0})
            k["objects"] += 1
            k["matched"] += int(o["iou"] > 0)
            k["split"] += int(o["split"])
            k["merged"] += int(o["merged"])
    return dict(sorted(out.items()))


def _kind_table(doc: dict) -> list[str]:
    variants = list(doc["variants"])
    kinds = sorted({k for v in variants for k in doc["variants"][v]["per_kind"]})
    lines = ["| kind | objects | " + " | ".join(f"{v}: matched / split / merged" for v in variants)
             + " |", "|---|---|" + "---|" * len(variants)]  # fmt: skip
    for kind in kinds:
        cells = []
        for v in variants:
            k = doc["variants"][v]["per_kind"].get(kind, {"matched": 0, "split": 0, "merged": 0})
            cells.append(f"{k['matched']} / {k['split']} / {k['merged']}")
        n = doc["variants"][variants[0]]["per_kind"].get(kind, {}).get("objects", 0)
        lines.append(f"| {kind} | {n} | " + " | ".join(cells) + " |")
    return lines


def _csv(rows: list[dict], variants: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(SCENE_FIELDS)
    for r in rows:
        for v in variants:
            s = r["variants"][v]
            w.writerow([r["scene"], v, ";".join(r["objects"]), *(s[k] for k in SCENE_FIELDS[3:])])
    return buf.getvalue()


_PALETTE = np.array(
    [[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48],
     [145, 30, 180], [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212],
     [0, 128, 128], [170, 110, 40]], dtype=np.uint8,
)[:, ::-1]  # fmt: skip


def _overlay(bgr: np.ndarray, labels: np.ndarray, valid: np.ndarray, title: str) -> np.ndarray:
    """Colour every label over a dimmed grey copy of the frame (so that colour means a
    label only); invalid depth in black."""
    import cv2

    grey = cv2.cvtColor(np.ascontiguousarray(bgr), cv2.COLOR_BGR2GRAY)
    img = cv2.cvtColor((grey * 0.5).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    img[~valid] = 0
    on = labels >= 0
    colours = _PALETTE[labels[on] % len(_PALETTE)]
    img[on] = (0.35 * img[on] + 0.65 * colours).astype(np.uint8)
    cv2.rectangle(img, (0, 0), (img.shape[1], 24), (0, 0, 0), -1)
    cv2.putText(img, title, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    return img


def scene_picture(arrays, row: dict, variants: list[str]) -> bytes:
    """PNG: the true objects beside every variant's regions (colours are per panel)."""
    import cv2

    layers = [arrays["labels"], *(arrays[f"regions_{v}"] for v in variants)]
    rows, cols = np.nonzero(arrays["labels"] >= 0)
    h, w = arrays["valid"].shape
    pad = 60
    crop: tuple[slice, slice] = np.s_[:, :]
    if len(rows):  # the part of the frame around the true objects
        top, left = max(rows.min() - pad, 0), max(cols.min() - pad, 0)
        bottom, right = min(rows.max() + pad, h), min(cols.max() + pad, w)
        right = max(right, min(left + 360, w))  # room for the titles
        crop = np.s_[top:bottom, left:right]
    bgr, valid = arrays["bgr"][crop], arrays["valid"][crop]
    titles = [f"scene {row['scene']}: true objects"]
    for v in variants:
        s = row["variants"][v]
        titles.append(f"{v}: {s['matched']}/{s['true_objects']} matched, {s['detected']} "
                      f"regions, {s['merges']} merged, {s['splits']} split")  # fmt: skip
    panels = [_overlay(bgr, layer[crop], valid, t) for layer, t in zip(layers, titles)]
    ok, png = cv2.imencode(".png", np.concatenate(panels, axis=1))
    return png.tobytes() if ok else b""


def _timing_lines(rows: list[dict], variants: list[str]) -> list[str]:
    timed = [r["timings_s"] for r in rows if "timings_s" in r]
    if not timed:
        return []
    mean = lambda xs: float(np.mean(xs))  # noqa: E731
    detect = ", ".join(f"{v} {mean([t['detect'][v] for t in timed]):.2f} s" for v in variants)
    return ["", f"Speed: {mean([t['total'] for t in timed]):.2f} s per scene on average "
            f"(build and settle {mean([t['build'] for t in timed]):.2f} s, render and noise "
            f"{mean([t['render'] for t in timed]):.2f} s, detect and score: {detect}), "
            f"{len(timed)} scenes."]  # fmt: skip


def _markdown(spec, doc: dict, rows: list[dict], pictures: list[tuple[str, dict]]) -> str:
    variants = list(doc["variants"])
    k = 1 if spec.scenario == "isolated" else spec.objects_per_round
    lines = [
        f"# Segmentation: {spec.scenario}, objects {spec.objects}", "",
        f"{spec.scenes} scenes (the piles of `bench sim` rounds 0-{spec.scenes - 1}), {k} "
        f"object(s) per scene, seed {spec.seed}, depth noise {'on' if spec.noise else 'off'}.",
        *dense_bin_line(spec.sim_config),
        "",
        "A region matches a true object at mask IoU > "
        f"{spec.scoring.min_iou:g} (one to one, greedy by IoU); true objects with fewer than "
        f"{spec.scoring.min_visible_px} visible valid pixels are ignored. A merge is a region "
        f"covering >= {100 * spec.scoring.merge_cover_fraction:g} % of each of two or more "
        f"true objects, a split a true object covered >= "
        f"{100 * spec.scoring.split_cover_fraction:g} % each by two or more regions "
        "(docs/segment.md).", "",
    ]  # fmt: skip
    lines += segmentation_table(doc["variants"], "variant")
    lines += ["", "Per object kind (counted true objects; a merged object is held by a region "
              "that holds another one too):", ""] + _kind_table(doc)  # fmt: skip
    lines += ["", "Variants:", ""]
    for v in spec.variants:
        sets = ", ".join(f"{key.replace('__', '.')}={val}" for key, val in v.settings) or "-"
        lines.append(f"- **{v.name}**: strategy {v.strategy}, settings {sets}")
    lines += _timing_lines(rows, variants)
    if pictures:
        lines += ["", f"## Worst scenes ({variants[0]})", "",
                  "Left: the true objects; then each variant's regions.", ""]  # fmt: skip
        for name, row in pictures:
            lines += [f"### scene {row['scene']}: {', '.join(row['objects'])}", "",
                      f"![{name}](worst/{name})", ""]  # fmt: skip
    return "\n".join(lines) + "\n"


def write_report(spec, out: Path, rows: list[dict]) -> dict:
    """Write results.json, scenes.csv, report.md and the worst scenes' pictures; return
    results.json's document."""
    variants = [v.name for v in spec.variants]
    doc = {
        "variants": {
            v: {**summarize(r["variants"][v] for r in rows), "per_kind": per_kind(rows, v)}
            for v in variants
        },
        "scenes": [{k: r[k] for k in ("scene", "objects", "variants")} for r in rows],
        "config": json.loads((out / "config.json").read_text()),
    }
    write_atomic(out / "results.json", json.dumps(doc, indent=1))
    write_atomic(out / "scenes.csv", _csv(rows, variants))
    pictures = []
    for stale in (out / "worst").glob("*.png"):  # the worst scenes change as scenes are added
        stale.unlink()
    for row in worst_scenes(rows, variants[0]) if variants else []:
        name = f"{scene_name(row['scene'])}.png"
        with np.load(out / "scenes" / f"{scene_name(row['scene'])}.npz") as arrays:
            write_atomic(out / "worst" / name, scene_picture(arrays, row, variants))
        pictures.append((name, row))
    write_atomic(out / "report.md", _markdown(spec, doc, rows, pictures))
    return doc


def scene_name(index: int) -> str:
    return f"s{index:04d}"
