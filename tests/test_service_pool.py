"""The services' detection pool: each call in a worker process, within a time and a memory
limit; a call past one gets OverLimit, its worker is replaced, the next call is served.
The ROS nodes' detection (``detect_messages`` on plain messages) runs through it here
without ROS."""

from __future__ import annotations

import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from skelgrasp import DetectorConfig, detect
from skelgrasp.core.camera import Intrinsics
from skelgrasp.core.errors import InputError
from skelgrasp.service.pool import DetectionPool, OverLimit
from skelgrasp.service.ros_msgs import detect_messages, image_fields_from_depth

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="the memory limit is Linux's RLIMIT_AS"
)


@pytest.fixture(scope="module")
def pool():
    p = DetectionPool(1, timeout_s=5.0, memory_mb=150.0)
    yield p
    p.close()


def _messages(depth: np.ndarray, fx: float, cx: float, cy: float):
    image = SimpleNamespace(**image_fields_from_depth(depth, "32FC1"))
    h, w = depth.shape
    info = SimpleNamespace(width=w, height=h, K=[fx, 0, cx, 0, fx, cy, 0, 0, 1])
    return image, info


def test_a_call_runs_in_a_worker_and_answers_as_here(pool, demo):
    image, info = _messages(demo.depth, demo.intrinsics.fx, demo.intrinsics.cx,
                            demo.intrinsics.cy)  # fmt: skip
    found = pool.run(detect_messages, image, info, None, DetectorConfig())
    want = detect(demo.depth, demo.intrinsics)
    assert len(found.grasps) == len(want.grasps) > 0
    for got, ref in zip(found.grasps, want.grasps):
        assert np.array_equal(got.pose_cam, ref.pose_cam)
    assert found.reason is None and '"grasps"' in found.json


def test_a_streams_state_goes_to_the_worker_and_back(pool, demo):
    """The node keeps its stream's state and hands it to the worker with each frame: the
    second frame keeps the support, a table 5 cm further away fits it anew, and a worker
    replaced in between loses nothing."""
    intr = demo.intrinsics
    image, info = _messages(demo.depth, intr.fx, intr.cx, intr.cy)
    moved = np.where(demo.depth > 0, demo.depth + 0.05, 0).astype(np.float32)
    moved_image, _ = _messages(moved, intr.fx, intr.cx, intr.cy)
    first = pool.run(detect_messages, image, info, None, DetectorConfig(), None, None)
    assert first.kept is False and first.state.support is not None
    with pytest.raises(OverLimit):
        pool.run(np.ones, 10**9)  # its worker is replaced
    second = pool.run(detect_messages, image, info, None, DetectorConfig(), None, first.state)
    assert second.kept is True and '"kept": true' in second.json
    assert [g.to_dict() for g in second.grasps] == [g.to_dict() for g in first.grasps]
    third = pool.run(detect_messages, moved_image, info, None, DetectorConfig(), None,
                     second.state)  # fmt: skip
    assert third.kept is False
    assert pool.run(detect_messages, image, info, None, DetectorConfig()).kept is False


def test_an_input_error_in_the_worker_is_an_input_error_here(pool):
    with pytest.raises(InputError, match="focal lengths"):
        pool.run(Intrinsics, -1.0, 1.0, 0.0, 0.0, 10, 10)
    rng = np.random.default_rng(0)  # the frame: its points span kilometres
    image, info = _messages(rng.uniform(0.5, 3.0, (45, 10)).astype(np.float32), 0.02, 5, 22)
    with pytest.raises(InputError, match="the workspace needs a "):
        pool.run(detect_messages, image, info, None, DetectorConfig())


def test_calls_past_the_limits_are_stopped_and_the_pool_goes_on(pool):
    replaced = pool.replaced
    start = time.monotonic()
    with pytest.raises(OverLimit, match="longer than 5 s") as info:
        pool.run(time.sleep, 60)
    assert info.value.limit == "time" and time.monotonic() - start < 30
    with pytest.raises(OverLimit, match="more than 150 MB") as info:
        pool.run(np.ones, 10**9)  # 8 GB
    assert info.value.limit == "memory"
    assert pool.replaced == replaced + 2
    assert pool.run(np.add, 2, 3) == 5  # a fresh worker serves the next call


def test_opencvs_failed_allocation_is_the_memory_limit_too(pool):
    """OpenCV raises cv2.error (StsNoMem), not MemoryError, when its allocation fails."""
    import cv2

    with pytest.raises(OverLimit) as err:
        pool.run(cv2.resize, np.zeros((10, 10), np.uint8), (60000, 60000))  # 3.6 GB
    assert err.value.limit == "memory"
    assert pool.run(int, "7") == 7  # a fresh worker serves the next call
