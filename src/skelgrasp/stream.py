"""Detections on the frames of one view, keeping what holds between them.

A camera over a table or a bin sees the same support frame after frame; only the
objects change. :class:`Stream` detects on each frame as :func:`~skelgrasp.detect` does,
but hands it the previous frame's support: while the frame agrees with it (the frame's
fit sample lies on its plane, :func:`~skelgrasp.scene.support.keep_support`), the plane,
its frame and so the height map's cells stay those of the first frame, and the support's
fit is skipped. A camera or a table that moves, or a new intrinsics, fits it anew.

``skelgrasp detect --all`` (bags, RealSense) runs its frames through one.
"""

from __future__ import annotations

import numpy as np

from .config import DetectorConfig
from .core.camera import Intrinsics
from .detector import detect
from .result import Detection
from .scene.support import Support

__all__ = ["Stream"]


class Stream:
    """Detect on the frames of one view in order, keeping the support between them.

    Parameters
    ----------
    config, cam_to_base, workspace_mask
        As :func:`~skelgrasp.detect` takes them, for every frame.

    Attributes
    ----------
    frames : int
        Frames detected on.
    refits : int
        Frames whose support was fitted anew (the first one included).
    """

    def __init__(
        self,
        *,
        config: DetectorConfig = DetectorConfig(),
        cam_to_base: np.ndarray | None = None,
        workspace_mask: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self.cam_to_base = cam_to_base
        self.workspace_mask = workspace_mask
        self.frames = 0
        self.refits = 0
        self._support: Support | None = None
        self._intrinsics: Intrinsics | None = None

    def detect(
        self, depth: np.ndarray, intrinsics: Intrinsics, color: np.ndarray | None = None
    ) -> Detection:
        """:func:`~skelgrasp.detect` on the next frame; raises what it raises (the
        stream keeps its support for the frame after)."""
        previous = self._support if intrinsics == self._intrinsics else None
        det = detect(
            depth, intrinsics, config=self.config, cam_to_base=self.cam_to_base,
            workspace_mask=self.workspace_mask, color=color, support=previous,
        )  # fmt: skip
        self.frames += 1
        if det.support is not None:
            self.refits += not det.support.kept
            self._support, self._intrinsics = det.support, intrinsics
        return det

    def reset(self) -> None:
        """Forget the support: the next frame fits it anew."""
        self._support = self._intrinsics = None
