"""``skelgrasp serve --http HOST:PORT``: grasp detection over HTTP, for cells without ROS.

Endpoints
---------
``POST /detect`` (``multipart/form-data``)
    Fields ``depth`` (a file ``skelgrasp detect --depth`` reads: ``.npy``, 16-bit
    ``.png``, ...), ``intrinsics`` (JSON or a gqcnn ``.intr`` file), optionally ``color``,
    ``cam_to_base`` and ``workspace_mask`` (as ``--color``, ``--cam-to-base`` and
    ``--workspace-mask``). Query parameters are the detector options of ``skelgrasp
    detect`` with ``_`` for ``-`` (``strategy=pca``, ``paper=true``,
    ``gripper_opening_m=0.08``, ``plan_in=camera``, ...), ``depth_scale``, ``depth_kind``
    and any number of ``set=GROUP.FIELD=VALUE``. The answer is the JSON document that
    ``skelgrasp detect --json`` writes. ``stream=NAME`` makes the request the next frame
    of the client's stream ``NAME``: the support is kept from its frame before while
    the frame agrees with it, and the grasp held (:class:`~skelgrasp.stream.Stream`);
    the server keeps the ``--max-streams`` most recently used streams.
``POST /detect/picture``
    The same, answering with the stages picture (PNG) of ``--viz``.
``GET /health``
    ``{"status": "ok", ...}`` and the counts of served, failed, refused requests.
``GET /ready``
    200 once a worker has loaded the detector and while the server is not shutting
    down, else 503: for a load balancer or an orchestrator's readiness probe.
``GET /openapi.json``
    The OpenAPI 3.1 description of these endpoints.

A bad request gets a 400 (413 when too large) with ``{"error": "<one line>"}``; the
server keeps serving. Each detection runs in one of ``--workers`` worker processes
(:class:`~skelgrasp.service.pool.DetectionPool`), so requests overlap; one that takes
longer than ``--timeout-s`` or more memory than ``--max-memory-mb`` is stopped and
answered 503, and its worker replaced, while the others go on. At most ``--queue``
requests wait for a worker; beyond them a request is answered 503 at once with
``Retry-After`` (seconds, from the recent detection times). A fault of the server is a
500 with one line (its trace goes to the log), never a 4xx. Each request is logged on
stderr (``--no-access-log`` turns it off). On SIGTERM or Ctrl-C the server stops
accepting, answers the requests it has (up to ``SHUTDOWN_S``), then stops its workers.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import math
import os
import socket
import statistics
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from .._version import __version__
from ..core.errors import InputError
from ..stream import Stream, StreamState
from .pool import DEFAULT_MEMORY_MB, DEFAULT_TIMEOUT_S, DetectionPool, OverLimit
from .streams import DEFAULT_STREAMS, FrameTimes, StreamStore, check_stream_name

#: Requests that may wait for a worker, per worker, unless ``--queue`` says otherwise.
QUEUE_PER_WORKER = 4
#: How long a shutdown waits for the requests in progress, seconds.
SHUTDOWN_S = 60.0
ACCESS_LOG_FORMAT = '%a "%r" %s %b %Tf'

__all__ = [
    "Answer", "RunningServer", "add_arguments", "detect_request", "make_app", "run",
    "start_server",
]  # fmt: skip

#: multipart fields of ``POST /detect``: name -> required
FIELDS = {
    "depth": True,
    "intrinsics": True,
    "color": False,
    "cam_to_base": False,
    "workspace_mask": False,
}
_DEPTH_SUFFIXES = (".npy", ".png", ".tif", ".tiff", ".pcd")
_MAGIC = {b"\x93NUMPY": ".npy", b"\x89PNG": ".png", b"II*\x00": ".tiff", b"MM\x00*": ".tiff"}


class _TooLarge(InputError):
    """A request body over the server's limit (HTTP 413)."""


