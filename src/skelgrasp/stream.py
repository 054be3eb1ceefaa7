"""Detections on the frames of one view, keeping what holds between them.

A camera over a table or a bin sees the same support frame after frame; only the
objects change. :class:`Stream` detects on each frame as :func:`~skelgrasp.detect` does,
but hands it the previous frame's support: while the frame agrees with it (the frame's
fit sample lies on its plane, :func:`~skelgrasp.scene.support.find_support`), the plane,
its frame and so the height map's cells stay those of the first frame, and the support's
fit is skipped. A camera or a table that moves, or a new intrinsics, fits it anew.

On a kept support the stream also holds its grasp (``hold_score``): when the previous
frame's first grasp is still a valid candidate (its centre within ``hold_m`` and its
closing direction within ``hold_rad``, in the support frame) scoring within
``hold_score`` of this frame's best, it stays first, so that sensor noise that reorders
equally good grasps does not make the robot's target jump.

``skelgrasp detect --all`` (bags, RealSense) runs its frames through one. What a stream
carries from frame to frame is one small :class:`StreamState` (``Stream.state``): the
services keep it between requests and hand it to the worker process that detects the
next frame (:mod:`skelgrasp.service`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from .config import DetectorConfig
from .core.camera import Intrinsics
from .core.checks import positive
from .detector import detect
from .grasps import grasp_maker
from .result import Detection, Grasp
from .scene.support import Support
from .stages.candidates import wrap_angle
from .stages.ranking import ranked_grasp

__all__ = ["Stream", "StreamState"]


class StreamState(NamedTuple):
    """What a stream carries from one frame to the next; picklable.

    Attributes
    ----------
    support : Support or None
        The last frame's support (None before the first, or on the camera path).
    intrinsics : Intrinsics or None
        The camera it was found with: a frame with other intrinsics fits anew.
    held : Grasp or None
        The last frame's first grasp, which the next frame may hold.
    """

    support: Support | None = None
    intrinsics: Intrinsics | None = None
    held: Grasp | None = None


class Stream:
    """Detect on the frames of one view in order, keeping the support between them.

    Parameters
    ----------
    config, cam_to_base, workspace_mask
        As :func:`~skelgrasp.detect` takes them, for every frame.
    hold_score : float
        The previous frame's grasp stays first while it scores within this of the best
        (``"geometric"`` ranking only); 0 never holds it.
    hold_m, hold_rad : float
        How far its centre may move and its closing direction turn (modulo pi) and
        still be the same grasp.
    state : StreamState, optional
        Go on from an earlier stream's :attr:`state` (a service keeps it between
        frames); by default the first frame starts afresh.

    Attributes
    ----------
    frames : int
        Frames detected on.
    refits : int
        Frames whose support was fitted anew (the first one included).
    holds : int
        Frames whose first grasp is the previous frame's, held over a better-scoring one.
    state : StreamState
        What the next frame starts from.
    """

    def __init__(
        self,
        *,
        config: DetectorConfig = DetectorConfig(),
        cam_to_base: np.ndarray | None = None,
        workspace_mask: np.ndarray | None = None,
        hold_score: float = 0.05,
        hold_m: float = 0.01,
        hold_rad: float = math.radians(10.0),
        state: StreamState | None = None,
    ) -> None:
        for name, value in (("hold_score", hold_score), ("hold_m", hold_m),
                            ("hold_rad", hold_rad)):  # fmt: skip
            positive(value, name, zero_ok=True)
        self.config = config
        self.cam_to_base = cam_to_base
        self.workspace_mask = workspace_mask
        self.hold_score, self.hold_m, self.hold_rad = hold_score, hold_m, hold_rad
        self.frames = 0
        self.refits = 0
        self.holds = 0
        self.state = StreamState() if state is None else state

    def detect(
        self, depth: np.ndarray, intrinsics: Intrinsics, color: np.ndarray | None = None
    ) -> Detection:
        """:func:`~skelgrasp.detect` on the next frame; raises what it raises (the
        stream keeps its support for the frame after)."""
        last = self.state
        previous = last.support if intrinsics == last.intrinsics else None
        det = detect(
            depth, intrinsics, config=self.config, cam_to_base=self.cam_to_base,
            workspace_mask=self.workspace_mask, color=color, support=previous,
        )  # fmt: skip
        self.frames += 1
        if det.support is None:
            self.state = last._replace(held=det.best)
            return det
        self.refits += not det.support.kept
        if det.support.kept and last.held is not None and self.hold_score > 0:
            det = self._hold(det, last.held)
        self.state = StreamState(det.support, intrinsics, det.best)
        return det

    def reset(self) -> None:
        """Forget the support and the held grasp: the next frame starts afresh."""
        self.state = StreamState()

    def _hold(self, det: Detection, held: Grasp) -> Detection:
        """``det`` with ``held``'s candidate first, if one of this frame's objects still
        has it (see the module docstring)."""
        best = det.grasps[0] if det.grasps else None
        if best is None or best.ranking is None or held.position_support_m is None:
            return det
        floor = best.ranking["score"] - self.hold_score
        hm, found = det.heightmap, None  # (object, candidate, score): the first best
        for obj in det.objects:
            c = obj.candidates
            if obj.ranking is None:
                return det
            near = np.linalg.norm(hm.cell_to_support(c.centres_uv[:, 0], c.centres_uv[:, 1])
                                  - held.position_support_m[:2], axis=1) <= self.hold_m  # fmt: skip
            # On the height map a candidate's support-frame yaw is minus its angle.
            turn = np.abs(wrap_angle(-c.angles_rad - held.yaw_support_rad))
            same = near & c.valid & (obj.ranking.score >= floor) & (turn <= self.hold_rad)
            for i in np.flatnonzero(same):
                if found is None or obj.ranking.score[i] > found[2]:
                    found = (obj, int(i), float(obj.ranking.score[i]))
        if found is None:
            return det
        obj, i, score = found
        if obj.object_id == best.object_id and score >= best.ranking["score"]:
            return det  # this frame's best anyway
        g = ranked_grasp(obj, i, self.config, grasp_maker(det, self.config, self.cam_to_base))
        self.holds += 1
        others = tuple(o for o in det.grasps if o.object_id != g.object_id)
        return replace(det, grasps=(g, *others))
