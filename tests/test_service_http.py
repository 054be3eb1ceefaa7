"""``skelgrasp serve --http``: a server on 127.0.0.1 (a free port) answers as
``skelgrasp detect --json`` does, rejects bad requests with one line, and keeps serving."""

from __future__ import annotations

import io
import json
import os
import shutil
import sys
import uuid
from concurrent.futures import ThreadPoolExecutor
from urllib import error, request

import cv2
import numpy as np
import pytest

pytest.importorskip("aiohttp")

from skelgrasp import DetectorConfig, Intrinsics, detect  # noqa: E402
from skelgrasp.cli import main  # noqa: E402
from skelgrasp.io.files import load_depth  # noqa: E402
from skelgrasp.service.http import parse_address, start_server  # noqa: E402

INTR = {"fx": 525.0, "fy": 525.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}


@pytest.fixture(scope="module")
def server():
    running = start_server("127.0.0.1", 0, workers=2, max_upload_mb=4)
    yield running
    running.stop()


@pytest.fixture(scope="module")
def files(demo_files):
    return demo_files


def _form(fields: dict[str, tuple[str, bytes]]) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    body = io.BytesIO()
    for name, (filename, data) in fields.items():
        body.write(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; "
                   f"filename=\"{filename}\"\r\n"
                   "Content-Type: application/octet-stream\r\n\r\n".encode())  # fmt: skip
        body.write(data + b"\r\n")
    body.write(f"--{boundary}--\r\n".encode())
    return body.getvalue(), f"multipart/form-data; boundary={boundary}"


def post(url: str, fields, query: str = "", content_type: str | None = None):
    """POST a form; returns (status, body bytes, content type)."""
    if isinstance(fields, bytes):
        data, ctype = fields, content_type or "application/octet-stream"
    else:
        data, ctype = _form(fields)
    req = request.Request(f"{url}/detect{query}", data=data, headers={"Content-Type": ctype})
    try:
        with request.urlopen(req, timeout=120) as resp:
            return resp.status, resp.read(), resp.headers.get_content_type()
    except error.HTTPError as exc:
        return exc.code, exc.read(), exc.headers.get_content_type()


def _fields(files, depth="depth.npy", intr="cam.json", **extra):
    out = {
        "depth": (depth, (files / depth).read_bytes()),
        "intrinsics": (intr, (files / intr).read_bytes()),
    }
    for name, path in extra.items():
        out[name] = (path.name, path.read_bytes())
    return out