def _import_aiohttp() -> Any:
    try:
        from aiohttp import web
    except ImportError:
        raise InputError("the HTTP service needs aiohttp: pip install 'skelgrasp[serve]'") from None
    return web


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) -> ``(host, port)``; port 0 = any free port."""
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise InputError(f"--http expects HOST:PORT (e.g. 127.0.0.1:8080), got {text!r}")
    return host, int(port_text)


# -- the detection of one request ------------------------------------------------------


def _options_parser() -> argparse.ArgumentParser:
    from ..options import OptionParser, add_detector_options, positive_float

    p = OptionParser(prog="POST /detect", add_help=False)
    add_detector_options(p)
    p.add_argument("--depth-scale", type=positive_float, default=0.001)
    p.add_argument("--depth-kind", choices=("z", "range"), default="z")
    return p


def _config(query: list[tuple[str, str]]):
    """Detector config and loader options from query parameters, checked as the CLI does."""
    from ..options import config_from_args

    parser = _options_parser()
    flags = {a.dest for a in parser._actions if a.nargs == 0}
    known = {a.dest for a in parser._actions} | {"set"}
    argv: list[str] = []
    for key, value in query:
        if key not in known or key == "settings":
            raise InputError(f"unknown query parameter {key!r}")
        if key in flags:
            if value.lower() not in ("", "1", "true", "yes", "0", "false", "no"):
                raise InputError(f"query parameter {key!r} is true or false, got {value!r}")
            if value.lower() in ("", "1", "true", "yes"):
                argv.append(f"--{key}")
        else:
            argv += [f"--{key.replace('_', '-')}", value]
    args = parser.parse_args(argv)
    return config_from_args(args), args.depth_scale, args.depth_kind


def _suffix(name: str, data: bytes, field: str) -> str:
    suffix = Path(name).suffix.lower()
    if field == "depth" and suffix not in _DEPTH_SUFFIXES:
        suffix = next((s for magic, s in _MAGIC.items() if data.startswith(magic)), "")
        if not suffix:
            raise InputError(
                f"cannot tell the depth file's format from {name!r}; send a file named "
                f"*.npy or *.png (16-bit)"
            )
    if field == "color" and suffix not in (".png", ".jpg", ".jpeg", ".bmp"):
        suffix = ".png"
    if field == "intrinsics":
        suffix = ".intr"  # every intrinsics format is told by its content
    if field == "cam_to_base" and suffix not in (".json", ".npy", ".txt", ".tf"):
        suffix = ".txt"
    if field == "workspace_mask":
        suffix = ".png"
    return suffix


class Answer(NamedTuple):
    """A request's answer: the JSON of ``skelgrasp detect --json`` (or the PNG of
    ``--viz``), whether the support was kept from the stream's frame before (False on
    the camera path), the detection's milliseconds, and the state its stream goes on from."""

    body: bytes
    kept: bool
    detect_ms: float
    state: StreamState


def detect_request(
    uploads: dict[str, tuple[str, bytes]],
    query: list[tuple[str, str]],
    *,
    picture: bool = False,
    state: StreamState | None = None,
) -> Answer:
    """Run one request: ``uploads`` maps field -> (file name, bytes); ``state`` is the
    stream's it continues (None: a lone frame). Raises :class:`InputError`."""
    from ..io.files import load_color, load_depth, load_mask, load_transform
    from ..io.intrinsics import read_camera_file
    from ..io.output import write_outputs

    for name, required in FIELDS.items():
        if required and name not in uploads:
            raise InputError(f"the form lacks the field {name!r} (a file)")
    config, depth_scale, depth_kind = _config(query)
    with tempfile.TemporaryDirectory(prefix="skelgrasp-") as tmp:
        paths = {}
        for field, (name, data) in uploads.items():
            paths[field] = Path(tmp) / f"{field}{_suffix(name, data, field)}"
            paths[field].write_bytes(data)
        camera = read_camera_file(paths["intrinsics"])
        # a bare camera matrix takes its image size from the depth image
        size = None if camera.width is not None else load_depth(paths["depth"]).shape
        intr = camera.intrinsics(size)
        depth = load_depth(
            paths["depth"], intrinsics=intr, depth_scale=depth_scale, depth_kind=depth_kind
        )
        cam_to_base = load_transform(paths["cam_to_base"]) if "cam_to_base" in paths else None
        mask_path = paths.get("workspace_mask")
        mask = load_mask(mask_path, depth.shape) if mask_path is not None else None
        color = load_color(paths["color"], depth.shape) if "color" in paths else None
        rgb = None if color is None else color[:, :, ::-1].copy()  # BGR -> RGB, for edges
        stream = Stream(config=config, cam_to_base=cam_to_base, workspace_mask=mask,
                        state=state)  # fmt: skip
        det = stream.detect(depth, intr, color=rgb)
        out = Path(tmp) / ("stages.png" if picture else "grasp.json")
        write_outputs(det, None if picture else out, out if picture else None, color)
        kept = det.support is not None and det.support.kept
        return Answer(out.read_bytes(), kept, det.timings_ms["total"], stream.state)


