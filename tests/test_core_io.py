"""File loaders on fixtures written in tmp_path, with exact expectations."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import tifffile

from skelgrasp import InputError, Intrinsics
from skelgrasp.io import load_cloud, load_depth, load_transform

INTR = Intrinsics(100.0, 100.0, 1.5, 1.0, 4, 3)
DEPTH = np.array([[1.0, 1.25, 0.0, 2.0], [0.5, 0.75, 1.0, 1.5], [3.0, 0.0, 1.0, 1.0]],
                 dtype=np.float32)  # fmt: skip


def test_png_npy_tiff_give_the_same_depth(tmp_path):
    cv2.imwrite(str(tmp_path / "d.png"), np.round(DEPTH * 4000).astype(np.uint16))
    np.save(tmp_path / "d.npy", DEPTH[:, :, None])
    tifffile.imwrite(tmp_path / "d.tiff", DEPTH)
    png = load_depth(tmp_path / "d.png", depth_scale=0.00025)
    npy = load_depth(tmp_path / "d.npy", intrinsics=INTR)
    tif = load_depth(tmp_path / "d.tiff")
    for got in (png, npy, tif):
        np.testing.assert_allclose(got, DEPTH, rtol=1e-6)


def test_range_becomes_z(tmp_path):
    tifffile.imwrite(tmp_path / "r.tiff", np.full((3, 4), 2.0, dtype=np.float32))
    z = load_depth(tmp_path / "r.tiff", intrinsics=INTR, depth_kind="range")
    u, v = 0, 2
    ray = np.array([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, 1.0])
    assert np.isclose(z[v, u], 2.0 / np.linalg.norm(ray))


def _write_pcd(path, xyz, width, height, binary):
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width * height}\n"
        f"DATA {'binary' if binary else 'ascii'}\n"
    )
    if binary:
        path.write_bytes(header.encode() + xyz.astype("<f4").tobytes())
    else:
        path.write_text(header + "\n".join(" ".join(f"{v:.6f}" for v in p) for p in xyz) + "\n")


@pytest.mark.parametrize("binary", [False, True])
def test_organized_pcd_depth(tmp_path, binary):
    xyz = np.zeros((12, 3), dtype=np.float32)
    xyz[:, 2] = DEPTH.ravel()
    xyz[2] = np.nan  # a missing point
    _write_pcd(tmp_path / "o.pcd", xyz, 4, 3, binary)
    got = load_depth(tmp_path / "o.pcd")
    np.testing.assert_allclose(got, DEPTH)


def test_clouds_pcd_ply_npy(tmp_path):
    xyz = np.array([[0, 0, 1], [0.1, 0.2, 1.5], [np.nan, 0, 1], [1, 2, 3]], dtype=np.float32)
    _write_pcd(tmp_path / "c.pcd", xyz, 4, 1, True)
    np.save(tmp_path / "c.npy", xyz)
    ply = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
           "property float z\nend_header\n"
           + "\n".join(" ".join(str(v) for v in p) for p in xyz) + "\n")  # fmt: skip
    (tmp_path / "c.ply").write_text(ply)
    expected = xyz[[0, 1, 3]]
    for name in ("c.pcd", "c.npy", "c.ply"):
        np.testing.assert_allclose(load_cloud(tmp_path / name), expected, rtol=1e-6)


def test_transforms(tmp_path):
    t = np.eye(4)
    t[:3, 3] = [0.1, 0.2, 0.3]
    (tmp_path / "t.json").write_text(json.dumps({"matrix": t.tolist()}))
    np.savetxt(tmp_path / "t.txt", t)
    (tmp_path / "t.tf").write_text("cam\nworld\n0.1 0.2 0.3\n1 0 0\n0 1 0\n0 0 1\n")
    for name in ("t.json", "t.txt", "t.tf"):
        np.testing.assert_allclose(load_transform(tmp_path / name), t)
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(InputError, match="transform"):
        load_transform(tmp_path / "bad.txt")


def test_unknown_format_and_8bit_png(tmp_path):
    (tmp_path / "d.bmp").write_bytes(b"x")
    with pytest.raises(InputError, match="unknown depth format"):
        load_depth(tmp_path / "d.bmp")
    cv2.imwrite(str(tmp_path / "d8.png"), np.ones((3, 4), dtype=np.uint8))
    with pytest.raises(InputError, match="16-bit"):
        load_depth(tmp_path / "d8.png")


def test_integer_npy_depth_uses_the_depth_scale(tmp_path):
    np.save(tmp_path / "mm.npy", np.round(DEPTH * 1000).astype(np.uint16))
    np.testing.assert_allclose(load_depth(tmp_path / "mm.npy"), DEPTH, rtol=1e-6)
