"""``skelgrasp bench serve``: latency of the HTTP service under concurrent clients.

It starts ``skelgrasp serve --http 127.0.0.1:0`` as a child process (with
``--threading-layer``, under that numba threading layer), sends one warm-up request (the
first one loads the compiled kernels), then ``--requests`` requests of one frame from
``--clients`` concurrent clients over loopback, and prints the median, p90 and p99
latency, the errors and the 503s (a full queue, or a request past a limit) apart,
whether every answer held the same grasps, and the resident memory (RSS) of the server
and its workers at start, after the warm-up and at the end. ``--soak`` also samples the
RSS ten times during the run, to show whether memory grows with the requests served.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import InputError

__all__ = ["add_arguments", "run"]

_SERVER = "import sys; from skelgrasp.cli import main; sys.exit(main())"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``skelgrasp bench serve``."""
    parser.add_argument("--requests", type=int, default=200, help="timed requests (200)")
    parser.add_argument("--clients", type=int, default=4, help="concurrent clients (4)")
    parser.add_argument("--frame", type=Path, help="depth file (default: the demo frame)")
    parser.add_argument("--intrinsics", type=Path, help="intrinsics of --frame")
    parser.add_argument("--query", default="", help="detector options, e.g. 'strategy=pca'")
    parser.add_argument("--workers", type=int, help="server detection processes (cores)")
    parser.add_argument("--threading-layer", choices=("omp", "tbb", "workqueue"),
                        help="the server's NUMBA_THREADING_LAYER (numba's own choice)")
    parser.add_argument("--soak", action="store_true",
                        help="sample the server's memory ten times during the run")
    parser.add_argument("--json", type=Path, help="also write the numbers here")


def _start_server(
    workers: int | None, log: Path, threading_layer: str | None = None
) -> tuple[subprocess.Popen[str], str]:
    """Start the server on a free loopback port; its stderr goes to ``log``."""
    import os

    argv = [sys.executable, "-c", _SERVER, "serve", "--http", "127.0.0.1:0", "--no-access-log"]
    if workers is not None:
        argv += ["--workers", str(workers)]
    env = dict(os.environ)
    if threading_layer is not None:
        env["NUMBA_THREADING_LAYER"] = threading_layer
    with log.open("w") as err:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("serving on "):
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
        last = (log.read_text().strip().splitlines() or [line.strip()])[-1]
        raise InputError(f"the server did not start: {last}")
    return proc, line.split()[2]


