"""``skelgrasp selftest fuzz``: hostile inputs for every loader, the detector and the CLI.

One generator, :func:`make_case`, builds case ``i`` of seed ``s`` from
``SeedSequence([s, i])`` alone, so a case is reproducible on its own
(``skelgrasp selftest fuzz --seed S --case I`` reruns it and shows its traceback). The
tests draw case numbers with hypothesis and run the very same cases.

A case is one call: a loader of :mod:`skelgrasp.io` or :mod:`skelgrasp.io.intrinsics` on
a written (and often truncated or bit-flipped) file (the intrinsics in every format
``--intrinsics`` reads: JSON, gqcnn, ROS camera_info YAML, CameraInfo dumps, Open3D, a
bare K), a ROS image message decoded by :mod:`skelgrasp.io.messages` (raw, compressedDepth
PNG and RVL, 16-bit and quantized 32-bit, JPEG/PNG colour; hostile headers and
payloads), a small ROS 1 or ROS 2 bag read frame by frame by
:func:`skelgrasp.io.bag.read_bag` (written with rosbags, then often damaged; skipped where
rosbags is not installed), :func:`~skelgrasp.detect` or
:func:`~skelgrasp.detect_cloud` on an odd array (wrong dtype or number of dimensions,
empty, 1x1, NaN, inf, negative, huge, tiny or denormal depths, one valid pixel, constant
depth, hostile intrinsics, configs and transforms), or the ``skelgrasp detect`` command
line run in-process through :func:`skelgrasp.cli.main` with the process's stdout and
stderr file descriptors captured (so C libraries' messages count too). Most images are
tiny (at most 48x48), so a case takes about a millisecond.

Outcomes:

* ``result``: the call returned (the CLI: exit 0, and its JSON is there and parses);
* ``clean error``: an :class:`~skelgrasp.core.errors.InputError` with a one-line message (the
  CLI: exit 2, stderr exactly one ``error: ...`` line, no output file written);
* ``crash``: anything else: another exception, a warning (warnings are errors here, as in
  the tests), or anything printed on stderr by the call itself (a C library's own line);
* ``hang``: no answer within ``--limit-s``. Cases run in worker processes; a worker that
  does not answer in time is killed and replaced, so a hang is counted, never waited on.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .core.bounds import OUT_OF_MEMORY
from .core.errors import InputError

__all__ = ["CaseOutcome", "FuzzSummary", "add_arguments", "fuzz", "make_case", "run", "run_case"]

_MAX_SIDE_PX = 48
_OVER = "over: "  # a case's verdict that starts so is over the limits
_DTYPES = (
    "float32",
    "float64",
    "float16",
    "int8",
    "uint8",
    "uint16",
    "int32",
    "int64",
    "bool",
    "complex64",
    "object",
    "<U4",
)
_HOSTILE_FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    0.0,
    -1.0,
    1e308,
    1e-308,
    5e-324,
    1e-30,
    1e30,
    1e12,
    1e-12,
)

# (kind, weight): the share of each kind of case.
_KINDS = (
    ("detect", 30),
    ("detect_cloud", 12),
    ("load_depth", 20),
    ("load_cloud", 10),
    ("load_intrinsics", 8),
    ("load_transform", 8),
    ("load_color", 2),
    ("cli", 10),
    ("message", 6),
    ("bag", 4),
)


@dataclass(frozen=True)
class Case:
    """One fuzz case: ``run(tmp_dir)`` does the call; ``kind`` and ``what`` describe it."""

    index: int
    kind: str
    what: str
    run: Callable[[Path], str | None]


@dataclass(frozen=True)
class CaseOutcome:
    """``status`` is ``result``, ``error`` (clean), ``crash``, ``hang`` or ``over`` (the
    time or memory limit); ``peak_mb`` is the worker's peak RSS after the case."""

    seed: int
    index: int
    kind: str
    what: str
    status: str
    ms: float
    peak_mb: float = 0.0
    detail: str = ""


# --------------------------------------------------------------------------- arrays


