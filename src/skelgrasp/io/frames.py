"""Streams of camera frames (a bag, a live camera) and the detect loop that runs over them.

A frame source is any iterable of :class:`Frame`; :mod:`skelgrasp.io.bag` and
:mod:`skelgrasp.io.realsense` provide two. A source may yield a :class:`BadFrame` where a
frame could not be decoded, and go on. :func:`run_frames` detects on one frame or on
every frame, writes the results and prints a line per frame, so the loop is the same
(and testable with a hand-made list of frames) whatever the source.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.camera import Intrinsics
from ..core.errors import InputError
from .atomic import JsonLinesWriter
from .output import grasp_line, write_outputs

if TYPE_CHECKING:
    from ..config import DetectorConfig
    from ..result import Detection

__all__ = ["BadFrame", "Frame", "detect_frames", "run_frames"]


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame from a source.

    Attributes
    ----------
    depth_m : (H, W) float32
        z-depth in metres, 0 = invalid.
    intrinsics : Intrinsics
        The camera of ``depth_m``.
    color : (H, W, 3) uint8 BGR, optional
        Colour registered to ``depth_m`` (for the picture only).
    index : int
        Position of the frame in its source, from 0.
    stamp_ns : int, optional
        Capture time in nanoseconds (a ROS header stamp, the camera's clock).
    name : str
        What the frame is called in a report (``clutter/depth_3``); may be empty.
    """

    depth_m: np.ndarray
    intrinsics: Intrinsics
    color: np.ndarray | None = None
    index: int = 0
    stamp_ns: int | None = None
    name: str = ""


@dataclass(frozen=True)
class BadFrame:
    """A frame that its source or the detector could not use, in the frame's place.

    Attributes
    ----------
    index : int
        Position of the frame in its source, from 0.
    stamp_ns : int, optional
        Capture time in nanoseconds, when the message got as far as telling it.
    error : str
        Why, in one line (an :class:`~skelgrasp.core.errors.InputError`'s message).
    """

    index: int
    stamp_ns: int | None
    error: str


def detect_frames(
    frames: Iterable[Frame | BadFrame],
    *,
    config: DetectorConfig | None = None,
    cam_to_base: np.ndarray | None = None,
    workspace_mask: Path | None = None,
    keep_going: bool = False,
) -> Iterator[tuple[Frame, Detection] | BadFrame]:
    """Detect grasps in every frame, in order, through one :class:`~skelgrasp.stream.Stream`
    (the support is kept while the frames agree with it); yields ``(frame, detection)``.

    ``workspace_mask`` is a mask PNG (non-zero = workspace) of the frames' size, as
    ``skelgrasp detect --workspace-mask`` takes it; it is read once. A source's
    :class:`BadFrame` is passed on; with ``keep_going``, so is a frame on which the
    detector raises an :class:`InputError` (as a :class:`BadFrame`), and the loop goes
    on; without it the error ends the loop.
    """
    from ..config import DetectorConfig
    from ..stream import Stream
    from .files import load_mask

    config = config if config is not None else DetectorConfig()
    stream = Stream(config=config, cam_to_base=cam_to_base)  # the support kept between frames
    mask: np.ndarray | None = None
    for frame in frames:
        if isinstance(frame, BadFrame):
            yield frame
            continue
        if workspace_mask is not None and (mask is None or mask.shape != frame.depth_m.shape):
            mask = load_mask(workspace_mask, frame.depth_m.shape)
            stream.workspace_mask = mask
            stream.reset()
        rgb = None if frame.color is None else frame.color[:, :, ::-1].copy()  # BGR -> RGB
        try:
            det = stream.detect(frame.depth_m, frame.intrinsics, color=rgb)
        except InputError as exc:
            if not keep_going:
                raise
            yield BadFrame(index=frame.index, stamp_ns=frame.stamp_ns, error=str(exc))
            continue
        yield frame, det


def _frame_record(frame: Frame, det: Detection) -> dict[str, Any]:
    from .._version import __version__

    return {"index": frame.index, "stamp_ns": frame.stamp_ns, **det.to_dict(version=__version__)}


