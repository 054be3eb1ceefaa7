"""results.json, grasps.csv and report.md (with PNG plots) from the finished rounds."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable
from pathlib import Path

from ..eval.segmentation import summarize
from ..io.atomic import write_atomic
from .protocol import RoundResult

__all__ = ["CSV_FIELDS", "dense_bin_line", "segmentation_table", "write_report"]

CSV_FIELDS = (
    "round", "attempt", "strategy", "object", "success", "reason", "hit",
    "u_px", "v_px", "angle_rad", "opening_m", "x_m", "y_m", "z_m", "yaw_rad", "grasp_on",
    "seg_true_objects", "seg_detected", "seg_matched", "seg_merges", "seg_splits", "picture",
)  # fmt: skip


def _savefig(fig, path: Path) -> None:
    """Save a figure atomically: a kill never leaves half a PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, dpi=100, format="png")
    write_atomic(path, buf.getvalue())


def _csv(results: list[RoundResult]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    rows = sorted(
        (a for r in results for a in r.attempts), key=lambda a: (a.round, a.strategy, a.attempt)
    )
    for a in rows:
        w.writerow([getattr(a, f) for f in CSV_FIELDS])
    return buf.getvalue()


def _plots(out: Path, strategies: dict) -> list[str]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    names = list(strategies)
    made = []
    fig, ax = plt.subplots(figsize=(5, 3))
    rates = [100 * strategies[s]["grasp_success_rate"] for s in names]
    cleared = [strategies[s]["percent_cleared"] for s in names]
    x = range(len(names))
    ax.bar([i - 0.2 for i in x], rates, 0.4, label="grasp success %")
    ax.bar([i + 0.2 for i in x], cleared, 0.4, label="% cleared")
    ax.set_xticks(list(x), names)
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _savefig(fig, out / "success_per_strategy.png")
    plt.close(fig)
    made.append("success_per_strategy.png")

    kinds = sorted({k for s in names for k in strategies[s]["per_object"]})
    totals = {
        k: sum(strategies[s]["per_object"].get(k, {}).get("attempts", 0) for s in names)
        for k in kinds
    }  # noqa: E501
    kinds = sorted(kinds, key=lambda k: -totals[k])[:20]
    if kinds:
        fig, ax = plt.subplots(figsize=(max(5, 0.5 * len(kinds) * len(names)), 3))
        width = 0.8 / len(names)
        for j, s in enumerate(names):
            po = strategies[s]["per_object"]
            vals = [
                100 * po[k]["successes"] / po[k]["attempts"] if k in po and po[k]["attempts"] else 0
                for k in kinds
            ]  # noqa: E501
            ax.bar([i + j * width for i in range(len(kinds))], vals, width, label=s)
        ax.set_xticks(
            [i + 0.4 - width / 2 for i in range(len(kinds))], kinds, rotation=45, fontsize=7
        )  # noqa: E501
        ax.set_ylabel("grasp success %")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=7)
        fig.tight_layout()
        _savefig(fig, out / "success_per_object.png")
        plt.close(fig)
        made.append("success_per_object.png")
    return made