def _scene_depth(rng: np.random.Generator) -> np.ndarray:
    """A small top-down table scene: a tilted plane with a few boxes, some holes."""
    h, w = (int(x) for x in rng.integers(8, _MAX_SIDE_PX + 1, size=2))
    z0 = rng.uniform(0.3, 1.5)
    rows, cols = np.mgrid[0:h, 0:w]
    depth = z0 + rng.uniform(-1e-3, 1e-3) * rows + rng.uniform(-1e-3, 1e-3) * cols
    for _ in range(int(rng.integers(0, 4))):
        r0, c0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        r1, c1 = r0 + int(rng.integers(2, h // 2 + 3)), c0 + int(rng.integers(2, w // 2 + 3))
        depth[r0:r1, c0:c1] -= rng.uniform(0.01, 0.12)
    depth += rng.normal(0, rng.choice([0.0, 1e-3, 5e-3]), size=depth.shape)
    depth[rng.random(depth.shape) < rng.choice([0.0, 0.02, 0.3])] = 0.0
    return depth.astype(np.float32)


def _corrupt_values(rng: np.random.Generator, depth: np.ndarray) -> np.ndarray:
    """Replace the values: scales to tiny/denormal/huge, NaN/inf/negative, a single pixel..."""
    d = depth.astype(np.float64)
    pick = int(rng.integers(0, 12))
    if pick == 0:
        d = d * float(rng.choice([1e-30, 1e-40, 1e-45, 1e-300, 1e30, 1e38, 1e300, -1.0]))
    elif pick == 1:
        frac = rng.uniform(0, 1)
        d[rng.random(d.shape) < frac] = float(rng.choice([math.nan, math.inf, -math.inf, -1.0]))
    elif pick == 2:
        d = np.full(d.shape, float(rng.choice([0.5, 1e-30, 1e30, 0.0, math.nan])))
    elif pick == 3:  # a single valid pixel
        keep = d.flat[int(rng.integers(0, d.size))] if d.size else 0.5
        d = np.zeros(d.shape)
        if d.size:
            d.flat[int(rng.integers(0, d.size))] = keep
    elif pick == 4:
        d[rng.random(d.shape) < 0.05] = float(rng.choice([1e30, 1e-30, 5e-324, 1e308]))
    elif pick == 5:
        d = rng.uniform(-1, 3, size=d.shape)  # white noise, half invalid
    return d


def _odd_dtype(rng: np.random.Generator, arr: np.ndarray) -> object:
    name = str(rng.choice(_DTYPES))
    with np.errstate(all="ignore"):
        if name == "object":
            return arr.astype(object)
        if name == "<U4":
            return arr.astype("<U4")
        if name == "bool":
            return arr > 0.5
        if np.issubdtype(np.dtype(name), np.integer):
            info = np.iinfo(name)
            clean = np.nan_to_num(arr * 1000, nan=0, posinf=info.max, neginf=info.min)
            return np.clip(clean, info.min, info.max).astype(name)
        return arr.astype(name)


def _odd_shape(rng: np.random.Generator, arr: np.ndarray) -> object:
    pick = int(rng.integers(0, 9))
    if pick == 0:
        return arr.flat[0] if arr.size else np.float32(0.5)  # 0-d
    if pick == 1:
        return arr.ravel()
    if pick == 2:
        return arr[:, :, None]
    if pick == 3:
        return np.repeat(arr[:, :, None], int(rng.integers(2, 4)), axis=2)
    if pick == 4:
        return arr[None, :, :, None]
    if pick == 5:
        return arr[:0] if rng.random() < 0.5 else arr[:, :0]
    if pick == 6:
        return arr[:1, :1]
    if pick == 7:
        return arr[: int(rng.integers(1, 4)), : int(rng.integers(1, 4))]
    return arr.tolist() if arr.size < 400 else arr


def _hostile_array(rng: np.random.Generator) -> Any:
    arr: object = _scene_depth(rng)
    if rng.random() < 0.4:
        arr = _corrupt_values(rng, arr)  # type: ignore[arg-type]
    if rng.random() < 0.25:
        arr = _odd_dtype(rng, np.asarray(arr))
    if rng.random() < 0.2:
        arr = _odd_shape(rng, np.asarray(arr))
    return arr


def _intrinsics_values(rng: np.random.Generator, shape: tuple[int, ...]) -> dict[str, object]:
    h, w = (shape + (16, 16))[:2] if len(shape) >= 2 else (16, 16)
    h, w = max(int(h), 1), max(int(w), 1)
    f = float(w * rng.uniform(0.7, 2.0))
    values: dict[str, object] = {
        "fx": f,
        "fy": f * rng.uniform(0.95, 1.05),
        "cx": (w - 1) / 2,
        "cy": (h - 1) / 2,
        "width": w,
        "height": h,
    }
    if rng.random() < 0.3:
        key = str(rng.choice(list(values)))
        values[key] = _hostile_value(rng)
    return values


def _hostile_value(rng: np.random.Generator) -> object:
    pick = int(rng.integers(0, 6))
    if pick <= 2:
        return float(rng.choice(_HOSTILE_FLOATS))
    choices: list[object] = [0, -3, 10**30, 2**40, 1.5, True, None, "12", [1.0], {"a": 1}]
    choices += [64, 3600, 10**4, 10**5, 10**6, 0.5, 10.0, 1e-6]  # large or small, yet valid
    return choices[int(rng.integers(0, len(choices)))]


def _intrinsics(rng: np.random.Generator, shape: tuple[int, ...]):
    from .core.camera import Intrinsics

    return Intrinsics.from_dict(_intrinsics_values(rng, shape))


# Settings given hostile values (one, sometimes several at once).
_HOSTILE_SETTINGS = (
    "boundary__radius_m",
    "boundary__threshold",
    "gripper__max_opening_m",
    "selection__finger_clearance_m",
    "ranking__weights",
    "ranking__method",
    "edges__crease_angle_rad",
    "edges__crease_window_m",
    "edges__color_low",
    "edges__color_blur_px",
    "plan__cell_m",
    "plan__margin_m",
    "plan__smooth_window_m",
    "support__iterations",
    "support__inlier_m",
    "support__sample_points",
    "loops__link_window_px",
    "loops__max_objects",
    "region__border_px",
    "skeleton__prune_px",
    "candidates__n_angles",
    "candidates__fit_radius_px",
    "candidates__pca_step_px",
)


def _config(rng: np.random.Generator):
    from .config import STRATEGIES, DetectorConfig

    strategy = str(rng.choice(STRATEGIES))
    config = DetectorConfig.paper(strategy) if rng.random() < 0.3 else DetectorConfig(strategy)
    settings = {}
    while rng.random() < (0.15 if not settings else 0.3) and len(settings) < 3:
        settings[str(rng.choice(_HOSTILE_SETTINGS))] = _hostile_value(rng)
    return config.with_options(**settings) if settings else config


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _transform(rng: np.random.Generator) -> np.ndarray:
    """A rigid 4x4 transform, often broken (NaN, inf, scaled, a wrong bottom row)."""
    m = np.eye(4)
    m[:3, :3] = _rotation(rng)
    m[:3, 3] = rng.uniform(-2, 2, size=3)
    pick = int(rng.integers(0, 8))
    if pick == 0:
        m[int(rng.integers(0, 4)), int(rng.integers(0, 4))] = float(rng.choice(_HOSTILE_FLOATS))
    elif pick == 1:
        m[:3, :3] *= rng.uniform(0.5, 2)
    elif pick == 2:
        m[3, int(rng.integers(0, 3))] = 1.0
    elif pick == 3:
        m = m[:3]
    elif pick == 4:
        m[:3, :3] = -m[:3, :3]  # a reflection
    return m


def _maybe_transform(rng: np.random.Generator) -> np.ndarray | None:
    return None if rng.random() < 0.6 else _transform(rng)


def _cloud(rng: np.random.Generator) -> object:
    depth = _scene_depth(rng).astype(np.float64)
    h, w = depth.shape
    rows, cols = np.mgrid[0:h, 0:w]
    f = w * rng.uniform(0.7, 2.0)
    pts = np.stack([(cols - w / 2) / f * depth, (rows - h / 2) / f * depth, depth], -1)
    pts = pts.reshape(-1, 3)
    pts = pts[pts[:, 2] > 0].astype(np.float64)
    pick = int(rng.integers(0, 12))
    if pick == 0:
        pts = pts[: int(rng.integers(0, 3))]
    elif pick == 1:
        pts = pts * float(rng.choice([1e-30, 1e30, 1e300, -1.0, 1e-300]))
    elif pick == 2:
        pts[rng.random(len(pts)) < rng.uniform(0, 1), int(rng.integers(0, 3))] = float(
            rng.choice([math.nan, math.inf, -math.inf])
        )
    elif pick == 3:
        pts = np.repeat(pts[:1], len(pts), axis=0)
    elif pick == 4:
        return _odd_dtype(rng, pts)
    elif pick == 5:
        return pts[:, : int(rng.integers(0, 3))] if rng.random() < 0.5 else np.c_[pts, pts[:, :1]]
    elif pick == 6:
        return pts.ravel() if rng.random() < 0.5 else pts[None]
    return pts


# --------------------------------------------------------------------------- files


def _mutate(rng: np.random.Generator, data: bytes) -> bytes:
    """Often leave the file intact; else truncate it, flip bits, or add garbage."""
    pick = int(rng.integers(0, 6))
    if pick <= 1 or not data:
        return data
    if pick == 2:
        return data[: int(rng.integers(0, len(data)))]
    if pick == 3:
        buf = bytearray(data)
        for _ in range(int(rng.integers(1, 9))):
            buf[int(rng.integers(0, len(buf)))] ^= 1 << int(rng.integers(0, 8))
        return bytes(buf)
    if pick == 4:
        return data + rng.bytes(int(rng.integers(1, 64)))
    return rng.bytes(int(rng.integers(0, 256)))


def _png_bytes(rng: np.random.Generator) -> bytes:
    import cv2

    depth = _scene_depth(rng)
    with np.errstate(all="ignore"):
        arr: np.ndarray = np.nan_to_num(depth * 1000).clip(0, 65535).astype(np.uint16)
    pick = int(rng.integers(0, 5))
    if pick == 0:
        arr = (arr // 256).astype(np.uint8)
    elif pick == 1:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    elif pick == 2:
        arr = arr[:1, :1]
    ok, png = cv2.imencode(".png", arr)
    return png.tobytes() if ok else b""


def _npy_bytes(rng: np.random.Generator, arr: object) -> bytes:
    buf = io.BytesIO()
    a = np.asarray(arr)
    np.save(buf, a, allow_pickle=a.dtype == object)
    return buf.getvalue()


def _tiff_bytes(rng: np.random.Generator) -> bytes:
    import tifffile

    arr = np.asarray(_hostile_array(rng))
    if arr.dtype.kind in "OU" or arr.ndim == 0 or arr.size == 0:
        arr = _scene_depth(rng)
    buf = io.BytesIO()
    tifffile.imwrite(buf, arr)
    return buf.getvalue()


def _pcd_bytes(rng: np.random.Generator, *, organized: bool) -> bytes:
    depth = _scene_depth(rng)
    h, w = depth.shape
    rows, cols = np.mgrid[0:h, 0:w]
    pts = np.stack([(cols - w / 2) / w * depth, (rows - h / 2) / w * depth, depth], -1)
    pts = pts.reshape(-1, 3).astype(np.float32)
    if rng.random() < 0.3:
        pts[rng.random(len(pts)) < 0.2] = np.nan
    width, height = (w, h) if organized else (len(pts), 1)
    binary = rng.random() < 0.5
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\n"
        f"TYPE F F F\nCOUNT 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {len(pts)}\nDATA {'binary' if binary else 'ascii'}\n"
    )
    if binary:
        return header.encode() + pts.astype("<f4").tobytes()
    body = "\n".join(" ".join(f"{v:.6g}" for v in p) for p in pts)
    return (header + body + "\n").encode()


def _ply_bytes(rng: np.random.Generator) -> bytes:
    pts = np.asarray(_cloud(rng))
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.dtype.kind not in "fiub":
        pts = np.zeros((4, 3)) + 0.5
    pts = pts.astype(np.float32)
    binary = rng.random() < 0.5
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\nelement vertex {len(pts)}\nproperty float x\n"
        "property float y\nproperty float z\nend_header\n"
    )
    if binary:
        return header.encode() + pts.astype("<f4").tobytes()
    return (header + "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in pts)).encode()


def _json_bytes(value: object) -> bytes:
    return json.dumps(value).encode()


def _intrinsics_bytes(rng: np.random.Generator, shape: tuple[int, ...]) -> bytes:
    values = _intrinsics_values(rng, shape)
    if rng.random() < 0.3:  # gqcnn's .intr keys
        values = {"_" + k: v for k, v in values.items()}
    if rng.random() < 0.1:
        values.pop(str(rng.choice(list(values))))
    if rng.random() < 0.05:
        return _json_bytes([values])
    return _json_bytes(values)


def _intrinsics_file(rng: np.random.Generator, shape: tuple[int, ...]) -> tuple[str, bytes]:
    """An intrinsics file in one of the formats :mod:`skelgrasp.io.intrinsics` reads,
    often with a hostile value, a missing key or a wrong matrix."""
    v = _intrinsics_values(rng, shape)
    k: list[object] = [v["fx"], 0.0, v["cx"], 0.0, v["fy"], v["cy"], 0.0, 0.0, 1.0]
    if rng.random() < 0.2:  # skew, a wrong last row, a hostile entry, a short matrix
        k[int(rng.integers(0, 9))] = _hostile_value(rng)
    if rng.random() < 0.05:
        k = k[: int(rng.integers(0, 9))]
    dist: list[object] = [float(x) for x in rng.normal(0, rng.choice([0.0, 0.05, 2.0]), 5)]
    if rng.random() < 0.1:
        dist[0] = _hostile_value(rng)
    size = {"width": v["width"], "height": v["height"]}
    pick = int(rng.integers(0, 7))
    if pick == 0:
        return ".intr", _intrinsics_bytes(rng, shape)
    if pick == 1:  # camera_calibration's YAML
        text = (f"image_width: {size['width']}\nimage_height: {size['height']}\n"
                f"camera_name: fuzz\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: {k!r}\n"
                f"distortion_model: {rng.choice(['plumb_bob', 'equidistant', 'weird'])}\n"
                f"distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: {dist!r}\n")
        return ".yaml", text.replace("None", "null").encode()
    if pick == 2:  # a CameraInfo dumped as YAML, ROS 1 or ROS 2 spelling
        key, d = ("K", "D") if rng.random() < 0.5 else ("k", "d")
        lines = [f"height: {size['height']}", f"width: {size['width']}",
                 "distortion_model: plumb_bob", f"{d}: {dist!r}", f"{key}: {k!r}", "---"]
        return ".yaml", "\n".join(lines).replace("None", "null").encode()
    if pick == 3:  # the same as JSON
        return ".json", _json_bytes({**size, "K": k, "D": dist, "distortion_model": "plumb_bob"})
    if pick == 4:  # Open3D: column-major
        column = k if len(k) != 9 else [k[0], k[3], k[6], k[1], k[4], k[7], k[2], k[5], k[8]]
        return ".json", _json_bytes({**size, "intrinsic_matrix": column})
    if pick == 5:  # a bare K as text
        return ".txt", "\n".join(" ".join(str(x) for x in k[i : i + 3])
                                 for i in range(0, len(k), 3)).encode()  # fmt: skip
    return ".npy", _npy_bytes(rng, np.asarray([x if isinstance(x, float) else np.nan for x in k]
                                              + [0.0] * (9 - len(k))).reshape(3, 3))  # fmt: skip


def _transform_file(rng: np.random.Generator) -> tuple[str, bytes]:
    m = _transform(rng)
    pick = int(rng.integers(0, 5))
    if pick == 0:
        return ".json", _json_bytes(m.tolist())
    if pick == 1:
        return ".json", _json_bytes({"matrix": m.tolist()})
    if pick == 2:
        return ".npy", _npy_bytes(rng, m)
    if pick == 3:
        return ".txt", "\n".join(" ".join(repr(float(x)) for x in r) for r in m).encode()
    rot, t = m[:3, :3], m[:3, 3] if m.shape[0] >= 3 else np.zeros(3)
    rows = [" ".join(repr(float(x)) for x in r) for r in rot]
    return ".tf", (
        "camera\nworld\n" + " ".join(repr(float(x)) for x in t) + "\n" + "\n".join(rows) + "\n"
    ).encode()


def _depth_file(rng: np.random.Generator) -> tuple[str, bytes]:
    pick = int(rng.integers(0, 5))
    if pick == 0:
        return ".png", _png_bytes(rng)
    if pick == 1:
        return ".npy", _npy_bytes(rng, _hostile_array(rng))
    if pick == 2:
        return str(rng.choice([".tiff", ".tif"])), _tiff_bytes(rng)
    if pick == 3:
        return ".pcd", _pcd_bytes(rng, organized=rng.random() < 0.8)
    return str(rng.choice([".jpg", ".exr", ".txt", ".PNG"])), rng.bytes(int(rng.integers(0, 64)))


def _cloud_file(rng: np.random.Generator) -> tuple[str, bytes]:
    pick = int(rng.integers(0, 4))
    if pick == 0:
        return ".pcd", _pcd_bytes(rng, organized=rng.random() < 0.2)
    if pick == 1:
        return ".ply", _ply_bytes(rng)
    if pick == 2:
        return ".npy", _npy_bytes(rng, _cloud(rng))
    return ".xyz", rng.bytes(16)


def _write(tmp: Path, name: str, data: bytes) -> Path:
    path = tmp / name
    path.write_bytes(data)
    return path


# --------------------------------------------------------------------------- cases


def _hostile_color(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray | None:
    """None mostly; else a colour image for a depth of ``shape``: registered, twice the
    size, another aspect, floats, grey, four channels or empty."""
    if rng.random() < 0.7 or len(shape) < 2:
        return None
    h, w = (max(int(v), 1) for v in shape[:2])
    pick = int(rng.integers(0, 7))
    sizes = [(h, w, 3), (2 * h, 2 * w, 3), (h + 3, w, 3), (h, w, 3), (h, w), (h, w, 4), (0, 0, 3)]
    image = rng.integers(0, 256, size=sizes[pick], dtype=np.uint8)
    return image.astype(np.float32) if pick == 3 else image


def _detect_case(rng: np.random.Generator) -> tuple[str, Callable[[Path], str | None]]:
    depth = _hostile_array(rng)
    shape = np.shape(depth)
    cam_to_base = _maybe_transform(rng)
    color = _hostile_color(rng, shape)
    seed = int(rng.integers(0, 2**31))

    def run(_tmp: Path) -> str | None:
        from .detector import detect

        r = np.random.default_rng(seed)
        intr = _intrinsics(r, shape)
        det = detect(depth, intr, config=_config(r), cam_to_base=cam_to_base, color=color)
        json.dumps(det.to_dict(version="fuzz"), allow_nan=False)
        return None

    colour = "" if color is None else f" colour {np.shape(color)}"
    return f"shape {shape} dtype {getattr(depth, 'dtype', type(depth).__name__)}{colour}", run


def _detect_cloud_case(rng: np.random.Generator) -> tuple[str, Callable[[Path], str | None]]:
    pts = _cloud(rng)
    cam_to_base = _maybe_transform(rng)
    seed = int(rng.integers(0, 2**31))

    def run(_tmp: Path) -> str | None:
        from .detector import detect_cloud

        r = np.random.default_rng(seed)
        intr = _intrinsics(r, (int(r.integers(4, _MAX_SIDE_PX)), int(r.integers(4, _MAX_SIDE_PX))))
        det = detect_cloud(pts, intr, config=_config(r), cam_to_base=cam_to_base)  # type: ignore[arg-type]
        json.dumps(det.to_dict(version="fuzz"), allow_nan=False)
        return None

    return f"cloud shape {getattr(pts, 'shape', '?')}", run


def _loader_case(rng: np.random.Generator, kind: str) -> tuple[str, Callable[[Path], str | None]]:
    from .core import camera
    from .io import files as sio
    from .io import intrinsics as camera_files

    if kind == "load_depth":
        suffix, data = _depth_file(rng)
        shape = (int(rng.integers(8, _MAX_SIDE_PX + 1)),) * 2
        intr_values = _intrinsics_values(rng, shape) if rng.random() < 0.3 else None
        scale = (
            float(rng.choice([0.001, 1.0, 1e-30, 1e30, 5e-324])) if rng.random() < 0.2 else 0.001
        )
        depth_kind = str(rng.choice(["z", "range"])) if rng.random() < 0.3 else "z"

        def call(path: Path) -> object:
            intr = None if intr_values is None else camera.Intrinsics.from_dict(intr_values)
            return sio.load_depth(path, intrinsics=intr, depth_scale=scale, depth_kind=depth_kind)
    elif kind == "load_cloud":
        suffix, data = _cloud_file(rng)
        call = sio.load_cloud
    elif kind == "load_intrinsics":
        shape = (int(rng.integers(1, 600)), int(rng.integers(1, 800)))
        suffix, data = _intrinsics_file(rng, shape)
        size = shape if rng.random() < 0.7 else None

        def call(path: Path) -> object:
            camera_file = camera_files.read_camera_file(path)
            intr = camera_file.intrinsics(size if camera_file.width is None else None)
            camera_files.distortion_shift_px(camera_file, intr.shape)
            return intr
    elif kind == "load_transform":
        suffix, data = _transform_file(rng)
        call = sio.load_transform
    else:
        suffix, data = str(rng.choice([".png", ".jpg"])), _png_bytes(rng)
        call = sio.load_color
    data = _mutate(rng, data)

    def run(tmp: Path) -> str | None:
        call(_write(tmp, "input" + suffix, data))
        return None

    return f"{suffix} file of {len(data)} bytes", run


def _cli_case(rng: np.random.Generator) -> tuple[str, Callable[[Path], str | None]]:
    files: dict[str, bytes] = {}
    argv = ["detect"]
    if rng.random() < 0.75:
        suffix, data = _depth_file(rng)
        files["depth" + suffix] = _mutate(rng, data)
        argv += ["--depth", "depth" + suffix]
    else:
        suffix, data = _cloud_file(rng)
        files["cloud" + suffix] = _mutate(rng, data)
        argv += ["--cloud", "cloud" + suffix]
    if rng.random() < 0.7:
        files["cam.intr"] = _mutate(rng, _intrinsics_bytes(rng, (_MAX_SIDE_PX, _MAX_SIDE_PX)))
        argv += ["--intrinsics", "cam.intr"]
    else:
        v = _intrinsics_values(rng, (_MAX_SIDE_PX, _MAX_SIDE_PX))
        for name in ("fx", "fy", "cx", "cy", "width", "height"):
            if rng.random() < 0.95:
                argv += [f"--{name}", str(v[name])]
    if rng.random() < 0.3:
        suffix, data = _transform_file(rng)
        files["pose" + suffix] = _mutate(rng, data)
        argv += ["--cam-to-base", "pose" + suffix]
    if rng.random() < 0.2:
        argv += ["--depth-scale", str(rng.choice(["0.001", "1", "1e-30", "-1", "nan", "x"]))]
    if rng.random() < 0.2:
        argv += ["--strategy", str(rng.choice(["skeleton", "centroid", "pca", "bogus"]))]
    if rng.random() < 0.2:
        argv += ["--paper"]
    if rng.random() < 0.1:
        argv += [
            str(rng.choice(["--radius-m", "--threshold"])),
            str(rng.choice(["0", "nan", "1e308"])),
        ]
    outputs = ["out.json"]
    argv += ["--json", "out.json"]
    if rng.random() < 0.05:
        outputs.append("out.png")
        argv += ["--viz", "out.png"]

    def run(tmp: Path) -> str | None:
        for name, data in files.items():
            _write(tmp, name, data)
        args = [a if not (tmp / a).exists() and a not in outputs else str(tmp / a) for a in argv]
        code, out, err = _run_cli(args)
        lines = err.splitlines()
        if code == 0:
            if err.strip():
                return f"exit 0 but stderr {err[:300]!r}"
            json.loads((tmp / "out.json").read_text())
            return "result"
        if code != 2 or len(lines) != 1 or not lines[0].startswith("error: "):
            return f"exit {code}, stderr {err[-600:]!r}"
        if lines[0].startswith(f"error: {OUT_OF_MEMORY}"):  # a MemoryError, caught
            return _OVER + lines[0]
        left = [p for p in tmp.iterdir() if p.name in outputs or p.name.endswith(".tmp")]
        if left:
            return f"exit 2 but left {[p.name for p in left]}"
        return "error"

    return " ".join(argv), run


def _depth_pixels(rng: np.random.Generator) -> np.ndarray:
    """uint16 depth units of a small scene (mm), sometimes all zero or at the top."""
    with np.errstate(all="ignore"):
        units = np.nan_to_num(_scene_depth(rng) * 1000).clip(0, 65535).astype(np.uint16)
    pick = int(rng.integers(0, 8))
    if pick == 0:
        units[:] = 0
    elif pick == 1:
        units[:] = 65535
    return units


def _compressed_depth_bytes(
    rng: np.random.Generator, units: np.ndarray, encoding: str, codec: str
) -> bytes:
    """image_transport's compressedDepth layout: a 12-byte header (int32 format, float32
    quantization A and B), then the image (PNG, or RVL behind its size); now and then the
    other codec's payload."""
    import struct

    import cv2

    a = float(rng.choice([10100.0, 10100.0, 10100.0, 1.0, 0.0, -5.0, np.nan, np.inf, 1e30]))
    b = float(rng.choice([-1009.0, -1009.0, -1009.0, 0.0, 1e30, np.nan]))
    header = struct.pack("<iff", 0, a, b) if encoding == "32FC1" else struct.pack("<iff", 0, 0, 0)
    if (codec != "rvl") != (rng.random() < 0.1):
        ok, png = cv2.imencode(".png", units)
        return header + (png.tobytes() if ok else b"")
    h, w = units.shape
    if rng.random() < 0.2:  # a size that is not the payload's
        h, w = int(rng.choice([0, 1, h + 1, 100_000])), int(rng.choice([0, w, 100_000]))
    words = rng.integers(0, 2**32, size=int(rng.integers(0, 64)), dtype=np.uint64)
    if rng.random() < 0.7:  # "all the pixels are zeros, then none", padded: a valid stream
        n, nibbles = h * w, []
        while True:
            nibbles.append((n & 7) | (8 if n >> 3 else 0))
            n >>= 3
            if not n:
                break
        nibbles += [0] * (-(len(nibbles) + 1) % 8 + 1)
        words = np.array([int("".join(f"{x:x}" for x in nibbles[i : i + 8]), 16)
                          for i in range(0, len(nibbles), 8)], dtype=np.uint64)  # fmt: skip
    return header + struct.pack("<II", w, h) + words.astype("<u4").tobytes()


def _image_message(rng: np.random.Generator) -> tuple[str, Any, tuple[int, int] | None, bool]:
    """``(what, message, expected shape, is colour)`` for :mod:`skelgrasp.io.messages`."""
    from types import SimpleNamespace

    import cv2

    units = _depth_pixels(rng)
    shape = units.shape if rng.random() < 0.5 else None
    pick = int(rng.integers(0, 5))
    if pick == 0:  # raw, with fields that may disagree with the data
        encoding = str(rng.choice(["16UC1", "32FC1", "mono16", "rgb8", "bgra8", "8UC1", "x"]))
        arr = units if encoding != "32FC1" else (units / 1000.0).astype(np.float32)
        h, w = arr.shape[:2]
        step = arr.strides[0] + int(rng.choice([0, 0, 0, -1, 2]))
        msg = SimpleNamespace(encoding=encoding, height=int(rng.choice([h, h, 0, h + 1])),
                              width=w, step=step, is_bigendian=int(rng.integers(0, 2)),
                              data=_mutate(rng, arr.tobytes()))  # fmt: skip
        return f"Image {encoding} {w}x{h} step {step}", msg, shape, encoding in (
            "rgb8", "bgra8", "8UC1")  # fmt: skip
    if pick <= 2:
        encoding = str(rng.choice(["16UC1", "32FC1"]))
        codec = str(rng.choice(["png", "png", "rvl", "rvl", "", "bogus"]))
        fmt = f"{encoding}; compressedDepth {codec}".strip() if codec else encoding
        data = _mutate(rng, _compressed_depth_bytes(rng, units, encoding, codec))
        return f"CompressedImage {fmt!r}", SimpleNamespace(format=fmt, data=data), shape, False
    if pick == 3:  # compressed's plain 16-bit PNG
        ok, png = cv2.imencode(".png", units)
        data = _mutate(rng, png.tobytes() if ok else b"")
        msg = SimpleNamespace(format="16UC1; png compressed", data=data)
        return "CompressedImage '16UC1; png compressed'", msg, shape, False
    colour = np.repeat((units // 256).astype(np.uint8)[:, :, None], 3, axis=2)
    codec = str(rng.choice(["jpeg", "png"]))
    ok, enc = cv2.imencode(".jpg" if codec == "jpeg" else ".png", colour)
    fmt = str(rng.choice([f"bgr8; {codec} compressed bgr8", codec, "rgb8; bogus"]))
    msg = SimpleNamespace(format=fmt, data=_mutate(rng, enc.tobytes() if ok else b""))
    return f"CompressedImage {fmt!r}", msg, None, True


def _message_case(rng: np.random.Generator) -> tuple[str, Callable[[Path], str | None]]:
    what, msg, shape, colour = _image_message(rng)
    scale = float(rng.choice([0.001, 0.001, 1.0, 1e-30]))

    def run(_tmp: Path) -> str | None:
        from .core.camera import check_depth
        from .io.messages import color_from_message, depth_from_message

        if colour:
            color_from_message(msg)
        else:
            check_depth(depth_from_message(msg, depth_scale=scale, shape=shape))
        return None

    return what, run


def _bag_case(rng: np.random.Generator) -> tuple[str, Callable[[Path], str | None]]:
    """A bag of a few frames (raw or compressed depth, its CameraInfo, maybe colour),
    ROS 1 or ROS 2 (sqlite3, mcap), often damaged; read frame by frame."""
    kind = str(rng.choice(["ros1", "sqlite3", "mcap"]))
    frames = [_image_message(rng)[1] for _ in range(int(rng.integers(1, 4)))]
    units = _depth_pixels(rng)
    v = _intrinsics_values(rng, units.shape)
    damage = int(rng.integers(0, 3))
    seed = int(rng.integers(0, 2**31))
    report = bool(rng.random() < 0.5)

    def run(tmp: Path) -> str | None:
        try:
            from rosbags.rosbag1 import Writer as Writer1
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2
            from rosbags.typesys import Stores, get_typestore
        except ImportError:
            return "result"  # reading bags is optional: nothing to fuzz
        from .io.bag import read_bag

        r = np.random.default_rng(seed)
        ts = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
        t = ts.types
        ros1 = kind == "ros1"
        path = tmp / ("in.bag" if ros1 else "in")
        writer = Writer1(path) if ros1 else Writer2(
            path, version=9,
            storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
        serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr

        def header(ns: int) -> Any:
            stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            extra = {"seq": 0} if ros1 else {}
            return t["std_msgs/msg/Header"](stamp=stamp, frame_id="cam", **extra)

        mats = {"K": np.array([_float(v["fx"]), 0, _float(v["cx"]), 0, _float(v["fy"]),
                               _float(v["cy"]), 0, 0, 1], dtype=np.float64),
                "D": np.zeros(5), "R": np.eye(3).reshape(-1), "P": np.zeros(12)}  # fmt: skip
        if not ros1:
            mats = {name.lower(): m for name, m in mats.items()}
        roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                     do_rectify=False)  # fmt: skip
        with writer:
            info_conn = writer.add_connection("/cam/depth/camera_info",
                                              "sensor_msgs/msg/CameraInfo", typestore=ts)
            conns: dict[str, Any] = {}
            for i, frame in enumerate(frames):
                ns = 10**9 + i * 10**8
                info = t["sensor_msgs/msg/CameraInfo"](
                    header=header(ns), height=_int(v["height"]), width=_int(v["width"]),
                    distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **mats)
                writer.write(info_conn, ns, serialize(info, info.__msgtype__))
                data = np.frombuffer(bytes(frame.data), dtype=np.uint8)
                if hasattr(frame, "format"):
                    topic, msg = "/cam/depth/image_raw/compressedDepth", t[
                        "sensor_msgs/msg/CompressedImage"](header=header(ns), format=frame.format,
                                                           data=data)  # fmt: skip
                else:
                    topic, msg = "/cam/depth/image_raw", t["sensor_msgs/msg/Image"](
                        header=header(ns), height=_int(frame.height), width=_int(frame.width),
                        encoding=frame.encoding, is_bigendian=frame.is_bigendian,
                        step=_int(frame.step), data=data)  # fmt: skip
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
                raw = serialize(msg, msg.__msgtype__)
                if damage == 1:
                    raw = _mutate(r, bytes(raw))
                writer.write(conns[topic], ns + 1000, raw)
        if damage == 2:  # the file itself
            target = path if ros1 else next(p for p in path.iterdir() if p.suffix != ".yaml")
            target.write_bytes(_mutate(r, target.read_bytes()))
        for _ in read_bag(path, index=None, errors="report" if report else "raise"):
            pass
        return None

    return f"{kind} bag of {len(frames)} frames, damage {damage}", run


def _float(value: object) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else 0.0


def _int(value: object) -> int:
    """A value as a uint32 message field takes it (clamped into range)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or value != value:
        return 0
    return int(min(max(value, 0), 2**32 - 1))


def make_case(seed: int, index: int) -> Case:
    """Case ``index`` of ``seed``: a pure function of the two numbers."""
    with np.errstate(all="ignore"):  # the generator's own casts of hostile values
        return _make_case(np.random.default_rng(np.random.SeedSequence([seed, index])), index)


def _make_case(rng: np.random.Generator, index: int) -> Case:
    names = [k for k, _ in _KINDS]
    weights = np.array([w for _, w in _KINDS], dtype=np.float64)
    kind = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    if kind == "detect":
        what, fn = _detect_case(rng)
    elif kind == "detect_cloud":
        what, fn = _detect_cloud_case(rng)
    elif kind == "cli":
        what, fn = _cli_case(rng)
    elif kind == "message":
        what, fn = _message_case(rng)
    elif kind == "bag":
        what, fn = _bag_case(rng)
    else:
        what, fn = _loader_case(rng, kind)
    return Case(index, kind, what, fn)


@contextlib.contextmanager
def _captured_fds() -> Iterator[dict[str, str]]:
    """Capture file descriptors 1 and 2 (Python's and C libraries' output) into strings."""
    got: dict[str, str] = {}
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    files = {fd: tempfile.TemporaryFile() for fd in (1, 2)}
    try:
        for fd, f in files.items():
            os.dup2(f.fileno(), fd)
        out = io.TextIOWrapper(os.fdopen(os.dup(1), "wb"))
        err = io.TextIOWrapper(os.fdopen(os.dup(2), "wb"))
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                yield got
        finally:
            out.close()
            err.close()
    finally:
        for fd in (1, 2):
            os.dup2(saved[fd], fd)
            os.close(saved[fd])
        for fd, f in files.items():
            f.seek(0)
            got["stdout" if fd == 1 else "stderr"] = f.read().decode("utf-8", "replace")
            f.close()


def _run_cli(argv: list[str]) -> tuple[int, str, str]:
    from .cli import main

    with _captured_fds() as got:
        code = main(argv)
    return code, got["stdout"], got["stderr"]


def run_case(seed: int, index: int, tmp_root: Path | None = None) -> CaseOutcome:
    """Run one case in this process and classify its outcome (no limits here: the
    runner of :func:`fuzz` applies them). ``peak_mb`` is this process's peak RSS so
    far, which includes what it held before the case."""
    case = make_case(seed, index)
    with tempfile.TemporaryDirectory(dir=tmp_root) as tmp:
        start = time.perf_counter()
        status, detail = "result", ""
        printed: dict[str, str] = {}
        try:
            with warnings.catch_warnings(), _captured_fds() as printed:
                warnings.simplefilter("error")
                warnings.simplefilter("ignore", DeprecationWarning)
                verdict = case.run(Path(tmp))
            if verdict == "error":
                status = "error"
            elif verdict is not None and verdict.startswith(_OVER):
                status, detail = "over", verdict[len(_OVER) :]
            elif verdict not in (None, "result"):
                status, detail = "crash", verdict
        except InputError as exc:
            text = str(exc)
            if not text or "\n" in text:
                status, detail = "crash", f"InputError message not one line: {text!r}"
            else:
                status = "error"
        except MemoryError as exc:  # an allocation no bound stopped: over the memory limit
            status, detail = "over", f"MemoryError: {str(exc)[:200]} at {_where(exc)}"
        except Exception as exc:  # a crash is what this function looks for
            status = "crash"
            detail = f"{type(exc).__name__}: {str(exc)[:300]} at {_where(exc)}"
        ms = (time.perf_counter() - start) * 1e3
        if status not in ("crash", "over") and printed.get("stderr", "").strip():
            status, detail = "crash", f"printed {printed['stderr'][-300:]!r}"  # beside ours
    return CaseOutcome(seed, index, case.kind, case.what[:300], status, ms, _peak_mb(), detail)


def _where(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    return f"{tb[-1].filename}:{tb[-1].lineno}" if tb else "?"


def _peak_mb() -> float:
    """This process's peak resident set size in MiB (``getrusage``; 0 where there is none)."""
    try:
        import resource
    except ImportError:  # not on Windows
        return 0.0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10  # bytes there, KiB here


def _reset_peak() -> None:
    """Set this process's peak RSS back to its current RSS (Linux's ``clear_refs``), so
    that the peak after a case is that case's own; elsewhere the peak stays the
    process's, and a worker whose peak passed the limit is replaced."""
    with contextlib.suppress(OSError), open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def _rss_mb(pid: int) -> float:
    """The current resident set size of process ``pid`` in MiB (Linux; 0 elsewhere)."""
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


# --------------------------------------------------------------------------- runner


def warm_up() -> None:
    """Compile (or load from the cache) every kernel once, so case times are the cases'."""
    from .config import STRATEGIES, DetectorConfig
    from .core.camera import Intrinsics, points_from_depth
    from .detector import detect, detect_cloud

    depth = np.full((48, 48), 0.8, np.float32)
    depth[16:32, 12:36] = 0.75
    intr = Intrinsics(60.0, 60.0, 23.5, 23.5, 48, 48)
    pts = points_from_depth(depth, intr).reshape(-1, 3)
    for strategy in STRATEGIES:
        for config in (DetectorConfig(strategy), DetectorConfig.paper(strategy)):
            detect(depth, intr, config=config, cam_to_base=np.eye(4))
            detect_cloud(pts, intr, config=config)
    from .io import files as sio

    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:  # the loaders' imports and first calls
        for suffix, data in (
            (".png", _png_bytes(rng)),
            (".tiff", _tiff_bytes(rng)),
            (".pcd", _pcd_bytes(rng, organized=True)),
        ):
            with contextlib.suppress(InputError):
                sio.load_depth(_write(Path(tmp), "d" + suffix, data))
        with contextlib.suppress(InputError):
            sio.load_cloud(_write(Path(tmp), "c.ply", _ply_bytes(rng)))


def _worker(conn, tmp_root: str | None) -> None:  # pragma: no cover - subprocess
    root = Path(tmp_root) if tmp_root else None
    warm_up()
    while True:
        job = conn.recv()
        if job is None:
            return
        _reset_peak()
        conn.send(tuple(run_case(*job, root).__dict__.values()))


#: Limits of one case (the cost model of docs/reliability.md): wall time and peak RSS.
LIMIT_S = 5.0
LIMIT_MB = 1536.0
# A worker still busy after this many times the time limit is killed (a hang); one whose
# resident memory passes this many times the memory limit is killed at once, so that a
# runaway case never takes the machine down.
_HANG_FACTOR = 4.0
_KILL_FACTOR = 2.0
_WATCH_S = 0.05  # how often a busy worker's memory is looked at
_FIRST_CASE_S = 120.0  # a fresh worker's first answer also waits for its warm-up


@dataclass
class FuzzSummary:
    """Counts of one fuzz run; ``failures`` holds the crashes, hangs and cases over the
    limits (at most 50). ``peak_mb`` is the largest peak RSS a worker reported after a
    case (its imports and kernels included); ``seeds`` the per-seed summaries of a run
    over several seeds."""

    cases: int = 0
    results: int = 0
    errors: int = 0
    crashes: int = 0
    hangs: int = 0
    over: int = 0
    slowest_ms: float = 0.0
    slowest: str = ""
    peak_mb: float = 0.0
    peak: str = ""
    wall_s: float = 0.0
    limit_s: float = LIMIT_S
    limit_mb: float = LIMIT_MB
    failures: list[CaseOutcome] | None = None
    seeds: dict[int, FuzzSummary] | None = None

    @property
    def failed(self) -> int:
        return self.crashes + self.hangs + self.over

    def add(self, o: CaseOutcome) -> None:
        self.cases += 1
        if o.status == "result":
            self.results += 1
        elif o.status == "error":
            self.errors += 1
        elif o.status == "crash":
            self.crashes += 1
        elif o.status == "over":
            self.over += 1
        else:
            self.hangs += 1
        name = f"seed {o.seed} #{o.index} {o.kind}"
        if o.status != "hang" and o.ms > self.slowest_ms:
            self.slowest_ms, self.slowest = o.ms, name
        if o.peak_mb > self.peak_mb:
            self.peak_mb, self.peak = o.peak_mb, name
        if o.status in ("crash", "hang", "over"):
            self.failures = self.failures or []
            if len(self.failures) < 50:
                self.failures.append(o)

    def line(self, seed: int | str, *, wall: bool = True) -> str:
        took = f"; {self.wall_s:.0f} s" if wall else ""
        return (
            f"fuzz seed {seed}: {self.cases} cases, {self.results} results, {self.errors} clean "
            f"errors, {self.crashes} crashes, {self.hangs} hangs, {self.over} over the limits "
            f"({self.limit_s:g} s, {self.limit_mb:g} MiB); slowest case {self.slowest_ms:.0f} ms "
            f"({self.slowest}), largest peak RSS {self.peak_mb:.0f} MiB ({self.peak}){took}"
        )


def _within_limits(o: CaseOutcome, limit_s: float, limit_mb: float) -> CaseOutcome:
    """A result or clean error that took longer or more memory than the limits is "over"."""
    if o.status not in ("result", "error"):
        return o
    if o.ms > limit_s * 1e3:
        return replace(o, status="over", detail=f"{o.ms / 1e3:.1f} s (limit {limit_s:g} s)")
    if o.peak_mb > limit_mb:
        return replace(o, status="over", detail=f"peak RSS {o.peak_mb:.0f} MiB "
                                                f"(limit {limit_mb:g} MiB)")  # fmt: skip
    return o


def fuzz(
    cases: int,
    seed: int | Sequence[int] = 0,
    *,
    workers: int = 1,
    limit_s: float = LIMIT_S,
    limit_mb: float = LIMIT_MB,
    start: int = 0,
    progress: Callable[[int], None] | None = None,
) -> FuzzSummary:
    """Run cases ``start .. start + cases - 1`` of each seed in ``workers`` processes.

    A case over ``limit_s`` seconds or ``limit_mb`` MiB of peak RSS counts as ``over``
    (a failure, like a crash). A worker that gives no answer within ``_HANG_FACTOR *
    limit_s`` is killed (a hang); one whose resident memory passes ``_KILL_FACTOR *
    limit_mb`` is killed at once (over). A fresh worker then goes on with the next case,
    as it does after a case that raised its peak over the limit.
    """
    import multiprocessing as mp
    import shutil

    seeds = [seed] if isinstance(seed, int) else list(seed)
    jobs = [(s, i) for s in seeds for i in range(start, start + cases)]
    ctx = mp.get_context("spawn")
    summary = FuzzSummary(limit_s=limit_s, limit_mb=limit_mb)
    per_seed = {s: FuzzSummary(limit_s=limit_s, limit_mb=limit_mb) for s in seeds}
    lock = threading.Lock()
    began = time.perf_counter()
    tmp_root = tempfile.mkdtemp(prefix="skelgrasp-fuzz-")

    def spawn():
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, tmp_root), daemon=True)
        proc.start()
        child.close()
        return proc, parent

    def answer(proc, conn, job: tuple[int, int], first: bool) -> CaseOutcome:
        """The worker's outcome of ``job``; a hang or "over" when it had to be killed."""
        deadline = time.monotonic() + _HANG_FACTOR * limit_s + (_FIRST_CASE_S if first else 0)
        c = None
        while not conn.poll(_WATCH_S):
            rss = _rss_mb(proc.pid)
            if rss > _KILL_FACTOR * limit_mb or time.monotonic() > deadline:
                proc.kill()
                proc.join()
                c = make_case(*job)
                if rss > _KILL_FACTOR * limit_mb:
                    return CaseOutcome(*job, c.kind, c.what[:300], "over", 0.0, rss,
                                       f"killed at {rss:.0f} MiB resident")  # fmt: skip
                return CaseOutcome(*job, c.kind, c.what[:300], "hang", _HANG_FACTOR * limit_s * 1e3)
        try:
            return CaseOutcome(*conn.recv())
        except EOFError:  # the worker died (a segfault, the kernel's OOM killer)
            proc.join()
            c = make_case(*job)
            return CaseOutcome(*job, c.kind, c.what[:300], "crash", 0.0, 0.0,
                               f"the worker died with exit code {proc.exitcode}")  # fmt: skip

    def stream(k: int) -> None:
        proc, conn = spawn()
        first = True
        for job in jobs[k::workers]:
            conn.send(job)
            o = _within_limits(answer(proc, conn, job, first), limit_s, limit_mb)
            first = False
            if not proc.is_alive() or o.peak_mb > limit_mb:
                if proc.is_alive():  # over the memory limit: its peak would stay there
                    conn.send(None)
                    proc.join(10)
                proc, conn = spawn()
                first = True
            with lock:
                summary.add(o)
                per_seed[o.seed].add(o)
                if progress is not None:
                    progress(summary.cases)
        conn.send(None)
        proc.join(10)

    threads = [threading.Thread(target=stream, args=(k,)) for k in range(max(1, workers))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    shutil.rmtree(tmp_root, ignore_errors=True)
    summary.wall_s = time.perf_counter() - began
    summary.seeds = per_seed
    return summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``fuzz`` to the ``selftest`` parser."""
    from .options import positive_float

    sub = parser.add_subparsers(dest="selftest_command", required=True, parser_class=type(parser))
    f = sub.add_parser("fuzz", help="hostile inputs for the loaders, the detector and the CLI")
    f.add_argument("--cases", type=int, default=1000, help="cases per seed (default 1000)")
    f.add_argument("--seed", type=int, nargs="+", default=[0], metavar="S",
                   help="one or more seeds (default 0)")  # fmt: skip
    f.add_argument("--start", type=int, default=0, help="first case number (default 0)")
    f.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    f.add_argument(
        "--limit-s",
        type=positive_float,
        default=LIMIT_S,
        help=f"a case slower than this is over the limits (default {LIMIT_S:g}); one still "
        f"running after {_HANG_FACTOR:g} times as long is killed, a hang",
    )
    f.add_argument(
        "--limit-mb",
        type=positive_float,
        default=LIMIT_MB,
        help=f"a case whose worker's peak RSS passes this many MiB is over the limits "
        f"(default {LIMIT_MB:g})",
    )
    f.add_argument("--case", type=int, help="run this one case here and show its traceback")
    f.add_argument("--json", type=Path, help="write the summary and failures here")


def _one_case(seed: int, index: int) -> int:
    case = make_case(seed, index)
    print(f"case #{index} of seed {seed}: {case.kind}: {case.what}")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            verdict = case.run(Path(tmp))
        except InputError as exc:
            verdict = "error"
            print(f"clean error: {exc}")
    took = f"{(time.perf_counter() - start) * 1e3:.0f} ms, peak RSS {_peak_mb():.0f} MiB"
    print(f"outcome: {verdict or 'result'} ({took}, imports included)")
    return 0 if verdict in (None, "result", "error") else 1


def run(args: argparse.Namespace) -> int:
    """Run the parsed ``selftest`` subcommand; exit 0 when no case crashed, hung or went
    over the limits."""
    if args.cases < 0 or args.workers < 1 or args.start < 0:
        raise InputError("--cases and --start must be >= 0 and --workers >= 1")
    if args.case is not None:
        if len(args.seed) != 1:
            raise InputError(f"--case reruns a case of one seed, got --seed {args.seed}")
        return _one_case(args.seed[0], args.case)
    if args.json is not None and not args.json.parent.is_dir():
        raise InputError(f"the folder of --json, {str(args.json.parent)!r}, does not exist")
    total = args.cases * len(args.seed)
    step = max(1, total // 20)

    def progress(n: int) -> None:
        if n % step == 0 or n == total:
            print(f"  {n}/{total}", file=sys.stderr, flush=True)

    s = fuzz(
        args.cases,
        args.seed,
        workers=args.workers,
        limit_s=args.limit_s,
        limit_mb=args.limit_mb,
        start=args.start,
        progress=progress,
    )
    for o in s.failures or []:
        print(f"{o.status}: seed {o.seed} case #{o.index} {o.kind} ({o.what}): {o.detail}")
    if len(args.seed) > 1:
        for seed, one in (s.seeds or {}).items():
            print(one.line(seed, wall=False))
    print(s.line(args.seed[0] if len(args.seed) == 1 else ",".join(map(str, args.seed))))
    if args.json is not None:
        from .io.atomic import save_json

        def plain(summary: FuzzSummary) -> dict[str, Any]:
            doc = {k: v for k, v in summary.__dict__.items() if k not in ("failures", "seeds")}
            doc["failures"] = [o.__dict__ for o in summary.failures or []]
            return doc

        doc = plain(s)
        doc["seed"] = args.seed
        doc["seeds"] = {str(k): plain(v) for k, v in (s.seeds or {}).items()}
        save_json(args.json, doc)
    return 0 if s.failed == 0 else 1