def _warm_request() -> None:
    """A small request of each kind, in a fresh worker: the kernels, loaders and writers
    are loaded before the first real request."""
    import io
    import json

    import numpy as np

    depth = np.full((48, 48), 0.8, np.float32)
    depth[16:32, 12:36] = 0.75
    buf = io.BytesIO()
    np.save(buf, depth)
    intr = {"fx": 60.0, "fy": 60.0, "cx": 23.5, "cy": 23.5, "width": 48, "height": 48}
    uploads = {"depth": ("depth.npy", buf.getvalue()), "intrinsics": ("k.json",
               json.dumps(intr).encode())}  # fmt: skip
    for query in ([], [("plan_in", "camera")]):
        for picture in (False, True):
            detect_request(uploads, query, picture=picture)


# -- the server --------------------------------------------------------------------------


def make_app(
    *,
    workers: int | None = None,
    max_upload_mb: float = 64.0,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    max_memory_mb: float = DEFAULT_MEMORY_MB,
    queue: int | None = None,
    max_streams: int = DEFAULT_STREAMS,
) -> Any:
    """The aiohttp application; detection runs in a pool of ``workers`` processes, each
    request within ``timeout_s`` and ``max_memory_mb`` (:class:`DetectionPool`), and at
    most ``queue`` requests (``QUEUE_PER_WORKER`` per worker) wait for a worker. The
    states of the ``max_streams`` most recently used named streams are kept here, and
    each goes to the worker that detects its stream's next frame."""
    web = _import_aiohttp()
    from aiohttp import BodyPartReader

    workers = workers or os.cpu_count() or 1
    queue = QUEUE_PER_WORKER * workers if queue is None else queue
    if queue < 0:
        raise InputError(f"--queue must be >= 0, got {queue}")
    max_bytes = int(max_upload_mb * 2**20)
    streams = StreamStore(max_streams)
    pool = DetectionPool(workers, timeout_s=timeout_s, memory_mb=max_memory_mb, warm=_warm_request)
    # One thread per worker process waits on it, so the event loop never blocks.
    executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="detect")
    stats = {"served": 0, "failed": 0, "over_limit": 0, "refused_busy": 0, "errors": 0}
    load = _Load(workers, workers + queue)
    frames = FrameTimes()

    def error(status: int, message: str, headers: dict[str, str] | None = None) -> Any:
        line = " ".join(str(message).split())  # one line, whatever the message held
        return web.json_response({"error": line}, status=status, headers=headers)

    async def read_form(request: Any) -> dict[str, tuple[str, bytes]]:
        if not request.content_type.startswith("multipart/"):
            raise InputError(
                f"POST /detect takes multipart/form-data, got {request.content_type!r}"
            )
        uploads: dict[str, tuple[str, bytes]] = {}
        total = 0
        reader = await request.multipart()
        while (part := await reader.next()) is not None:
            if not isinstance(part, BodyPartReader) or part.name not in FIELDS:
                name = getattr(part, "name", None)
                raise InputError(f"unknown form field {name!r}; expected {list(FIELDS)}")
            if part.name in uploads:
                raise InputError(f"form field {part.name!r} is given twice")
            data = bytearray()
            while chunk := await part.read_chunk(1 << 16):
                data += chunk
                total += len(chunk)
                if total > max_bytes:
                    raise _TooLarge(f"the request is larger than {max_upload_mb:g} MB")
            uploads[part.name] = (part.filename or part.name, bytes(data))
        return uploads

    def detect_handler(picture: bool):
        async def handler(request: Any) -> Any:
            if not load.admit():  # shed load before reading the body
                stats["refused_busy"] += 1
                wait = load.retry_after_s()
                return error(503, f"the server is busy: {load.admitted} requests are in "
                             f"progress or waiting; retry in {wait} s",
                             headers={"Retry-After": str(wait)})  # fmt: skip
            try:
                name, query = _stream_name(list(request.query.items()))
                uploads = await read_form(request)
                stream = None if name is None else (name, _stream_key(query, uploads))
                state = None if stream is None else streams.get(*stream)
                start = time.perf_counter()
                answer = await asyncio.get_running_loop().run_in_executor(
                    executor, lambda: pool.run(detect_request, uploads, query,
                                               picture=picture, state=state),
                )  # fmt: skip
                load.took(time.perf_counter() - start)
                frames.add(answer.kept, answer.detect_ms)
                if stream is not None:
                    streams.put(*stream, answer.state)
            except InputError as exc:
                stats["failed"] += 1
                return error(413 if isinstance(exc, _TooLarge) else 400, str(exc))
            except ValueError as exc:  # a malformed multipart body
                stats["failed"] += 1
                return error(400, f"malformed request: {exc}")
            except OverLimit as exc:  # stopped; the other requests go on
                stats["over_limit"] += 1
                return error(503, str(exc))
            finally:
                load.release()
            stats["served"] += 1
            kind = "image/png" if picture else "application/json"
            return web.Response(body=answer.body, content_type=kind)

        return handler

    async def health(request: Any) -> Any:
        return web.json_response(
            {"status": "ok", "skelgrasp_version": __version__, "workers": workers,
             "workers_ready": pool.ready, "queue": queue, "in_progress": load.admitted,
             "timeout_s": timeout_s, "max_memory_mb": max_memory_mb,
             "worker_pids": pool.pids(), **stats, "streams": len(streams),
             "max_streams": streams.most, "frames": frames.to_dict()}
        )  # fmt: skip

    async def ready(request: Any) -> Any:
        up = pool.ready
        status = 200 if up > 0 and not load.closing else 503
        return web.json_response({"ready": status == 200, "workers_ready": up,
                                  "workers": workers}, status=status)  # fmt: skip

    async def openapi(request: Any) -> Any:
        return web.json_response(openapi_document())

    @web.middleware
    async def one_line_errors(request: Any, handler: Any) -> Any:
        try:
            return await handler(request)
        except web.HTTPException as exc:
            if exc.status < 400:
                raise
            return error(exc.status, exc.reason if exc.text is None else exc.text)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # the server's fault, not the client's: 500, trace logged
            stats["errors"] += 1
            traceback.print_exc(file=sys.stderr)
            return error(500, f"internal error: {type(exc).__name__}: {exc}")

    async def closing(app: Any) -> None:
        load.closing = True  # /ready says so while the requests in progress finish

    async def shutdown(app: Any) -> None:
        executor.shutdown(wait=True, cancel_futures=True)
        pool.close()

    app = web.Application(client_max_size=max_bytes, middlewares=[one_line_errors])
    app.add_routes(
        [
            web.post("/detect", detect_handler(False)),
            web.post("/detect/picture", detect_handler(True)),
            web.get("/health", health),
            web.get("/ready", ready),
            web.get("/openapi.json", openapi),
        ]
    )
    app.on_shutdown.append(closing)
    app.on_cleanup.append(shutdown)
    return app


