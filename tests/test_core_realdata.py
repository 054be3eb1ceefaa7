"""Integration on real Primesense frames from ../shared/data (skipped when absent)."""

from __future__ import annotations

import cv2
import numpy as np

from skelgrasp import detect, load_intrinsics
from skelgrasp.eval.frames import finger_regions

FRAMES = [("single_object", i) for i in range(10)] + [("clutter", i) for i in range(5)]

# Measured on these 15 frames (see the issue note). The goal is all 15; this
# floor guards the measured level against regressions.
FLOOR = 7


def _good_grasp(shared_data, folder, i) -> bool:
    """A grasp whose centre is on the object mask and whose finger footprints are off it."""
    root = shared_data / "gqcnn_primesense"
    intr = load_intrinsics(root / "primesense.intr")
    depth = np.load(root / folder / f"depth_{i}.npy")
    mask = cv2.imread(str(root / folder / f"segmask_{i}.png"), cv2.IMREAD_GRAYSCALE) > 0
    det = detect(depth, intr)
    for g in det.grasps:
        left, right = finger_regions(g, mask.shape, intr)
        if mask[int(round(g.v_px)), int(round(g.u_px))] and not (mask & (left | right)).any():
            return True
    return False


def test_primesense_frames_give_grasps_on_the_object(shared_data):
    hits = [_good_grasp(shared_data, folder, i) for folder, i in FRAMES]
    assert sum(hits) >= FLOOR, hits
