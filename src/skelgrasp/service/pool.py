"""Detection in worker processes, each request under a time and a memory limit.

The services (``skelgrasp serve --http``, the ROS 1 and ROS 2 nodes) hand every
detection to a :class:`DetectionPool`. Each worker is a process of its own that loads
the kernels once, then sets its address-space limit to what it holds plus
``memory_mb``; a request that takes longer than ``timeout_s`` has its worker killed,
one that runs out of memory ends in a :class:`MemoryError` inside its worker, and
either way the request gets :class:`OverLimit` and a fresh worker takes the dead one's
place. Other requests, in the other workers, go on. The cost model of
``docs/reliability.md`` says what a valid request needs; the defaults leave it several
times that.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

from ..core.errors import InputError
from ..selftest import warm_up

__all__ = ["DEFAULT_MEMORY_MB", "DEFAULT_TIMEOUT_S", "WORKER_START_S", "DetectionPool", "OverLimit"]

DEFAULT_TIMEOUT_S = 30.0  # a valid frame takes milliseconds; the largest about 5 s
DEFAULT_MEMORY_MB = 2048.0  # a detection at the height map's ceiling adds about 1 GB
WORKER_START_S = 300.0  # a fresh worker's imports and kernel loads (a cold numba cache: ~60 s)
_MOST_RESTARTS = 1000  # workers that failed to start are replaced this often at most


class OverLimit(RuntimeError):
    """A request passed the pool's time or memory limit; ``limit`` is ``"time"`` or
    ``"memory"``. The services answer it with 503."""

    def __init__(self, limit: str, message: str) -> None:
        super().__init__(message)
        self.limit = limit


def _set_memory_limit(extra_mb: float) -> None:
    """Address space: what this process maps now plus ``extra_mb`` (Linux only)."""
    try:
        import resource

        with open("/proc/self/statm") as f:
            mapped = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (ImportError, OSError, ValueError):
        return
    limit = mapped + int(extra_mb * 2**20)
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _worker(conn: Any, memory_mb: float, warm: Callable[[], None]) -> None:  # pragma: no cover
    import signal

    from ..core.memory import keep_freed_memory

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's, which stops us
    keep_freed_memory()
    warm()
    _set_memory_limit(memory_mb)
    conn.send(("ready", None))
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        fn, args, kwargs = job
        try:
            conn.send(("ok", fn(*args, **kwargs)))
        except InputError as exc:
            conn.send(("input", str(exc)))
        except MemoryError:
            conn.send(("memory", None))
            return  # its heap may be in pieces: a fresh worker takes over
        except Exception as exc:  # a defect: one line for the client, the trace in the log
            if _out_of_memory(exc):
                conn.send(("memory", None))
                return
            traceback.print_exc(file=sys.stderr)
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


def _out_of_memory(exc: Exception) -> bool:
    """OpenCV reports a failed allocation as ``cv2.error`` with ``StsNoMem``, not as a
    MemoryError: within a worker's memory limit it is the same thing."""
    import cv2

    return isinstance(exc, cv2.error) and getattr(exc, "code", None) == cv2.Error.StsNoMem