def _cli_json(tmp_path, *argv) -> dict:
    out = tmp_path / f"cli{uuid.uuid4().hex}.json"
    assert main(["detect", *argv, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def _same(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    assert {k: v for k, v in a.items() if k != "timing_ms"} == {
        k: v for k, v in b.items() if k != "timing_ms"
    }
    assert set(a["timing_ms"]) == set(b["timing_ms"])


def test_health(server):
    with request.urlopen(f"{server.url}/health", timeout=10) as resp:
        doc = json.loads(resp.read())
    assert doc["status"] == "ok" and doc["workers"] == 2


def test_detect_equals_the_cli(server, files, tmp_path):
    status, body, ctype = post(server.url, _fields(files))
    assert status == 200 and ctype == "application/json"
    want = _cli_json(tmp_path, "--depth", str(files / "depth.npy"), "--intrinsics",
                     str(files / "cam.json"))  # fmt: skip
    got = json.loads(body)
    assert got["grasps"]
    _same(got, want)


def test_png_options_and_transform_equal_the_cli(server, files, tmp_path, demo):
    query = ("?strategy=pca&gripper_opening_m=0.08&depth_scale=0.001"
             "&set=selection.finger_margin_m=0.012")  # fmt: skip
    status, body, _ = post(server.url, _fields(files, "depth.png", cam_to_base=files / "tf.json"),
                           query)  # fmt: skip
    assert status == 200, body
    want = _cli_json(tmp_path, "--depth", str(files / "depth.png"), "--intrinsics",
                     str(files / "cam.json"), "--strategy", "pca", "--gripper-opening-m",
                     "0.08", "--cam-to-base", str(files / "tf.json"))  # fmt: skip
    got = json.loads(body)
    assert got["strategy"] == "pca" and "position_base_m" in got["grasps"][0]
    config = DetectorConfig("pca").with_options(
        gripper__max_opening_m=0.08, selection__finger_margin_m=0.012
    )
    depth = load_depth(files / "depth.png")
    lib = detect(depth, Intrinsics(**INTR), config=config, cam_to_base=demo.cam_to_world)
    assert got["grasps"] == lib.to_dict(version="x")["grasps"]
    assert got["grasps"] != want["grasps"]  # the setting took effect
    status, body, _ = post(server.url, _fields(files, "depth.png", cam_to_base=files / "tf.json"),
                           "?strategy=pca&gripper_opening_m=0.08")  # fmt: skip
    _same(json.loads(body), want)


def test_workspace_mask_and_plan_option_equal_the_cli(server, files, tmp_path):
    mask = np.zeros((480, 640), np.uint8)
    mask[:, :320] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    fields = _fields(files, workspace_mask=tmp_path / "mask.png")
    for query, options in (("", []), ("?plan_in=camera", ["--plan-in", "camera"])):
        status, body, _ = post(server.url, fields, query)
        assert status == 200, body
        want = _cli_json(tmp_path, "--depth", str(files / "depth.npy"), "--intrinsics",
                         str(files / "cam.json"), "--workspace-mask", str(tmp_path / "mask.png"),
                         *options)  # fmt: skip
        _same(json.loads(body), want)


def test_paper_flag_and_gqcnn_intrinsics(server, files, tmp_path, shared_data):
    intr = shared_data / "gqcnn_primesense" / "primesense.intr"
    depth = shared_data / "gqcnn_primesense" / "single_object" / "depth_0.npy"
    fields = {"depth": ("d.npy", depth.read_bytes()), "intrinsics": ("p.intr", intr.read_bytes())}
    status, body, _ = post(server.url, fields, "?paper=true")
    assert status == 200, body
    want = _cli_json(tmp_path, "--depth", str(depth), "--intrinsics", str(intr), "--paper")
    _same(json.loads(body), want)


def test_picture_with_colour_equals_the_cli(server, files, tmp_path):
    fields = _fields(files, color=files / "color.png")
    req_body, ctype = _form(fields)
    req = request.Request(f"{server.url}/detect/picture", data=req_body,
                          headers={"Content-Type": ctype})  # fmt: skip
    with request.urlopen(req, timeout=120) as resp:
        assert resp.headers.get_content_type() == "image/png"
        img = cv2.imdecode(np.frombuffer(resp.read(), np.uint8), cv2.IMREAD_COLOR)
    want = tmp_path / "want.png"
    assert main(["detect", "--depth", str(files / "depth.npy"), "--intrinsics",
                 str(files / "cam.json"), "--color", str(files / "color.png"),
                 "--viz", str(want)]) == 0  # fmt: skip
    np.testing.assert_array_equal(img, cv2.imread(str(want)))


def test_concurrent_requests_all_answer_the_same(server, files):
    fields = _fields(files)
    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(lambda _: post(server.url, fields), range(8)))
    assert {a[0] for a in answers} == {200}
    grasps = {json.dumps(json.loads(a[1])["grasps"]) for a in answers}
    assert len(grasps) == 1


def test_bad_requests_get_one_line_and_the_server_keeps_serving(server, files, tmp_path):
    bad_npy = tmp_path / "bad.npy"
    bad_npy.write_bytes(b"\x93NUMPY garbage")
    wrong_size = tmp_path / "small.npy"
    np.save(wrong_size, np.ones((10, 10), np.float32))
    shutil.copy(files / "cam.json", tmp_path / "cam.json")
    good = _fields(files)
    cases = [
        ({"intrinsics": good["intrinsics"]}, "", 400, "lacks the field 'depth'"),
        ({"depth": good["depth"]}, "", 400, "lacks the field 'intrinsics'"),
        ({**good, "extra": ("x", b"1")}, "", 400, "unknown form field 'extra'"),
        ({**good, "depth": ("bad.npy", bad_npy.read_bytes())}, "", 400, "cannot read"),
        ({**good, "depth": ("s.npy", wrong_size.read_bytes())}, "", 400, "but the intrinsics"),
        ({**good, "depth": ("blob", b"0123456789")}, "", 400, "cannot tell the depth file"),
        ({**good, "intrinsics": ("c.json", b"{")}, "", 400, "is not valid JSON"),
        (good, "?strategy=nope", 400, "invalid choice: 'nope'"),
        (good, "?gripper_opening_m=-1", 400, "positive"),
        (good, "?colour=1", 400, "unknown query parameter 'colour'"),
        (good, "?paper=maybe", 400, "true or false"),
        (good, "?set=selection.nope=1", 400, "unknown detector setting"),
        (good, "?set=novalue", 400, "expected GROUP.FIELD=VALUE"),
        (b"not a form", "", 400, "takes multipart/form-data"),
        ({"depth": ("big.npy", b"\0" * (5 << 20)), **{"intrinsics": good["intrinsics"]}},
         "", 413, "larger than 4 MB"),
    ]  # fmt: skip
    for fields, query, status, message in cases:
        code, body, ctype = post(server.url, fields, query)
        assert code == status, (message, body)
        assert ctype == "application/json"
        line = json.loads(body)["error"]
        assert message in line and "\n" not in line, (message, line)
    code, body, _ = post(server.url, good)
    assert code == 200 and json.loads(body)["grasps"]


# --- streams ------------------------------------------------------------------------------


def _health(url: str) -> dict:
    with request.urlopen(f"{url}/health", timeout=10) as resp:
        return json.loads(resp.read())


def _kept(url: str, fields, query: str = "") -> bool:
    status, body, _ = post(url, fields, query)
    assert status == 200, body
    return json.loads(body)["support"]["kept"]


def test_a_named_stream_keeps_its_support_until_the_table_moves(server, files, demo):
    still = _fields(files)
    # The table 5 cm further away (tests/test_stream.py): the stream fits it anew.
    moved = np.where(demo.depth > 0, demo.depth + 0.05, 0).astype(np.float32)
    shifted = {**still, "depth": ("depth.npy", _npy(moved))}
    before = _health(server.url)["frames"]
    assert [_kept(server.url, still, "?stream=cell-1") for _ in range(2)] == [False, True]
    assert [_kept(server.url, shifted, "?stream=cell-1") for _ in range(2)] == [False, True]
    assert _kept(server.url, shifted, "?stream=cell_2.b") is False  # another name: its own
    assert [_kept(server.url, still) for _ in range(2)] == [False, False]  # no stream
    # Other options (or another cam_to_base, workspace mask) start the stream afresh.
    assert _kept(server.url, shifted, "?stream=cell-1&strategy=pca") is False
    assert _kept(server.url, shifted, "?strategy=pca&stream=cell-1") is True
    health = _health(server.url)
    assert health["max_streams"] == 16 and health["streams"] >= 2
    after = health["frames"]
    assert after["kept"] - before["kept"] == 3 and after["fitted"] - before["fitted"] == 6
    assert after["kept_median_ms"] > 0 and after["fitted_median_ms"] > 0


def test_a_kept_support_answers_as_the_frame_alone_but_for_kept(server, files):
    fields = _fields(files)
    alone = json.loads(post(server.url, fields)[1])
    post(server.url, fields, "?stream=same")
    status, body, _ = post(server.url, fields, "?stream=same")
    kept = json.loads(body)
    assert status == 200 and kept["support"].pop("kept") and not alone["support"].pop("kept")
    _same(kept, alone)
    req_body, ctype = _form(fields)  # the picture takes a stream too
    req = request.Request(f"{server.url}/detect/picture?stream=same", data=req_body,
                          headers={"Content-Type": ctype})  # fmt: skip
    with request.urlopen(req, timeout=120) as resp:
        assert resp.status == 200 and resp.headers.get_content_type() == "image/png"


def test_bad_stream_names_get_a_400_with_one_line(server, files):
    fields = _fields(files)
    for query, message in (("?stream=", "a name of 1-64 letters"),
                           ("?stream=a%20b", "got 'a b'"),
                           (f"?stream={'x' * 65}", "a name of 1-64 letters"),
                           ("?stream=a&stream=b", "'stream' is given twice")):  # fmt: skip
        code, body, _ = post(server.url, fields, query)
        line = json.loads(body)["error"]
        assert code == 400 and message in line and "\n" not in line, (query, line)


def test_the_store_keeps_the_most_recently_used_streams():
    from skelgrasp import InputError
    from skelgrasp.service.streams import StreamStore
    from skelgrasp.stream import StreamState

    store = StreamStore(2)
    marked = StreamState(held="g")  # any state, told apart from a fresh one
    for name in ("a", "b"):
        store.put(name, ("q",), marked)
    assert store.get("a", ("q",)) is marked  # "a" used: "b" is the least recent
    store.put("c", ("q",), marked)
    assert len(store) == 2 and store.get("b", ("q",)) == StreamState()
    assert store.get("a", ("other options",)) == StreamState()
    assert store.get("c", ("q",)) is marked
    with pytest.raises(InputError, match="--max-streams must be >= 1"):
        StreamStore(0)


def test_unknown_route_and_method(server):
    for url, method, status in ((f"{server.url}/nowhere", "GET", 404),
                                (f"{server.url}/detect", "GET", 405)):  # fmt: skip
        with pytest.raises(error.HTTPError) as info:
            request.urlopen(request.Request(url, method=method), timeout=10)
        assert info.value.code == status
        assert "error" in json.loads(info.value.read())


def test_address_parsing():
    assert parse_address("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_address("[::1]:0") == ("::1", 0)
    from skelgrasp.core.errors import InputError

    for text in ("8080", "host:", "host:70000", ":80", "host:x"):
        with pytest.raises(InputError, match="HOST:PORT"):
            parse_address(text)


def test_serve_cli_errors(capsys):
    assert main(["serve", "--http", "nonsense"]) == 2
    assert capsys.readouterr().err.startswith("error: --http expects HOST:PORT")
    assert main(["serve", "--http", "127.0.0.1:0", "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err


def test_bench_serve_prints_its_numbers(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "serve", "--requests", "20", "--clients", "2", "--soak",
                 "--threading-layer", "workqueue", "--json", str(out)]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "20 requests from 2 concurrent clients" in text and "errors 0" in text
    assert "threading layer workqueue; server alive at the end" in text
    doc = json.loads(out.read_text())
    assert doc["errors"] == 0 and doc["same_grasps"] and doc["requests"] == 20
    assert doc["busy_503"] == 0 and doc["server_alive"]
    assert [done for done, _ in doc["rss_samples_mib"]] == list(range(2, 21, 2))
    assert all(mib > 0 for _, mib in doc["rss_samples_mib"])
    assert 0 < doc["median_ms"] <= doc["p99_ms"] <= doc["max_ms"]
    assert doc["rss_start_mib"] > 0 and doc["rss_end_mib"] >= doc["rss_start_mib"] * 0.5


def test_bench_serve_bad_input(tmp_path, capsys):
    assert main(["bench", "serve", "--frame", str(tmp_path / "x.npy")]) == 2
    assert "--frame needs --intrinsics" in capsys.readouterr().err
    assert main(["bench", "serve", "--requests", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err


def test_serve_process_stops_cleanly_on_ctrl_c():
    import signal
    import subprocess
    import sys

    code = "import sys; from skelgrasp.cli import main; sys.exit(main())"
    proc = subprocess.Popen([sys.executable, "-c", code, "serve", "--http", "127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    line = proc.stdout.readline()
    assert line.startswith("serving on http://127.0.0.1:")
    url = line.split()[2]
    with request.urlopen(f"{url}/health", timeout=10) as resp:
        assert json.loads(resp.read())["status"] == "ok"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0
    import re

    # stderr holds the access log only: date, time, client, request line, status, bytes, s
    (line,) = err.splitlines()
    assert re.fullmatch(r'\S+ \S+ 127\.0\.0\.1 "GET /health HTTP/1\.1" 200 \d+ [\d.]+', line), line


# --- bounded requests --------------------------------------------------------------------


def _rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def _frame_fields(depth: np.ndarray, intr: dict) -> dict[str, tuple[str, bytes]]:
    return {"depth": ("depth.npy", _npy(depth)),
            "intrinsics": ("cam.json", json.dumps(intr).encode())}  # fmt: skip


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RSS from /proc")
def test_hostile_requests_get_4xx_or_503_and_the_others_the_same_answers(files):
    """The issue's frame (a 45x10 frame seen with fx = 0.02: its points span kilometres)
    between valid requests, with a request past the time limit (a radius of 0.5 m in the
    camera image: every pixel a neighbour of most others) and one past the memory limit
    (a height map of 3.9 million cells): 400, 503, 503, and the valid answers are those
    of the first request; the workers are replaced, their memory stays bounded."""
    rng = np.random.default_rng(0)
    hostile = _frame_fields(
        rng.uniform(0.5, 3.0, size=(45, 10)).astype(np.float32),
        {"fx": 0.02, "fy": 0.02, "cx": 5, "cy": 22, "width": 10, "height": 45},
    )
    wide = np.full((480, 640), 1.0, np.float32)
    for r in range(0, 456, 24):
        for c in range(0, 616, 24):
            wide[r + 2 : r + 22, c + 2 : c + 22] = 1.0 - rng.uniform(0.02, 0.08)
    huge = _frame_fields(wide, {"fx": 80.0, "fy": 80.0, "cx": 319.5, "cy": 239.5,
                                "width": 640, "height": 480})  # fmt: skip
    good = _fields(files)
    server = start_server("127.0.0.1", 0, workers=2, timeout_s=5.0, max_memory_mb=150.0)
    try:
        status, first, _ = post(server.url, good)
        assert status == 200
        with request.urlopen(f"{server.url}/health", timeout=10) as resp:
            pids = json.loads(resp.read())["worker_pids"]
        before = _rss_mib(os.getpid()) + sum(_rss_mib(pid) for pid in pids)
        answers = []
        for fields, query in [(hostile, ""), (good, ""), (good, "?radius_m=0.5&plan_in=camera"),
                              (good, ""), (huge, ""), (good, ""), (hostile, ""), (good, "")]:
            status, body, _ = post(server.url, fields, query)
            answers.append((status, json.loads(body)))
        with request.urlopen(f"{server.url}/health", timeout=10) as resp:
            health = json.loads(resp.read())
        after = _rss_mib(os.getpid()) + sum(_rss_mib(pid) for pid in health["worker_pids"])
    finally:
        server.stop()
    assert [a[0] for a in answers] == [400, 200, 503, 200, 503, 200, 400, 200]
    assert "the workspace needs a " in answers[0][1]["error"]
    assert "longer than 5 s" in answers[2][1]["error"]
    assert "more than 150 MB" in answers[4][1]["error"]
    want = json.loads(first)
    for status, doc in answers:
        if status == 200:
            assert doc["grasps"] == want["grasps"]  # the valid answers are unchanged
    assert health["over_limit"] == 2 and set(health["worker_pids"]) != set(pids)
    assert after < before + 300  # two workers replaced, nothing kept


# --- holding load -------------------------------------------------------------------------

SLOW = "?plan_in=camera&radius_m=0.1&set=boundary.method=exact"  # about 3 s on the demo frame


def _get(url: str):
    try:
        with request.urlopen(url, timeout=60) as resp:
            return resp.status, json.loads(resp.read()), dict(resp.headers)
    except error.HTTPError as exc:
        return exc.code, json.loads(exc.read()), dict(exc.headers)


def _post_full(url, fields, query=""):
    """POST a form; (status, JSON body, headers)."""
    data, ctype = _form(fields)
    req = request.Request(f"{url}/detect{query}", data=data, headers={"Content-Type": ctype})
    try:
        with request.urlopen(req, timeout=120) as resp:
            return resp.status, json.loads(resp.read()), dict(resp.headers)
    except error.HTTPError as exc:
        return exc.code, json.loads(exc.read()), dict(exc.headers)


def _wait_ready(url: str) -> dict:
    import time

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        status, body, _ = _get(f"{url}/ready")
        if status == 200:
            return body
        assert status == 503 and body["ready"] is False
        time.sleep(0.2)
    pytest.fail("the server never became ready")


def test_a_full_queue_answers_503_with_retry_after(files):
    import threading

    running = start_server("127.0.0.1", 0, workers=1, queue=0)
    try:
        assert _wait_ready(running.url) == {"ready": True, "workers_ready": 1, "workers": 1}
        slow: list = []
        worker = threading.Thread(target=lambda: slow.append(
            _post_full(running.url, _fields(files), SLOW)))  # fmt: skip
        worker.start()
        import time

        deadline = time.monotonic() + 30
        while _get(f"{running.url}/health")[1]["in_progress"] < 1:
            assert time.monotonic() < deadline, "the slow request never arrived"
            time.sleep(0.02)
        status, body, headers = _post_full(running.url, _fields(files))
        assert status == 503 and body["error"].startswith("the server is busy: 1 requests")
        assert int(headers["Retry-After"]) >= 1
        worker.join(120)
        assert slow[0][0] == 200
        assert _post_full(running.url, _fields(files))[0] == 200  # a place again
        health = _get(f"{running.url}/health")[1]
        assert health["refused_busy"] == 1 and health["served"] == 2
    finally:
        running.stop()


def test_openapi_document_lists_every_route():
    from skelgrasp.service.http import make_app

    app = make_app(workers=1)
    try:
        served = {(r.method, r.resource.canonical) for r in app.router.routes()
                  if r.method != "HEAD"}  # fmt: skip
    finally:
        import asyncio

        for hook in app.on_cleanup:
            asyncio.run(hook(app))
    from skelgrasp.service.http import openapi_document

    doc = openapi_document()
    assert doc["openapi"] == "3.1.0"
    documented = {(m.upper(), p) for p, ops in doc["paths"].items() for m in ops}
    assert documented == served
    detect = doc["paths"]["/detect"]["post"]
    assert "stream" in {p["name"] for p in detect["parameters"]}
    assert set(detect["responses"]) == {"200", "400", "413", "500", "503"}
    assert detect["requestBody"]["content"]["multipart/form-data"]["schema"]["required"] == [
        "depth", "intrinsics"]  # fmt: skip
    json.dumps(doc)  # plain JSON


def test_a_fault_of_the_server_is_a_500_with_one_line():
    import asyncio

    from aiohttp.test_utils import TestClient, TestServer

    from skelgrasp.service.http import make_app

    async def boom(request):
        raise ZeroDivisionError("division by zero in a handler")

    async def main_():
        app = make_app(workers=1)
        app.router.add_get("/boom", boom)
        async with TestClient(TestServer(app)) as client:
            resp = await client.get("/boom")
            body = await resp.json()
            health = await (await client.get("/health")).json()
            missing = await client.get("/nothing")
            return resp.status, body, health, missing.status

    status, body, health, missing = asyncio.run(main_())
    assert status == 500
    assert body == {"error": "internal error: ZeroDivisionError: division by zero in a handler"}
    assert health["errors"] == 1 and missing == 404


def _serve_process(*args: str, env: dict | None = None):
    import subprocess

    code = "import sys; from skelgrasp.cli import main; sys.exit(main())"
    proc = subprocess.Popen([sys.executable, "-c", code, "serve", "--http", "127.0.0.1:0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)  # fmt: skip
    line = proc.stdout.readline()
    assert line.startswith("serving on http://127.0.0.1:"), proc.stderr.read()
    return proc, line.split()[2]


def test_sigterm_finishes_the_requests_in_progress(files):
    import signal
    import threading
    import time

    proc, url = _serve_process("--workers", "1", "--no-access-log")
    try:
        _wait_ready(url)
        answers: list = []
        client = threading.Thread(target=lambda: answers.append(
            _post_full(url, _fields(files), SLOW)))  # fmt: skip
        client.start()
        deadline = time.monotonic() + 30
        while _get(f"{url}/health")[1]["in_progress"] < 1:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        client.join(120)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert answers and answers[0][0] == 200 and answers[0][1]["grasps"]
    assert proc.returncode == 0, err


def test_concurrent_requests_under_numbas_workqueue_layer(files):
    """numba's workqueue threading layer aborts the process when two threads run its
    kernels at once ("Concurrent access has been detected"); each detection has a worker
    process of its own, so eight clients at once all get their answers."""
    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue")
    proc, url = _serve_process("--workers", "2", "--no-access-log", env=env)
    try:
        _wait_ready(url)
        with ThreadPoolExecutor(8) as pool:
            answers = list(pool.map(lambda _: _post_full(url, _fields(files)), range(16)))
        assert [a[0] for a in answers] == [200] * 16
        assert len({json.dumps(a[1]["grasps"]) for a in answers}) == 1
        assert _get(f"{url}/health")[0] == 200 and proc.poll() is None
    finally:
        proc.terminate()
        proc.communicate(timeout=60)