def _stream_name(query: list[tuple[str, str]]) -> tuple[str | None, list[tuple[str, str]]]:
    """The ``stream=NAME`` of a query, checked, and the query without it."""
    names = [value for key, value in query if key == "stream"]
    if len(names) > 1:
        raise InputError("query parameter 'stream' is given twice")
    rest = [(key, value) for key, value in query if key != "stream"]
    return (check_stream_name(names[0]) if names else None), rest


def _stream_key(query: list[tuple[str, str]], uploads: dict[str, tuple[str, bytes]]) -> tuple:
    """What a stream's frames share: the options and the files besides the frame (a
    request that changes one starts its stream afresh; the intrinsics are the
    stream's own to compare)."""
    files = tuple(hashlib.sha256(uploads[f][1]).hexdigest() if f in uploads else None
                  for f in ("cam_to_base", "workspace_mask"))  # fmt: skip
    return (tuple(query), *files)


class _Load:
    """The requests admitted (in a worker or waiting for one) and the recent detection
    times, on the event loop's thread."""

    def __init__(self, workers: int, most: int) -> None:
        self.workers, self.most = workers, most
        self.admitted = 0
        self.closing = False
        self._recent_s: deque[float] = deque([1.0], maxlen=32)

    def admit(self) -> bool:
        if self.admitted >= self.most:
            return False
        self.admitted += 1
        return True

    def release(self) -> None:
        self.admitted -= 1

    def took(self, seconds: float) -> None:
        self._recent_s.append(seconds)

    def retry_after_s(self) -> int:
        """When a place should be free: the queue ahead served at the recent pace."""
        per_request = statistics.median(self._recent_s)
        return max(1, math.ceil(per_request * self.admitted / self.workers))