class _Worker:
    def __init__(self, ctx: Any, memory_mb: float, warm: Callable[[], None]) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, memory_mb, warm), daemon=True)
        self.proc.start()
        child.close()
        self.ready = False

    def stop(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(10)
        self.conn.close()


class DetectionPool:
    """``workers`` processes that run one call each at a time, within the limits.

    :meth:`run` is blocking and thread-safe: a caller waits for an idle worker, which
    then runs ``fn(*args, **kwargs)`` (a module-level function; arguments and result
    are pickled). Each worker first runs ``warm`` (module-level too), so that its first
    request costs what the others do; the limits start after it.
    """

    def __init__(
        self,
        workers: int,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        memory_mb: float = DEFAULT_MEMORY_MB,
        warm: Callable[[], None] = warm_up,
    ) -> None:
        if workers < 1:
            raise InputError(f"a detection pool needs at least one worker, got {workers}")
        self.workers, self.timeout_s, self.memory_mb = workers, timeout_s, memory_mb
        self._warm = warm
        self._ctx = mp.get_context("spawn")  # no inherited threads or locks
        self._idle: queue.Queue[_Worker] = queue.Queue()
        self._all: list[_Worker] = []
        self._lock = threading.Lock()
        self._closed = False
        self.replaced = 0  # workers killed for a limit and replaced
        for _ in range(workers):
            self._spawn()

    def _spawn(self) -> None:
        """Start a worker; a thread waits for its warm-up and then makes it idle, so
        that :meth:`run` only ever takes a ready worker."""
        w = _Worker(self._ctx, self.memory_mb, self._warm)
        with self._lock:
            self._all.append(w)
        threading.Thread(target=self._await_ready, args=(w,), daemon=True,
                         name="skelgrasp-worker-start").start()  # fmt: skip

    def _await_ready(self, w: _Worker) -> None:
        try:
            started = w.conn.poll(WORKER_START_S) and w.conn.recv()[0] == "ready"
        except (EOFError, OSError):
            started = False
        if self._closed:
            return
        if not started:  # it died while loading (or hangs): count it out, try another
            code = w.proc.exitcode
            why = f"did not start in {WORKER_START_S:g} s" if code is None else f"exited ({code})"
            print(f"skelgrasp: a detection worker {why} while loading", file=sys.stderr)
            self._retire(w)
            if self.replaced < _MOST_RESTARTS:
                self._spawn()
            return
        w.ready = True
        self._idle.put(w)

    def _retire(self, w: _Worker) -> None:
        w.stop()
        with self._lock:
            if w in self._all:
                self._all.remove(w)
            self.replaced += 1

    def _replace(self, w: _Worker) -> None:
        self._retire(w)
        if not self._closed:
            self._spawn()

    @property
    def ready(self) -> int:
        """How many workers have loaded and can take a request (busy ones included)."""
        with self._lock:
            return sum(w.ready for w in self._all)

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a worker to have loaded; whether one has."""
        deadline = time.monotonic() + timeout_s
        while self.ready == 0:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)
        return True

    def pids(self) -> list[int]:
        """The workers' process ids (for their memory, in tests and benchmarks)."""
        with self._lock:
            return [w.proc.pid for w in self._all if w.proc.pid is not None]

    def run(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """``fn(*args, **kwargs)`` in a worker; its result, or its :class:`InputError`.

        Raises
        ------
        OverLimit
            The call took longer than ``timeout_s`` (its worker is killed) or ran out
            of its ``memory_mb``.
        RuntimeError
            The call failed otherwise (a defect) or its worker died.
        """
        try:
            w = self._idle.get(timeout=WORKER_START_S)
        except queue.Empty:
            raise RuntimeError(
                f"no detection worker became ready in {WORKER_START_S:g} s"
            ) from None
        start = time.monotonic()
        w.conn.send((fn, args, kwargs))
        if not w.conn.poll(self.timeout_s):
            self._replace(w)
            raise OverLimit(
                "time", f"the detection took longer than {self.timeout_s:g} s, this "
                "server's limit (--timeout-s); the request was stopped",
            )  # fmt: skip
        try:
            kind, value = w.conn.recv()
        except (EOFError, OSError):  # killed from outside (the kernel's OOM killer)
            code = w.proc.exitcode
            self._replace(w)
            raise RuntimeError(
                f"the detection worker died (exit code {code}) after "
                f"{time.monotonic() - start:.1f} s"
            ) from None
        if kind == "memory":
            self._replace(w)
            raise OverLimit(
                "memory", f"the detection needed more than {self.memory_mb:g} MB, this "
                "server's limit (--max-memory-mb); the request was stopped",
            )  # fmt: skip
        self._idle.put(w)
        if kind == "input":
            raise InputError(value)
        if kind == "error":
            raise RuntimeError(value)
        return value

    def close(self) -> None:
        self._closed = True
        with self._lock:
            workers = list(self._all)
        for w in workers:
            try:
                w.conn.send(None)
            except OSError:
                pass
            w.proc.join(2)
            w.stop()
