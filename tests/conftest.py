"""Shared fixtures: small synthetic scenes and the optional ../shared/data folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=8, deadline=None, derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED_DATA


@pytest.fixture(scope="session")
def demo():
    from skelgrasp.synthetic import demo_scene

    return demo_scene(0)


@pytest.fixture(scope="session")
def demo_files(tmp_path_factory, demo) -> Path:
    """The demo frame as files: depth.npy, depth.png (mm), color.png, cam.json, tf.json."""
    import json

    import cv2
    import numpy as np

    d = tmp_path_factory.mktemp("demo_files")
    np.save(d / "depth.npy", demo.depth)
    cv2.imwrite(str(d / "depth.png"), np.round(demo.depth * 1000).astype(np.uint16))
    cv2.imwrite(str(d / "color.png"), demo.color)
    (d / "cam.json").write_text(json.dumps(demo.intrinsics.to_dict()))
    (d / "tf.json").write_text(json.dumps(demo.cam_to_world.tolist()))
    return d


@pytest.fixture(scope="session")
def demo_detection(demo):
    from skelgrasp import detect

    return detect(demo.depth, demo.intrinsics, cam_to_base=demo.cam_to_world)


@pytest.fixture(scope="session")
def demo_detection_camera(demo):
    """The demo planned in the camera image: stage outputs indexed like ``demo.depth``."""
    from skelgrasp import DetectorConfig, detect

    return detect(
        demo.depth, demo.intrinsics, config=DetectorConfig(plan_in="camera"),
        cam_to_base=demo.cam_to_world,
    )  # fmt: skip
