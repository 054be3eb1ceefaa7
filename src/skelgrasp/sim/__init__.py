"""Simulated pick-and-place benchmark on MuJoCo.

A table, a tote, a top-down Kinect-like camera and a floating WSG-50-like hand. The
detector sees a rendered depth frame and the hand runs the paper's motion cycle
(Vohra et al., Sec. IV-B); the protocol is VGN's clutter removal. Needs the extra
``skelgrasp[sim]``; MuJoCo is imported lazily, so importing this package is cheap.

>>> from skelgrasp.sim import BenchSpec, run_benchmark  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "BenchSpec",
    "CameraConfig",
    "HandConfig",
    "MotionConfig",
    "ObjectModel",
    "SceneConfig",
    "SimConfig",
    "SimScene",
    "builtin_object",
    "execute_grasp",
    "load_urdf",
    "run_benchmark",
    "run_round",
]

_WHERE = {
    "BenchSpec": "runner",
    "run_benchmark": "runner",
    "CameraConfig": "config",
    "HandConfig": "config",
    "MotionConfig": "config",
    "SceneConfig": "config",
    "SimConfig": "config",
    "ObjectModel": "objects",
    "builtin_object": "objects",
    "SimScene": "scene",
    "execute_grasp": "cycle",
    "load_urdf": "urdf",
    "run_round": "protocol",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