#: ``run_frames``' exit code when every frame of ``--all`` gave a detection.
ALL_FRAMES = 0
#: ... when some frames could not be decoded or detected on (each is reported), or the
#: source broke off after some frames; the others' results are written.
SOME_FRAMES_FAILED = 1


def run_frames(
    frames: Iterable[Frame | BadFrame],
    *,
    config: DetectorConfig,
    cam_to_base: np.ndarray | None = None,
    every_frame: bool = False,
    workspace_mask: Path | None = None,
    json_path: Path | None = None,
    viz_path: Path | None = None,
    echo: Callable[[str], None] = print,
    warn: Callable[[str], None] | None = None,
) -> int:
    """The loop of ``skelgrasp detect --bag/--realsense``; returns the exit code.

    Without ``every_frame`` it detects on the first frame and writes the JSON of
    ``skelgrasp detect --json`` and the picture; a bad frame is an :class:`InputError`.
    With it, it writes one JSON line per frame (``index``, ``stamp_ns`` and the
    detection) until the source ends or Ctrl-C, and prints the rate. A frame that cannot
    be decoded or detected on gets a line ``{"index", "stamp_ns", "error"}`` and a line
    on ``warn`` (stderr), and the loop goes on; a source that breaks off after some
    frames keeps their lines. The exit code is then :data:`ALL_FRAMES` (0) or
    :data:`SOME_FRAMES_FAILED` (1); no frame at all is an :class:`InputError` (exit 2).
    """

    if warn is None:
        warn = _stderr
    if every_frame and viz_path is not None:
        raise InputError("--viz draws one frame; use --index N instead of --all")
    results = detect_frames(frames, config=config, cam_to_base=cam_to_base,
                            workspace_mask=workspace_mask, keep_going=every_frame)  # fmt: skip
    if not every_frame:
        for result in results:
            if isinstance(result, BadFrame):  # pragma: no cover - sources raise here
                raise InputError(result.error)
            frame, det = result
            write_outputs(det, json_path, viz_path, frame.color)
            echo(f"frame {frame.index}{_stamp_text(frame)}: {grasp_line(det)}")
            return 0
        raise InputError("the source gave no frame")

    start = time.perf_counter()
    count = failed = 0
    broke_off: str | None = None
    writer = JsonLinesWriter(json_path) if json_path is not None else None
    with writer if writer is not None else nullcontext():
        try:
            for result in results:
                count += 1
                if isinstance(result, BadFrame):
                    failed += 1
                    if writer is not None:
                        writer.write({"index": result.index, "stamp_ns": result.stamp_ns,
                                      "error": result.error})  # fmt: skip
                    warn(f"frame {result.index}{_stamp_text(result)}: error: {result.error}")
                    continue
                frame, det = result
                if writer is not None:
                    writer.write(_frame_record(frame, det))
                rate = count / max(time.perf_counter() - start, 1e-9)
                echo(f"frame {frame.index}{_stamp_text(frame)}: {grasp_line(det)} [{rate:.1f} Hz]")
        except KeyboardInterrupt:  # the normal end of a live stream
            echo("stopped (Ctrl-C)")
        except InputError as exc:  # the source itself: keep what was done before it
            if count == 0:
                raise
            broke_off = str(exc)
        if count == 0:
            raise InputError("the source gave no frame")
    elapsed = time.perf_counter() - start
    failures = f", {failed} could not be used" if failed else ""
    echo(f"{count} frames in {elapsed:.2f} s: {count / elapsed:.2f} Hz{failures}")
    if writer is not None:
        echo(f"wrote {writer.path}")
    if broke_off is not None:
        warn(f"error: the source broke off after {count} frames: {broke_off}")
    return SOME_FRAMES_FAILED if failed or broke_off is not None else ALL_FRAMES


def _stderr(line: str) -> None:
    import sys

    print(line, file=sys.stderr)


def _stamp_text(frame: Frame | BadFrame) -> str:
    if frame.stamp_ns is None:
        return ""
    return f" @ {frame.stamp_ns / 1e9:.3f} s"
