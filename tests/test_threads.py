"""The helper thread: the same results with and without it, and only where it is safe."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from skelgrasp import _threads, detect, detector
from skelgrasp.synthetic import demo_scene


def _fail(message: str) -> None:
    raise RuntimeError(message)


@pytest.mark.parametrize("helper", [True, False])
def test_run_beside_returns_the_result_and_raises_the_error(monkeypatch, helper):
    monkeypatch.setattr(_threads, "helper_available", lambda: helper)
    assert _threads.run_beside(divmod, 17, 5).result() == (3, 2)
    job = _threads.run_beside(_fail, "from the helper")
    with pytest.raises(RuntimeError, match="from the helper"):
        job.result()


def test_the_work_runs_on_the_helper_only_when_it_is_available(monkeypatch):
    where = lambda: threading.current_thread().name  # noqa: E731
    monkeypatch.setattr(_threads, "helper_available", lambda: True)
    assert _threads.run_beside(where).result().startswith("skelgrasp")
    monkeypatch.setattr(_threads, "helper_available", lambda: False)
    assert _threads.run_beside(where).result() == threading.current_thread().name


def test_no_helper_on_one_thread_or_on_the_workqueue_layer(monkeypatch):
    monkeypatch.setattr(_threads.numba, "get_num_threads", lambda: 2)
    for layer, safe in (("omp", True), ("tbb", True), ("workqueue", False)):
        monkeypatch.setattr(_threads.numba, "threading_layer", lambda layer=layer: layer)
        assert _threads.helper_available() is safe
    monkeypatch.setattr(_threads.numba, "get_num_threads", lambda: 1)
    monkeypatch.setattr(_threads.numba, "threading_layer", lambda: "omp")
    assert _threads.helper_available() is False

    def unknown() -> str:
        raise ValueError("Threading layer is not initialized.")

    monkeypatch.setattr(_threads.numba, "get_num_threads", lambda: 2)
    monkeypatch.setattr(_threads.numba, "threading_layer", unknown)
    assert _threads.helper_available() is False


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_starts_its_own_helper(monkeypatch):
    monkeypatch.setattr(_threads, "helper_available", lambda: True)
    assert _threads.run_beside(int, "7").result() == 7
    assert _threads._helper is not None
    pid = os.fork()
    if pid == 0:  # the child: the parent's helper thread does not exist here
        ok = _threads._helper is None and _threads.run_beside(int, "8").result() == 8
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def _fingerprint(det) -> list[bytes]:
    parts = [det.boundary_score.tobytes(), det.boundary.tobytes(), det.curves.tobytes()]
    parts.append(np.asarray(det.edges if det.edges is not None else []).tobytes())
    for obj in det.objects:
        parts += [np.packbits(obj.region).tobytes(), np.packbits(obj.skeleton).tobytes()]
        parts += [np.ascontiguousarray(a).tobytes() for a in obj.candidates]
    for g in det.grasps:
        parts.append(np.array([g.u_px, g.v_px, g.angle_rad, g.opening_m]).tobytes())
        parts.append(g.pose_cam.tobytes())
    return parts


def test_detection_is_the_same_with_and_without_the_helper(monkeypatch):
    scene = demo_scene(3, n_objects=8)
    branch_on: list[str] = []
    objects_on: list[tuple[int, str]] = []
    branch, one_object = detector._footprint_branch, detector._object

    def spy_branch(*args):
        branch_on.append(threading.current_thread().name)
        return branch(*args)

    helper_took_one = threading.Event()

    def spy_object(object_id, *args):
        name = threading.current_thread().name
        objects_on.append((object_id, name))
        if name.startswith("skelgrasp"):
            helper_took_one.set()
        elif _threads.helper_available():  # let the helper start before this thread is done
            helper_took_one.wait(timeout=5)
        return one_object(object_id, *args)

    monkeypatch.setattr(detector, "_footprint_branch", spy_branch)
    monkeypatch.setattr(detector, "_object", spy_object)
    monkeypatch.setattr(_threads, "helper_available", lambda: True)
    beside = detect(scene.depth, scene.intrinsics)
    beside_objects = list(objects_on)
    objects_on.clear()
    monkeypatch.setattr(_threads, "helper_available", lambda: False)
    alone = detect(scene.depth, scene.intrinsics)
    main = threading.current_thread().name
    assert branch_on[0].startswith("skelgrasp") and branch_on[1] == main
    # Both threads took objects, each object once; alone, this thread took them all.
    n = len(alone.objects)
    assert n >= 4 and alone.grasps
    assert sorted(i for i, _ in beside_objects) == list(range(n))
    assert {name.startswith("skelgrasp") for _, name in beside_objects} == {True, False}
    assert objects_on == [(i, main) for i in range(n)]
    assert [o.object_id for o in beside.objects] == list(range(n))
    assert _fingerprint(beside) == _fingerprint(alone)
    assert beside.timings_ms.keys() == alone.timings_ms.keys()
