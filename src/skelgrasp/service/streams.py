"""What the services keep of their streams between frames, and the frames' times.

A service detects each frame in a worker process (:mod:`.pool`), which keeps nothing
between calls: the service keeps each stream's :class:`~skelgrasp.stream.StreamState`
(the support, its intrinsics, the held grasp; a few kilobytes), hands it to whichever
worker detects the stream's next frame, and keeps the state that comes back. A worker
that is replaced loses nothing; a frame that fails leaves its stream's state as it was.

The ROS nodes each keep one stream, their frames'; the HTTP service keeps the
:data:`DEFAULT_STREAMS` most recently used of the streams its clients name
(:class:`StreamStore`). :class:`FrameTimes` counts the detections that kept their
support apart from those that fitted it, with their recent median times.
"""

from __future__ import annotations

import re
import statistics
import threading
from collections import OrderedDict, deque
from typing import Any

from ..core.errors import InputError
from ..stream import StreamState

__all__ = ["DEFAULT_STREAMS", "FrameTimes", "StreamStore", "check_stream_name"]

#: Named streams the HTTP service keeps, the most recently used.
DEFAULT_STREAMS = 16
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_RECENT = 64  # detections each median is taken over


def check_stream_name(name: str) -> str:
    """A stream's name as a client gives it: 1-64 letters, digits, ``_``, ``-``, ``.``."""
    if not _NAME.fullmatch(name):
        raise InputError(
            f"query parameter 'stream' is a name of 1-64 letters, digits, '_', '-' or '.', "
            f"got {name[:80]!r}"
        )
    return name


class StreamStore:
    """The states of the ``most`` most recently used named streams; thread-safe.

    Each stream remembers the key of the inputs it was made with (the options and files
    besides the frame): a frame with another key starts its stream afresh, as does one
    whose stream was dropped to make room for others.
    """

    def __init__(self, most: int = DEFAULT_STREAMS) -> None:
        if most < 1:
            raise InputError(f"--max-streams must be >= 1, got {most}")
        self.most = most
        self._lock = threading.Lock()
        self._streams: OrderedDict[str, tuple[tuple[Any, ...], StreamState]] = OrderedDict()

    def __len__(self) -> int:
        with self._lock:
            return len(self._streams)

    def get(self, name: str, key: tuple[Any, ...]) -> StreamState:
        """The state stream ``name``'s next frame starts from."""
        with self._lock:
            kept = self._streams.get(name)
            if kept is None or kept[0] != key:
                return StreamState()
            self._streams.move_to_end(name)
            return kept[1]

    def put(self, name: str, key: tuple[Any, ...], state: StreamState) -> None:
        """Stream ``name`` goes on from ``state``; the least recently used beyond
        ``most`` is dropped. Of two frames of one stream detected at once, the one that
        finishes last is what the next frame starts from."""
        with self._lock:
            self._streams[name] = (key, state)
            self._streams.move_to_end(name)
            while len(self._streams) > self.most:
                self._streams.popitem(last=False)


class FrameTimes:
    """Detections counted by whether their support was kept from the frame before
    (``"kept"``) or fitted (``"fitted"``: a lone frame, a stream's first, one after
    the camera or the table moved; the camera path, which has no support, too), with
    the median detection time of the last 64 of each; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count = {"kept": 0, "fitted": 0}
        self._ms: dict[str, deque[float]] = {k: deque(maxlen=_RECENT) for k in self._count}

    def add(self, kept: bool, detect_ms: float) -> None:
        kind = "kept" if kept else "fitted"
        with self._lock:
            self._count[kind] += 1
            self._ms[kind].append(detect_ms)

    def to_dict(self) -> dict[str, Any]:
        """``{"kept": N, "kept_median_ms": T, "fitted": N, "fitted_median_ms": T}``, a
        median None before the first of its kind."""
        with self._lock:
            out: dict[str, Any] = {}
            for kind, n in self._count.items():
                recent = self._ms[kind]
                out[kind] = n
                out[f"{kind}_median_ms"] = round(statistics.median(recent), 3) if recent else None
            return out