def segmentation_table(summaries: dict[str, dict], first: str) -> list[str]:
    """Markdown table rows of :func:`~skelgrasp.eval.segmentation.summarize` totals, one
    per name, the names in the column ``first``."""
    lines = [
        f"| {first} | frames | true objects | detected | matched | precision | recall "
        "| merges | splits | mean IoU |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, g in summaries.items():
        lines.append(
            f"| {name} | {g['frames']} | {g['true_objects']} | {g['detected']} | {g['matched']} "
            f"| {100 * g['precision']:.1f} % | {100 * g['recall']:.1f} % | {g['merges']} "
            f"| {g['splits']} | {g['mean_iou']:.3f} |"
        )
    return lines


def dense_bin_line(sim) -> list[str]:
    """The report's line on a dense bin and a tilted camera (``SimConfig`` ``sim``), if any."""
    s, cam = sim.scene, sim.camera
    if not s.fills_bin_densely and cam.max_tilt_rad <= 0:
        return []
    parts = [f"layout {s.bin_layout}", f"{s.flat_boxes} flat box(es)",
             f"{s.leaning_objects} leaning object(s)"]  # fmt: skip
    if cam.max_tilt_rad > 0:
        parts.append(f"camera tilted 0-{math.degrees(cam.max_tilt_rad):g} deg per round")
    return ["", "Bin: " + ", ".join(parts) + " (docs/sim.md)."]


def _markdown(spec, strategies: dict, results: list[RoundResult], plots: list[str]) -> str:
    lines = [
        f"# Simulated pick-and-place: {spec.scenario}, objects {spec.objects}",
        "",
        f"{spec.rounds} rounds, {1 if spec.scenario == 'isolated' else spec.objects_per_round} "
        f"object(s) per round, seed {spec.seed}, depth noise {'on' if spec.noise else 'off'}.",
        *dense_bin_line(spec.sim_config),
        "",
        "| strategy | rounds | attempts | successes | grasp success | objects | cleared "
        "| % cleared | wall grasps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s, v in strategies.items():
        lines.append(
            f"| {s} | {v['rounds']} | {v['attempts']} | {v['successes']} | "
            f"{100 * v['grasp_success_rate']:.1f} % | {v['objects']} | {v['cleared']} | "
            f"{v['percent_cleared']:.1f} % | {v['wall_grasps']} "
            f"({100 * v['wall_grasp_rate']:.1f} %) |"
        )
    tilts = sorted(r.camera_tilt_rad for r in results if r.camera_tilt_rad is not None)
    if tilts:
        lines += ["", f"Camera tilts {math.degrees(tilts[0]):.1f}-{math.degrees(tilts[-1]):.1f} "
                  "deg from straight down (seeded per round)."]  # fmt: skip
    heights = sorted(r.bin_wall_height_m for r in results if r.bin_wall_height_m is not None)
    if heights:
        lines += ["", f"Bin walls {100 * heights[0]:.1f}-{100 * heights[-1]:.1f} cm high "
                  "(seeded per round). A wall grasp is an attempt whose grasp centre lies on a "
                  "bin wall or its rim, from the simulator's geometry: the first surface "
                  "straight below the centre is a wall, or the centre is on no object and "
                  f"within {100 * spec.sim_config.scene.wall_grasp_tolerance_m:.1f} cm of a "
                  "wall."]  # fmt: skip
    lines += ["", "## Segmentation of the attempts' frames", "",
              "Object regions against the simulator's true labels (docs/segment.md): a region "
              "matches an object at mask IoU > 0.5.", "",
              ]  # fmt: skip
    lines += segmentation_table({s: v["segmentation"] for s, v in strategies.items()}, "strategy")
    lines += ["", "## What the grasp centre lay on", ""]
    for s, v in strategies.items():
        on = ", ".join(f"{k}: {n}" for k, n in v["grasp_on"].items()) or "no attempts"
        lines.append(f"- **{s}**: {on}")
    lines += ["", "## Failures", ""]
    for s, v in strategies.items():
        reasons = ", ".join(f"{k}: {n}" for k, n in v["failure_reasons"].items()) or "none"
        lines.append(f"- **{s}**: {reasons}")
    lines += ["", "## Round ends", "",
              "Why each round ended, and how many objects were then left on the table "
              "(in the bin); the others not cleared were knocked off during an attempt.",
              "", "| strategy | round ended by | rounds | objects left |",
              "|---|---|---|---|"]  # fmt: skip
    for s, v in strategies.items():
        for end, row in v["round_ends"].items():
            lines.append(f"| {s} | {end} | {row['rounds']} | {row['objects_left']} |")
    wall = sum(r.wall_s for r in results)
    n_att = sum(len(r.attempts) for r in results)
    if wall > 0:
        lines += ["", f"Compute: {n_att} attempts in {wall:.0f} s of task time "
                  f"({n_att / wall * 60:.1f} attempts per minute per worker)."]  # fmt: skip
    lines += [""] + [f"![{p}]({p})" for p in plots]
    pics = sorted(
        ((a.picture, a) for r in results for a in r.attempts if a.picture), key=lambda t: t[0]
    )[:8]
    if pics:
        lines += ["", "## Some failed attempts", "",
                  "Panels: boundary and loops, regions and skeletons, candidates, chosen grasp, "
                  "and the view camera with the hand at the grasp, after closing.", ""]  # fmt: skip
        for name, a in pics:
            lines += [f"### round {a.round}, {a.strategy}, attempt {a.attempt}: {a.object}, "
                      f"{a.reason} (hand touched: {a.hit or 'nothing'})", "",
                      f"![{name}](failures/{name})", ""]  # fmt: skip
    return "\n".join(lines) + "\n"


def write_report(spec, out: Path, results: list[RoundResult]) -> dict:
    """Write results.json, grasps.csv, report.md and plots; return results.json's document."""
    strategies = aggregate(results, spec.strategies)
    doc = {"strategies": strategies, "config": json.loads((out / "config.json").read_text())}
    write_atomic(out / "results.json", json.dumps(doc, indent=1, sort_keys=False))
    write_atomic(out / "grasps.csv", _csv(results))
    plots = _plots(out, strategies)
    write_atomic(out / "report.md", _markdown(spec, strategies, results, plots))
    return doc


def aggregate(results: Iterable[RoundResult], strategies: Iterable[str]) -> dict:
    """The ``strategies`` block of results.json."""
    out: dict = {}
    results = list(results)
    for s in strategies:
        mine = [r for r in results if r.strategy == s]
        atts = [a for r in mine for a in r.attempts]
        succ = sum(a.success for a in atts)
        spawned = sum(r.spawned for r in mine)
        cleared = sum(r.cleared for r in mine)
        per_object: dict[str, dict[str, int]] = {}
        for a in atts:
            row = per_object.setdefault(a.object, {"attempts": 0, "successes": 0})
            row["attempts"] += 1
            row["successes"] += int(a.success)
        reasons: dict[str, int] = {}
        for a in atts:
            if not a.success:
                reasons[a.reason] = reasons.get(a.reason, 0) + 1
        grasp_on: dict[str, int] = {}
        for a in atts:
            grasp_on[a.grasp_on or "-"] = grasp_on.get(a.grasp_on or "-", 0) + 1
        walls = grasp_on.get("wall", 0)
        ends: dict[str, dict[str, int]] = {}
        for r in mine:
            row = ends.setdefault(r.end, {"rounds": 0, "objects_left": 0})
            row["rounds"] += 1
            row["objects_left"] += r.left
        out[s] = {
            "attempts": len(atts),
            "successes": succ,
            "grasp_success_rate": round(succ / len(atts), 4) if atts else 0.0,
            "objects": spawned,
            "cleared": cleared,
            "percent_cleared": round(100 * cleared / spawned, 2) if spawned else 0.0,
            "rounds": len(mine),
            "wall_grasps": walls,
            "wall_grasp_rate": round(walls / len(atts), 4) if atts else 0.0,
            "grasp_on": dict(sorted(grasp_on.items(), key=lambda kv: (-kv[1], kv[0]))),
            "failure_reasons": dict(sorted(reasons.items(), key=lambda kv: -kv[1])),
            "round_ends": dict(sorted(ends.items(), key=lambda kv: (-kv[1]["rounds"], kv[0]))),
            "objects_left": sum(r.left for r in mine),
            "per_object": dict(sorted(per_object.items())),
            "segmentation": summarize(a.segmentation() for a in atts),
        }
    return out