def openapi_document() -> dict[str, Any]:
    """The OpenAPI 3.1 description of the service's endpoints."""
    one_line = {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}

    def errors(*codes: int) -> dict[str, Any]:
        why = {400: "bad input: a missing or unreadable field, a bad option value",
               413: "the request is larger than --max-upload-mb",
               500: "a fault of the server (its trace is in the server's log)",
               503: "busy (Retry-After says when to retry), or the detection passed "
                    "--timeout-s or --max-memory-mb"}  # fmt: skip
        return {str(c): {"description": why[c], "content": one_line} for c in codes}

    form = {
        "type": "object",
        "required": [name for name, required in FIELDS.items() if required],
        "properties": {name: {"type": "string", "contentMediaType": "application/octet-stream"}
                       for name in FIELDS},  # fmt: skip
    }
    detect_params = [
        {"name": name, "in": "query", "required": False, "schema": {"type": "string"},
         "description": "a detector option of skelgrasp detect, '_' for '-'"}
        for name in ("strategy", "paper", "gripper_opening_m", "plan_in", "depth_scale",
                     "depth_kind", "set")
    ] + [{
        "name": "stream", "in": "query", "required": False,
        "schema": {"type": "string", "pattern": "^[A-Za-z0-9_.-]{1,64}$"},
        "description": "the client's stream this frame is the next of: its support is kept "
        "from the stream's frame before while the frame agrees with it (\"kept\" in the "
        "answer's support), and its grasp held; the server keeps the --max-streams "
        f"({DEFAULT_STREAMS} by default) most recently used streams, and a request with "
        "other options or files starts its stream afresh",
    }]  # fmt: skip

    def detect(answer: dict[str, Any], summary: str) -> dict[str, Any]:
        return {"post": {
            "summary": summary, "parameters": detect_params,
            "requestBody": {"required": True, "content": {"multipart/form-data": {"schema": form}}},
            "responses": {"200": answer, **errors(400, 413, 500, 503)},
        }}  # fmt: skip

    status = {"application/json": {"schema": {"type": "object"}}}
    return {
        "openapi": "3.1.0",
        "info": {"title": "skelgrasp", "version": __version__,
                 "description": "Parallel-jaw grasp detection from one depth frame "
                 "(skelgrasp serve --http)."},  # fmt: skip
        "paths": {
            "/detect": detect({"description": "the JSON of skelgrasp detect --json",
                               "content": status}, "detect grasps"),  # fmt: skip
            "/detect/picture": detect({"description": "the stages picture of --viz",
                                       "content": {"image/png": {}}}, "the stages picture"),
            "/health": {"get": {"summary": "counts and limits",
                                "responses": {"200": {"description": "ok", "content": status}}}},
            "/ready": {"get": {"summary": "readiness", "responses": {
                "200": {"description": "a worker is ready", "content": status},
                "503": {"description": "no worker yet, or shutting down", "content": status},
            }}},  # fmt: skip
            "/openapi.json": {"get": {"summary": "this document",
                                      "responses": {"200": {"description": "OpenAPI 3.1",
                                                            "content": status}}}},
        },
        "components": {"schemas": {"Error": {
            "type": "object", "required": ["error"],
            "properties": {"error": {"type": "string", "description": "one line"}},
        }}},
    }  # fmt: skip


