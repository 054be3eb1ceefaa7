"""Integration on real Primesense frames from ../shared/data (skipped when absent)."""

from __future__ import annotations

import cv2
import numpy as np

from skelgrasp import detect, load_intrinsics

FRAMES = [("single_object", i) for i in range(10)] + [("clutter", i) for i in range(5)]


def _grasp_inside_mask(shared_data, folder, i):
    root = shared_data / "gqcnn_primesense"
    intr = load_intrinsics(root / "primesense.intr")
    depth = np.load(root / folder / f"depth_{i}.npy")
    mask = cv2.imread(str(root / folder / f"segmask_{i}.png"), cv2.IMREAD_GRAYSCALE) > 0
    det = detect(depth, intr)
    for g in det.grasps:
        if mask[int(round(g.v_px)), int(round(g.u_px))]:
            return True
    return False


def test_primesense_frames_give_grasps_inside_the_mask(shared_data):
    hits = [_grasp_inside_mask(shared_data, folder, i) for folder, i in FRAMES]
    # Measured floor (see the README's "what is still weak"): the goal is 15/15.
    assert sum(hits) >= FLOOR, hits


FLOOR = 2