async def _load(
    url: str, form: dict[str, tuple[str, bytes]], query: str, n: int, clients: int,
    on_progress: Any = None,
):  # fmt: skip
    """``n`` requests from ``clients`` clients; ``on_progress(done)`` after each tenth."""
    import aiohttp

    latencies: list[float] = []
    errors: list[str] = []
    busy: list[str] = []
    answers: set[str] = set()
    remaining = iter(range(n))
    done = [0]

    async def one(session: Any) -> None:
        data = aiohttp.FormData()
        for name, (filename, payload) in form.items():
            data.add_field(name, io.BytesIO(payload), filename=filename)
        t0 = time.perf_counter()
        try:
            async with session.post(f"{url}/detect", data=data, params=query or None) as resp:
                body = await resp.read()
                if resp.status != 200:
                    (busy if resp.status == 503 else errors).append(
                        f"HTTP {resp.status}: {body[:200]!r}")  # fmt: skip
                    return
        except aiohttp.ClientError as exc:
            errors.append(f"{type(exc).__name__}: {exc}")
            return
        finally:
            done[0] += 1
            if on_progress is not None and done[0] % max(n // 10, 1) == 0:
                on_progress(done[0])
        latencies.append((time.perf_counter() - t0) * 1e3)
        answers.add(json.dumps(json.loads(body)["grasps"]))

    async def client() -> None:
        timeout = aiohttp.ClientTimeout(total=300)
        async with aiohttp.ClientSession(timeout=timeout) as session:
            for _ in remaining:
                await one(session)

    await asyncio.gather(*(client() for _ in range(clients)))
    return latencies, errors, busy, answers


def _rss_mib(pid: int) -> float:
    """The RSS of the server and of its detection workers, which hold the detector."""
    import psutil

    server = psutil.Process(pid)
    total = 0
    for proc in [server, *server.children(recursive=True)]:
        with contextlib.suppress(psutil.NoSuchProcess):  # a worker replaced meanwhile
            total += proc.memory_info().rss
    return total / 2**20


def _frame_files(args: argparse.Namespace, tmp: Path) -> tuple[Path, Path]:
    if args.frame is None:
        from ..synthetic import demo_scene

        scene = demo_scene(0)
        np.save(tmp / "demo_depth.npy", scene.depth)
        (tmp / "demo_intrinsics.json").write_text(json.dumps(scene.intrinsics.to_dict()))
        return tmp / "demo_depth.npy", tmp / "demo_intrinsics.json"
    if args.intrinsics is None:
        raise InputError("--frame needs --intrinsics")
    for path in (args.frame, args.intrinsics):
        if not path.is_file():
            raise InputError(f"file {str(path)!r} does not exist")
    return args.frame, args.intrinsics


def run(args: argparse.Namespace) -> int:
    """Entry point of ``skelgrasp bench serve``; returns the exit code."""
    from ..io.atomic import save_json
    from ..io.files import load_depth
    from ..io.intrinsics import load_intrinsics

    try:
        import aiohttp  # noqa: F401
        import psutil  # noqa: F401
    except ImportError:
        raise InputError(
            "bench serve needs aiohttp and psutil: pip install 'skelgrasp[serve]'"
        ) from None
    if args.requests < 1 or args.clients < 1:
        raise InputError(f"--requests and --clients must be >= 1, got {args.requests}, "
                         f"{args.clients}")  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="skelgrasp-bench-") as tmp:
        depth_path, intr_path = _frame_files(args, Path(tmp))
        intr = load_intrinsics(intr_path)
        load_depth(depth_path, intrinsics=intr)  # a bad frame is an error here, not 200 times
        form = {
            "depth": (depth_path.name, depth_path.read_bytes()),
            "intrinsics": (intr_path.name, intr_path.read_bytes()),
        }
        proc, url = _start_server(args.workers, Path(tmp) / "server.log", args.threading_layer)
        samples: list[tuple[int, float]] = []
        try:
            rss_start = _rss_mib(proc.pid)
            t0 = time.perf_counter()
            _, warm_errors, warm_busy, _ = asyncio.run(_load(url, form, args.query, 1, 1))
            warm_ms = (time.perf_counter() - t0) * 1e3
            if warm_errors or warm_busy:
                raise InputError(f"the warm-up request failed: {(warm_errors + warm_busy)[0]}")
            rss_warm = _rss_mib(proc.pid)

            def sample(done: int) -> None:
                samples.append((done, round(_rss_mib(proc.pid), 1)))

            t0 = time.perf_counter()
            lat, errors, busy, answers = asyncio.run(
                _load(url, form, args.query, args.requests, args.clients,
                      sample if args.soak else None)  # fmt: skip
            )
            wall_s = time.perf_counter() - t0
            alive = proc.poll() is None
            rss_end = _rss_mib(proc.pid) if alive else float("nan")
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=30)
            if proc.stdout is not None:
                proc.stdout.close()
    result = {
        "url": url,
        "frame": str(args.frame or "demo frame"),
        "size": f"{intr.width}x{intr.height}",
        "requests": args.requests,
        "clients": args.clients,
        "warmup_ms": round(warm_ms, 1),
        "median_ms": round(float(np.median(lat)), 1) if lat else None,
        "p90_ms": round(float(np.percentile(lat, 90)), 1) if lat else None,
        "p99_ms": round(float(np.percentile(lat, 99)), 1) if lat else None,
        "max_ms": round(max(lat), 1) if lat else None,
        "throughput_rps": round(len(lat) / wall_s, 2),
        "errors": len(errors),
        "busy_503": len(busy),
        "server_alive": alive,
        "threading_layer": args.threading_layer or "numba's choice",
        "rss_samples_mib": samples,
        "same_grasps": len(answers) == 1,
        "rss_start_mib": round(rss_start, 1),
        "rss_after_warmup_mib": round(rss_warm, 1),
        "rss_end_mib": round(rss_end, 1),
    }
    print(f"server {url} (pid {proc.pid}); frame {result['frame']} ({result['size']})")
    print(f"{args.requests} requests from {args.clients} concurrent clients over loopback, "
          f"after 1 warm-up request ({result['warmup_ms']} ms)")  # fmt: skip
    print(f"latency ms: median {result['median_ms']}, p90 {result['p90_ms']}, "
          f"p99 {result['p99_ms']}, max {result['max_ms']}")  # fmt: skip
    print(f"throughput {result['throughput_rps']} requests/s; errors {result['errors']}; "
          f"503 (busy or over a limit) {result['busy_503']}; same grasps in every answer: "
          f"{'yes' if result['same_grasps'] else 'NO'}; threading layer "
          f"{result['threading_layer']}; server "
          f"{'alive' if alive else 'DEAD'} at the end")  # fmt: skip
    print(f"server RSS MiB, its workers included: start {result['rss_start_mib']}, after warm-up "
          f"{result['rss_after_warmup_mib']}, end {result['rss_end_mib']}")  # fmt: skip
    if samples:
        print("RSS MiB during the run (requests done: MiB): "
              + ", ".join(f"{done}: {mib}" for done, mib in samples))
    for what, first in (("error", errors), ("503", busy)):
        if first:
            print(f"first {what}: {first[0]}")
    if args.json is not None:
        save_json(args.json, result)
    return 0 if not errors and alive else 1