def _listen(host: str, port: int) -> socket.socket:
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        return socket.create_server((host, port), family=family, reuse_port=False)
    except OSError as exc:
        raise InputError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None


def _url(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


@dataclass
class RunningServer:
    """A server started by :func:`start_server` in a background thread."""

    url: str
    _loop: asyncio.AbstractEventLoop
    _runner: Any
    _thread: threading.Thread

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self._runner.cleanup(), self._loop).result(30)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(30)


def start_server(host: str = "127.0.0.1", port: int = 0, **app_options: Any) -> RunningServer:
    """Serve in a background thread of this process (for tests and embedding)."""
    web = _import_aiohttp()
    sock = _listen(host, port)
    loop = asyncio.new_event_loop()
    runner = web.AppRunner(make_app(**app_options), access_log=None)
    loop.run_until_complete(runner.setup())
    loop.run_until_complete(web.SockSite(runner, sock).start())
    thread = threading.Thread(target=loop.run_forever, name="skelgrasp-http", daemon=True)
    thread.start()
    return RunningServer(_url(sock), loop, runner, thread)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``skelgrasp serve``."""
    from ..options import positive_float

    parser.add_argument("--http", required=True, metavar="HOST:PORT",
                        help="listen here (port 0: any free port, printed)")  # fmt: skip
    parser.add_argument("--workers", type=int,
                        help="detection processes (the number of cores)")  # fmt: skip
    parser.add_argument("--max-upload-mb", type=positive_float, default=64.0,
                        help="largest request body (64)")  # fmt: skip
    parser.add_argument("--timeout-s", type=positive_float, default=DEFAULT_TIMEOUT_S,
                        help="a detection running longer is stopped, 503 "
                        f"({DEFAULT_TIMEOUT_S:g})")  # fmt: skip
    parser.add_argument("--max-memory-mb", type=positive_float, default=DEFAULT_MEMORY_MB,
                        help="memory one detection may add to its worker; past it, 503 "
                        f"({DEFAULT_MEMORY_MB:g})")  # fmt: skip
    parser.add_argument("--queue", type=int,
                        help="requests that may wait for a worker; beyond them, 503 with "
                        f"Retry-After ({QUEUE_PER_WORKER} per worker)")  # fmt: skip
    parser.add_argument("--max-streams", type=int, default=DEFAULT_STREAMS,
                        help="named streams (stream=NAME) kept, the most recently used "
                        f"({DEFAULT_STREAMS})")  # fmt: skip
    parser.add_argument("--no-access-log", action="store_true",
                        help="do not log each request on stderr")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Entry point of ``skelgrasp serve``; serves until Ctrl-C or SIGTERM."""
    web = _import_aiohttp()
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    host, port = parse_address(args.http)
    sock = _listen(host, port)
    app = make_app(
        workers=args.workers, max_upload_mb=args.max_upload_mb, timeout_s=args.timeout_s,
        max_memory_mb=args.max_memory_mb, queue=args.queue, max_streams=args.max_streams,
    )  # fmt: skip
    line = f"serving on {_url(sock)} (POST /detect, GET /health, /ready); Ctrl-C stops"
    # run_app calls ``print`` once the socket serves and Ctrl-C is handled; on SIGTERM or
    # Ctrl-C it stops accepting and waits for the handlers in progress.
    web.run_app(app, sock=sock, print=lambda _: print(line, flush=True),
                access_log=None if args.no_access_log else _access_log(),
                access_log_format=ACCESS_LOG_FORMAT, shutdown_timeout=SHUTDOWN_S)  # fmt: skip
    return 0


def _access_log() -> Any:
    """``skelgrasp.access`` on stderr: client, request line, status, bytes, seconds."""
    import logging

    log = logging.getLogger("skelgrasp.access")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(asctime)s %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    return log
